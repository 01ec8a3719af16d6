"""Any policy runs in every app: a target-error policy (9 inputs) and a velocity + target-error policy (12 inputs)
drive evaluation, compare, the follower, static and dynamic navigation from the command line, each in the world it
was trained in (the rig: tests/test_rig_real_eas.py); ``--policy pid`` still works."""
from __future__ import annotations

import json

import pytest

from microbot.apps.training.train import train
from microbot.commands import main as cli
from microbot.recipes import load_recipe
from microbot.runs import load_policy

TINY = ["env.field_model=paper", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=16", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
        "log.mcap=false", "log.tensorboard=false", "env.obs_noise_std=1e-5"]
TERMS = {9: "env.obs.terms=[mr_pos,target_pos,target_error]",
         12: "env.obs.terms=[mr_pos,target_pos,velocity,target_error]"}


@pytest.fixture(scope="module", params=[9, 12], ids=["target_error", "velocity_target_error"])
def run(request, tmp_path_factory):
    return request.param, train(load_recipe("quickstart", [*TINY, TERMS[request.param]]),
                                run=tmp_path_factory.mktemp("run"), progress=False)


def test_the_loader_says_what_the_policy_reads(run):
    width, path = run
    source = load_policy(path)
    assert source.observation.width == width and source.field_model == "paper" and not source.is_pid


def test_eval_and_compare(run, tmp_path, capsys):
    _, path = run
    assert cli(["eval", str(path), "--out", str(tmp_path), "--no-figures"]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["n"] == 2
    assert cli(["compare", str(path), "--out", str(tmp_path), "--n", "2", "--steps", "3", "--random-steps", "3",
                "--no-figures"]) == 0
    capsys.readouterr()


def test_follow_a_spiral(run, tmp_path, capsys):
    _, path = run
    assert cli(["follow", "traj_spiral", "n=3", "max_steps=2", "--policy", str(path), "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "traj_spiral.json").read_text())
    assert res["policy"] == str(path) and res["waypoints"] == 3 and sum(res["steps"]) == 6  # 2 steps on each
    assert (tmp_path / "traj_spiral.mcap").stat().st_size > 0
    capsys.readouterr()


def test_navigate_two_cylinders_and_among_moving_obstacles(run, tmp_path, capsys):
    _, path = run
    assert cli(["navigate", "nav_two_cylinders", "max_steps=1", "--policy", str(path), "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "nav_two_cylinders.json").read_text())
    assert res["policy"] == str(path) and res["field_model"] == "paper" and res["steps"] == res["waypoints"]
    assert cli(["navigate", "nav_dynamic", "max_steps=3", "--policy", str(path), "--out", str(tmp_path)]) == 0
    dyn = json.loads((tmp_path / "nav_dynamic.json").read_text())
    assert dyn["policy"] == str(path) and dyn["steps"] == 3 and len(dyn["targets_mm"]) == 3
    capsys.readouterr()


def test_pid_still_drives(tmp_path, capsys):
    assert cli(["follow", "traj_scurve", "n=3", "max_steps=2", "--policy", "pid", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "traj_scurve.json").read_text())["policy"] == "pid"
    capsys.readouterr()
