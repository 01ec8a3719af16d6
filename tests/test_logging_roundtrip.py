"""Rollouts written by RolloutLogger read back exactly: every message decoded and checked (microbot.logging.check)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from microbot.logging.check import check_file
from microbot.logging.contract_env import ContractEnv, synthetic_rollout
from microbot.logging.schemas import plot_topic
from microbot.recording import RolloutLogger

DT_NS = 50_000_000  # default control period 0.05 s


def write(path, *tds, time_dim=None, **kw):
    kw.setdefault("start_time_ns", 0)  # simulated time 0 at log time 0: log times are the step times here
    with RolloutLogger(path, **kw) as lg:
        for td in tds:
            lg.log(td, time_dim=time_dim)
    return lg


def rot_z(q) -> np.ndarray:
    """Where the unit quaternion q (x, y, z, w) sends +z."""
    x, y, z, w = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def plot_json(rep, world):
    return [m for _, m in rep.decoded[plot_topic(world)]]


@pytest.fixture(scope="module")
def rollout():
    return synthetic_rollout(8, 25, done_at=[(2, 9), (6, 20)], seed=1)


@pytest.fixture(scope="module")
def written(rollout, tmp_path_factory):
    path = tmp_path_factory.mktemp("rt") / "run.mcap"
    lg = write(path, rollout)
    return lg, check_file(path)


def test_sampled_worlds_and_channels(written):
    lg, rep = written
    assert lg.worlds == [0, 2, 4, 6]  # 4 of 8, strided from 0
    plots = {t for t in rep.by_topic if t.endswith("/plot")}
    assert plots == {plot_topic(w) for w in (0, 2, 4, 6)}
    assert rep.chunks >= 1 and rep.json_validated > 0 and rep.protobuf_decoded > 0
    # workspace, floor, MR and target entities of each logged world, and the 8 coils (the paper EAS's by default)
    assert rep.frames_checked == 4 * (4 + 8)


def test_plot_values_equal_the_tensordict(written, rollout):
    _, rep = written
    for w in (0, 2, 4, 6):
        msgs = plot_json(rep, w)
        steps = [m for m in msgs if "reward" in m]
        starts = [m for m in msgs if "reward" not in m]  # an episode start has no reward or action: left out
        assert all("action" not in m for m in starts)
        assert len(steps) == 25
        assert len(starts) == 1 + sum(1 for ww, t in [(2, 9), (6, 20)] if ww == w)
        for t, m in enumerate(steps):
            nxt = rollout[w, t]["next"]
            assert m["time_s"] == pytest.approx((t + 1) * 0.05)
            assert np.float32(m["distance_m"]) == nxt["distance"].item()
            assert m["distance_mm"] == pytest.approx(1e3 * nxt["distance"].item())
            assert np.float32(m["reward"]) == nxt["reward"].item()
            assert np.array_equal(np.float32(m["currents_A"]), nxt["currents"].numpy())
            assert np.array_equal(np.float32(m["action"]), rollout[w, t]["action"].numpy())
            assert np.array_equal(np.float32(m["mr_pos_m"]), nxt["mr_pos"].numpy())
            assert m["field_magnitude_mT"] == pytest.approx(1e3 * nxt["field"].norm().item(), rel=1e-5)
            assert m["step"] == nxt["step_count"].item()
            assert m["done"] == nxt["done"].item() and m["terminated"] == nxt["terminated"].item()


def test_transforms_move_mr_and_target_frames(written, rollout):
    _, rep = written
    tfs = rep.transforms_at()
    for w in (0, 4):
        for t in (0, 7, 24):
            nxt = rollout[w, t]["next"]
            tf = tfs[(t + 1) * DT_NS][f"env{w}/mr"]
            assert tf.parent_frame_id == f"env{w}"
            p = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
            assert np.array_equal(p.astype(np.float32), nxt["mr_pos"].numpy())
            q = (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w)
            assert rot_z(q) == pytest.approx(nxt["mr_axis"].numpy().astype(float), abs=1e-6)
            g = tfs[(t + 1) * DT_NS][f"env{w}/target"]
            assert np.array_equal(np.float32([g.translation.x, g.translation.y, g.translation.z]),
                                  nxt["target_pos"].numpy())


def test_episode_events_and_logs(written, rollout):
    _, rep = written
    ev = [m for _, m in rep.decoded["/episodes"] if m["world"] == 2]
    assert [(e["event"], e["episode"]) for e in ev] == [("start", 0), ("end", 0), ("start", 1)]
    end = ev[1]
    assert end["steps"] == 10 and end["terminated"] and not end["truncated"] and not end["interrupted"]
    assert end["time_s"] == pytest.approx(10 * 0.05)
    assert np.float32(end["distance_m"]) == rollout[2, 9]["next", "distance"].item()
    assert end["return"] == pytest.approx(rollout[2, :10]["next", "reward"].sum().item(), rel=1e-6)
    assert np.float32(ev[2]["distance_m"]) == rollout[2, 10]["distance"].item()  # the reset state
    texts = [m.message for _, m in rep.decoded["/log"]]
    assert any(t.startswith("env2 episode 0 terminated after 10 steps") for t in texts)
    assert any(t.startswith("env2 episode 1 started to target (") for t in texts)  # starts show in the Log panel
    assert "steps" not in ev[0] and "return" not in ev[0]  # not known at a start: left out, never null
    assert any(t.startswith("env0 episode 0 still running when the log closed (25 steps)") for t in texts)


def test_step_by_step_logging_equals_rollout_logging(written, rollout, tmp_path):
    _, rep = written
    path = tmp_path / "steps.mcap"
    write(path, *[rollout[:, t] for t in range(rollout.shape[1])])
    rep2 = check_file(path)
    for w in (0, 2, 4, 6):
        assert plot_json(rep2, w) == plot_json(rep, w)
    assert [m for _, m in rep2.decoded["/episodes"]] == [m for _, m in rep.decoded["/episodes"]]
    assert [t for t, _ in rep2.decoded["/tf"]] == [t for t, _ in rep.decoded["/tf"]]


def test_unbatched_rollout_is_one_world(rollout, tmp_path):
    one = rollout[3]  # [T], dim named "time"
    lg = write(tmp_path / "one.mcap", one)
    rep = check_file(tmp_path / "one.mcap")
    assert lg.worlds == [0]
    steps = [m for m in plot_json(rep, 0) if "reward" in m]
    assert [np.float32(m["distance_m"]) for m in steps] == one["next", "distance"][:, 0].tolist()
    unnamed = TensorDict(one.to_dict(), batch_size=one.batch_size)  # no dim names: say which dim is time
    write(tmp_path / "one_b.mcap", unnamed, time_dim=0)
    assert plot_json(check_file(tmp_path / "one_b.mcap"), 0) == plot_json(rep, 0)


def test_real_torchrl_rollout_with_autoreset(tmp_path):
    env = ContractEnv(num_worlds=8, max_steps=12, seed=3)
    td = env.rollout(40, break_when_any_done=False)
    lg = write(tmp_path / "env.mcap", td, mode="eval")
    rep = check_file(tmp_path / "env.mcap")
    assert lg.worlds == list(range(8))
    ends = [m for _, m in rep.decoded["/episodes"] if m["event"] == "end"]
    done = td["next", "done"][..., 0]
    assert len(ends) == int(done.sum())
    for w in range(8):
        finals = [np.float32(e["distance_m"]) for e in ends if e["world"] == w]
        assert finals == td["next", "distance"][w][done[w]][:, 0].tolist()
        lengths = [e["steps"] for e in ends if e["world"] == w]
        assert all(n <= 12 for n in lengths)


def test_world_selection_and_input_errors(rollout, tmp_path):
    lg = write(tmp_path / "a.mcap", rollout, worlds=[1, 5])
    assert {t for t in check_file(tmp_path / "a.mcap").by_topic if t.endswith("/plot")} == {"/env1/plot", "/env5/plot"}
    lg = write(tmp_path / "b.mcap", rollout, worlds="all")
    assert lg.worlds == list(range(8))
    with pytest.raises(ValueError, match="distinct indices in \\[0, 8\\)"):
        write(tmp_path / "c.mcap", rollout, worlds=[1, 9])
    with RolloutLogger(tmp_path / "d.mcap") as lg:
        lg.log(rollout)
        with pytest.raises(ValueError, match="logs 8 worlds, got a tensordict with 4"):
            lg.log(rollout[:4])
    bad = rollout.clone()
    del bad["next", "reward"]
    with RolloutLogger(tmp_path / "e.mcap") as lg, pytest.raises(ValueError, match="next/reward"):
        lg.log(bad)
    with pytest.raises(ValueError, match="mode must be one of"):
        RolloutLogger(tmp_path / "f.mcap", mode="training")
    with pytest.raises(ValueError, match="batch_size"), RolloutLogger(tmp_path / "g.mcap") as lg:
        lg.log(rollout.unsqueeze(0))


def test_warnings_nan_roi_and_current(tmp_path):
    td = synthetic_rollout(4, 10, seed=2)
    td["next", "distance"][0, 3] = math.nan
    out = torch.tensor([0.02, 0.0, 0.0])  # outside the 20 mm box for two steps (roots follow: no state jump)
    td["next", "mr_pos"][1, 5:7] = out
    td["mr_pos"][1, 6:8] = out
    td["next", "out_of_roi"][1, 5:7] = True
    td["next", "currents"][2, 2, 0] = 9.5  # above i_max = 8 A
    write(tmp_path / "w.mcap", td, worlds="all")
    rep = check_file(tmp_path / "w.mcap")  # JSON still valid: a NaN is left out of the message
    row = plot_json(rep, 0)[4]  # index 0 is the start row
    assert "distance_m" not in row and "distance_mm" not in row and "reward" in row
    warn = [m.message for _, m in rep.decoded["/log"] if m.level == 3]
    assert sum("env0" in m and "non-finite" in m for m in warn) == 1
    assert sum("env1" in m and "left the ROI at (20.00, 0.00, 0.00) mm" in m for m in warn) == 1
    assert sum("env2" in m and "9.500 A exceeds i_max = 8 A" in m for m in warn) == 1
    assert all("env3" not in m for m in warn)


def test_reset_tensordict_then_steps(tmp_path):
    env = ContractEnv(num_worlds=4, seed=5)
    with RolloutLogger(tmp_path / "r.mcap", worlds="all") as lg:
        td = env.reset()
        lg.log(td)  # episode starts only
        for _ in range(3):
            td.set("action", env.action_spec.rand())
            stepped, td = env.step_and_maybe_reset(td)
            lg.log(stepped)
    rep = check_file(tmp_path / "r.mcap")
    starts = [m for _, m in rep.decoded["/episodes"] if m["event"] == "start"]
    assert len(starts) == 4  # the steps after the reset continue those episodes, no second start
    assert all(m["time_s"] == 0.0 for m in starts)
    assert len(plot_json(rep, 0)) == 4  # start row + 3 steps


def test_wall_clock_for_the_rig(tmp_path):
    import time

    td = synthetic_rollout(1, 6, seed=4)
    t0 = time.time_ns()
    with RolloutLogger(tmp_path / "rig.mcap", mode="rig") as lg:
        for t in range(6):
            lg.log(td[:, t])
    t1 = time.time_ns()
    rep = check_file(tmp_path / "rig.mcap")
    times = [t for t, _ in rep.decoded[plot_topic(0)]]
    assert times == sorted(times) and len(set(times)) == len(times)
    assert t0 - DT_NS <= times[0] and times[-1] <= t1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_rollout_matches_cpu(rollout, tmp_path):
    write(tmp_path / "cpu.mcap", rollout)
    write(tmp_path / "gpu.mcap", *[rollout[:, t].to("cuda") for t in range(rollout.shape[1])])
    a, b = check_file(tmp_path / "cpu.mcap"), check_file(tmp_path / "gpu.mcap")
    for w in (0, 2, 4, 6):
        assert plot_json(a, w) == plot_json(b, w)
