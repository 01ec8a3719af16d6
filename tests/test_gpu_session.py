"""benchmarks/gpu_session.sh's flow part at tiny sizes on a CPU: the zoo's chain_fast-s0 unpacked as the start,
flow_1mm_s retrained from its step 4 with the reproduction's overrides (repro_base.FLOW), and a zoo entry that
``reproduce --zoo`` reads as that kind."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from microbot.apps.reproduce.base import ABLATION, TINY

ROOT = Path(__file__).resolve().parents[1]


def _run_part(tmp_path: Path, part: str) -> tuple[Path, dict]:
    """``gpu_session.sh OUT <part>:0`` at tiny sizes, runs under ``tmp_path``; its output folder and the entry's card
    (the part and its zoo entry both said exit 0)."""
    env = {**os.environ, "MICROBOT_RUNS": str(tmp_path / "runs"), "EXTRA_OVERRIDES": " ".join(TINY),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    out = tmp_path / "out"
    done = subprocess.run(["bash", "benchmarks/gpu_session.sh", str(out), f"{part}:0"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    log = (out / f"{part}-s0.log").read_text()
    assert done.returncode == 0 and "exit 0" in log and "policies add: exit 0" in log, done.stderr + log
    return out, json.loads((out / f"{part}-s0" / "card.json").read_text())


@pytest.mark.skipif(not (ROOT / "policies" / "chain_fast-s0" / "card.json").is_file(), reason="no chain_fast-s0")
def test_the_flow_part_retrains_the_zoo_entry_with_the_velocity_input(tmp_path):
    out, card = _run_part(tmp_path, "flow_velocity")
    assert card["policy"]["observation"] == ["mr_pos", "target_pos", "velocity", "target_error"]
    assert card["training"]["recipe"] == "flow_1mm_s" and "stage.reward=log_progress" in card["training"]["overrides"]
    start = tmp_path / "runs" / "ours-s0" / "4-stage4_fixed_distance" / "checkpoints" / "final.pt"
    assert f"init_from={start}" in card["training"]["overrides"]
    assert (out / "flow_velocity-s0.tar.gz").is_file()


def test_the_ablation_part_trains_step_4_with_the_reproductions_overrides(tmp_path):
    _, card = _run_part(tmp_path, "ablation")
    assert card["training"]["recipe"] == "stage4_fixed_distance"
    assert card["training"]["overrides"][1:1 + len(ABLATION)] == ABLATION  # after seed=, before the tiny sizes


def test_a_try_part_trains_any_recipe_under_its_label_with_the_seed_in_its_overrides(tmp_path):
    """``try:LABEL:S``: TRY_RECIPE with TRY_OVERRIDES, ``{S}`` replaced by the seed, as run and entry LABEL-s<S>."""
    out = tmp_path / "out"
    env = {**os.environ, "MICROBOT_RUNS": str(tmp_path / "runs"), "EXTRA_OVERRIDES": " ".join(TINY),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "TRY_RECIPE": "stage4_fixed_distance", "TRY_OVERRIDES": "stage.target_distance=0.00{S}3"}
    done = subprocess.run(["bash", "benchmarks/gpu_session.sh", str(out), "try:dist:2"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    log = (out / "dist-s2.log").read_text()
    assert done.returncode == 0 and "exit 0" in log and "policies add: exit 0" in log, done.stderr + log
    card = json.loads((out / "dist-s2" / "card.json").read_text())
    assert card["training"]["recipe"] == "stage4_fixed_distance"
    assert card["training"]["overrides"][:2] == ["seed=2", "stage.target_distance=0.0023"]


def test_a_try_part_without_overrides_runs_its_recipe_as_it_is(tmp_path):
    """TRY_OVERRIDES unset is no overrides (the script runs under ``set -u``): the recipe is started (here a name no
    recipe has, so the training's own one-line error is in the part's log, not the shell's)."""
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "TRY_OVERRIDES"}
    env |= {"MICROBOT_RUNS": str(tmp_path / "runs"), "TRY_RECIPE": "no_such_recipe",
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(["bash", "benchmarks/gpu_session.sh", str(out), "try:plain:0"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert "unbound variable" not in done.stderr, done.stderr
    log = (out / "plain-s0.log").read_text()
    assert "no_such_recipe" in log and "exit 2" in log, log
