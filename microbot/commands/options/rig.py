"""``microbot rig``'s arguments and checks (see ``microbot.commands.rig``). The virtual rig's settings default to
its own (``microbot.virtual_rig.device.VirtualRigConfig``), filled in when the command runs: ``--help`` imports nothing
heavy."""
from __future__ import annotations

import argparse

from microbot.commands.options.common import check_live
from microbot.commands.options.rig_flags import add_plant_arguments

RIG_DEFAULT = "default: the virtual rig's own"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="rig_command", metavar="{virtual,calibrate}", required=True)
    v = sub.add_parser("virtual", help="emulated coil driver on a pty + two MJPEG cameras, driven by one sim world; "
                                       "prints {\"port\", \"cameras\"} as JSON first")
    add_plant_arguments(v)
    v.add_argument("--clock", choices=("real", "virtual"), default="real",
                   help="real (default): the world runs in real time, as hardware does; virtual: lock-step, the world "
                        "moves only on the host's 'advance' command (tests and benchmarks; figures say which)")
    v.add_argument("--control", metavar="HOST:PORT", help="also take the rig's commands over TCP there (port 0: any "
                                                           "free one; printed as \"control\"): a trainer attaches with "
                                                           "--rig-control")
    v.add_argument("--fps", type=float, help=f"camera frame rate, Hz ({RIG_DEFAULT})")
    v.add_argument("--physics-dt", type=float, help="physics step, s (default: 0.02 with --clock real, 0.01 with "
                                                    "--clock virtual)")
    v.add_argument("--fov-mm", type=float, help=f"field of view of both cameras, mm ({RIG_DEFAULT})")
    v.add_argument("--start-mm", type=float, nargs=3, help=f"initial MR position, mm, lying along x ({RIG_DEFAULT}: "
                                                           "on the floor)")
    v.add_argument("--seed", type=int, help=f"seed of the rig's simulation ({RIG_DEFAULT})")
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


def check(args: argparse.Namespace) -> None:
    check_live(args)
