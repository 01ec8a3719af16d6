"""Fidelity of the physics step: end positions after 20-step episodes against a fine reference (dt 1 ms).

Every physics step size runs the same episodes from the same starts (uniform in the ROI, a share lying on the
floor, so floor contact is exercised), in two modes:

- ``pid`` (closed loop, the headline): the paper's PID drives each MR to a random target (currents allocated for
  a 10 mT holding field plus the PID's gradient, the kind of currents a controller sends);
- ``random`` (open loop): currents uniform in ±i_max, a share bang-bang, held per 50-ms step. The field then
  reverses from step to step, and an MR left anti-aligned sits at an unstable equilibrium: when it flips depends
  exponentially on tiny differences, so this mode measures that sensitivity, not the integrator (it does not
  converge as dt -> 0).

Reported per dt: the distance between its end positions and the reference's, mean / p99 / max (µm).

    python benchmarks/fidelity.py --n 1000 --dts 0.005 0.01 0.0125 0.025 --out fidelity.json
    python benchmarks/fidelity.py --dts 0.01 --iterations 0 1 2 5   # MuJoCo solver iterations (0: the scene's)
"""
from __future__ import annotations

import argparse
import json
import time

import torch

from microbot.control import PIDController
from microbot.magnetics import load_field_model
from microbot.sim import SimConfig, make_batched_sim
from microbot.sim import config as sim_config


def episodes(n: int, steps: int, seed: int, floor_share: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Starts (n, 3) m, axes (n, 3) and currents (steps, n, 8) A."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor([-0.009, -0.009, -0.0045]), torch.tensor([0.009, 0.009, 0.0045])
    pos = lo + torch.rand(n, 3, generator=g) * (hi - lo)
    axis = torch.zeros(n, 3)
    axis[:, 2] = 1.0
    on_floor = torch.rand(n, generator=g) < floor_share
    pos[on_floor, 2] = -0.005 + 0.0002
    phi = 2 * torch.pi * torch.rand(n, generator=g)
    axis[on_floor] = torch.stack([phi.cos(), phi.sin(), torch.zeros_like(phi)], -1)[on_floor]
    amps = (torch.rand(steps, n, 8, generator=g) * 2 - 1) * 8.0
    bang = torch.rand(steps, n, 1, generator=g) < 0.3
    amps = torch.where(bang, amps.sign() * 8.0, amps)
    return pos, axis, amps


def run(dt: float, pos, axis, amps, model, device, targets=None,
        kd: float = 20.0, iterations: int | None = None, backend: str = "auto",
        ) -> tuple[torch.Tensor, torch.Tensor, float]:
    """End positions (n, 3) m, whether each episode touched the floor (n,), seconds per batch. With
    ``targets`` (n, 3) m the PID drives (on the sim's own baked field), else ``amps`` (steps, n, 8) A."""
    cfg = SimConfig(physics_dt=dt, control_period=0.05, solver_iterations=iterations, ls_iterations=iterations,
                    backend=backend)
    sim = make_batched_sim(pos.shape[0], model, cfg, device=device)
    sim.reset(torch.ones(pos.shape[0], dtype=torch.bool, device=device), pos.to(device), axis.to(device))
    pid = PIDController(sim.grid, kd=kd, dt=0.05) if targets is not None else None
    floor = torch.zeros(pos.shape[0], dtype=torch.bool, device=device)
    t = time.perf_counter()
    for k in range(amps.shape[0]):
        if pid is not None:
            sim.currents.copy_(pid(sim.position.float(), targets.to(device)) * pid.i_max)
        else:
            sim.currents.copy_(amps[k].to(device))
        sim.step()
        floor |= sim.position[:, 2] < sim.floor_z + sim.cfg.mr.radius + 50e-6
    if device.type == "cuda":
        torch.cuda.synchronize()
    return sim.position.double().cpu().clone(), floor.cpu(), time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--dts", type=float, nargs="+", default=[0.01, 0.0125, 0.0166667, 0.025])
    ap.add_argument("--reference", type=float, default=0.001)
    ap.add_argument("--floor-share", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", choices=("pid", "random"), default="pid")
    ap.add_argument("--kd", type=float, default=5.0, help="PID Kd (the paper's 20 rings at 50 ms: mobility x Kd > 1)")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--iterations", type=int, nargs="+", default=[0],
                    help="MuJoCo solver and line-search iterations of the runs under test (0: the scene's); the "
                         "reference keeps the scene's")
    ap.add_argument("--backend", choices=("auto", "warp", "mujoco"), default="auto",
                    help="physics engine of every run (SimConfig.backend)")
    ap.add_argument("--out")
    a = ap.parse_args()
    sim_config.MAX_PHYSICS_DT = max(sim_config.MAX_PHYSICS_DT, *a.dts)  # the study is what sets that bound
    device = torch.device(a.device)
    model = load_field_model("paper")
    pos, axis, amps = episodes(a.n, a.steps, a.seed, a.floor_share)
    g = torch.Generator().manual_seed(a.seed + 1)
    targets = None
    if a.mode == "pid":
        lo, hi = torch.tensor([-0.008, -0.008, -0.004]), torch.tensor([0.008, 0.008, 0.004])
        targets = lo + torch.rand(a.n, 3, generator=g) * (hi - lo)
    ref, floor, ref_s = run(a.reference, pos, axis, amps, model, device, targets, a.kd, backend=a.backend)
    rows = []
    for dt, it in ((dt, it) for dt in a.dts for it in a.iterations):
        end, _, s = run(dt, pos, axis, amps, model, device, targets, a.kd, it or None, a.backend)
        err = (end - ref).norm(dim=-1) * 1e6
        row = {"mode": a.mode, "physics_dt_s": dt, "substeps": round(0.05 / dt), "solver_iterations": it or "scene",
               "n": a.n, "steps": a.steps,
               "floor_episodes": int(floor.sum()), "mean_um": float(err.mean()),
               "p99_um": float(err.quantile(0.99)), "max_um": float(err.max()),
               "floor_mean_um": float(err[floor].mean()) if floor.any() else None,
               "free_mean_um": float(err[~floor].mean()) if (~floor).any() else None, "seconds": round(s, 3)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    result = {"reference_dt_s": a.reference, "reference_seconds": round(ref_s, 3), "device": str(device),
              "backend": a.backend,
              "rows": rows}
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
