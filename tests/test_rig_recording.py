"""A rig run's log replays as the rig saw it: both camera views (the frames its tracker used, JPEG at their capture
time, every ``log.rig_camera_every`` control periods and at every episode start) and the tracked MR as its own frame
(``env0/mr_tracked``, drawn as a marker) beside the true one (``env0/mr``, a virtual rig's truth), from a small
``microbot eval --rig`` on a lock-step virtual rig; the simulation's files stay as they were."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from microbot.commands import main as cli_main
from microbot.envs.seen_frames import SeenFrames
from microbot.logging.check import check_file, check_seek, latest_at
from microbot.logging.contract_env import synthetic_rollout
from microbot.logging.schemas import camera_topic, mr_frame, mr_tracked_frame
from microbot.recording import RolloutLogger
from microbot.virtual_rig.link import VirtualRigProcess
from microbot.vision.calibration import RigCalibration
from tests.kinds import tracked_rollout

EVERY = 5  # control periods between logged camera frames in the evaluation below
EPISODES, STEPS = 2, 20


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = VirtualRigProcess(["--clock", "virtual", "--control", "127.0.0.1:0"])
    try:
        r.calibration = tmp_path_factory.mktemp("rig") / "cal.json"
        assert cli_main(["rig", "calibrate", "--cameras", *r.cameras, "--out", str(r.calibration)]) == 0
        yield r
    finally:
        r.close()


@pytest.fixture(scope="module")
def evaluation(rig, tmp_path_factory):
    """The check's report of a 2-episode rig evaluation's MCAP (every message decoded and kept)."""
    out = tmp_path_factory.mktemp("eval")
    assert cli_main(["eval", "zoo:chain_fast-s0", f"eval.n={EPISODES}", f"log.rig_camera_every={EVERY}",
                     "--rig", rig.port, "--cameras", *rig.cameras, "--rig-control", rig.control,
                     "--calibration", str(rig.calibration), "--out", str(out)]) == 0
    return check_file(out / "rollouts" / "rig_eval.mcap", keep=True)


def _episodes(rep) -> list[tuple[int, int, int]]:
    """(start ns, end ns, steps) of each episode."""
    ev = [m for _, m in rep.decoded["/episodes"]]
    t = {(m["episode"], m["event"]): t for (t, m) in rep.decoded["/episodes"]}
    return [(t[(m["episode"], "start")], t[(m["episode"], "end")], m["steps"]) for m in ev if m["event"] == "end"]


def test_both_views_are_logged_as_jpeg_of_the_cameras_size_at_the_configured_rate(evaluation, rig):
    import cv2

    w, h = RigCalibration.load(rig.calibration).image_size
    episodes = _episodes(evaluation)
    assert [s for *_, s in episodes] == [STEPS] * EPISODES
    # observations are numbered from the first episode's start (its reset: 0), each episode its reset and its steps;
    # kept: every EVERY-th and every episode start
    starts = np.cumsum([0] + [s + 1 for *_, s in episodes])[:-1]
    kept = set(starts) | {n for n in range(sum(s + 1 for *_, s in episodes)) if n % EVERY == 0}
    for view in ("top", "side"):
        msgs = evaluation.decoded[camera_topic(0, view)]
        assert len(msgs) == len(kept), view
        for _, m in msgs:
            img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_UNCHANGED)
            assert m.format == "jpeg" and img is not None and img.shape == (h, w), view


def test_frames_are_stamped_at_their_capture_time_inside_the_episodes(evaluation):
    episodes = _episodes(evaluation)
    for view in ("top", "side"):
        times = [t for t, _ in evaluation.decoded[camera_topic(0, view)]]
        assert times == sorted(times)
        # a frame is older than the state that used it (camera delay, frame interval: < 0.25 s, the loop's limit);
        # the first episode's start frame is at the file's start (nothing comes before the scene)
        assert times[0] == episodes[0][0]
        assert all(any(a - 250_000_000 <= t <= b for a, b, _ in episodes) for t in times), view
        assert any(t % 50_000_000 != episodes[0][0] % 50_000_000 for t in times)  # not on the steps' grid


def test_the_tracked_mr_is_its_own_frame_near_the_true_one(evaluation):
    gaps = []
    for _, m in evaluation.decoded["/tf"]:
        at = {tf.child_frame_id: np.array([tf.translation.x, tf.translation.y, tf.translation.z])
              for tf in m.transforms}
        gaps.append(np.linalg.norm(at[mr_tracked_frame(0)] - at[mr_frame(0)]))
    gaps = np.array(gaps)
    # the track lags the true MR by the frames' age while it moves (~50 ms at up to ~15 mm/s), plus the tracker's
    # noise (50 episodes: median 161 um, 90th percentile 378 um, largest 827 um)
    assert len(gaps) == EPISODES * (STEPS + 1) and gaps.max() < 1.2e-3 and np.median(gaps) < 300e-6
    assert gaps.min() > 0  # two positions, not one drawn twice
    ents = {e.id for _, m in evaluation.decoded["/scene/static"] for e in m.entities}
    assert {"env0/mr", "env0/mr_tracked"} <= ents
    plot = [m for _, m in evaluation.decoded["/env0/plot"]]  # the plots keep the tracked position (sysid's input)
    tracked = [np.array([tf.translation.x, tf.translation.y, tf.translation.z]) for _, m in evaluation.decoded["/tf"]
               for tf in m.transforms if tf.child_frame_id == mr_tracked_frame(0)]
    assert np.allclose([p["mr_pos_m"] for p in plot], tracked, atol=1e-9)


def test_a_seek_holds_the_newest_frame_of_each_view_and_its_transforms(evaluation):
    times = [t for t, _ in evaluation.decoded["/tf"]]
    for t in (times[len(times) // 3], times[-1]):
        check_seek(evaluation.frames_by_topic, t)
        held = latest_at(evaluation.frames_by_topic, t)
        for view in ("top", "side"):
            assert held[camera_topic(0, view)][0] <= t


def test_the_logger_places_kept_frames_at_their_capture_time_and_the_true_mr(tmp_path):
    td, seen = tracked_rollout()
    with RolloutLogger(tmp_path / "rig.mcap", mode="rig", wall_clock=False, start_time_ns=10**9,
                       tracked_frames=seen) as lg:
        lg.log(td)
    rep = check_file(lg.paths[0], keep=True)
    times = [t for t, _ in rep.decoded[camera_topic(0, "top")]]
    assert times == [10**9, *(10**9 + n * 50_000_000 - 30_000_000 for n in (4, 8, 12))] and len(seen) == 0
    first = {tf.child_frame_id: tf.translation.x for tf in rep.decoded["/tf"][0][1].transforms}
    assert first["env0/mr"] == pytest.approx(first["env0/mr_tracked"] + 1e-4, abs=1e-7)  # true vs tracked


def test_frames_are_kept_only_while_a_log_records_them():
    seen = SeenFrames()
    assert not seen.wanted(0, start=True)
    with seen.recording(3):
        assert seen.wanted(0, start=False) and seen.wanted(7, start=True) and not seen.wanted(7, start=False)
        seen.keep(3, {"top": (np.zeros((2, 2), np.uint8), 0.01)})
    assert len(seen) == 0 and not seen.wanted(3, start=True)
    small = SeenFrames(1, capacity=2)
    for n in range(3):
        small.keep(n, {"top": (np.zeros((2, 2), np.uint8), 0.0)})
    assert small.take(0) is None and small.take(2) is not None and small.take(2) is None


SIM_DIGEST = "8fb87c74e844484be4822f58e0aae11bb21cf0a5579a649b43d32e9671ab71fe"  # as written before rig recording


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_the_simulations_files_are_unchanged(tmp_path, mode):
    path = tmp_path / f"{mode}.mcap"
    with RolloutLogger(path, mode=mode, start_time_ns=0) as lg:
        lg.log(synthetic_rollout(4, 12, done_at=[(1, 5)], seed=3))
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            h.update(f"{channel.topic}|{schema.name}|{msg.log_time}|".encode())
            h.update(schema.data)
            h.update(msg.data)
    assert h.hexdigest() == SIM_DIGEST
    assert json.dumps(sorted(check_file(path).by_topic)).count("camera") == 0
