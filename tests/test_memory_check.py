"""The memory check before a run allocates: an absurd world count is refused in one line within seconds (the estimate,
what is available, the largest ``env.num_worlds`` that fits; exit 2, nothing written), the count it suggests fits,
the estimate's parts match the real run (the frame of a batch, the field grid), and it bounds a real run's peak."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torchrl.collectors import Collector

from microbot.commands import main as cli
from microbot.control.ppo import make_actor
from microbot.recipes import load_recipe
from microbot.task import build_env, memory

TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=32", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
        "log.tensorboard=false"]


def _refusal(capsys, rc: int) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert "\n" not in err and "Traceback" not in err, err
    return err


# a child's own peak resident memory (KiB) after running ``microbot ARGS`` (or, with no arguments, after importing
# what ``microbot train`` imports and sizing one and two worlds of the scene as the estimate does: Warp's CPU runtime
# and a MuJoCo-Warp model, 120-210 MiB whatever the world count): VmHWM, which no earlier test of this process can
# have raised already
PEAK = """
import sys
if sys.argv[1:]:
    from microbot.commands import main
    main(sys.argv[1:])
else:
    import microbot.commands.train, microbot.recipes
    from microbot.sim import footprint
    footprint.world_bytes(microbot.recipes.load_recipe("quickstart").env.scene_file)
with open("/proc/self/status") as f:
    print(next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")))
"""


def _peak_kib(args: list[str], tmp_path: Path) -> int:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), "MICROBOT_LOGS": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", PEAK, *args], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the peak resident memory from /proc")
def test_an_absurd_world_count_allocates_nothing_big(tmp_path):
    """Measured in a child process of its own, against a child that imports what the command imports and sizes the
    scene: the refusal adds less than 100 MiB to the peak (a test process's own peak is long past any refusal's)."""
    base = _peak_kib([], tmp_path)
    refused = _peak_kib(["train", "quickstart", "env.num_worlds=100000000"], tmp_path)
    assert refused - base < 100 * 1024, f"the refusal raised the peak by {(refused - base) / 1024:.0f} MiB"


def test_an_absurd_world_count_is_refused_in_seconds(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MICROBOT_LOGS", str(tmp_path / "logs"))
    t = time.perf_counter()
    rc = cli(["train", "quickstart", "env.num_worlds=100000000"])
    seconds = time.perf_counter() - t
    err = _refusal(capsys, rc)
    assert seconds < 10, seconds
    assert "env.num_worlds=100000000 needs about" in err and "TiB" in err and "of RAM is available" in err, err
    assert "env.num_worlds=" in err.split("of it): ", 1)[1] and "nothing was allocated or written" in err, err
    assert not (tmp_path / "logs").exists()
    _refusal(capsys, cli(["train", "chain_fast", "env.num_worlds=100000000"]))  # a chain: before its folder is made
    assert not (tmp_path / "logs").exists()


def test_the_suggested_world_count_fits(monkeypatch, capsys, tmp_path):
    """A GPU-sized recipe with env.device=cpu on a machine with 2 GiB free: refused; the count it names fits."""
    have = 2 * 2**30
    monkeypatch.setattr(memory, "available", lambda device: (have, "of RAM is available"))
    rc = cli(["train", "quickstart", "env.num_worlds=65536", "ppo.minibatch_size=65536", "env.device=cpu",
              "--run-dir", str(tmp_path / "r")])
    err = _refusal(capsys, rc)
    assert "2.0 GiB of RAM is available" in err and "sim " in err and "rollout buffer " in err, err
    fits = int(err.split("env.num_worlds=")[2].split()[0])
    cfg = load_recipe("quickstart", [f"env.num_worlds={fits}", "ppo.minibatch_size=65536"])
    assert 0 < fits < 65536 and memory.estimate(cfg, "cpu").total <= memory.HEADROOM * have
    over = load_recipe("quickstart", [f"env.num_worlds={int(fits * 1.2)}", "ppo.minibatch_size=65536"])
    assert memory.estimate(over, "cpu").total > memory.HEADROOM * have  # and not far below what would fit
    assert not (tmp_path / "r").exists()
    monkeypatch.setenv(memory.CHECK_ENV, "off")
    memory.check_training(load_recipe("quickstart", ["env.num_worlds=65536"]), torch.device("cpu"))  # skipped


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("mem") / "r"
    assert cli(["train", "quickstart", *TINY, "--run-dir", str(run), "--no-eval", "--quiet"]) == 0
    return run


def test_an_evaluation_too_big_is_refused(trained, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("MICROBOT_LOGS", str(tmp_path / "logs"))
    err = _refusal(capsys, cli(["eval", str(trained), "eval.n=100000000"]))
    assert "eval.n=100000000 needs about" in err and "eval.n=" in err.split("of it): ", 1)[1], err
    assert not (trained / "eval.json").exists() and not (tmp_path / "logs").exists()  # no folder was made


@pytest.mark.parametrize("terms", ["[mr_pos,target_pos]", "[mr_pos,target_pos,velocity,target_error]"])
def test_a_frame_is_what_a_real_batch_holds(terms):
    cfg = load_recipe("quickstart", [*TINY, f"env.obs.terms={terms}"])
    env = build_env(cfg, "cpu", num_worlds=4)
    actor = make_actor(cfg.ppo, "cpu", cfg.env.obs.width)
    collector = Collector(env, actor, frames_per_batch=8, total_frames=8, device="cpu", storing_device="cpu",
                          auto_register_policy_transforms=False)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert memory.frame_bytes(cfg.env.obs.width) == batch.bytes() / batch.numel()


def test_the_field_grid_is_the_one_the_sim_bakes():
    from microbot.sim import footprint

    cfg = load_recipe("quickstart", TINY)
    env = build_env(cfg, "cpu", num_worlds=1)
    grid = env.base_env.sim.grid
    nodes = footprint.grid_nodes(cfg.env.scene_file, cfg.env.grid_spacing, cfg.env.grid_margin)
    assert nodes == grid.table.shape[0] * grid.table.shape[1] * grid.table.shape[2]
    fixed, per_world = footprint.world_bytes(cfg.env.scene_file)
    assert 1000 < per_world < 10**6 and fixed >= 0


def test_available_memory_reads_the_cgroup_limit(tmp_path):
    proc = tmp_path / "cgroup"
    proc.write_text("0::/job\n")
    (tmp_path / "job").mkdir()
    (tmp_path / "job" / "memory.max").write_text("1073741824\n")
    (tmp_path / "job" / "memory.current").write_text("73741824\n")
    assert memory._cgroup_available(proc, tmp_path) == 10**9
    (tmp_path / "job" / "memory.max").write_text("max\n")
    assert memory._cgroup_available(proc, tmp_path) is None
    proc.write_text("4:memory:/v1job\n0::/\n")  # v1 (a hybrid set-up lists the unified part too)
    v1 = tmp_path / "memory" / "v1job"
    v1.mkdir(parents=True)
    (v1 / "memory.limit_in_bytes").write_text(str(2**31))
    (v1 / "memory.usage_in_bytes").write_text(str(2**30))
    assert memory._cgroup_available(proc, tmp_path) == 2**30
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24683724 kB\nMemAvailable:   1000 kB\n")
    assert memory._meminfo_available(info) == 1000 * 1024


# the peak from VmHWM, not ru_maxrss: Linux carries the parent's peak over exec into the child's ru_maxrss
CHILD = """
import json, sys
from microbot.apps.training.train import train
from microbot.recipes import load_recipe
from microbot.task import memory
def status(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))
cfg = load_recipe("quickstart", sys.argv[2:])
estimate = memory.estimate(cfg, "cpu").total
base = status("VmRSS")
train(cfg, run=sys.argv[1], progress=False)
print(json.dumps({"estimate": estimate, "peak": status("VmHWM") - base}))
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the resident memory from /proc")
def test_the_estimate_bounds_a_real_runs_peak(tmp_path):
    """One batch of 512 worlds x 20 steps on the CPU: a run the check lets through (its estimate within HEADROOM
    of what is available) stays within what is available, and the estimate is not more than twice the peak the run
    adds to the process (BENCHMARKS.md has the measurements at several sizes)."""
    args = ["env.num_worlds=512", "ppo.rollout_steps=20", "ppo.total_frames=10240", "ppo.epochs=1"]
    root = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "r"), *args], capture_output=True, text=True,
                         timeout=600, env={**os.environ, "PYTHONPATH": root})
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["peak"] <= r["estimate"] / memory.HEADROOM and r["estimate"] <= 2 * r["peak"], r
