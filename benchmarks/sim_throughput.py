"""SimEAS throughput: env-steps/s (random actions, 50 ms control period) over world counts.

    python benchmarks/sim_throughput.py --device cuda --worlds 1024 4096 16384 65536 262144
    python benchmarks/sim_throughput.py --device cpu --worlds 1 16 64
    python benchmarks/sim_throughput.py --worlds 131072 --walls on off   # env.wall_contacts, side by side
    python benchmarks/sim_throughput.py --worlds 131072 --iterations 0 1 3   # solver iterations (0: the scene's)
    python benchmarks/sim_throughput.py --device cpu --backends warp mujoco --worlds 16 128 1024 4096  # side by side

Reports, per size: the bare BatchedSim control step (graph replay on CUDA) and the full TorchRL
``env.step`` path (action clamp, latency buffer, observation, reward, TensorDict), as env-steps/s and
physics-steps/s. Writes JSON lines to --out if given.
"""
from __future__ import annotations

import argparse
import itertools
import json
import time

import torch

from microbot.envs import SimEAS, SimEASConfig


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench(n: int, device: torch.device, cfg: SimEASConfig, steps: int) -> dict:
    t0 = time.perf_counter()
    env = SimEAS(n, device=device, config=cfg, seed=0)
    td = env.reset()
    build = time.perf_counter() - t0
    for _ in range(3):  # warm-up: compile, capture the graph
        td["action"] = torch.rand(n, 8, device=device) * 2 - 1
        td = env.step(td)["next"]
    _sync(device)
    t = time.perf_counter()
    for _ in range(steps):
        env.sim.step()
    _sync(device)
    sim_s = (time.perf_counter() - t) / steps
    actions = torch.rand(steps, n, 8, device=device) * 2 - 1
    td = env.reset()
    _sync(device)
    t = time.perf_counter()
    for k in range(steps):
        td["action"] = actions[k]
        td = env.step(td)["next"]
    _sync(device)
    env_s = (time.perf_counter() - t) / steps
    sub = cfg.substeps
    return {
        "worlds": n, "device": str(device), "backend": env.sim.backend, "substeps": sub, "physics_dt": cfg.physics_dt,
        "wall_contacts": cfg.wall_contacts, "solver_iterations": env.sim.mjm.opt.iterations,
        "ls_iterations": env.sim.mjm.opt.ls_iterations, "build_s": round(build, 2),
        "sim_env_steps_per_s": n / sim_s, "sim_physics_steps_per_s": n * sub / sim_s,
        "env_steps_per_s": n / env_s, "env_step_ms": env_s * 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 16384, 65536, 262144])
    ap.add_argument("--physics-dt", type=float, nargs="+", default=[0.01])
    ap.add_argument("--field-model", default="paper")
    ap.add_argument("--walls", nargs="+", choices=["on", "off"], default=["on"],
                    help="wall and oil-surface contacts (SimEASConfig.wall_contacts); off: only the floor collides")
    ap.add_argument("--iterations", type=int, nargs="+", default=[0],
                    help="MuJoCo solver iterations (SimConfig.solver_iterations, line search the same); 0: the scene's")
    ap.add_argument("--backends", nargs="+", choices=["auto", "warp", "mujoco"], default=["auto"],
                    help="physics engines (SimConfig.backend), side by side")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    device = torch.device(args.device)
    rows = []
    for dt, walls, it, backend in itertools.product(args.physics_dt, args.walls, args.iterations, args.backends):
        cfg = SimEASConfig(field_model=args.field_model, physics_dt=dt, wall_contacts=walls == "on",
                           solver_iterations=it or None, ls_iterations=it or None, backend=backend)
        for n in args.worlds:
            r = bench(n, device, cfg, args.steps)
            rows.append(r)
            print(json.dumps(r), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(r) + "\n")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"\n{name}  field={args.field_model}")
    print(f"{'backend':>7} {'dt ms':>6} {'sub':>4} {'walls':>5} {'iter':>4} {'worlds':>8} "
          f"{'sim env-steps/s':>16} {'physics steps/s':>16} {'env.step steps/s':>17}")
    for r in rows:
        walls = "on" if r["wall_contacts"] else "off"
        print(f"{r['backend']:>7} "
              f"{r['physics_dt']*1e3:6.1f} {r['substeps']:4d} {walls:>5} {r['solver_iterations']:4d} {r['worlds']:8d} "
              f"{r['sim_env_steps_per_s']:16.3e} {r['sim_physics_steps_per_s']:16.3e} {r['env_steps_per_s']:17.3e}")


if __name__ == "__main__":
    main()
