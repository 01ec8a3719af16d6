"""TorchRL environments with the microbot spec: the simulated EAS and the real rig (same spec, asserted by tests).

Importing this imports neither OpenCV nor pyserial: the rig's modules load them only when a rig is opened."""
from microbot.envs.real_eas import RealEAS, RealEASConfig, RecoveryFailed, RigInterrupted, RigSafeStop
from microbot.envs.sim_eas import SimEAS, SimEASConfig

__all__ = ["SimEAS", "SimEASConfig", "RealEAS", "RealEASConfig", "RecoveryFailed", "RigInterrupted", "RigSafeStop"]
