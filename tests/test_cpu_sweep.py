"""benchmarks/cpu_sweep.sh at tiny sizes: two one-core runs started in their own sessions, one finished and one
stopped by ``pack`` (SIGTERM: it keeps ``latest.pt`` and can be resumed), and a tarball with each run's small
files and no rollouts."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

from microbot.apps.reproduce.base import TINY

ROOT = Path(__file__).resolve().parents[1]


def _sweep(*args: str, timeout: float = 120) -> str:
    env = {**os.environ, "PYTHON": sys.executable}
    done = subprocess.run(["bash", "benchmarks/cpu_sweep.sh", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done.stdout


def _wait_for(predicate, what: str, timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.5)


def _stop_all(sweep: Path) -> None:
    """Stop whatever a failed test left running: the runs outlive the script that started them."""
    for pid_file in sweep.glob("*.pid"):
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(pid_file.read_text()), signal.SIGKILL)


def test_a_sweep_packs_a_finished_and_a_stopped_run(tmp_path):
    sweep = tmp_path / "sweep"
    try:
        _sweep_and_pack(tmp_path, sweep)
    finally:
        _stop_all(sweep)


def _sweep_and_pack(tmp_path: Path, sweep: Path) -> None:
    tiny = " ".join(TINY)
    started = _sweep("start", str(sweep), "0", f"a quickstart {tiny} --no-eval",
                     f"b quickstart {tiny} ppo.total_frames=100000000 log.checkpoint_every=1 log.mcap=true --no-eval")
    assert "started a on core 0" in started and "started b on core 1" in started
    _wait_for(lambda: "a: done" in _sweep("status", str(sweep)), "run a to finish")
    _wait_for(lambda: (sweep / "b" / "checkpoints" / "latest.pt").is_file(), "run b's first checkpoint")
    assert (sweep / "b" / "rollouts" / "train.mcap").is_file()  # there, and left out of the tarball below
    packed = _sweep("pack", str(sweep), str(tmp_path / "sweep.tar.xz"), "0")
    assert "a: done" in packed and "b: ended without final.pt" in packed and "stopped by SIGTERM" in packed
    with tarfile.open(tmp_path / "sweep.tar.xz") as tar:
        names = {n.removeprefix("./") for n in tar.getnames()}
    assert {"a.log", "b.log", "a/checkpoints/final.pt", "b/checkpoints/latest.pt", "a/config.yaml",
            "b/summary.json"} <= names
    assert "b/checkpoints/final.pt" not in names and not any("rollouts" in n for n in names)


def test_a_spec_without_a_recipe_or_an_existing_name_is_refused(tmp_path):
    env = {**os.environ, "PYTHON": sys.executable}
    run = ["bash", "benchmarks/cpu_sweep.sh", "start", str(tmp_path), "0"]
    bad = subprocess.run([*run, "lonely"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "needs 'NAME RECIPE" in bad.stderr and not list(tmp_path.iterdir())
    (tmp_path / "x").mkdir()
    taken = subprocess.run([*run, "x quickstart"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert taken.returncode == 2 and "exists" in taken.stderr and not (tmp_path / "x.pid").exists()
