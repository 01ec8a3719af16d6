"""The start shared by the commands that drive one policy through a recipe (``follow``, ``navigate``): the device,
the live address and the policy are checked before the new output folder is made and printed."""
from __future__ import annotations

from pathlib import Path

from microbot.live.address import from_cli
from microbot.runs import load_policy, output_dir, source_label
from microbot.task import resolve_device


def open_policy_run(kind: str, args, writes) -> tuple:
    """``(live address, policy, output folder)`` for ``args`` (``device``, ``live``, ``policy``, ``out``,
    ``overwrite``); ``kind`` names the folder (e.g. ``follow-traj_spiral``), ``writes`` the files it will hold."""
    resolve_device(args.device)
    live = from_cli(args.live)
    policy = load_policy(args.policy, args.device)
    out = output_dir(kind, source_label(args.policy), Path(args.out) if args.out else None, writes=writes,
                     overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    return live, policy, out
