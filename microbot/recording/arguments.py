"""The ``RolloutLogger`` constructor's argument checks (``ValueError`` naming the argument and its unit)."""
from __future__ import annotations

import math

MODES = ("train", "eval", "rig")


def check_args(mode, control_period_s, max_segment_bytes, process_every, image_every, world_spacing_m, worlds):
    """``ValueError`` for a bad constructor argument, naming it and its unit."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not (control_period_s > 0 and math.isfinite(control_period_s)):
        raise ValueError(f"control_period_s must be a positive number of seconds, got {control_period_s!r}")
    if max_segment_bytes is not None and max_segment_bytes < 2**16:
        raise ValueError(f"max_segment_bytes must be at least 64 KiB (or None), got {max_segment_bytes}")
    if process_every is not None and process_every < 1:
        raise ValueError(f"process_every must be >= 1 step, got {process_every}")
    if image_every < 1:
        raise ValueError(f"image_every must be >= 1, got {image_every}")
    if world_spacing_m < 0:
        raise ValueError(f"world_spacing_m must be >= 0 m, got {world_spacing_m}")
    if isinstance(worlds, str) and worlds != "all":
        raise ValueError(f"worlds must be an int, a list of indices or 'all', got {worlds!r}")
    if isinstance(worlds, int) and worlds < 1:
        raise ValueError(f"worlds must sample at least 1 world, got {worlds!r}")
