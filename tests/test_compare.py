"""`microbot compare`: RL vs PID on identical starts/targets; JSON structure, sane PID numbers, figures, CLI."""
from __future__ import annotations

import json

import pytest
import torch

from microbot.apps.evaluation.compare import compare, first_time_below
from microbot.apps.training.train import train
from microbot.recipes import load_recipe

TINY = ["env.field_model=paper_centre", "env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=32", "eval.heatmap=false", "log.mcap=false", "log.tensorboard=false"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return train(load_recipe("quickstart", TINY), run=tmp_path_factory.mktemp("run"), progress=False)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("compare")


@pytest.fixture(scope="module")
def result(run_dir, out):
    return compare(run_dir, out=out, n=4, steps=40, random_steps=20, seed=7, figures=True)


def test_first_time_below_closed_form():
    d = torch.tensor([[4.0, 3.0, 1.0, 0.3, 0.2], [4.0, 4.0, 4.0, 4.0, 4.0]])
    t = first_time_below(d, 0.1 * d[:, 0], 0.05)
    assert t[0].item() == pytest.approx(0.15) and torch.isnan(t[1])


def test_json_structure(result, out):
    from microbot.files.jsonio import strict

    def no_nan(name):
        raise AssertionError(f"compare.json holds a bare {name}: not strict JSON")

    on_disk = json.loads((out / "compare.json").read_text(), parse_constant=no_nan)
    assert on_disk["n"] == 4 and on_disk == json.loads(json.dumps(strict(result)))
    for name in ("rl", "pid"):
        rise = result["rise"][name]
        assert len(rise["curve_mean_um"]) == 41 == len(result["rise"]["t_s"])
        assert rise["curve_mean_um"][0] == pytest.approx(4000.0, rel=1e-4)  # both start 4 mm from the target
        got = rise["rise_reached"]
        assert got["n"] == 4 and 0 <= got["count"] <= 4 and got["fraction"] == got["count"] / 4
        md = result["min_distance"][name]
        assert len(md["values_um"]) == 4 and md["mean_um"] > 0 and md["median_um"] > 0
        assert md["mean_um"] == pytest.approx(sum(md["values_um"]) / 4, abs=0.05 + 1e-9)  # both rounded to 0.1 µm
    h = result["ratios"]["half_time_rl_over_pid"]
    assert h["value"] is None and "fewer than 5 episodes" in h["reason"]  # 4 episodes a side: no ratio
    assert len(result["rise"]["targets_mm"]) == 4 and len(result["min_distance"]["targets_mm"]) == 4
    assert (out / "compare_rise.png").is_file() and (out / "compare_min_distance.png").is_file()


def test_a_ratio_needs_enough_episodes_on_both_sides():
    from microbot.apps.evaluation.compare import ratios

    def side(t, count):
        return {"rise_time_s_mean": t, "rise_reached": {"count": count}, "half_time_s_mean": t,
                "half_reached": {"count": 10}}

    r = ratios({"rl": side(0.6, 10), "pid": side(1.0, 1)}, ["rl", "pid"])
    assert r["rise_time_rl_over_pid"] == {"value": None, "reason": "fewer than 5 episodes: pid over 1"}
    assert r["half_time_rl_over_pid"] == {"value": 0.6, "reason": None}


def test_pid_numbers_are_sane(result):
    pid = result["rise"]["pid"]
    curve = pid["curve_mean_um"]
    assert curve[-1] < 0.5 * 4000.0  # more than halves a 4-mm distance within 40 steps
    assert pid["half_time_s_mean"] <= 40 * result["control_period_s"]
    md = result["min_distance"]["pid"]
    assert all(v < 10_000 for v in md["values_um"])  # approaches every random target


def test_same_targets_for_both_controllers(result):
    import numpy as np

    starts, targets = np.array(result["rise"]["starts_mm"]), np.array(result["rise"]["targets_mm"])
    assert np.linalg.norm(targets - starts, axis=1) == pytest.approx([4.0] * 4, rel=1e-4)
    assert result["rise"]["rl"]["curve_mean_um"][0] == result["rise"]["pid"]["curve_mean_um"][0]


def test_cli(run_dir, tmp_path, capsys):
    from microbot.commands import main

    assert main(["compare", str(run_dir), "--out", str(tmp_path), "--n", "2", "--steps", "3",
                 "--random-steps", "3", "--no-figures"]) == 0
    first, rest = capsys.readouterr().out.split("\n", 1)
    printed = json.loads(rest)
    assert first == f"out: {tmp_path}" and set(printed) == {"rl", "pid", "ratios"}
    assert (tmp_path / "compare.json").is_file()
    assert not (tmp_path / "compare_rise.png").exists()
    assert main(["compare", str(tmp_path / "nothing")]) == 2


def test_run_with_extra_observation_terms(tmp_path):
    """The actor gets its own observation (9 floats with velocity), the PID the SI positions."""
    ext = train(load_recipe("quickstart", [*TINY, "ppo.total_frames=16", "env.obs.terms=[mr_pos,target_pos,velocity]"]),
                run=tmp_path, progress=False)
    r = compare(ext, out=tmp_path / "cmp", n=2, steps=3, random_steps=3, figures=False)
    assert len(r["rise"]["pid"]["curve_mean_um"]) == 4 and r["min_distance"]["rl"]["mean_um"] > 0


def test_compare_with_a_second_pid(run_dir, tmp_path):
    r = compare(run_dir, out=tmp_path, n=2, steps=5, random_steps=5, figures=False,
                pids={"pid": {"kp": 50.0, "ki": 10.0, "kd": 20.0}, "pid_stable": {"kp": 50.0, "ki": 10.0, "kd": 5.0}})
    assert r["controllers"] == ["rl", "pid", "pid_stable"] and "rise_time_rl_over_pid_stable" in r["ratios"]
    assert r["rise"]["pid"]["curve_mean_um"] != r["rise"]["pid_stable"]["curve_mean_um"]  # the gains matter
