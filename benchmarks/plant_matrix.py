"""Policies on the virtual rig's plant matrix (issue 40): each policy on each named plant, n episodes, the true final
error on the rig beside the same starts and targets in the simulation. One JSON line per (policy, plant) appended to
--out; a pair already there is skipped, so a stopped run goes on where it was. With --compensate DIR, each pair also
runs the delay compensation (``compare.compensate_seed`` on that plant: the policy on the rig with its episodes logged,
``microbot sysid`` on that log, the same targets again with the fitted Smith predictor) into DIR, one row of kind
"compensated" each.

    python benchmarks/plant_matrix.py --policies zoo:chain_fast-s0 zoo:robust-s0 --plants realistic slow laggy strong \\
        --n 30 --out benchmarks/results/plant_matrix.jsonl
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    """Run the matrix; see the module docstring."""
    from microbot.virtual_rig.plant import NAMED

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", required=True, help="zoo:NAME, run folders or checkpoints")
    ap.add_argument("--plants", nargs="+", default=["realistic", "slow", "laggy", "strong"], choices=sorted(NAMED))
    ap.add_argument("--n", type=int, default=30, help="episodes per policy and plant (4-mm targets, 20 steps)")
    ap.add_argument("--out", type=Path, required=True, help="a JSON-lines file (appended; pairs in it are skipped)")
    ap.add_argument("--compensate", type=Path, metavar="DIR", help="also the sysid delay compensation, its runs in DIR")
    a = ap.parse_args(argv)
    if a.n < 1:
        ap.error(f"--n must be >= 1, got {a.n}")
    done = set()
    if a.out.is_file():
        for line in a.out.read_text().splitlines():
            row = json.loads(line)
            done.add((row.get("kind", "uncompensated"), row["policy"], row["plant"], row["n"]))
    from microbot.apps.rig.compare import compensate_seed, plant_row
    from microbot.runs import load_policy

    for policy in a.policies:
        load_policy(policy, "cpu")  # every policy loads before any rig time
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for policy in a.policies:
        for plant in a.plants:
            if ("uncompensated", policy, plant, a.n) not in done:
                _append(a.out, plant_row(policy, plant, n=a.n))
            if a.compensate is not None and ("compensated", policy, plant, a.n) not in done:
                folder = a.compensate / f"{policy.replace(':', '_').replace('/', '_')}-{plant}"
                r = compensate_seed(folder, 0, policy, [f"eval.n={a.n}"], plant=plant)
                _append(a.out, {"kind": "compensated", "policy": policy, "plant": plant, "n": a.n,
                                "before_um": r["before_um"], "compensated_um": r["sysid_compensated_um"],
                                "sim_um": r["sim_same_targets_um"], "sysid_delay_periods": r["sysid_delay_periods"],
                                "sysid_error": r["sysid_error"], "compensation_refused": r["compensation_refused"]})
    return 0


def _append(path: Path, row: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    sys.exit(main())
