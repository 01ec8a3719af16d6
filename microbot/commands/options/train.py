"""``microbot train``'s arguments and checks (see ``microbot.commands.train``)."""
from __future__ import annotations

import argparse
from pathlib import Path

from microbot import preflight
from microbot.commands.options.common import add_live, add_with, check_live
from microbot.commands.options.rig_flags import add_rig_arguments, check_rig_arguments
from microbot.errors import RunDirError, UserError
from microbot.files import folders
from microbot.files.fragments import fragment_overrides


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", nargs="?", help="recipe name in recipes/ (e.g. quickstart) or a path to a .yaml; "
                        "left out with --resume RUN_DIR: the run's own config.yaml")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. ppo.lr=1e-3 env.num_worlds=64")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue this run (its checkpoints/latest.pt) with its "
                        "own settings, or with the recipe given (a warning names what it changes)")
    parser.add_argument("--run-dir", help="write the run here (default: a new logs/<recipe>-<time>/, printed first)")
    parser.add_argument("--overwrite", action="store_true", help="replace the run already in --run-dir")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation after training")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_live(parser)
    add_with(parser)
    add_rig_arguments(parser)


def check(args: argparse.Namespace) -> None:
    """The recipe and the overrides' keys, and the run folder (values are checked by the config classes)."""
    check_live(args)
    check_rig_arguments(args)
    _recipe_or_run(args)
    args.overrides = [o for f in args.fragments for o in fragment_overrides(f)] + list(args.overrides)
    chain = preflight.check_train_recipe(args.recipe, args.overrides)
    target = Path(args.resume or args.run_dir) if (args.resume or args.run_dir) else None
    if not chain:
        folders.check_run_dir(target, resume=bool(args.resume), overwrite=args.overwrite)
    elif args.resume and not target.is_dir():
        raise RunDirError(f"--resume {target}: no such chain folder")
    elif target is None:
        folders.logs_root()


def _recipe_or_run(args: argparse.Namespace) -> None:
    """No recipe (or only overrides) with ``--resume RUN``: the run's own ``config.yaml``, so the run goes on as it
    was configured; a chain folder has none and needs its chain recipe named."""
    if args.recipe is not None and not (args.resume and "=" in args.recipe and not Path(args.recipe).exists()):
        return
    if args.recipe is not None:  # argparse took the first override for the recipe
        args.overrides = [args.recipe, *args.overrides]
    if not args.resume:
        raise UserError("train needs a recipe (e.g. microbot train quickstart), or --resume RUN_DIR")
    own = Path(args.resume) / "config.yaml"
    if not own.is_file():
        raise RunDirError(f"--resume {args.resume}: no config.yaml there (a chain folder, or not a run): name the "
                          f"recipe too, e.g. microbot train RECIPE --resume {args.resume}")
    args.recipe = str(own)
