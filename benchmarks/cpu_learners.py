"""PPO against TorchRL's off-policy learners on the CPU at equal wall time: learner x seed, each trained until the
last of ``--at`` (s of training), its checkpoints evaluated at every ``--at`` on the same held-out targets.

    python benchmarks/cpu_learners.py --out bench/cpu                                # every learner below, seeds 0-2
    python benchmarks/cpu_learners.py --out bench/cpu --learners ppo crossq --at 60 150 300
    python benchmarks/cpu_learners.py --out bench/cpu --learners --learner "sac2=precise_cpu algo=sac offpolicy.utd=2"
    python benchmarks/cpu_learners.py --out bench/cpu --clock cpu ...               # on shared cores: CPU seconds

Each run is ``microbot train RECIPE OVERRIDES seed=S`` in a child process (``--run-dir OUT/runs/<learner>-s<seed>``,
a checkpoint after every batch). This process watches ``checkpoints/latest.pt`` and keeps a copy of the first one at
or past each time of ``--at`` (``snap-<T>s.pt``; training wall time as the run counts it, which excludes the env
build and the evaluation), with the child's CPU time (user + sys) at that moment; once the last is kept (or the run
ends) the child is stopped with SIGTERM. Training the next run waits for the last, so runs never share the cores.
Then every snapshot is evaluated here: the deterministic actor on ``--eval-n`` held-out 4-mm targets of the run's own
evaluation task, seed ``--eval-seed`` (the same targets for every learner; with the camera noise the run trained
with). One JSON line per (learner, seed, time) goes to ``OUT/results.jsonl`` and ``OUT/error_vs_time.png`` shows the
mean error over the seeds against training time, one line per learner, the band spanning the seeds.

Resumable: a (learner, seed, time) already in results.jsonl is skipped; a run whose folder holds a checkpoint but not
all its snapshots continues with ``--resume`` (its wall time carries over, so the snapshots' times stay right).
Times measured on a loaded machine are not figures: note the machine and its load with the results.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import resource
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from microbot.apps.evaluation.evaluate import final_distances
from microbot.control.deploy import deterministic_actor
from microbot.runs import actor_from, checkpoint_config, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
# name -> (recipe, overrides): the learners compared, each on precise_cpu's task (step 4 with the camera noise on)
# and run past the longest time (the benchmark stops it); the off-policy ones with the settings that learned most in
# 300 s of CPU on 2 shared cores (BENCHMARKS.md, "CPU learners"): 32 worlds, 10 steps a batch, one gradient step per
# frame, 128 x 128 critics, the log-progress reward x 10; PPO at precise_cpu's constant-rate settings of sessions 9-11
# (its annealing to 0 over a fixed number of frames has no meaning in a run the clock stops)
OFF_POLICY = ["env.num_worlds=32", "stage.reward_scale=10", "offpolicy.critic_hidden=[128,128]",
              "offpolicy.steps_per_batch=10", "offpolicy.total_frames=1000000000"]
LEARNERS = {
    "ppo": ("precise_cpu", ["ppo.total_frames=1000000000", "ppo.anneal_lr=false"]),
    "sac": ("precise_cpu", ["algo=sac", *OFF_POLICY]),
    "td3": ("precise_cpu", ["algo=td3", *OFF_POLICY, "offpolicy.policy_delay=2"]),
    "crossq": ("precise_cpu", ["algo=crossq", *OFF_POLICY, "offpolicy.policy_delay=3"]),
}
TIMES = (60, 150, 300, 900, 1800)
POLL_S = 0.5


def parse_learner(text: str) -> tuple[str, str, list[str]]:
    """``NAME=RECIPE [key=value ...]`` -> (name, recipe, overrides)."""
    head, *overrides = shlex.split(text)
    name, sep, recipe = head.partition("=")
    if not sep or not name or not recipe:
        raise SystemExit(f"--learner {text!r}: expected NAME=RECIPE [key=value ...]")
    return name, recipe, overrides


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time (s) of a running process, from /proc (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def children_cpu() -> float:
    """User + system CPU time (s) of this process's waited-for children so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def read_state(path: Path):
    """(bytes, state) of a checkpoint file, or None while it is missing or being replaced."""
    try:
        data = path.read_bytes()
        return data, torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)["state"]
    except (OSError, RuntimeError, EOFError, KeyError):
        return None


def snapshot_path(run: Path, t: float) -> Path:
    return run / f"snap-{t:g}s.pt"


def snapshots_done(run: Path, times: list[float]) -> bool:
    return all(snapshot_path(run, t).is_file() for t in times)


def train_run(run: Path, recipe: str, overrides: list[str], seed: int, times: list[float], clock: str, log) -> None:
    """Train one run in a child process, keeping a snapshot at each of ``times`` (s of training by ``clock``: the
    run's own wall time, or the child's CPU time); stops it after the last. A run with a checkpoint continues with
    --resume."""
    latest = run / "checkpoints" / "latest.pt"
    resume = latest.is_file()
    cmd = [sys.executable, "-m", "microbot", "train", recipe, *overrides, f"seed={seed}", "log.checkpoint_every=1",
           "--no-eval", "--quiet", *(["--resume", str(run)] if resume else ["--run-dir", str(run), "--overwrite"])]
    log(f"{'resuming' if resume else 'training'} {run.name}: {shlex.join(cmd[3:])}")
    meta = run.parent / f"{run.name}.snapshots.json"
    kept = json.loads(meta.read_text()) if meta.is_file() and resume else {}
    cpu_before = max([k["cpu_s"] or 0.0 for k in kept.values()], default=0.0)  # CPU of the earlier segments
    before = children_cpu()
    child = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    started, seen = time.monotonic(), None
    try:
        while not snapshots_done(run, times):
            alive = child.poll() is None
            cpu = cpu_seconds(child.pid)
            cpu = None if cpu is None else cpu_before + cpu
            due = [t for t in times if not snapshot_path(run, t).is_file()]
            # the run's wall time never exceeds the child's age: no checkpoint need be read before then
            age = time.monotonic() - started + wall_before(kept)
            near = (cpu or 0.0) >= due[0] if clock == "cpu" else age >= due[0]
            stamp = latest.stat().st_mtime_ns if latest.is_file() else None
            if near and stamp is not None and stamp != seen:
                got = read_state(latest)
                if got is not None:
                    seen = stamp
                    _keep(run, got, due, kept, cpu, clock, meta, log)
            if not alive:
                final = run / "checkpoints" / "final.pt"
                got = read_state(final) if final.is_file() else None
                if got is not None:  # finished before the last time: its end counts for the rest
                    cpu = cpu_before + children_cpu() - before  # the child is waited for: its whole CPU time
                    _keep(run, got, due, kept, cpu, clock, meta, log, finished=True)
                break
            time.sleep(POLL_S)
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        _, err = child.communicate(timeout=600)
    if not snapshots_done(run, times):
        raise SystemExit(f"{run.name}: training stopped before its snapshots ({child.returncode}): "
                         f"{err.strip().splitlines()[-1] if err.strip() else 'no message'}")


def wall_before(kept: dict) -> float:
    """Training wall time of the earlier segments of a resumed run (the last snapshot's; 0 for a new run)."""
    return max([k["wall_s"] for k in kept.values()], default=0.0)


def _keep(run: Path, got, due: list[float], kept: dict, cpu, clock: str, meta: Path, log,
          finished: bool = False) -> None:
    """Copy the checkpoint ``got`` to every due snapshot whose time it has reached (or all of them, ``finished``)."""
    data, state = got
    now = cpu if clock == "cpu" else state["wall_s"]
    for t in due:
        if not (finished or (now is not None and now >= t)):
            continue
        snapshot_path(run, t).write_bytes(data)
        kept[f"{t:g}"] = {"clock": clock, "wall_s": round(state["wall_s"], 1),
                          "cpu_s": None if cpu is None else round(cpu, 1), "frames": state["frames"],
                          "grad_steps": state.get("grad_steps"), "batches": state["batches"],
                          "finished_early": finished}
        meta.write_text(json.dumps(kept, indent=1))
        log(f"  {run.name}: kept {snapshot_path(run, t).name} at {state['wall_s']:.0f} s wall, cpu {cpu} s, "
            f"{state['frames']} frames")


def evaluate_snapshot(path: Path, n: int, seed: int) -> dict:
    """Final error (µm) of the snapshot's deterministic actor on ``n`` held-out targets of its evaluation task."""
    ck = load_checkpoint(path)
    cfg = checkpoint_config(ck, str(path))
    cfg = replace(cfg, eval=replace(cfg.eval, n=n, seed=seed))
    actor = deterministic_actor(actor_from(cfg, ck["actor"]))
    um = final_distances(cfg, actor, "cpu").double() * 1e6
    return {"error_um_mean": round(float(um.mean()), 1), "error_um_std": round(float(um.std()), 1),
            "error_um_median": round(float(um.median()), 1), "within_50um": round(float((um < 50).double().mean()), 3),
            "n": int(um.numel()), "eval_seed": seed, "obs_noise_std_m": cfg.env.obs_noise_std}


def done_rows(results: Path) -> set[tuple[str, int, str]]:
    if not results.is_file():
        return set()
    rows = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    return {(r["learner"], r["seed"], f"{r['at_s']:g}") for r in rows}


def figure(results: Path, out: Path) -> None:
    """Mean error over the seeds against training time, one line per learner; the band spans the seeds, and a point
    averaged over fewer seeds than the learner's others has an open marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    rows = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    clocks = {r.get("clock", "wall") for r in rows}
    fig, ax = plt.subplots(figsize=(9.0, 5.0))
    for name in dict.fromkeys(r["learner"] for r in rows):
        mine = [r for r in rows if r["learner"] == name]
        ts = sorted({r["at_s"] for r in mine})
        means, lo, hi, counts = [], [], [], []
        for t in ts:
            e = [r["error_um_mean"] for r in mine if r["at_s"] == t]
            means.append(sum(e) / len(e))
            lo.append(min(e))
            hi.append(max(e))
            counts.append(len(e))
        seeds = max(counts)
        fewer = [k for k, n in enumerate(counts) if n < seeds]
        label = f"{name} ({seeds} seed{'s' * (seeds > 1)}" + ("; open: fewer seeds" if fewer else "") + ")"
        (line,) = ax.plot(ts, means, marker="o", markevery=[k for k in range(len(ts)) if k not in fewer], label=label)
        if fewer:  # a mean over fewer seeds than the rest of the line: an open marker, so no one reads a trend in it
            ax.plot([ts[k] for k in fewer], [means[k] for k in fewer], linestyle="none", marker="o",
                    markerfacecolor="white", color=line.get_color())
        ax.fill_between(ts, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(sorted({r["at_s"] for r in rows}))
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.set_xlabel("training CPU time (s, user + sys)" if clocks == {"cpu"} else "training wall time (s)")
    ax.set_ylabel("mean final error on held-out 4-mm targets (µm)")
    ax.axhline(100, color="grey", linestyle=":", linewidth=1, label="100 µm")
    ax.axhline(50, color="grey", linestyle="--", linewidth=1, label="50 µm")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title("CPU learners: error vs training time (band: min-max over seeds)")
    # below the axes, outside the data, so long labels never squeeze the plot
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="results folder (resumable)")
    ap.add_argument("--learners", nargs="*", default=None, help=f"of {', '.join(LEARNERS)} (default: all)")
    ap.add_argument("--learner", action="append", default=[], help='extra "NAME=RECIPE [key=value ...]"')
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--at", type=float, nargs="+", default=list(TIMES), help="training times (s) to evaluate at")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="what --at counts: the run's training wall time, or the training process's CPU time (user "
                         "+ sys, env build included: a proxy for wall time on quiet cores when the machine is shared)")
    ap.add_argument("--eval-n", type=int, default=1000)
    ap.add_argument("--eval-seed", type=int, default=12345)
    ap.add_argument("--figure-only", action="store_true")
    args = ap.parse_args()
    out: Path = args.out
    (out / "runs").mkdir(parents=True, exist_ok=True)
    results = out / "results.jsonl"
    if not args.figure_only:
        table = {k: LEARNERS[k] for k in (args.learners if args.learners is not None else LEARNERS)}
        for text in args.learner:
            name, recipe, overrides = parse_learner(text)
            table[name] = (recipe, overrides)
        run_all(out, table, args)
    if results.is_file():
        figure(results, out / "error_vs_time.png")
        print(f"wrote {results} and {out / 'error_vs_time.png'}")


def run_all(out: Path, table: dict, args) -> None:
    times = sorted(args.at)
    results = out / "results.jsonl"

    def log(msg: str) -> None:
        print(msg, flush=True)

    for name, (recipe, overrides) in table.items():
        for seed in args.seeds:
            done = done_rows(results)
            if all((name, seed, f"{t:g}") in done for t in times):
                continue
            run = out / "runs" / f"{name}-s{seed}"
            if not snapshots_done(run, times):
                train_run(run, recipe, overrides, seed, times, args.clock, log)
            kept = json.loads((run.parent / f"{run.name}.snapshots.json").read_text())
            for t in times:
                if (name, seed, f"{t:g}") in done:
                    continue
                row = {"learner": name, "seed": seed, "at_s": t, "recipe": recipe, "overrides": overrides,
                       **kept[f"{t:g}"], **evaluate_snapshot(snapshot_path(run, t), args.eval_n, args.eval_seed)}
                with open(results, "a") as f:
                    f.write(json.dumps(row) + "\n")
                log(f"{name} s{seed} @ {t:g} s: {row['error_um_mean']} ± {row['error_um_std']} µm "
                    f"({row['frames']} frames, cpu {row['cpu_s']} s)")


if __name__ == "__main__":
    main()
