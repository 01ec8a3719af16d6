"""Segments, `microbot replay`, the shipped Foxglove layout and the overhead benchmark's plumbing."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from microbot.commands import main as cli_main
from microbot.logging.check import check_file
from microbot.logging.contract_env import ContractEnv, synthetic_rollout
from microbot.logging.layout import ASSET, RIG_ASSET, RIG_CAMERAS, build_layout, layout_topics, render
from microbot.logging.replay import summarize, write_plots
from microbot.logging.schemas import STEP_PLOT_SCHEMA, TOPIC_TRAINING, TRAINING_BATCH_SCHEMA
from microbot.recording import RolloutLogger

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def long_rollout():
    return ContractEnv(num_worlds=8, max_steps=20, seed=7).rollout(300, break_when_any_done=False)


@pytest.fixture(scope="module")
def one_file(long_rollout, tmp_path_factory):
    path = tmp_path_factory.mktemp("one") / "run.mcap"
    with RolloutLogger(path) as lg:
        lg.log(long_rollout)
    return path


def test_segments_roll_over_and_each_stands_alone(long_rollout, one_file, tmp_path):
    base = tmp_path / "seg.mcap"
    with RolloutLogger(base, max_segment_bytes=64 * 1024, chunk_size=16 * 1024) as lg:
        lg.log(long_rollout)
    assert len(lg.paths) >= 3
    assert lg.paths[0] == base and lg.paths[1].name == "seg-seg001.mcap"
    reports = [check_file(p) for p in lg.paths]  # each file: summary, indexes, frames resolvable on its own
    for p, rep in zip(lg.paths, reports, strict=True):
        assert rep.by_topic["/scene/static"] == 1, p
        assert p.stat().st_size < 64 * 1024 + 64 * 1024  # the cap, overshot by at most about one chunk
    whole = check_file(one_file)
    for topic in ("/env0/plot", "/env6/plot", "/episodes"):
        joined = [m for rep in reports for _, m in rep.decoded[topic]]
        assert joined == [m for _, m in whole.decoded[topic]]  # nothing lost or repeated at the seams
    a, b = summarize(lg.paths), summarize([one_file])
    assert len(a.ended()) == len(b.ended()) == sum(int(long_rollout["next", "done"][w].sum()) for w in (0, 2, 4, 6))
    assert a.complete and a.metadata["num_worlds"] == "8" and a.metadata["logged_worlds"] == "[0, 2, 4, 6]"


def test_replay_cli_summary_and_plots(one_file, long_rollout, tmp_path, capsys):
    assert cli_main(["replay", str(one_file), "--plots", str(tmp_path / "png"), "--world", "2"]) == 0
    out = capsys.readouterr().out
    run = summarize([one_file])
    assert f"{run.messages} messages on {len(run.channels)} channels" in out
    assert re.search(r"^\s+/env2/plot\s+\d+\s+microbot\.StepPlot \(json\)$", out, re.M)
    assert re.search(r"^\s+/tf\s+\d+\s+foxglove\.FrameTransforms \(protobuf\)$", out, re.M)
    assert "duration: 15.000 s" in out  # 300 steps of 0.05 s
    ends = run.ended()
    assert f"episodes: {len(ends)} ended" in out
    finals = sorted(e.final_distance_m for e in ends)
    assert f"min {1e3 * finals[0]:.3f} mm, max {1e3 * finals[-1]:.3f} mm" in out
    for name in ("distance.png", "currents.png"):
        data = (tmp_path / "png" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    with pytest.raises(ValueError, match="world 1 was not logged"):
        write_plots([one_file], tmp_path / "png2", world=1)
    assert cli_main(["replay", str(tmp_path / "missing.mcap")]) == 2
    capsys.readouterr()
    assert cli_main(["replay", str(one_file), "--check"]) == 0
    assert re.search(r"check .*run\.mcap: OK \(\d+ messages in \d+ chunks", capsys.readouterr().out)


def test_replay_counts_warnings_and_episodes_exactly(tmp_path):
    td = synthetic_rollout(2, 12, done_at=[(0, 4)], truncate_at=[(1, 8)])
    td["next", "currents"][1, 2, 3] = -8.5  # one over-current warning for env1
    path = tmp_path / "w.mcap"
    with RolloutLogger(path, worlds="all") as lg:
        lg.log(td)
    run = summarize([path])
    assert run.warnings == 1
    ends = {(e.world, e.episode): e for e in run.ended()}
    assert set(ends) == {(0, 0), (1, 0)}
    assert ends[(0, 0)].terminated and ends[(0, 0)].steps == 5
    assert ends[(1, 0)].truncated and ends[(1, 0)].steps == 9
    assert len(run.episodes) == 4  # plus one unfinished episode per world


def test_layout_assets_are_current_and_read_only_logged_topics(tmp_path):
    assert ASSET.read_text() == render(), "regenerate with: python -m microbot.logging.layout"
    assert RIG_ASSET.read_text() == render(RIG_CAMERAS), "regenerate with: python -m microbot.logging.layout"
    sim = build_layout()
    assert not any(k.startswith("Image!") for k in sim["configById"])  # no camera panel where no file has one
    layout = build_layout(cameras=RIG_CAMERAS)
    for lay in (sim, layout):
        assert set(lay["configById"]) == set(re.findall(r'"([A-Za-z0-9]+![a-z_]+)"', json.dumps(lay["layout"])))
    env = ContractEnv(num_worlds=2, pixels=(16, 16), seed=0)
    path = tmp_path / "cam.mcap"
    with RolloutLogger(path, mode="eval", obstacles=[{"type": "sphere", "center": (0, 0, 0), "radius": 1e-3}],
                       planned_path=[[0, 0, 0], [1e-3, 0, 0]]) as lg:
        lg.log(env.rollout(3))
        lg.log_image("side", np.zeros((16, 16), np.uint8))  # the rig's second camera
    written = set(check_file(path).by_topic)
    assert layout_topics(layout) <= written
    train = tmp_path / "train.mcap"  # the simulated runs' layout: its training plots read what training writes
    with RolloutLogger(train, mode="train") as lg:
        lg.log(env.rollout(3))
        lg.training({"frames": 6, "batch": 1, "final_distance_um": 800.0, "episode_return": -2.0})
    assert TOPIC_TRAINING in layout_topics(sim) and TOPIC_TRAINING not in layout_topics(layout)
    assert layout_topics(sim) <= written | set(check_file(train).by_topic)
    schemas = {TOPIC_TRAINING: TRAINING_BATCH_SCHEMA, "/env0/plot": STEP_PLOT_SCHEMA}
    for lay in (sim, layout):
        for cfg in lay["configById"].values():
            for p in cfg.get("paths", []):
                topic, field = p["value"].split(".", 1)
                assert field.split("[", 1)[0] in schemas[topic]["properties"], p["value"]


def test_overhead_benchmark_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "logging_overhead.py"),
                        "--env", "microbot.logging.contract_env:ContractEnv", "--worlds", "64", "--steps", "16",
                        "--warmup", "2", "--repeats", "2", "--device", "cpu", "--out", str(tmp_path), "--json"],
                       capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    res = json.loads(r.stdout.decode().strip().splitlines()[-1])
    assert res["worlds"] == 64 and res["logged_worlds"] == 4
    for v in ("plain", "inline", "background"):
        assert res[f"frames_per_s_{v}"] > 0
    for v in ("inline", "background"):  # both loggers wrote the same 2 x 16 steps of 4 worlds
        rep = check_file(tmp_path / f"bench-{v}.mcap")
        assert rep.by_topic["/env0/plot"] >= 32
        assert (tmp_path / f"bench-{v}.mcap").stat().st_size == pytest.approx(res[f"mcap_bytes_per_step_{v}"] * 32)
