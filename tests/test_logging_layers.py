"""The logger's layers on their own (episode tracking, clock, segments) and the file-safety guarantees:
resuming never destroys earlier logs, an existing file is refused, every closed segment is indexed, and
``microbot replay`` says "not an MCAP file" for anything else."""
from __future__ import annotations

import hashlib
import json
import math
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from microbot.commands import main as cli_main
from microbot.logging import LoggingError
from microbot.logging.check import check_file
from microbot.logging.clock import Clock
from microbot.logging.contract_env import ContractEnv, synthetic_rollout
from microbot.logging.episodes import EpisodeTracker, episode_starts, previous_states
from microbot.logging.replay import run_start_ns
from microbot.logging.scene import default_coil_poses
from microbot.logging.writer import existing_segments, next_free_segment, segment_path
from microbot.recording import RolloutLogger

DT_NS = 50_000_000


def states(*rows):
    """(T, k, 6) from T lists of k (x, target_x) pairs (other coordinates 0)."""
    return np.array([[[x, 0, 0, g, 0, 0] for x, g in row] for row in rows], float)


# ----------------------------------------------------------------------------------------- episodes
def test_episode_starts_first_state_jump_step_count_and_done():
    root = states([(0, 1), (0, 1)], [(0.1, 1), (5, 5)], [(0.2, 1), (5.1, 5)])
    nxt = states([(0.1, 1), (0.1, 1)], [(0.2, 1), (5.1, 5)], [(0.3, 1), (5.2, 5)])
    prev = previous_states(None, nxt, 2)
    start = episode_starts(root, prev, active=np.zeros(2, bool), fresh=np.zeros(2, bool))
    # t0: nothing logged before; world 1 at t1: its root (5, 5) is not where the last step left it (0.1, 1)
    assert start.tolist() == [[True, True], [False, True], [False, False]]
    done = np.array([[False, False], [True, False], [False, False]])
    start = episode_starts(root, prev, np.ones(2, bool), np.zeros(2, bool), next_done=done)
    assert start[:, 0].tolist() == [True, False, True]  # prev NaN at t0; world 0's step t1 was done
    sc = np.array([[3, 0], [4, 1], [5, 2]])
    start = episode_starts(states(*[[(0, 1), (0, 1)]] * 3), states(*[[(0, 1), (0, 1)]] * 3), np.ones(2, bool),
                           np.array([False, True]), root_step_count=sc)
    # step count 0 starts an episode, except the one a reset tensordict has just logged
    assert start.tolist() == [[False, False], [False, False], [False, False]]
    start = episode_starts(states(*[[(0, 1), (0, 1)]] * 3), states(*[[(0, 1), (0, 1)]] * 3), np.ones(2, bool),
                           np.zeros(2, bool), root_step_count=sc)
    assert start[0].tolist() == [False, True]


def test_nan_states_count_as_equal_and_tracker_sums_episodes():
    nan = states([(math.nan, 1)])
    assert not episode_starts(nan, nan, np.ones(1, bool), np.zeros(1, bool)).any()
    tk = EpisodeTracker(1)
    tk.begin(0, 0.004, out_of_roi=False)
    for r, d in ((-1.0, 0.003), (-0.5, 0.002), (None, None)):
        tk.step(0, r, d)
    steps, ret, dist = tk.end(0)
    assert steps == 3 and math.isnan(ret) and math.isnan(dist) and tk.running() == []
    tk.begin(0, 0.001, out_of_roi=True)
    tk.step(0, -2.0, 0.0005)
    assert tk.episode == [1] and tk.running() == [0] and tk.end(0) == (1, -2.0, 0.0005)
    tk.finish_block(states([(1, 2)])[-1], has_next=False, start=np.array([[True]]))
    assert tk.fresh.tolist() == [True] and tk.last_state.tolist() == [[1, 0, 0, 2, 0, 0]]


# ----------------------------------------------------------------------------------------- clock
def test_sim_clock_is_wall_start_plus_sim_time():
    c = Clock(0.05, wall_clock=False, start_ns=1_000)
    assert c.now() == 1_000
    root, nxt = c.block(frame=3, steps=2, has_next=True)
    assert root.tolist() == [1_000 + 3 * DT_NS, 1_000 + 4 * DT_NS] and nxt.tolist() == [1_000 + 4 * DT_NS,
                                                                                       1_000 + 5 * DT_NS]
    assert c.now() == nxt[-1] and c.seconds(int(nxt[-1])) == pytest.approx(0.25)
    t0 = time.time_ns()
    assert t0 <= Clock(0.05, wall_clock=False).start_ns <= time.time_ns()  # default: the run's wall-clock start


def test_wall_clock_never_goes_back(monkeypatch):
    c = Clock(0.05, wall_clock=True)
    monkeypatch.setattr(time, "time_ns", lambda: 10 * DT_NS)
    _, a = c.block(0, 3, True)
    _, b = c.block(3, 3, True)  # the host clock did not move: the block is shifted after the last one
    assert a.tolist() == [8 * DT_NS, 9 * DT_NS, 10 * DT_NS] and b[0] == a[-1] + 1 and np.all(np.diff(b) > 0)
    assert c.now() == b[-1]


def test_log_times_are_the_runs_date_and_messages_keep_sim_time(tmp_path):
    t0 = time.time_ns()
    with RolloutLogger(tmp_path / "d.mcap") as lg:
        lg.log(synthetic_rollout(4, 5, seed=1))
    rep = check_file(tmp_path / "d.mcap")
    (t_first, first), *rest = rep.decoded["/env0/plot"]
    assert t0 <= t_first <= time.time_ns()  # not 1970
    for (t, m) in rest:
        assert m["time_s"] == pytest.approx(m["step"] * 0.05) and t - t_first == m["step"] * DT_NS
    with open(tmp_path / "d.mcap", "rb") as f:
        meta = {k: v for r in make_reader(f).iter_metadata() for k, v in r.metadata.items()}
    assert int(meta["start_time_ns"]) == t_first == run_start_ns(tmp_path / "d.mcap") and meta["clock"] == "sim"


# ----------------------------------------------------------------------------------------- input keys
def test_no_observation_key_needed_and_observed_position_logged(tmp_path):
    td = synthetic_rollout(2, 6, seed=2)
    assert "observation" not in td.keys()  # noqa: SIM118 - a TensorDict; the env contract has SI keys only
    plain = td.exclude("mr_pos_observed", ("next", "mr_pos_observed"))
    td["mr_pos_observed"] = td["mr_pos"] + 1e-5
    td["next", "mr_pos_observed"] = td["next", "mr_pos"] - 1e-5
    for name, x in (("obs.mcap", td), ("plain.mcap", plain)):
        with RolloutLogger(tmp_path / name, worlds="all", start_time_ns=0) as lg:
            lg.log(x)
    a, b = (check_file(tmp_path / n).decoded["/env1/plot"] for n in ("obs.mcap", "plain.mcap"))
    for (_, ra), (_, rb) in zip(a, b, strict=True):
        observed = ra.pop("mr_pos_observed_m")
        assert observed == pytest.approx(np.add(rb["mr_pos_m"], 1e-5 if "reward" not in rb else -1e-5), abs=1e-9)
        assert ra == rb
    assert "mr_pos_observed_m" not in b[0][1]


def test_coils_drawn_whatever_the_field_model(tmp_path):
    for name, poses, n in (("none.mcap", None, 8), ("empty.mcap", [], 0)):
        with RolloutLogger(tmp_path / name, coil_poses=poses) as lg:
            lg.log(synthetic_rollout(1, 2))
        (_, upd), = check_file(tmp_path / name).decoded["/scene/static"]
        coils = [e for e in upd.entities if "/coil" in e.id]
        assert len(coils) == n, name
    paper = default_coil_poses()
    with RolloutLogger(tmp_path / "paper.mcap") as lg:
        lg.log(synthetic_rollout(1, 2))
    (_, upd), = check_file(tmp_path / "paper.mcap").decoded["/scene/static"]
    coils_pos = [e.lines[0].pose.position for e in upd.entities if "/coil" in e.id]
    assert np.allclose([(q.x, q.y, q.z) for q in coils_pos], [c["position"] for c in paper])
    assert all(0.05 < np.linalg.norm(c["position"]) < 0.15 for c in paper)  # the EAS's coils, ~83-95 mm out


# ----------------------------------------------------------------------------------------- segments, resume
def digest(paths) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


def test_segment_names(tmp_path):
    base = tmp_path / "run.mcap"
    assert existing_segments(base) == [] and next_free_segment(base) == 0
    base.write_bytes(b"x")
    segment_path(base, 2).write_bytes(b"x")
    (tmp_path / "run-seg0007.mcap").write_bytes(b"x")  # not a segment name
    (tmp_path / "other-seg001.mcap").write_bytes(b"x")
    assert existing_segments(base) == [base, tmp_path / "run-seg002.mcap"] and next_free_segment(base) == 3


@pytest.mark.parametrize("background", [False, True])
def test_resume_continues_in_the_next_free_segment_and_loses_nothing(tmp_path, background):
    base = tmp_path / "train.mcap"
    env = ContractEnv(num_worlds=8, max_steps=20, seed=3)
    with RolloutLogger(base, max_segment_bytes=64 * 1024, chunk_size=16 * 1024) as first:
        first.log(env.rollout(200, break_when_any_done=False))
    assert len(first.paths) >= 2 and first.segment_count == len(first.paths)
    before = digest(first.paths)
    with RolloutLogger(base, resume=True, background=background) as lg:
        lg.log(env.rollout(20, break_when_any_done=False))
    n = len(first.paths)
    assert lg.paths == [segment_path(base, n)] and lg.segment_count == n + 1
    assert digest(first.paths) == before  # the earlier run's files are untouched
    assert check_file(lg.paths[0]).by_topic["/env0/plot"] > 0
    with RolloutLogger(base, resume=True) as again:  # and once more: the next one after that
        again.log(synthetic_rollout(8, 2))
    assert again.paths == [segment_path(base, n + 1)] and digest(first.paths) == before


def test_an_existing_file_is_refused_without_overwrite_or_resume(tmp_path):
    path = tmp_path / "run.mcap"
    with RolloutLogger(path) as lg:
        lg.log(synthetic_rollout(2, 3))
    before = digest([path])
    with pytest.raises(LoggingError, match=r"run\.mcap already exists \(pass overwrite=True .* or resume=True"):
        RolloutLogger(path)
    with pytest.warns(RuntimeWarning, match="already exists"):
        off = RolloutLogger(path, required=False)
    off.log(synthetic_rollout(2, 3))
    off.close()
    assert isinstance(off.failed, LoggingError) and digest([path]) == before and off.segment_count == 1
    with RolloutLogger(path, overwrite=True) as lg:
        lg.log(synthetic_rollout(2, 5))
    assert digest([path]) != before


@pytest.mark.parametrize("background", [False, True])
def test_every_closed_segment_has_its_summary_and_index(tmp_path, background):
    base = tmp_path / "idx.mcap"
    with RolloutLogger(base, max_segment_bytes=64 * 1024, chunk_size=16 * 1024, background=background) as lg:
        lg.log(ContractEnv(num_worlds=8, max_steps=20, seed=4).rollout(250, break_when_any_done=False))
    assert len(lg.paths) >= 3
    for p in lg.paths:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count > 0
            assert summary.chunk_indexes and all(ci.message_index_offsets for ci in summary.chunk_indexes)
            plot_id = next(c for c, ch in summary.channels.items() if ch.topic == "/env0/plot")
            n = summary.statistics.channel_message_counts[plot_id]
            msgs = list(reader.iter_messages(topics=["/env0/plot"]))  # indexed: only that channel's chunks
            assert len(msgs) == n > 0
            mid = msgs[len(msgs) // 2][2].log_time
            later = list(reader.iter_messages(topics=["/env0/plot"], starting_at=mid))  # seek by the index
            assert [m.log_time for _, _, m in later] == [m.log_time for _, _, m in msgs if m.log_time >= mid]


# ----------------------------------------------------------------------------------------- bad input to replay
@pytest.mark.parametrize("content", [b"", b"\x89MCA", bytes(np.random.default_rng(0).integers(0, 256, 4096,
                                                                                               dtype=np.uint8)),
                                     json.dumps({"not": "mcap"}).encode(), b"\x89MCAP0\r"])
def test_replay_refuses_what_is_not_mcap_in_one_line(tmp_path, capsys, content):
    path = tmp_path / "input.mcap"
    path.write_bytes(content)
    assert cli_main(["replay", str(path)]) == 2
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [f"microbot replay: {path}: not an MCAP file"] and not out  # as every error
    assert cli_main(["replay", str(path), "--check", "--plots", str(tmp_path / "png")]) == 2
    assert capsys.readouterr().err.strip().endswith(": not an MCAP file")
    assert not (tmp_path / "png").exists()
