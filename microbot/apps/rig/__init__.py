"""The rig apps: training on the rig (before/after evaluations), the rig evaluation, the sim-vs-rig comparison and
system identification from a rig's log."""
