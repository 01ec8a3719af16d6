"""Options that several commands share, worded once."""
from __future__ import annotations

import argparse

from microbot import preflight
from microbot.errors import UserError
from microbot.files import folders
from microbot.live.address import LIVE_HELP, parse_address


def add_out(parser: argparse.ArgumentParser, writes: str) -> None:
    """``--out DIR`` and ``--overwrite``: where the command writes ``writes``."""
    parser.add_argument("--out", metavar="DIR", help=f"write {writes} into DIR (default: a new folder under the logs "
                                                     "root, ./logs or $MICROBOT_LOGS; its path is printed first)")
    parser.add_argument("--overwrite", action="store_true", help="replace what an earlier run left in --out DIR")


def add_device(parser: argparse.ArgumentParser, default: str | None = "cpu") -> None:
    shown = default or "the run's own"
    parser.add_argument("--device", default=default, help=f"cpu | cuda | cuda:N | auto (default: {shown})")


def add_seed(parser: argparse.ArgumentParser, default: int, what: str) -> None:
    parser.add_argument("--seed", type=int, default=default, help=f"seed of {what} (default: %(default)s)")


def add_no_figures(parser: argparse.ArgumentParser, figures: str) -> None:
    parser.add_argument("--no-figures", action="store_true", help=f"skip {figures} (JSON only; no matplotlib)")


def check_out_and_device(args: argparse.Namespace) -> None:
    """``--out`` is not a file or a run's own folder, the logs root is usable, ``--device`` is a device."""
    if getattr(args, "out", None):
        folders.check_out(args.out)
    else:
        folders.logs_root()
    preflight.check_device(getattr(args, "device", None))


def add_live(parser: argparse.ArgumentParser) -> None:
    """``--live [HOST:]PORT``: also serve the command's log live (``microbot.live.server``)."""
    parser.add_argument("--live", metavar="[HOST:]PORT", help=LIVE_HELP)


def check_live(args: argparse.Namespace) -> None:
    """A ``--live`` address that does not parse is refused before the heavy imports (a taken port is refused when
    the command starts, ``microbot.live.address.from_cli``)."""
    if getattr(args, "live", None) is not None:
        try:
            parse_address(args.live)
        except ValueError as e:
            raise UserError(f"--live: {e}") from None


def add_with(parser: argparse.ArgumentParser) -> None:
    """``--with FILE``: a recipe fragment (e.g. ``microbot sysid``'s ``sysid.yaml``) applied as overrides."""
    parser.add_argument("--with", dest="fragments", metavar="FILE", action="append", default=[],
                        help="a YAML recipe fragment (sections of recipe keys, e.g. sysid.yaml's randomize:) applied "
                             "on top of the recipe, before the command line's overrides; repeatable")

