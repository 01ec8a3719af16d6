"""``microbot policies [list | show NAME | add RUN --name NAME | evaluate NAME ...]``: the policy zoo — trained
policies shipped with the package, each with a card (provenance and held-out evaluation). Use one anywhere a run is
accepted as ``zoo:NAME`` (``microbot eval zoo:NAME``, ``microbot follow traj_spiral --policy zoo:NAME``).
``evaluate`` runs entries' held-out evaluation again (after a change to the task) and keeps the previous figures on
the card (``eval_history``)."""
from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path

from microbot import preflight
from microbot.errors import CheckpointError
from microbot.files import zoo_cards as zoo


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.add_parser("list", help="the entries with their headline figure and provenance (the default)")
    show = sub.add_parser("show", help="an entry's card (JSON)")
    show.add_argument("name", help="the entry (NAME or zoo:NAME)")
    show.add_argument("--full", action="store_true", help="with every stage's config and training history")
    add = sub.add_parser("add", help="make an entry from a finished run: evaluate it on held-out targets, then "
                                     "write its weights and card")
    add.add_argument("run", help="a run folder, a chain folder, a stage of a chain, or a packed run (.tar.gz)")
    add.add_argument("--name", required=True, help="the entry's name, e.g. chain_fast-s0")
    add.add_argument("--into", help="the zoo folder to write into (default: the zoo, $MICROBOT_ZOO or policies/)")
    add.add_argument("--eval-n", type=int, help="held-out episodes (default: the run's eval.n)")
    add.add_argument("--device", help="cpu | cuda | cuda:N for the evaluation (default: the run's)")
    add.add_argument("--overwrite", action="store_true", help="replace an entry of the same name")
    ev = sub.add_parser("evaluate", help="run entries' held-out evaluation again (after a change to the task) and "
                                         "rewrite their cards, the previous evaluation kept in eval_history")
    ev.add_argument("names", nargs="+", metavar="NAME", help="the entries (NAME or zoo:NAME)")
    ev.add_argument("--eval-n", type=int, help="held-out episodes (default: as many as the card's evaluation)")
    ev.add_argument("--device", help="cpu | cuda | cuda:N for the evaluation (default: cpu)")
    zoo_help = "the zoo folder to read (default: $MICROBOT_ZOO, else the packaged policies/)"
    parser.add_argument("--zoo", help=zoo_help)
    for p in sub.choices.values():  # after the action too; unset there, it keeps what was given before it
        p.add_argument("--zoo", default=argparse.SUPPRESS, help=zoo_help)


def check(args) -> None:
    """What can be checked without torch: ``--eval-n`` and ``--device`` of ``add`` and ``evaluate``, and that every
    entry ``evaluate`` names is there."""
    if args.action in ("add", "evaluate"):
        zoo.check_eval_n(args.eval_n)
        preflight.check_device(args.device)
    if args.action == "evaluate":
        where = Path(args.zoo) if args.zoo else None
        for name in args.names:  # every entry there and its card readable, before any is evaluated
            zoo.read_card(zoo.entry_dir(name, where))


def run(args) -> int:
    where = Path(args.zoo) if getattr(args, "zoo", None) else None
    if args.action == "evaluate":
        return _evaluate(args, where)
    if args.action == "add":
        zoo.check_name(args.name)  # before the heavy imports: a bad name or a missing run answers at once
        if not Path(args.run).exists():
            raise CheckpointError(f"{args.run}: no such run folder or packed run")
        # the evaluation's imports (torch, the simulator) only for adding: listing and showing stay light
        add = importlib.import_module("microbot.apps.zoo").add
        dest = add(args.run, args.name, into=Path(args.into) if args.into else where, n=args.eval_n,
                   device=args.device, overwrite=args.overwrite)
        print(_line(zoo.read_card(dest)))
        print(f"entry: {dest}")
        return 0
    if args.action == "show":
        card = zoo.read_card(zoo.entry_dir(args.name, where))
        if not args.full:
            card["stages"] = [{k: v for k, v in s.items() if k not in ("config", "history")} for s in card["stages"]]
        print(json.dumps(card, indent=1))
        return 0
    names = zoo.names(where)
    if not names:
        print(f"no policies in {where or zoo.root()}")
        return 0
    for name in names:
        print(_line(zoo.read_card(zoo.entry_dir(name, where))))
    return 0


def _evaluate(args, where: Path | None) -> int:
    """``policies evaluate``: each entry's line as ``list`` prints it, with its new evaluation, and old → new mean."""
    # main has run check(args): every name is an entry, before the evaluation's imports (torch, the simulator)
    reevaluate = importlib.import_module("microbot.apps.zoo").reevaluate
    folders = reevaluate(args.names, into=where, n=args.eval_n, device=args.device, done=_changed)
    print(f"cards rewritten: {len(folders)} in {folders[0].parent}")
    return 0


def _changed(old: dict, new: dict) -> None:
    a, b = old["eval"], new["eval"]
    print(_line(new))
    print(f"  {new['name']}: held-out mean {a['final_distance_um']['mean']:.1f} → {b['final_distance_um']['mean']:.1f}"
          f" µm (n={a['n']} → {b['n']}; on {a.get('device', '?')} → {b['device']})", flush=True)


def _line(card: dict) -> str:
    """One entry: name, error on held-out targets, its training and where it came from."""
    e, t = card["eval"], card["training"]
    d = e["final_distance_um"]
    commit = (t.get("commit") or {}).get("sha") or "?"
    where = t.get("device_name") or t.get("device") or "?"
    where += f" ({t['physics']})" if t.get("physics") else ""
    trained = f"{t['recipe']} seed {t['seed']}"
    if t.get("recipe_now") and t["recipe_now"] != t["recipe"]:  # a recipe renamed since: the name now, the old beside
        trained = f"{t['recipe_now']} seed {t['seed']}: {t.get('recipe_note') or 'renamed'}, trained as {trained}"
    return (f"{card['name']:<22} {d['mean']:8.1f} ± {d['std']:6.1f} µm (median {d['median']:.1f}, p95 "
            f"{d['p95']:.1f}; n={e['n']}, {e['steps']} steps to {e['distance_m'] * 1e3:g}-mm targets)  "
            f"{trained}, {t['frames'] / 1e6:.2f} M frames in {t['wall_s']:.0f} s on {where}, commit {commit[:9]}")
