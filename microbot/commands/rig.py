"""``microbot rig virtual`` runs the virtual rig; ``microbot rig calibrate`` fits and saves the camera calibration."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from microbot.apps.rig import VirtualRigConfig, calibrate, config_from_args, serve
from microbot.commands.options.rig_flags import add_plant_arguments


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="rig_command", metavar="{virtual,calibrate}", required=True)
    v = sub.add_parser("virtual", help="emulated coil driver on a pty + two MJPEG cameras, driven by one sim world; "
                                       "prints {\"port\", \"cameras\"} as JSON first")
    d = VirtualRigConfig()
    add_plant_arguments(v)
    v.add_argument("--clock", choices=("real", "virtual"), default="real",
                   help="real (default): the world runs in real time, as hardware does; virtual: lock-step, the world "
                        "moves only on the host's 'advance' command (tests and benchmarks; figures say which)")
    v.add_argument("--control", metavar="HOST:PORT", help="also take the rig's commands over TCP there (port 0: any "
                                                           "free one; printed as \"control\"): a trainer attaches with "
                                                           "--rig-control")
    v.add_argument("--fps", type=float, default=d.fps, help="camera frame rate, Hz (default: %(default)s)")
    v.add_argument("--physics-dt", type=float, default=None,
                   help="physics step, s (default: 0.02 with --clock real, 0.01 with --clock virtual)")
    v.add_argument("--fov-mm", type=float, default=d.fov * 1e3, help="field of view of both cameras, mm")
    v.add_argument("--start-mm", type=float, nargs=3, default=[x * 1e3 for x in d.start[:3]],
                   help="initial MR position, mm (lying along x)")
    v.add_argument("--seed", type=int, default=d.seed)
    v.add_argument("--live", metavar="[HOST:]PORT", help="also serve the rig's true state and both camera views live "
                                                         "to Foxglove/Lichtblick (ws://HOST:PORT; host 127.0.0.1 "
                                                         "unless given)")
    v.add_argument("--commands", choices=("stdin", "none"), default="stdin",
                   help="stdin (default): read test commands from stdin, stop at its EOF; none: read nothing, run "
                        "until SIGINT/SIGTERM (for a background job or a service)")
    c = sub.add_parser("calibrate", help="fit each camera's pixel->metre map from the ROI's corner marks and save it")
    c.add_argument("--cameras", nargs=2, required=True, metavar=("TOP", "SIDE"),
                   help="camera URIs (see microbot.vision.sources)")
    c.add_argument("--out", default="rig_calibration.json", help="output file (.json or .yaml; default: %(default)s)")
    c.add_argument("--roi-mm", type=float, nargs=3, default=[20.0, 20.0, 10.0],
                   help="ROI size, mm (marks at its corners)")
    c.add_argument("--max-residual-px", type=float, default=1.0, help="refuse a fit worse than this (RMS px)")


def run(args) -> int:
    if args.rig_command == "virtual":
        return serve(config_from_args(args), commands=sys.stdin if args.commands == "stdin" else None,
                     control=args.control)
    print(json.dumps(calibrate(args.cameras, Path(args.out), args.roi_mm, args.max_residual_px)))
    return 0
