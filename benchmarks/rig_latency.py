"""Latency and jitter of RealEAS's fixed-rate control loop against the virtual rig (or real hardware).

    python benchmarks/rig_latency.py                      # starts `microbot rig virtual`, 400 steps (20 s)
    python benchmarks/rig_latency.py --steps 1200 --pixels
    python benchmarks/rig_latency.py --port /dev/ttyACM0 --cameras pylon:SERIAL1 pylon:SERIAL2 --calibration cal.json

The policy is the paper's PID toward a new uniform target in the ROI every ``--episode`` steps (it keeps the MR
inside, so the loop runs instead of recovering). Per step the env records: ``late`` (wake-up after the period's
deadline: jitter), ``latency`` (deadline -> observation ready: frame grab, JPEG decode, tracking, fusion, field
model), ``frame_age`` (capture time of the older of the two frames used -> observation ready) and ``period``
(time between consecutive wake-ups). Printed as percentiles in ms, with the machine's load average, the CPU
cores each of our processes used (env, virtual rig, its emulator) and the rig's own overruns.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc), 0 if unreadable."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _tree(pid: int) -> list[int]:
    """pid and its descendants (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--episode", type=int, default=100, help="steps per episode (a new target each)")
    ap.add_argument("--period", type=float, default=0.05, help="control period, s")
    ap.add_argument("--port", default=None, help="coil driver port (default: start a virtual rig)")
    ap.add_argument("--cameras", nargs=2, default=None)
    ap.add_argument("--calibration", default="auto")
    ap.add_argument("--pixels", action="store_true", help="also copy both frames into the tensordict")
    ap.add_argument("--json", default=None, help="write the result here too")
    a = ap.parse_args(argv)

    import torch

    from microbot.envs.real_eas import RealEASConfig
    from microbot.runs import make_pid
    from microbot.task import open_rig
    from microbot.virtual_rig.link import VirtualRigProcess

    torch.set_num_threads(1)
    rig = None
    if a.port is None:
        rig = VirtualRigProcess()
        port, cameras = rig.port, rig.cameras
    else:
        if not a.cameras:
            ap.error("--port needs --cameras TOP SIDE")
        port, cameras = a.port, a.cameras
    env = None
    try:
        env = open_rig(port, cameras, a.calibration, config=RealEASConfig(control_period=a.period), pixels=a.pixels,
                       seed=0)
        policy = make_pid(env)
        pid = policy.module
        rig_pids = _tree(rig._proc.pid) if rig is not None else []
        cpu0 = {p: _cpu_s(p) for p in rig_pids} | {"env": time.process_time()}
        t0, done_steps, halts = time.monotonic(), 0, 0
        while done_steps < a.steps:
            n = min(a.episode, a.steps - done_steps)
            pid.reset()
            r = env.rollout(n, policy, break_when_any_done=True)
            done_steps += r.batch_size[-1]
            halts += int(r["next", "done"].any())
        wall = time.monotonic() - t0
        cpu = {"env": (time.process_time() - cpu0["env"]) / wall}
        for i, p in enumerate(rig_pids):  # the rig (sim + cameras), then its emulator process
            cpu["rig" if i == 0 else f"rig_child{i}"] = (_cpu_s(p) - cpu0[p]) / wall
        p = env.stats.percentiles((50, 90, 99, 100))
        out = {
            "steps": done_steps, "wall_s": round(wall, 2), "period_s": a.period, "halts": halts,
            "loop_overruns": env.stats.overruns, "pixels": a.pixels,
            "load_avg_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
            "cpu_cores_used": {k: round(v, 3) for k, v in cpu.items()},
            "ms": {k: {q: round(v * 1e3, 2) for q, v in d.items()} for k, d in p.items()},
        }
        if rig is not None:
            st = rig.state()
            out["rig"] = {"sim_time_s": round(st["t"], 2), "overruns": st["overruns"], "frames": st["frames"]}
        print(json.dumps(out, indent=1))
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1))
    finally:
        if env is not None:
            env.close()
        if rig is not None:
            rig.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
