"""Where one control step's time goes on the GPU: every kernel of ``substeps`` x (wrench kernel, MuJoCo-Warp
step), timed by the CUDA profiler (torch.profiler, CUPTI) with the step launched kernel by kernel, grouped by
stage; then the same step replayed as one CUDA graph, and SimEAS's TorchRL step around it (tensordict work,
observation, noise), side by side in one process.

    python benchmarks/profile_step.py --worlds 131072 --steps 20 --json profile.json
    python benchmarks/profile_step.py --device cpu --worlds 16 --steps 3     # the times alone: a check that it runs
                                                                              # (SimEAS on a CPU picks its own engine)
"""
from __future__ import annotations

import argparse
import json
import re
import time
from collections import defaultdict

import torch
from torch.profiler import ProfilerActivity, profile

from microbot.envs import SimEAS, SimEASConfig
from microbot.magnetics import load_field_model
from microbot.sim import BatchedSim

# kernel name -> stage, first match wins (MuJoCo-Warp's kernel names follow its module and function names)
STAGES = [
    ("wrench (microbot)", r"magnetic_wrench"),
    ("collision", r"collision|broadphase|narrowphase|_plane|_sphere|_capsule|_box|primitive|contact|sap_|nxn"),
    ("constraint solve", r"solver|_solve|linesearch|cg_|newton|_update_constraint|efc|hessian|cholesky|jaref"),
    ("constraint build", r"constraint|_efc_|make_constraint|instantiate"),
    ("smooth / kinematics", r"kinematics|com_pos|com_vel|crb|rne|transmission|tendon|camlight|flex|factor_m|"
                            r"_qM|mul_m|subtree|cdof|cinert"),
    ("passive / actuation", r"passive|actuator|fwd_actuation|damping|spring|gravcomp|fluid"),
    ("integration", r"euler|implicit|integrat|advance|next_"),
    ("sensors / energy", r"sensor|energy"),
]


def stage_of(name: str) -> str:
    low = name.lower()
    for stage, pattern in STAGES:
        if re.search(pattern, low):
            return stage
    return "other"


def kernel_profile(n: int, steps: int, device: torch.device) -> dict:
    sim = BatchedSim(n, load_field_model("paper"), SimEASConfig(), device=device, cuda_graph=False)
    sim.currents.uniform_(-2.0, 2.0)
    for _ in range(3):
        sim.step()
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for _ in range(steps):
            sim.step()
        torch.cuda.synchronize()
    by_stage, by_kernel, launches = defaultdict(float), defaultdict(float), 0
    for evt in prof.events():
        if evt.device_type != torch.autograd.DeviceType.CUDA:
            continue
        us = evt.device_time_total if hasattr(evt, "device_time_total") else evt.cuda_time_total
        by_kernel[evt.name] += us
        by_stage[stage_of(evt.name)] += us
        launches += 1
    per_step = {k: v / steps / 1e3 for k, v in sorted(by_stage.items(), key=lambda kv: -kv[1])}
    top = sorted(by_kernel.items(), key=lambda kv: -kv[1])[:25]
    return {"worlds": n, "steps": steps, "launches_per_step": launches / steps,
            "gpu_ms_per_step_by_stage": per_step, "gpu_ms_per_step": sum(per_step.values()),
            "top_kernels_ms_per_step": [(k[:90], v / steps / 1e3) for k, v in top]}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def step_times(n: int, steps: int, device: torch.device) -> dict:
    """Wall time per control step (ms) of the same states three ways: eager kernels, one CUDA graph, and SimEAS.step
    (graph + TorchRL). One SimEAS after a reset with random actions (seeded) drives the states; before each timed
    step the eager sim is given the env's positions, velocities and currents, and the graph and SimEAS columns
    each advance the env from where the previous one left it, so every column times states of one trajectory
    (an earlier version timed the graph right after the build, MRs at rest, against SimEAS after a random reset:
    the 'overhead' it reported was the physics state)."""
    env = SimEAS(n, device=device, config=SimEASConfig(obs_noise_std=1e-5, obs_quantum=2.5e-5))
    td = env.reset()
    gen = torch.Generator(device=device).manual_seed(0)
    td["action"] = torch.rand(n, 8, device=device, generator=gen) * 2 - 1
    env.step(td)  # the action's currents applied: the MRs move
    eager = BatchedSim(n, load_field_model("paper"), SimEASConfig(), device=device, cuda_graph=False)

    def eager_step():
        eager.step()

    columns = {"eager": eager_step, "graph": env.sim.step, "simeas": lambda: env.step(td)}
    total = dict.fromkeys(columns, 0.0)
    for k in range(steps + 1):  # the first round compiles and warms; it is not counted
        for name, fn in columns.items():
            if name == "eager":
                for a, b in ((eager.qpos, env.sim.qpos), (eager.qvel, env.sim.qvel),
                             (eager.currents, env.sim.currents)):
                    a.copy_(b)
            sync(device)
            t = time.perf_counter()
            fn()
            sync(device)
            total[name] += (time.perf_counter() - t) * (k > 0)
    ms = {name: v / steps * 1e3 for name, v in total.items()}
    return {"worlds": n, "eager_ms": ms["eager"], "graph_ms": ms["graph"], "simeas_step_ms": ms["simeas"],
            "torchrl_overhead_ms": ms["simeas"] - ms["graph"], "graph_env_steps_per_s": n / ms["graph"] * 1e3,
            "simeas_env_steps_per_s": n / ms["simeas"] * 1e3, "same_states": True}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, nargs="+", default=[131072])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json")
    ap.add_argument("--device", default="cuda", help="cuda (the kernel profile and the times) or cpu (the times "
                    "alone, on Warp's CPU device: a check that the script runs)")
    a = ap.parse_args()
    device = torch.device(a.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    out = {"device": name, "profile": [], "times": []}
    for n in a.worlds:
        if device.type == "cuda":
            out["profile"].append(kernel_profile(n, a.steps, device))
            print(json.dumps(out["profile"][-1], indent=1), flush=True)
        out["times"].append(step_times(n, a.steps, device))
        print(json.dumps(out["times"][-1]), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
