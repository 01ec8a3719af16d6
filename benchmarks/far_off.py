"""Which held-out targets a trained policy ends far from, and why: the evaluation's own episodes (4-mm targets,
camera noise on), the worst ones by final error, with where they start and aim (distance to the ROI's faces and
floor), whether the MR was still closing in at the end, sat on the floor, or swung about the target.

    python benchmarks/far_off.py RUN [--n 1000] [--worst 20] [--json far_off.json]
"""
from __future__ import annotations

import argparse
import json

import torch

from microbot.apps.evaluation.evaluate import rollout
from microbot.runs import actor_from, checkpoint_config, load_checkpoint
from microbot.task import eval_stage


def classify(d: torch.Tensor, z: torch.Tensor, floor_z: float, radius: float) -> str:
    """Why one episode ended far off, from its distance (steps,) and height (steps,) curves (m)."""
    if (z[-5:] < floor_z + radius + 30e-6).all():
        return "on the floor"
    if d[-1] < d[-5] * 0.7:
        return "still closing in"
    if (d[-6:].diff().sign().diff().abs() > 0).sum() >= 3:
        return "swinging about the target"
    return "stalled off target"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--worst", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json")
    a = ap.parse_args()
    ck = load_checkpoint(a.run)
    cfg = checkpoint_config(ck, a.run)
    actor = actor_from(cfg, ck["actor"], a.device)
    r = rollout(cfg, actor, eval_stage(cfg), a.n, cfg.eval.steps, cfg.eval.seed, a.device)
    d = r["next", "distance"][..., 0].cpu()
    z = r["next", "mr_pos"][..., 2].cpu()
    final = d[:, -1]
    order = final.argsort(descending=True)[: a.worst]
    half = torch.tensor(cfg.env.roi.size) / 2
    floor_z, radius = -0.005, cfg.env.mr.radius

    def to_faces(p):  # m to the nearest ROI face
        return float((half - p.abs()).min())

    rows = []
    for i in order.tolist():
        start, target = r["mr_pos"][i, 0].cpu(), r["target_pos"][i, 0].cpu()
        rows.append({"final_um": float(final[i] * 1e6), "start_mm": (start * 1e3).tolist(),
                     "target_mm": (target * 1e3).tolist(), "start_to_face_mm": to_faces(start) * 1e3,
                     "target_to_face_mm": to_faces(target) * 1e3, "why": classify(d[i], z[i], floor_z, radius)})
    why = {}
    for row in rows:
        why[row["why"]] = why.get(row["why"], 0) + 1
    out = {"run": a.run, "n": a.n, "mean_um": float(final.mean() * 1e6), "median_um": float(final.median() * 1e6),
           "mean_without_worst_um": float(final[final.argsort()[: a.n - a.worst]].mean() * 1e6),
           "worst": rows, "why": why,
           "target_near_floor_share_worst": sum(row["target_mm"][2] < -4.0 for row in rows) / len(rows),
           "target_near_floor_share_all": float((r["target_pos"][:, 0, 2] < -0.004).float().mean())}
    print(json.dumps({k: v for k, v in out.items() if k != "worst"}, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
