"""The rig flags that ``microbot rig virtual`` and ``microbot train --rig`` share (light: no torch here): the
virtual rig's plant (``microbot.virtual_rig.plant``) and, for training, which rig to train on."""
from __future__ import annotations

import argparse

from microbot.errors import UserError

# plant flag -> (type, help); values in the units their names say (mm and degrees at the edge)
PLANT_FLAGS = {
    "--moment-scale": (float, "MR moment / the model's"),
    "--drag-scale": (float, "drag / the model's"),
    "--coil-gain-std": (float, "spread of the per-coil field gains (1 +- std)"),
    "--coil-tau-s": (float, "coil current time constant, s"),
    "--command-delay-s": (float, "dead time before a set-point acts, s"),
    "--camera-delay-s": (float, "capture-to-host delay of a frame, s"),
    "--coil-shift-mm": (float, "spread of each coil's position off the model, mm"),
    "--coil-tilt-deg": (float, "spread of each coil's axis off the model, degrees"),
    "--noise-std": (float, "camera sensor noise, grey levels"),
    "--blur-sigma-px": (float, "optical blur, px"),
}


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """The virtual rig's plant: a name or YAML file, then single values (default: the realistic mismatch)."""
    g = parser.add_argument_group("virtual rig plant (how it differs from the training sim; default: the realistic "
                                  "mismatch, microbot.virtual_rig.plant)")
    g.add_argument("--plant", metavar="NAME|FILE", help="realistic (default), slow, laggy, strong (the plant "
                                                        "matrix), ideal (the training sim itself), or a YAML file of "
                                                        "plant keys")
    g.add_argument("--field-model", default=None, help="the plant's field model (name or YAML; default: paper)")
    for flag, (kind, text) in PLANT_FLAGS.items():
        g.add_argument(flag, type=kind, help=text)


def plant_argv(args: argparse.Namespace) -> list[str]:
    """The plant flags that were given, as arguments for ``microbot rig virtual``."""
    out = []
    for flag in ("--plant", "--field-model", *PLANT_FLAGS):
        value = getattr(args, flag[2:].replace("-", "_"), None)
        if value is not None:
            out += [flag, str(value)]
    return out


def add_rig_arguments(parser: argparse.ArgumentParser, what: str = "training on the rig (recipes/rig/...)") -> None:
    """``--rig ...``: train a rig recipe (or evaluate a policy) on a rig instead of the simulation."""
    g = parser.add_argument_group(what)
    g.add_argument("--rig", metavar="virtual|PORT", help="virtual: start a virtual rig for the run; PORT: the coil "
                                                         "driver's serial port of a real rig (with --cameras)")
    g.add_argument("--cameras", nargs=2, metavar=("TOP", "SIDE"), help="a real rig's camera URIs")
    g.add_argument("--calibration", default="auto", help="camera calibration file (microbot rig calibrate), or auto: "
                                                         "fit it from the ROI's corner marks at the start")
    g.add_argument("--rig-control", metavar="HOST:PORT", help="a virtual rig started elsewhere (`microbot rig virtual "
                                                              "--control HOST:PORT`): its port is --rig, its "
                                                              "streams --cameras")
    g.add_argument("--rig-clock", choices=("virtual", "real"), default="virtual",
                   help="--rig virtual: lock-step virtual clock (default; as fast as the machine allows) or real "
                        "time. A real rig always runs in real time")
    g.add_argument("--operator", choices=("stdin", "none"), default="none",
                   help="when homing fails: stdin asks the person at the rig once (Enter to go on); none (default) "
                        "stops safely with a checkpoint")
    add_plant_arguments(parser)


def check_rig_arguments(args: argparse.Namespace) -> None:
    """The rig flags fit together (before any heavy import)."""
    rig = getattr(args, "rig", None)
    plant = plant_argv(args)
    if rig is None:
        extra = [f for f in ("cameras", "rig_control") if getattr(args, f, None)] + (["plant flags"] if plant else [])
        if extra:
            raise UserError(f"--{extra[0].replace('_', '-')} needs --rig (virtual or a serial port)")
        return
    if rig != "virtual" and not args.cameras:
        raise UserError(f"--rig {rig}: a real rig needs --cameras TOP SIDE")
    if args.rig_control and not args.cameras:
        raise UserError("--rig-control: give the virtual rig's port as --rig and its streams as --cameras")
    if rig != "virtual" and plant and not args.rig_control:
        raise UserError("plant flags describe a virtual rig: a real rig is what it is (drop them, or --rig virtual)")


def rig_spec_kwargs(args: argparse.Namespace) -> dict | None:
    """``microbot.apps.rig.train.RigSpec`` keywords of the arguments (None: no --rig)."""
    if getattr(args, "rig", None) is None:
        return None
    virtual = ["--clock", args.rig_clock, *plant_argv(args)]
    return {"target": args.rig, "cameras": list(args.cameras or []), "calibration": args.calibration,
            "control": args.rig_control, "virtual_args": virtual, "operator": args.operator, "flags": rig_argv(args)}


def rig_argv(args: argparse.Namespace) -> list[str]:
    """The rig flags that were given (defaults left out), as arguments again: what a printed command that goes on
    with the same rig (``--resume RUN ...``) needs."""
    out = ["--rig", args.rig]
    if args.cameras:
        out += ["--cameras", *args.cameras]
    if args.calibration != "auto":
        out += ["--calibration", args.calibration]
    if args.rig_control:
        out += ["--rig-control", args.rig_control]
    if args.rig_clock != "virtual":
        out += ["--rig-clock", args.rig_clock]
    if args.operator != "none":
        out += ["--operator", args.operator]
    return out + plant_argv(args)
