"""MuJoCo-Warp against MuJoCo's C engine: the same episodes from the same starts on both backends, end positions
compared (the C engine is MuJoCo's reference implementation; MuJoCo-Warp is the GPU path).

Episodes as ``benchmarks/fidelity.py`` (starts uniform in the ROI, a share lying on the floor; 20 steps of 50 ms
at the default 10-ms physics step): ``pid`` (closed loop, the paper's PID to random targets on each backend's own
baked field, the headline) and ``random`` (open loop, currents uniform in ±8 A, a share bang-bang: an MR left
anti-aligned at an unstable equilibrium flips when tiny differences say, so that mode measures sensitivity, not
agreement). Reported per mode: the end-position difference, mean / p99 / max (µm), floor starts and free starts
apart, and each backend's wall time for the batch.

    python benchmarks/backend_crosscheck.py --n 1000 --out crosscheck.json
"""
from __future__ import annotations

import argparse
import json

import torch
from fidelity import episodes, run  # the same episodes as the fidelity study (benchmarks/ is on sys.path)

from microbot.magnetics import load_field_model


def compare(mode: str, n: int, steps: int, seed: int, floor_share: float, kd: float) -> dict:
    model = load_field_model("paper")
    pos, axis, amps = episodes(n, steps, seed, floor_share)
    targets = None
    if mode == "pid":
        g = torch.Generator().manual_seed(seed + 1)
        lo, hi = torch.tensor([-0.008, -0.008, -0.004]), torch.tensor([0.008, 0.008, 0.004])
        targets = lo + torch.rand(n, 3, generator=g) * (hi - lo)
    floor_start = pos[:, 2] < -0.005 + 0.0003
    ends, seconds = {}, {}
    for backend in ("warp", "mujoco"):
        ends[backend], _, seconds[backend] = run(0.01, pos, axis, amps, model, torch.device("cpu"), targets, kd,
                                                 backend=backend)
    d = (ends["warp"] - ends["mujoco"]).norm(dim=-1) * 1e6

    def stats(x: torch.Tensor) -> dict:
        return {"n": int(x.numel()), "mean_um": round(float(x.mean()), 3), "p99_um": round(float(x.quantile(0.99)), 3),
                "max_um": round(float(x.max()), 3)} if x.numel() else {"n": 0}

    return {"mode": mode, "episodes": n, "steps": steps, "seed": seed, "all": stats(d),
            "floor_starts": stats(d[floor_start]), "free_starts": stats(d[~floor_start]),
            "seconds": {k: round(v, 2) for k, v in seconds.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--floor-share", type=float, default=0.3)
    ap.add_argument("--kd", type=float, default=5.0, help="PID Kd (as benchmarks/fidelity.py)")
    ap.add_argument("--modes", nargs="+", choices=("pid", "random"), default=["pid", "random"])
    ap.add_argument("--out")
    a = ap.parse_args()
    rows = [compare(m, a.n, a.steps, a.seed, a.floor_share, a.kd) for m in a.modes]
    for r in rows:
        print(json.dumps(r), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
