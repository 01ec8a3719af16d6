"""Where a policy's large misses come from: its card's held-out evaluation rerun (the same targets, 20 steps), and
for every episode that ends farther than ``--miss-um`` from its target, whether the MR left the ROI, how close its
start lay to the ROI's faces, and how its distance went (the largest it reached, where it ended).

A mean over 1 000 targets can be held up by a handful of millimetre misses while the median sits at ~25 µm; this
says which episodes those are (e.g. starts in one corner driven out of the ROI at saturated currents), and how
many targets lie below the lowest height the MR's centre can reach (the scene's floor, the ROI's bottom face, plus
the MR's radius): their distance to that height is an error no policy can remove.

    python benchmarks/misses.py zoo:ablation_cpu-s0 zoo:ablation_cpu-s2 --json misses.jsonl
"""
from __future__ import annotations

import argparse
import json

import torch

from microbot.apps.evaluation.evaluate import rollout
from microbot.runs import actor_from, checkpoint_config, load_checkpoint
from microbot.task import eval_stage


def _mm(p: torch.Tensor) -> list[float]:
    return [round(v * 1e3, 2) for v in p.tolist()]


def misses(policy: str, miss_um: float, device: str = "cpu") -> dict:
    """The episodes of ``policy``'s card evaluation that end beyond ``miss_um`` µm: counts, and per miss its start
    and target (mm), its distance to the nearest ROI face at the start (mm), whether it left the ROI, the largest
    and the final distance (µm)."""
    ck = load_checkpoint(policy)
    cfg = checkpoint_config(ck, policy)
    actor = actor_from(cfg, ck["actor"], torch.device(device))
    r = rollout(cfg, actor, eval_stage(cfg), cfg.eval.n, cfg.eval.steps, cfg.eval.seed, torch.device(device))
    d = r["next", "distance"][..., 0].double() * 1e6  # (n, steps) µm
    start, target = r["mr_pos"][:, 0].double(), r["target_pos"][:, 0].double()
    roi = cfg.env.roi
    margin = (roi.half().double() - (start - roi.centre_t().double()).abs()).min(dim=1).values * 1e3  # mm to a face
    left = r["next", "out_of_roi"][..., 0].any(dim=1)
    floor = float(roi.low()[2])  # the scene's floor is the ROI's bottom face (spec.ROI)
    lowest = floor + cfg.env.mr.radius  # m: the MR's centre when it lies on the floor
    below = target[:, 2] < lowest
    near_floor = target[:, 2] < floor + 1e-3
    bad = (d[:, -1] > miss_um).nonzero().flatten()
    rows = [{"episode": int(i), "start_mm": _mm(start[i]), "target_mm": _mm(target[i]),
             "start_margin_mm": round(float(margin[i]), 2), "left_roi": bool(left[i]),
             "largest_um": round(float(d[i].max()), 1), "final_um": round(float(d[i, -1]), 1)} for i in bad.tolist()]
    return {"policy": policy, "n": int(d.shape[0]), "miss_um": miss_um, "mean_um": round(float(d[:, -1].mean()), 1),
            "mean_without_misses_um": round(float(d[d[:, -1] <= miss_um, -1].mean()), 1), "misses": len(rows),
            "misses_left_roi": sum(row["left_roi"] for row in rows),
            "misses_start_within_1mm_of_a_face": sum(row["start_margin_mm"] < 1 for row in rows),
            "all_start_within_1mm_of_a_face": round(float((margin < 1).double().mean()), 3),
            "episodes_left_roi": int(left.sum()), **_reach(d[:, -1], target, lowest, below, near_floor, bad),
            "rows": rows}


def _reach(final: torch.Tensor, target: torch.Tensor, lowest: float, below: torch.Tensor, near_floor: torch.Tensor,
           bad: torch.Tensor) -> dict:
    """The targets below the MR centre's lowest height ``lowest`` (m): how many, their least possible error (µm),
    the mean and p95 of the final error (µm) without them, and how many misses (``bad``) aim below it or within
    1 mm of the floor (``near_floor``)."""
    ok = final[~below]
    return {"lowest_centre_mm": round(lowest * 1e3, 3), "targets_below_reach": int(below.sum()),
            "below_reach_least_error_um": round(float(((lowest - target[below, 2]) * 1e6).mean()), 1)
            if below.any() else None,
            "mean_reachable_um": round(float(ok.mean()), 1), "p95_um": round(float(final.quantile(0.95)), 1),
            "p95_reachable_um": round(float(ok.quantile(0.95)), 1),
            "misses_target_below_reach": int(below[bad].sum()), "misses_target_within_1mm_of_floor":
            int(near_floor[bad].sum()), "all_target_within_1mm_of_floor": round(float(near_floor.double().mean()), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policies", nargs="+", help="zoo:NAME, a run folder or a checkpoint")
    ap.add_argument("--miss-um", type=float, default=1000.0, help="a miss ends farther than this (µm)")
    ap.add_argument("--json", help="append one JSON line per policy here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for policy in args.policies:
        out = misses(policy, args.miss_um)
        print(f"{policy}: mean {out['mean_um']} µm ({out['mean_without_misses_um']} without the misses); "
              f"{out['misses']} of {out['n']} end beyond {args.miss_um:g} µm, {out['misses_left_roi']} of them left "
              f"the ROI, {out['misses_start_within_1mm_of_a_face']} started within 1 mm of a face (of all starts: "
              f"{100 * out['all_start_within_1mm_of_a_face']:.0f} %); "
              f"{out['episodes_left_roi']} episodes left the ROI in all")
        print(f"  {out['targets_below_reach']} targets lie below the MR centre's lowest height "
              f"({out['lowest_centre_mm']} mm; {out['misses_target_below_reach']} of the misses); "
              f"{out['misses_target_within_1mm_of_floor']} misses aim within 1 mm of the floor "
              f"(of all targets: {100 * out['all_target_within_1mm_of_floor']:.0f} %); without the unreachable "
              f"targets: mean {out['mean_reachable_um']} µm, p95 {out['p95_reachable_um']} (all: {out['p95_um']})")
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
