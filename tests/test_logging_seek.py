"""Every kind of file the project writes shows whole wherever a viewer seeks, and its messages keep their schemas.

A viewer that seeks (Foxglove, Lichtblick) keeps the newest message of each topic at the new time and draws from
those alone. ``microbot.logging.check.check_file`` emulates that at start + 0.1 s, the middle and the end: the
newest message of each transform topic must carry a chain from every frame logged so far to the display frame.
It also validates every JSON message strictly against the schema its channel publishes (a value not known is
left out, never null). These tests run it over every kind of file, and show that it fails where a viewer would.
"""
from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from microbot.logging.check import CheckError, check_file, check_seek
from microbot.logging.contract_env import synthetic_rollout
from microbot.logging.schemas import JSON_SCHEMAS
from microbot.recording import RolloutLogger
from tests.kinds import write_project_files


@pytest.fixture(scope="module")
def project_files(tmp_path_factory):
    return write_project_files(tmp_path_factory.mktemp("kinds"))


def test_every_kind_of_file_places_every_frame_at_every_seek_time(project_files):
    for kind, paths in project_files.items():
        for p in paths:
            rep = check_file(p)  # raises CheckError naming the frame and the time
            last = max(t for ms in rep.decoded.values() for t, _ in ms)
            # start + 0.1 s, the middle, the end (fewer where a wall-clock file spans less than 0.1 s)
            assert len(rep.seek_times) >= 2 and rep.seek_times[-1] == last, (kind, p, rep.seek_times)
            worlds = {tf.child_frame_id for _, m in rep.decoded["/tf_static"] for tf in m.transforms}
            assert worlds and all(f.startswith("env") for f in worlds), (kind, p)


def test_every_message_validates_strictly_against_its_own_schema(project_files):
    validators = {name: jsonschema.Draft202012Validator(s, format_checker=jsonschema.FormatChecker())
                  for name, s in JSON_SCHEMAS.items()}
    counted = 0
    for paths in project_files.values():
        for p in paths:
            with open(p, "rb") as f:
                for schema, channel, msg in make_reader(f).iter_messages():
                    if channel.message_encoding != "json":
                        continue
                    assert json.loads(schema.data) == JSON_SCHEMAS[schema.name]
                    errors = list(validators[schema.name].iter_errors(json.loads(msg.data)))
                    assert not errors, (p, channel.topic, msg.log_time, errors[0].message)
                    counted += 1
    assert counted > 1000


def test_a_training_log_has_one_scalars_message_a_batch_on_the_training_s_sim_time(project_files):
    (path,) = project_files["train"]
    with open(path, "rb") as f:
        got = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages(
            topics=["/training", "/env0/plot"], log_time_order=True)]
    train = [(t, m) for topic, t, m in got if topic == "/training"]
    assert [m["batch"] for _, m in train] == [1, 2, 3, 4, 5] and [m["frames"] for _, m in train][-1] == 3200
    start = train[0][0] - int(2e9)  # batch 1's 40 steps of 50 ms end at 2 s
    # one point per batch, each at the end of its 40 steps, logged or not: a line on the time axis, not a stack
    assert [t - start for t, _ in train] == [int(2e9) * b for b in range(1, 6)]
    assert all(m["time_s"] == pytest.approx((t - start) * 1e-9) for t, m in train)
    assert "loss_critic" not in train[0][1] and train[0][1]["loss_objective"] == pytest.approx(0.1)  # NaN left out
    rows = [t - start for topic, t, _ in got if topic == "/env0/plot"]
    # the logged batches (1, 3, 5) at the time they ran; the others left gaps
    assert min(rows) == 0 and max(rows) == int(10e9) and not [t for t in rows if 2e9 < t < 4e9 or 6e9 < t < 8e9]


def test_the_log_panel_shows_every_episode_start_and_end_as_it_happens(project_files):
    for kind, paths in project_files.items():
        for p in paths:
            rep = check_file(p)
            events = [(t, m) for t, m in rep.decoded["/episodes"]]
            lines = {(t, m.message) for t, m in rep.decoded["/log"]}
            for t, e in events:
                what = "started" if e["event"] == "start" else ""
                assert any(tt == t and text.startswith(f"env{e['world']} episode {e['episode']} {what}")
                           for tt, text in lines), (kind, e)
    follower = check_file(project_files["follower"][0])
    texts = [m.message for _, m in follower.decoded["/log"]]
    assert texts[0].startswith("env0 episode 0 started to target")
    assert texts[-1].startswith("env0 episode 0 finished the trajectory (3 of 3 waypoints reached")
    assert not any("still running" in t for t in texts)
    ends = [m for _, m in follower.decoded["/episodes"] if m["event"] == "end"]
    assert [e["outcome"] for e in ends] == ["finished the trajectory (3 of 3 waypoints reached within 50 um)"]
    nav = [m for _, m in check_file(project_files["navigation"][0]).decoded["/episodes"] if m["event"] == "end"]
    assert [e["outcome"].split(" (")[0] for e in nav] == ["reached the goal", "did not reach the goal"]


def test_the_seek_check_fails_where_a_viewer_loses_a_frame():
    """The layout the viewer could not draw: ``world -> env<w>`` only in the first message of the per-step topic."""
    index = {"/tf": [(0, "tf", (("env0", "world"), ("env1", "world"), ("env0/mr", "env0"))),
                     (50, "tf", (("env0/mr", "env0"), ("env1/mr", "env1")))],
             "/scene/static": [(0, "uses", ("env0", "env1", "env0/mr"))]}
    check_seek(index, 0)  # at the first message every frame still reaches the display frame
    with pytest.raises(CheckError, match="frame 'env0' does not reach 'world'"):
        check_seek(index, 100)
    index["/tf_static"] = [(0, "tf", (("env0", "world"), ("env1", "world")))]
    check_seek(index, 100)  # on a topic of their own they stay reachable
    index["/tf"].append((150, "tf", (("env0/mr", "env0"),)))  # a message that forgets a world's frame
    with pytest.raises(CheckError, match="frame 'env1/mr' does not reach"):
        check_seek(index, 150)


def _viewer_rates(path) -> dict[str, float | None]:
    """Each topic's message rate as Lichtblick works it out for its "High frequency topics (> 60 Hz)" alert
    (``calculateStaticItemFrequency``: (messages - 1) / (last - first log time); None for one instant)."""
    times: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            times.setdefault(channel.topic, []).append(msg.log_time)
    return {k: (len(ts) - 1) / ((max(ts) - min(ts)) / 1e9) if max(ts) > min(ts) else None
            for k, ts in times.items()}


def test_a_100_world_evaluation_is_over_60_hz_only_on_its_episode_and_log_topics(tmp_path):
    """The README's account of the viewer's alert on an evaluation file: each of 100 worlds starts and ends its
    episode at the same instants, so /episodes (and /log, which the viewer leaves out of the alert) hold 200
    messages within the file's 1 s; every world's own topics and /tf stay at the 20 Hz control rate."""
    with RolloutLogger(tmp_path / "eval.mcap", mode="eval", i_max=8.0) as lg:
        lg.log(synthetic_rollout(100, 20, truncate_at=[(w, 19) for w in range(100)], seed=9))
    rates = _viewer_rates(lg.paths[0])
    assert {k for k, r in rates.items() if r is not None and r > 60} == {"/episodes", "/log"}, rates
    assert rates["/episodes"] > 150 and rates["/tf"] == pytest.approx(20.0, rel=0.1)
    per_world = [r for k, r in rates.items() if k.startswith("/env")]
    assert len(per_world) == 100 and all(r == pytest.approx(20.0, rel=0.1) for r in per_world), per_world[:3]
    episodes = check_file(lg.paths[0]).decoded["/episodes"]
    assert len(episodes) == 200 and len({t for t, _ in episodes}) == 2  # every start at one instant, every end at one
