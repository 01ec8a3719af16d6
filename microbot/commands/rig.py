"""``microbot rig virtual`` runs the virtual rig; ``microbot rig calibrate`` fits and saves the camera calibration.
Arguments in ``microbot.commands.options.rig``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from microbot.virtual_rig.device import VirtualRigConfig
from microbot.virtual_rig.serve import calibrate, config_from_args, serve


def with_rig_defaults(args):
    """``args`` with every virtual-rig setting not given filled in from ``VirtualRigConfig`` (mm at the edge; the
    plant's from its own defaults, the physics step from the clock)."""
    d = VirtualRigConfig()
    given = {"fps": d.fps, "fov_mm": d.fov * 1e3, "start_mm": [x * 1e3 for x in d.start[:3]], "seed": d.seed}
    for key, default in given.items():
        if getattr(args, key, None) is None:
            setattr(args, key, default)
    return args


def run(args) -> int:
    if args.rig_command == "virtual":
        return serve(config_from_args(with_rig_defaults(args)),
                     commands=sys.stdin if args.commands == "stdin" else None, control=args.control)
    print(json.dumps(calibrate(args.cameras, Path(args.out), args.roi_mm, args.max_residual_px)))
    return 0
