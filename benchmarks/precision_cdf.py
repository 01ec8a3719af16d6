"""The final-error distribution of zoo policies on held-out targets (issue 39): each entry evaluated on ``--n``
4-mm targets with its own camera noise (the cards' evaluation settings) and an evaluation seed of its own choosing
(``--eval-seed``: other targets than the cards' 12345), the per-target final errors kept, one CDF figure of every
group (a recipe, its seeds) on a log axis with the paper's 29.8 µm marked, and a JSON of the errors and summaries.

    python benchmarks/precision_cdf.py --group chain_fast zoo:chain_fast-s0 zoo:chain_fast-s1 zoo:chain_fast-s2 \\
        --group chain_precise zoo:chain_precise-s0 zoo:chain_precise-s1 zoo:chain_precise-s2 \\
        --eval-seed 777 --out benchmarks/results/precision_cdf
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PAPER_MEAN_UM = 29.8  # Abbasi et al. 2024, the mean final error of step 4 on their EAS


def errors_um(policy: str, n: int, seed: int, device: str) -> list[float]:
    """``policy``'s final errors (µm) on ``n`` held-out targets of evaluation seed ``seed``."""
    import torch

    from microbot.apps.evaluation.evaluate import check_fits, final_distances
    from microbot.runs import actor_from, checkpoint_config, load_checkpoint

    ck = load_checkpoint(policy)
    cfg = checkpoint_config(ck, policy)
    cfg.eval.n, cfg.eval.seed = n, seed
    dev = check_fits(cfg, device)
    with torch.no_grad():
        d = final_distances(cfg, actor_from(cfg, ck["actor"], dev), dev)
    return [round(float(x) * 1e6, 2) for x in d.cpu()]


def summary(errors: list[float]) -> dict:
    """Mean, std, median, p95, max (µm) and the count above 1 mm."""
    import numpy as np

    e = np.asarray(errors)
    return {"n": len(e), "mean": round(float(e.mean()), 1), "std": round(float(e.std(ddof=1)), 1),
            "median": round(float(np.median(e)), 1), "p95": round(float(np.percentile(e, 95)), 1),
            "max": round(float(e.max()), 1), "over_1mm": int((e > 1000).sum())}


def main(argv: list[str] | None = None) -> int:
    """Evaluate, write errors.json and cdf.png; see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", nargs="+", action="append", required=True, metavar=("LABEL", "POLICY"),
                    help="a label, then its policies (zoo:NAME, runs or checkpoints); repeat per group")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--eval-seed", type=int, default=777)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True, help="a folder: errors.json and cdf.png")
    a = ap.parse_args(argv)
    if a.n < 1 or any(len(g) < 2 for g in a.group):
        ap.error("--n must be >= 1 and each --group needs a label and at least one policy")
    from microbot.runs import load_checkpoint

    for g in a.group:
        for policy in g[1:]:
            load_checkpoint(policy)  # every policy before any evaluation
    a.out.mkdir(parents=True, exist_ok=True)
    saved = a.out / "errors.json"
    got = json.loads(saved.read_text()) if saved.is_file() else {}
    for g in a.group:
        for policy in g[1:]:
            key = f"{policy}@{a.eval_seed}/{a.n}"
            if key not in got:
                e = errors_um(policy, a.n, a.eval_seed, a.device)
                got[key] = {"group": g[0], "policy": policy, "eval_seed": a.eval_seed, "errors_um": e,
                            "summary": summary(e)}
                saved.write_text(json.dumps(got))
            print(f"{policy}: {got[key]['summary']}")
    from microbot.apps import plots

    groups = {g[0]: [got[f"{p}@{a.eval_seed}/{a.n}"]["errors_um"] for p in g[1:]] for g in a.group}
    plots.error_cdf(a.out / "cdf.png", groups, f"final error on {a.n} held-out 4-mm targets per seed (camera noise "
                    f"on, eval seed {a.eval_seed})", marks={f"the paper's mean, {PAPER_MEAN_UM} µm (its EAS)":
                                                             PAPER_MEAN_UM, "1 mm": 1000.0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
