"""The ``microbot`` command: every user entry point is one sub-command here.

Each sub-command is a module of this package with ``run(args) -> int``, and its arguments: ``add_arguments(parser)``
and ``check(args)`` in ``microbot.commands.options.<name>`` (light: no torch, no simulator) or, for the commands
without one, in the module itself. A module is imported only when its command runs, and only after its arguments
parse (positionals such as ``key=value`` overrides anywhere among the options) and pass their checks, so ``--help``
and a bad argument answer in well under a second and a machine without the optional packages (OpenCV, pyserial,
matplotlib) can still run the others. A user's error (a bad recipe, a
missing checkpoint, a device that is not there) is one line on stderr and exit status 2; a failed write (a full
disk) 74; training stopped by a signal exits 128 + signal. A command that writes prints the folder it writes into
as its first line, ``out: DIR`` (``microbot.files.folders``).
Under ``torchrun`` (several processes) only the commands in ``SPREAD`` run, in one process group
(``microbot.runs.distributed.session``); the others refuse, as every process would do the same work.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

from microbot.errors import UserError

# name -> one-line help. Add a command by adding a module microbot/commands/<name>.py and a line here.
COMMANDS: dict[str, str] = {
    "train": "train PPO from a recipe (recipes/*.yaml or a path) with key=value overrides; --resume a run",
    "eval": "evaluate a run or checkpoint in sim, into a new folder: eval.json and the paper's figures",
    "compare": "RL run vs the paper's PID on the same targets: rise time, min distance (JSON, Fig. 4a/4b)",
    "follow": "follow a trajectory recipe (recipes/trajectories) with a run's policy or the PID; JSON + MCAP",
    "navigate": "plan and navigate a scene (recipes/navigation; static or moving obstacles) with any policy",
    "robustness": "a run's error against a physical parameter off its nominal value (JSON + PNG)",
    "reproduce": "the paper's figures with the RL policy beside the paper's (report.md; --scale smoke|full|cpu)",
    "sysid": "fit moment, drag scale, buoyancy and field gains to logged runs (MCAP/rollouts); "
             "writes a recipe fragment",
    "policies": "the policy zoo: list trained policies with their figures; `policies add RUN --name NAME`; "
                "`policies evaluate NAME` again after a task change; use one anywhere as zoo:NAME",
    "replay": "summarise a rollout MCAP log (channels, episodes, final distances); PNG plots",
    "hw": "coil-driver firmware without a board: `hw sim` runs it in simavr on a pty; `hw build`",
    "rig": "`rig virtual`: emulated coils + MJPEG cameras on one sim world; `rig calibrate`: camera maps",
}

SPREAD = ("train", "eval", "reproduce")  # the commands that run on several ranks (torchrun)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="microbot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_ in COMMANDS.items():
        sub.add_parser(name, help=help_)  # each command's own arguments are added when it runs (see main)
    return parser


def _front(name: str):
    """The module that holds a command's arguments: its light ``options`` module, else the command's own."""
    light = f"microbot.commands.options.{name}"
    return importlib.import_module(light if importlib.util.find_spec(light) else f"microbot.commands.{name}")


def _parse(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """The arguments, positionals anywhere among the options (``train R --resume RUN ppo.lr=1e-3``); a command with
    sub-commands of its own (``rig virtual ...``), which argparse cannot intermix, in order."""
    try:
        return parser.parse_intermixed_args(argv)
    except TypeError:  # argparse: "parse_intermixed_args: positional arg with nargs=A..." (sub-commands)
        return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        build_parser().print_help()
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"microbot: unknown command {name!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and name not in SPREAD:
        print(f"microbot {name}: runs in one process; start it without torchrun (several ranks run only "
              f"{', '.join(SPREAD)})", file=sys.stderr)
        return 2
    front = _front(name)
    parser = argparse.ArgumentParser(prog=f"microbot {name}", description=COMMANDS[name])
    front.add_arguments(parser)
    args = _parse(parser, argv[1:])
    try:
        check = getattr(front, "check", None)
        if check is not None:
            check(args)  # before the command's imports: a bad argument answers at once
        return int(importlib.import_module(f"microbot.commands.{name}").run(args) or 0)
    except UserError as e:
        print(f"microbot {name}: {e}", file=sys.stderr)
        return 128 + e.signum if hasattr(e, "signum") else e.exit_status
    except BrokenPipeError:  # stdout closed early (`microbot eval RUN | head -1` for the folder): the work is done
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes it
        return 0
