"""The choices and defaults of the apps' parameters that the command line offers and checks before it imports the
apps (plain data, no torch here)."""
from __future__ import annotations

# robustness: the physical parameters a test puts off nominal, and the factors on the nominal value it tries
PARAMETERS = ("moment", "buoyancy", "field_gain", "drag_scale", "friction")
FACTORS = (0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5)
# sysid: the quantity that fixes the one absolute scale of a fit from motion alone
ANCHORS = ("net_weight", "moment", "drag_scale")
