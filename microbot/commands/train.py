"""``microbot train RECIPE [key=value ...]``: train a recipe or a chain, then evaluate the last stage (under
``torchrun``: on every rank, rank 0 writing)."""
from __future__ import annotations

from pathlib import Path

from microbot.apps.chain import train_chain
from microbot.apps.evaluate import evaluate
from microbot.apps.train import train
from microbot.live_address import LIVE_HELP, from_cli
from microbot.recipes import ChainConfig, load_recipe
from microbot.runs import distributed


def add_arguments(parser) -> None:
    parser.add_argument("recipe", help="recipe name in recipes/ (e.g. quickstart) or a path to a .yaml")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. ppo.lr=1e-3 env.num_worlds=64")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue this run (its checkpoints/latest.pt)")
    parser.add_argument("--run-dir", help="write the run here instead of logs/<name>-<time>/")
    parser.add_argument("--overwrite", action="store_true", help="replace the run already in --run-dir")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation after training")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--live", metavar="[HOST:]PORT", help=LIVE_HELP)


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun
        return _run(args)


def _run(args) -> int:
    cfg = load_recipe(args.recipe, args.overrides)
    live = from_cli(args.live) if distributed.is_main() else None
    target = Path(args.resume) if args.resume else (Path(args.run_dir) if args.run_dir else None)
    kwargs = {"run": target, "resume": bool(args.resume), "progress": not args.quiet, "overwrite": args.overwrite,
              "origin": {"recipe": args.recipe, "overrides": list(args.overrides)}, "live": live}
    if isinstance(cfg, ChainConfig):
        last, evaluate_after = train_chain(cfg, **kwargs)[-1], True
    else:
        last, evaluate_after = train(cfg, **kwargs), cfg.eval.after_train
    if not args.no_eval and evaluate_after:
        r = evaluate(last, live=live)  # on every rank, gathered on rank 0
        if distributed.is_main():
            print(f"eval: final distance {r['final_distance_um_mean']:.0f} ± {r['final_distance_um_std']:.0f} µm "
                  f"(n={r['n']}); untrained {r['untrained_final_distance_um_mean']:.0f} µm")
    if distributed.is_main():
        print(f"run: {last}")
    return 0
