"""The virtual rig: a stand-in for the EAS hardware beside ``microbot.hw`` (a device, not an app) -- its plant (the sim
made to differ), the device that steps it and serves its cameras and emulated coil driver, its command line bodies,
and the clients that start or attach to one."""
