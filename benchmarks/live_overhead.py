"""What a live view costs: the rig's control loop and PPO training with a Foxglove client attached vs without.

    python benchmarks/live_overhead.py                    # both parts, side by side in one run
    python benchmarks/live_overhead.py --part rig --steps 400 --repeats 2
    python benchmarks/live_overhead.py --part train --repeats 3 --json out.json

Rig: RealEAS against the virtual rig (``microbot rig virtual``), the paper's PID toward a new target every
``--episode`` steps, each step logged as it happens with ``RolloutLogger(mode="rig")`` (as the rig logs) in
variants run one after another in the same process, ``--repeats`` times interleaved: ``mcap`` (the log only),
``live_idle`` (the log and a live server nobody watches), ``live_client`` (a viewer attached, reading everything)
and ``live_stalled`` (a viewer that subscribed and stopped reading). Per step: ``busy`` = deadline -> observation
ready + the policy and logging after it (what must fit the 50 ms period), and the loop's ``period``; p50/p99 in ms.

Train: the recipe (default ``quickstart``, 5 batches, every batch logged: ``log.mcap_every=1``) trained without
and with ``--live`` and a client attached, alternating, ``--repeats`` times; frames/s medians (summary.json), and
the share of the wall time the loop spent inside ``RolloutLogger.log`` (``mcap_log_s``), the figure to trust
where the shared cores' noise exceeds the effect.

A viewer is a separate process (``--client URL``: the test suite's Foxglove WebSocket client, ``tests/live``),
as Foxglove or Lichtblick would be, so its own work competes for the cores as a real one does, not for our GIL.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RIG_VARIANTS = ("mcap", "live_idle", "live_client", "live_stalled")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_viewer(url: str, stalled: bool = False) -> subprocess.Popen:
    """A viewer process subscribed to every channel of ``url`` (connecting as soon as the server is up)."""
    args = [sys.executable, str(Path(__file__).resolve()), "--client", url] + (["--stalled"] if stalled else [])
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def stop_viewer(proc: subprocess.Popen) -> int:
    """Stop the viewer; returns how many messages it received."""
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    lines = out.strip().splitlines()
    return int(lines[-1]) if lines and lines[-1].isdigit() else -1


def run_client(url: str, stalled: bool) -> None:
    """Body of ``--client``: connect (retrying while the server starts), subscribe to every channel, count messages
    until SIGTERM; prints the count. ``stalled``: subscribe to what is advertised in the first 5 s, then never
    read again (its socket buffers fill and the server's outbox for it overflows)."""
    import signal

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    n = _stalled_viewer(url, stop) if stalled else _reading_viewer(url, stop)
    print(n, flush=True)
    os._exit(0)


def _reading_viewer(url: str, stop: list) -> int:
    from tests.live.client import FoxgloveClient

    client = None
    while client is None and not stop:
        try:
            client = FoxgloveClient(url, timeout=2)
        except OSError:
            time.sleep(0.2)
    while not stop:
        time.sleep(0.1)
    return sum(len(v) for v in client.messages.values()) if client is not None else 0


def _stalled_viewer(url: str, stop: list) -> int:
    from websockets.sync.client import connect

    from tests.live.client import SUBPROTOCOLS

    ws = None
    while ws is None and not stop:
        try:
            ws = connect(url, subprotocols=SUBPROTOCOLS, compression=None, open_timeout=2).__enter__()
        except OSError:
            time.sleep(0.2)
    subs, end = [], time.monotonic() + 5.0  # the run's channels open with its first log, ~2 s in
    while ws is not None and time.monotonic() < end:
        try:
            msg = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
            new = [{"id": len(subs) + i, "channelId": c["id"]} for i, c in enumerate(json.loads(msg)["channels"])]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            subs += new
    while not stop:
        time.sleep(0.1)
    return 0


# ----------------------------------------------------------------------------------------------------- rig
def rig_part(steps: int, episode: int, repeats: int, out_dir: Path, max_frame_age_s: float = 0.25) -> dict:
    import torch

    from microbot.envs.real_eas import RealEASConfig, RigSafeStop
    from microbot.recording import RolloutLogger
    from microbot.runs import make_pid
    from microbot.task import open_rig
    from microbot.virtual_rig.link import VirtualRigProcess

    torch.set_num_threads(1)
    rig = VirtualRigProcess()
    env = None
    results: dict[str, list[dict]] = {v: [] for v in RIG_VARIANTS}
    try:
        env = open_rig(rig.port, rig.cameras, "auto", seed=0,
                       config=RealEASConfig(control_period=0.05, max_frame_age_s=max_frame_age_s))
        policy = make_pid(env)
        for r in range(repeats):
            for variant in RIG_VARIANTS:
                results[variant].append(_rig_variant(env, policy, variant, steps, episode, out_dir / f"{variant}-{r}",
                                                     RolloutLogger, RigSafeStop))
                print(variant, json.dumps(results[variant][-1]), flush=True)
    finally:
        if env is not None:
            env.close()
        rig.close()
    return {v: {k: round(statistics.median(x[k] for x in runs), 2) for k in runs[0] if k != "live"}
            | {"live": runs[-1].get("live")} for v, runs in results.items()}


def _rig_variant(env, policy, variant: str, steps: int, episode: int, out: Path, RolloutLogger,
                 RigSafeStop) -> dict:
    import numpy as np

    live = f"127.0.0.1:{free_port()}" if variant != "mcap" else None
    viewer = None
    log = RolloutLogger(out / "rig.mcap", mode="rig", control_period_s=0.05, roi=env.roi, overwrite=True, live=live)
    if variant in ("live_client", "live_stalled"):
        viewer = start_viewer(f"ws://{live}", stalled=variant == "live_stalled")
    env.stats.late.clear(), env.stats.latency.clear(), env.stats.period.clear()
    overruns0 = env.stats.overruns
    after: list[float] = []  # per step: policy + logging after the observation, s

    def on_step(_env, td):
        t0 = time.monotonic()
        log.log(td)
        after.append(time.monotonic() - t0)

    pid = policy.module
    done = stops = 0
    try:
        if viewer is not None:
            time.sleep(2.0)  # let the viewer connect and subscribe before measuring
        while done < steps:
            n = min(episode, steps - done)
            pid.reset()
            try:
                r = env.rollout(n, policy, break_when_any_done=True, callback=on_step)
            except RigSafeStop:  # the starved rig's camera fell behind: the env stopped the coils; go on
                stops += 1
                if stops > 50:
                    raise
                continue
            log.log(r[..., -1])
            done += r.batch_size[-1]
    finally:
        log.close()
        received = stop_viewer(viewer) if viewer is not None else None
    lat = np.asarray(env.stats.latency[: len(after)])
    busy = (lat + np.asarray(after[: len(lat)])) * 1e3
    period = np.asarray(env.stats.period) * 1e3
    out = {"busy_p50_ms": float(np.percentile(busy, 50)), "busy_p99_ms": float(np.percentile(busy, 99)),
           "log_p99_ms": float(np.percentile(np.asarray(after) * 1e3, 99)),
           "period_p50_ms": float(np.percentile(period, 50)), "period_p99_ms": float(np.percentile(period, 99)),
           "overruns": env.stats.overruns - overruns0, "safe_stops": stops}
    if log.live_stats is not None:
        out["live"] = {k: log.live_stats[k] for k in ("clients_max", "offered", "sent", "dropped")}
        out["live"]["viewer_received"] = received
    return out


# ----------------------------------------------------------------------------------------------------- train
def train_part(recipe: str, overrides: list[str], repeats: int) -> dict:
    from microbot.apps.training.train import train
    from microbot.recipes import load_recipe

    base = [*overrides, "eval.after_train=false", "log.tensorboard=false", "log.mcap=true", "log.mcap_every=1"]
    got: dict[str, list[float]] = {"mcap": [], "live_client": []}
    share: dict[str, list[float]] = {"mcap": [], "live_client": []}  # of the wall time inside RolloutLogger.log
    live_stats = None
    for _ in range(repeats):
        for variant in got:
            live = f"127.0.0.1:{free_port()}" if variant == "live_client" else None
            viewer = start_viewer(f"ws://{live}") if live else None
            try:
                run = train(load_recipe(recipe, base), progress=False, live=live)
            finally:
                received = stop_viewer(viewer) if viewer is not None else None
            s = json.loads((run / "summary.json").read_text())
            got[variant].append(s["frames_per_s"])
            share[variant].append(100 * s["mcap_log_s"] / s["wall_s"])
            if live:
                live_stats = {**{k: s["live"][k] for k in ("clients_max", "offered", "sent", "dropped")},
                              "viewer_received": received}
            print(variant, f"{s['frames_per_s']:.0f} frames/s, {share[variant][-1]:.2f} % in RolloutLogger.log",
                  live_stats if live else "", flush=True)
    med = {k: statistics.median(v) for k, v in got.items()}
    return {"recipe": recipe, "overrides": base, "frames_per_s": got, "median": med, "in_logger_percent": share,
            "live_vs_mcap_percent": 100 * (med["live_client"] / med["mcap"] - 1), "live": live_stats}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("both", "rig", "train"), default="both")
    ap.add_argument("--steps", type=int, default=300, help="rig: steps per variant")
    ap.add_argument("--episode", type=int, default=100, help="rig: steps per target")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--max-frame-age", type=float, default=0.25,
                    help="rig: the oldest camera frame RealEAS accepts, s (raise it where the shared cores starve the "
                         "virtual rig's cameras)")
    ap.add_argument("--recipe", default="quickstart")
    ap.add_argument("overrides", nargs="*", default=["ppo.total_frames=12800"])
    ap.add_argument("--out", default="/tmp/microbot-live-bench")
    ap.add_argument("--json", default=None)
    ap.add_argument("--client", help=argparse.SUPPRESS)  # internal: run as the viewer process
    ap.add_argument("--stalled", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.client:
        run_client(a.client, a.stalled)
        return
    os.environ.setdefault("MICROBOT_LOGS", str(Path(a.out) / "logs"))  # the training runs' folders
    out = {"machine": f"{os.cpu_count()} CPU cores", "load_avg_1min_start": round(os.getloadavg()[0], 2)}
    if a.part in ("both", "rig"):
        out["rig"] = rig_part(a.steps, a.episode, a.repeats, Path(a.out), a.max_frame_age)
        out["rig_max_frame_age_s"] = a.max_frame_age
    if a.part in ("both", "train"):
        out["train"] = train_part(a.recipe, a.overrides, a.repeats)
    out["load_avg_1min_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
