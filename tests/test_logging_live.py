"""The live view: a Foxglove WebSocket client subscribed to a run gets what the run writes to its MCAP file.

The client (``tests/live/client.py``) speaks the Foxglove WebSocket protocol as a viewer does: it subscribes to
every channel as it is advertised and keeps each message's bytes and log time. A slow or absent client never
blocks the producer: messages are dropped and counted instead.
"""
from __future__ import annotations

import itertools
import json
import os
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from microbot.errors import UserError
from microbot.live.address import LiveAddress, from_cli, parse_address
from microbot.live.server import STATIC_EVERY_S, TIME_BURST, TIME_EVERY_S, LiveServer
from microbot.live.session import LiveSession
from microbot.logging import LoggingError
from microbot.logging.check import check_file, check_seek
from microbot.logging.contract_env import ContractEnv
from microbot.logging.schemas import TOPIC_LOG, TOPIC_SCENE_STATIC, TOPIC_TF, TOPIC_TF_STATIC, TOPIC_TRAINING
from microbot.recording import RolloutLogger
from tests.live.client import SUBPROTOCOLS, FoxgloveClient, Panel

ROOT = Path(__file__).resolve().parents[1]


def file_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log time, raw bytes)] of an MCAP file, in log-time order."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            out[ch.topic].append((msg.log_time, msg.data))
    return out


def step_env(env, td, lg, steps: int):
    for _ in range(steps):
        td.set("action", env.action_spec.rand())
        stepped, td = env.step_and_maybe_reset(td)
        lg.log(stepped)
    return td


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def all_sent(client: FoxgloveClient, lg) -> bool:
    return sum(len(v) for v in client.messages.values()) >= lg.live_stats["sent"]


def frame_index(client: FoxgloveClient, messages: dict) -> dict:
    """What a viewer holds for ``check_seek``: per transform message its (child, parent) pairs, per scene update the
    frames its entities draw in; ``messages``: topic -> [(log time, payload, ...)]."""
    index = defaultdict(list)
    for topic in (TOPIC_TF, TOPIC_TF_STATIC):
        for t, data, *_ in messages.get(topic, []):
            pairs = tuple((tf.child_frame_id, tf.parent_frame_id) for tf in client.decode(topic, data).transforms)
            index[topic].append((t, "tf", pairs))
    for t, data, *_ in messages.get(TOPIC_SCENE_STATIC, []):
        index[TOPIC_SCENE_STATIC].append((t, "uses", tuple(e.frame_id for e in client.decode(TOPIC_SCENE_STATIC,
                                                                                               data).entities)))
    return index


def paced(env, td, lg, steps: int, period_s: float = 0.03):
    """``steps`` steps, ``period_s`` of wall time apart (as a paced run sends them)."""
    for _ in range(steps):
        td = step_env(env, td, lg, 1)
        time.sleep(period_s)
    return td


# --------------------------------------------------------------------------------------------- the address
@pytest.mark.parametrize("text, host, port", [("8765", "127.0.0.1", 8765), ("0.0.0.0:9000", "0.0.0.0", 9000),
                                              ("localhost:1", "localhost", 1), ("[::1]:8765", "::1", 8765)])
def test_address_binds_loopback_unless_a_host_is_given(text, host, port):
    assert parse_address(text) == LiveAddress(host, port)


@pytest.mark.parametrize("text, expect", [("notaport", "the port must be a number"), ("host:70000", "0 to 65535"),
                                          (":8765", "empty host"), ("::1:8765", "IPv6 host in brackets")])
def test_a_bad_address_says_what_is_wrong(text, expect):
    with pytest.raises(ValueError, match=expect):
        parse_address(text)


def test_a_taken_port_is_refused_in_one_line_before_anything_runs(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(UserError, match=f"--live: live address 127.0.0.1:{port}: cannot listen there"):
            from_cli(f"127.0.0.1:{port}")
        with pytest.raises(LoggingError, match=f"cannot start the live view server on 127.0.0.1:{port}"):
            LiveServer(LiveAddress("127.0.0.1", port))
        # asked for by name, a live view that cannot start stops the logger even where logging may fail quietly
        with pytest.raises(LoggingError, match="live view"):
            RolloutLogger(tmp_path / "x.mcap", live=f"127.0.0.1:{port}", required=False)
    assert not (tmp_path / "x.mcap").exists()  # the server starts first: no file left behind


def test_the_command_line_says_a_bad_live_address_in_one_line():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "microbot", "follow", "traj_spiral", "--live", "host:port"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "microbot follow: --live: live address 'host:port': the port must be a number from 0 to 65535 "
        "([HOST:]PORT)"]


# --------------------------------------------------------------------------------------------- the stream
def test_a_live_client_gets_what_the_run_writes_to_its_mcap(tmp_path):
    env = ContractEnv(num_worlds=3, max_steps=12, seed=3)
    path = tmp_path / "live.mcap"
    lg = RolloutLogger(path, mode="eval", live="127.0.0.1:0")
    td = env.reset()
    lg.log(td)  # the first log opens the run's channels; a client that connects now subscribes to each
    client = FoxgloveClient(lg.live_stats["address"])
    try:
        client.wait(lambda: len(client.topics) >= 10 and lg.live_stats["subscriptions"] == len(client.topics),
                    what="subscriptions")
        step_env(env, td, lg, 40)
        lg.flush()
        client.wait(lambda: all_sent(client, lg), what="messages")
    finally:
        lg.close()
        client.close()
    stats = lg.live_stats
    assert stats["dropped"] == 0 and stats["offered"] == stats["sent"] > 0 and stats["clients_max"] == 1
    assert client.server_info["name"] == "microbot"
    written = file_messages(path)
    got = client.messages
    # the static topics: sent again to the client that subscribed after they were written (and again each second)
    for topic in (TOPIC_SCENE_STATIC, TOPIC_TF_STATIC):
        assert got[topic] and set(got[topic]) == set(written[topic])
    # every step after the reset (logged before the client subscribed): plot rows, transforms, episode events and
    # log lines, byte for byte as in the file
    reset_t = written[TOPIC_TF_STATIC][0][0]
    for topic in ("/env0/plot", "/env1/plot", "/env2/plot", TOPIC_TF, "/episodes", "/log"):
        after = [m for m in written[topic] if m[0] > reset_t]
        assert len(after) > 0, topic
        assert [m for m in got[topic] if m[0] > reset_t] == after, topic
    rows = [m for _, m in client.decoded("/env1/plot")]
    assert {"distance_mm", "currents_A", "reward"} <= set(rows[-1])
    assert any(m["event"] == "end" for _, m in client.decoded("/episodes"))
    tfs = client.decoded(TOPIC_TF)[-1][1]
    assert {tf.child_frame_id for tf in tfs.transforms} == {f"env{w}/{f}" for w in range(3) for f in ("mr", "target")}


def test_a_training_log_serves_its_scalars_each_batch_stamped_with_its_own_time(tmp_path):
    env = ContractEnv(num_worlds=4, max_steps=12, seed=5)
    path = tmp_path / "train.mcap"
    lg = RolloutLogger(path, mode="train", live="127.0.0.1:0")
    lg.log(env.reset())
    client = FoxgloveClient(lg.live_stats["address"])
    try:
        client.wait(lambda: TOPIC_TRAINING in client.topics and lg.live_stats["subscriptions"] == len(client.topics),
                    what="subscriptions")
        for b in range(1, 7):  # one batch in three logged, as training logs one in log.mcap_every
            rollout = env.rollout(5, break_when_any_done=False)
            if b % 3 == 1:
                lg.log(rollout)
            lg.training({"frames": 20 * b, "batch": b, "loss_objective": 0.5 / b, "lr": 1e-3, "rig_faults": 0},
                        skipped=0 if b % 3 == 1 else 5)
            time.sleep(0.03)  # a batch takes longer than this
        lg.flush()
        client.wait(lambda: all_sent(client, lg), what="messages")
    finally:
        lg.close()
        client.close()
    written = file_messages(path)[TOPIC_TRAINING]
    assert len(written) == 6 and client.received(TOPIC_TRAINING) == written  # byte for byte, one a batch
    assert [m["batch"] for _, m in client.decoded(TOPIC_TRAINING)] == [1, 2, 3, 4, 5, 6]
    assert "rig_faults" not in client.decoded(TOPIC_TRAINING)[0][1]  # only the schema's fields
    # one batch after another, 5 steps of 50 ms apart: a line on the viewer's time axis. The viewer stamps each with
    # the server's clock, its own time or (the SDK sends time and data on two queues) at most one batch before
    assert [b - a for a, b in itertools.pairwise(t for t, _ in written)] == [250_000_000] * 5
    stamps = client.stamps(TOPIC_TRAINING)
    assert stamps == sorted(stamps) and all(0 <= t - s <= 250_000_000 for s, (t, _) in zip(stamps, written))


def test_a_viewer_that_connects_late_gets_the_scene_and_can_place_every_frame(tmp_path):
    env = ContractEnv(num_worlds=2, max_steps=50, seed=4)
    path = tmp_path / "late.mcap"
    lg = RolloutLogger(path, mode="train", worlds="all", live="127.0.0.1:0")
    td = step_env(env, env.reset(), lg, 5)
    client = FoxgloveClient(lg.live_stats["address"])
    try:
        client.wait(lambda: {TOPIC_SCENE_STATIC, TOPIC_TF_STATIC} <= {t for t, v in client.messages.items() if v},
                    what="static scene")
        step_env(env, td, lg, 5)
        lg.flush()
        client.wait(lambda: all_sent(client, lg) and client.messages.get(TOPIC_TF), what="steps")
    finally:
        lg.close()
        client.close()
    written = file_messages(path)
    assert set(client.messages[TOPIC_SCENE_STATIC]) == set(written[TOPIC_SCENE_STATIC])
    assert lg.live_stats["resent"] >= 2
    # what the viewer holds: its newest message of each topic must place every frame in the display frame
    check_seek(frame_index(client, client.messages), max(t for t, _ in client.received(TOPIC_TF)), "live view")


def test_a_viewer_that_connects_between_sampled_rollouts_places_every_world_at_once(tmp_path):
    """Issue 42: between a training's sampled rollouts no /tf is sent; a viewer that connected then showed "Missing
    transform env*/mr -> world" until the next one (10 s or more). The newest /tf is kept and sent to it."""
    env = ContractEnv(num_worlds=2, max_steps=50, seed=4)
    lg = RolloutLogger(tmp_path / "gap.mcap", mode="train", worlds="all", live="127.0.0.1:0")
    step_env(env, env.reset(), lg, 5)
    lg.flush()
    client = FoxgloveClient(lg.live_stats["address"])
    try:  # no step after the client connects
        client.wait(lambda: client.messages.get(TOPIC_TF) and client.messages.get(TOPIC_TF_STATIC),
                    what="the newest /tf without a new step")
    finally:
        lg.close()
        client.close()
    newest = max(t for t, _ in client.received(TOPIC_TF))
    assert newest == max(t for t, _ in file_messages(tmp_path / "gap.mcap")[TOPIC_TF])  # the last step's transforms
    check_seek(frame_index(client, client.messages), newest, "between rollouts")


def test_a_viewer_in_lichtblick_order_places_every_world_and_shows_sim_time(tmp_path):
    """The README's order in Lichtblick: connect (its default 3D panel subscribes to the transforms and the scene),
    then import the layout. The layout's new 3D panel needs topics the viewer subscribed already, so it subscribes
    to nothing new and gets only what arrives from then on; its log panel and plots subscribe anew. Within one
    static re-send period the new 3D panel places every world's frames; the log panel shows the episode starts
    logged before it subscribed, once each; and each message is stamped, by the viewer's rule (the newest server
    time when it arrives), with the sim time it was logged at, as in the recorded file."""
    env = ContractEnv(num_worlds=3, max_steps=500, seed=5)
    dt, start = 0.05, 1_700_000_000 * 10**9
    lg = RolloutLogger(tmp_path / "live.mcap", mode="eval", live="127.0.0.1:0", control_period_s=dt,
                       start_time_ns=start)
    td = env.reset()
    lg.log(td)  # the scene and the episode starts go out before any viewer is there
    client = FoxgloveClient(lg.live_stats["address"], auto=False)
    try:
        scene = [TOPIC_TF, TOPIC_TF_STATIC, TOPIC_SCENE_STATIC]
        client.wait(lambda: set(scene) <= set(client.topics), what="advertised channels")
        client.panel(scene)  # the viewer's default 3D panel
        client.wait(lambda: lg.live_stats["subscriptions"] == 3, what="subscriptions")
        td = paced(env, td, lg, 5)
        layout_3d = client.panel(scene)  # the imported layout's: no new subscription
        log_panel, plots = client.panel([TOPIC_LOG]), client.panel(["/env0/plot", "/env2/plot"])
        client.wait(lambda: lg.live_stats["subscriptions"] == 6, what="the layout's subscriptions")
        paced(env, td, lg, int(1.5 * STATIC_EVERY_S / 0.03))
        lg.flush()
        client.wait(lambda: all_sent(client, lg), what="messages")
    finally:
        lg.close()
        client.close()
    assert client.has_time, "the server does not publish its clock (no 'time' capability)"
    last = max(t for t, *_ in layout_3d.messages[TOPIC_TF])
    check_seek(frame_index(client, layout_3d.messages), last, "the imported layout's 3D panel")
    lines = [client.decode(TOPIC_LOG, d) for _, d, _ in log_panel.messages[TOPIC_LOG]]
    starts = [m.message for m in lines if " episode 0 started" in m.message]
    assert sorted(m.split()[0] for m in starts) == ["env0", "env1", "env2"], [m.message for m in lines]
    for m, (t, _, _) in zip(lines, log_panel.messages[TOPIC_LOG]):  # the log panel shows each line's own time
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == t >= start
    assert_sim_stamped(client, plots, start, dt)
    assert_sim_stamped(client, layout_3d, start, dt)


def assert_sim_stamped(client: FoxgloveClient, panel: Panel, start: int, dt: float) -> None:
    """Every message of ``panel`` logged at sim time (start + k dt) and stamped by the viewer within a step of it
    (the SDK sends time and data on two queues; static re-sends keep their own earlier log time)."""
    for topic, got in panel.messages.items():
        assert got, topic
        for t, _, stamp in got:
            k = (t - start) / (dt * 1e9)
            assert abs(k - round(k)) < 1e-6, (topic, t)  # a sim time, not a wall-clock time
            if topic in (TOPIC_TF_STATIC, TOPIC_SCENE_STATIC):
                assert stamp is not None and stamp >= t, (topic, t, stamp)
            else:
                assert stamp is not None and abs(stamp - t) <= dt * 1e9, (topic, t, stamp)
        if topic.endswith("/plot"):
            for t, data, _ in got:
                assert abs(start + client.decode(topic, data)["time_s"] * 1e9 - t) < 1e3


def test_a_burst_sends_the_clock_at_a_bounded_rate_and_ends_on_the_newest_time():
    """Thousands of steps a second (training): past the first TIME_BURST the clock goes out at most every
    TIME_EVERY_S, so a viewer's queue of control messages cannot fill (the SDK would disconnect it), and once the
    burst is over the viewer's clock is the newest log time."""
    live = LiveServer(LiveAddress("127.0.0.1", 0), ["/env0/plot"])
    client = FoxgloveClient(live.url)
    try:
        client.wait(lambda: live.stats()["subscriptions"] == 1, what="subscription")
        t0 = time.monotonic()
        for i in range(3000):
            live.publish("/env0/plot", json.dumps({"world": 0, "step": i}).encode(), 10**9 + i * 50_000_000)
        client.wait(lambda: client.clock_ns == 10**9 + 2999 * 50_000_000, what="the newest time")
        seconds = time.monotonic() - t0
    finally:
        live.close()
        client.close()
    assert client.time_messages <= TIME_BURST + seconds / TIME_EVERY_S + 3 < 3000


class _Calls:
    """Stands in for the SDK's server or a channel and notes, in one shared list, what the sender thread hands it:
    ``("time", t)`` for ``broadcast_time(t)``, ``("log", t)`` for ``log(msg, log_time=t)``."""

    def __init__(self, inner, calls: list) -> None:
        self.inner, self.calls = inner, calls

    def broadcast_time(self, t: int) -> None:
        self.calls.append(("time", t))
        self.inner.broadcast_time(t)

    def log(self, msg, log_time: int) -> None:
        self.calls.append(("log", log_time))
        self.inner.log(msg, log_time=log_time)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_every_row_of_a_sampled_rollout_is_stamped_with_its_own_sim_time():
    """Issue 42: a training's sampled rollout (20-33 steps of 4 worlds) reaches the server within a few ms, and one
    time message every 10 ms let ~3 of its log times through: most rows carried one stamp and a rollout drew as a
    vertical stack of points. Each newer log time now goes to the SDK before the rows stamped with it (a burst
    allowance of TIME_BURST), so the viewer stamps the rows with their own sim time. The SDK picks between its time
    and data queues at random: a row now and then comes a step before its time (a first row before the viewer has
    any clock), and where the SDK's sender stalls (2 loaded cores) the times run a few steps ahead of the rows
    (stamped late: in 3 of 60 runs here)."""
    dt, steps, topics = 50_000_000, 33, [f"/env{w}/plot" for w in range(4)]
    live = LiveServer(LiveAddress("127.0.0.1", 0), topics)
    calls: list[tuple[str, int]] = []
    live.server = _Calls(live.server, calls)
    live._channels = {t: _Calls(ch, calls) for t, ch in live._channels.items()}
    client = FoxgloveClient(live.url)
    try:
        client.wait(lambda: live.stats()["subscriptions"] == len(topics), what="subscriptions")
        times = [10**9 + k * dt for k in range(steps)]
        for t in times:  # the whole rollout at once, as the recorder hands it over
            for topic in topics:
                live.publish(topic, json.dumps({"t": t}).encode(), t)
        client.wait(lambda: all(len(client.received(t)) == steps for t in topics), what="the rollout's rows")
    finally:
        live.close()
        client.close()
    clock = 0
    for kind, t in calls:  # what the server hands the SDK: each row after a time at or past its own
        if kind == "time":
            clock = t
        else:
            assert clock >= t, f"a row of {t} ns handed over with the clock at {clock} ns"
    rows = [(t, s) for topic in topics for (t, _), s in zip(client.received(topic), client.stamps(topic))]
    assert [t for t, _ in rows[:steps]] == times
    early = [(t, s) for t, s in rows if (s is None and t > times[0]) or (s is not None and s < t - dt)]
    assert not early, f"rows stamped more than a step before their time: {early[:5]}"
    exact = sum(s == t for t, s in rows)
    assert exact >= 0.75 * len(rows), f"{len(rows) - exact} of {len(rows)} rows not stamped with their own time"


def test_one_session_serves_a_training_then_its_evaluation_to_a_viewer_that_stays(tmp_path):
    """Issue 42: ``train --live`` closed its server when training ended, and the evaluation's new one was done in
    ~3 s, before a viewer's 3 s reconnect (eval.json: ``clients_max: 0``). A ``LiveSession`` keeps one server for
    both: a viewer connected during training stays connected and gets the evaluation (on ``/env0/plot``, as the
    shipped layout's plots, and the evaluation's new topics advertised), stamped with the evaluation's own clock,
    which starts again (here earlier than the training's); each log counts the viewer."""
    # a few steps of 50 ms: the SDK's sender can run the times ahead of the data by 2-4 steps on loaded cores (seen
    # in the full suite); the clocks this tells apart are 1e18 ns apart
    dt = 5 * 50_000_000
    session = LiveSession(LiveAddress("127.0.0.1", 0))
    client = None
    try:
        train = RolloutLogger(tmp_path / "train.mcap", mode="train", worlds=[0, 2], live=session,
                              start_time_ns=2 * 10**18)
        env = ContractEnv(num_worlds=4, max_steps=50, seed=6)
        td = step_env(env, env.reset(), train, 1)
        client = FoxgloveClient(session.server.url)
        client.wait(lambda: train.live_stats["subscriptions"] == len(client.topics) >= 10, what="subscriptions")
        step_env(env, td, train, 5)
        train.close()
        port = session.server.port
        ev = RolloutLogger(tmp_path / "eval.mcap", mode="eval", live=session, start_time_ns=10**18)
        env = ContractEnv(num_worlds=3, max_steps=50, seed=7)
        step_env(env, env.reset(), ev, 8)
        ev.close()
        client.wait(lambda: len(evaluated(client)) >= 8, what="the evaluation's rows")
        assert client.connected, "the viewer was disconnected between the training and its evaluation"
        assert session.server.port == port and "/env1/plot" in client.topics  # the evaluation's world 1, advertised
    finally:
        session.close()
        if client is not None:
            client.close()
    for stats in (train.live_stats, ev.live_stats):  # each log's own counts, the viewer in both
        assert stats["clients_max"] == 1 and stats["sent"] > 0 and stats["offered"] == stats["sent"]
    written = file_messages(tmp_path / "eval.mcap")["/env0/plot"]
    got = evaluated(client)
    assert [m for m, _ in got] == written  # the evaluation's rows, byte for byte, after the training's
    for (t, _), stamp in got:  # on the evaluation's clock, not the training's
        assert stamp is not None and abs(stamp - t) <= dt, (t, stamp)
    assert client.clock_ns == max(t for t, _ in written) < 2 * 10**18


def evaluated(client: FoxgloveClient) -> list:
    """The evaluation's rows on ``/env0/plot`` (logged before 2e18 ns, the training's start) with their stamps."""
    return [(m, s) for m, s in zip(client.received("/env0/plot"), client.stamps("/env0/plot")) if m[0] < 2 * 10**18]


def test_the_log_is_replayed_to_a_late_subscriber_but_never_twice_to_a_viewer():
    """A viewer that subscribes to ``/log`` late gets the lines logged before; a second viewer that subscribes
    while the first one does gets only new lines (the SDK cannot send to one client alone), so the first never
    sees a line twice."""
    from foxglove.messages import Log, LogLevel

    live = LiveServer(LiveAddress("127.0.0.1", 0), [TOPIC_LOG])

    def line(i: int) -> None:
        live.publish(TOPIC_LOG, Log(message=f"line {i}", level=LogLevel.Info, name="microbot"), 1000 + i)

    first = second = None
    try:
        for i in range(3):
            line(i)
        first = FoxgloveClient(live.url)
        first.wait(lambda: len(first.received(TOPIC_LOG)) == 3, what="the replayed lines")
        second = FoxgloveClient(live.url)
        second.wait(lambda: live.stats()["subscriptions"] == 2, what="the second subscription")
        line(3)
        second.wait(lambda: second.received(TOPIC_LOG) and len(first.received(TOPIC_LOG)) == 4, what="line 3")
    finally:
        stats = live.close()
        for c in (first, second):
            if c is not None:
                c.close()
    assert [m.message for _, m in first.decoded(TOPIC_LOG)] == ["line 0", "line 1", "line 2", "line 3"]
    assert [m.message for _, m in second.decoded(TOPIC_LOG)] == ["line 3"]
    assert stats["replayed"] == 3


def test_nobody_watching_queues_nothing_and_a_full_queue_drops_and_counts():
    live = LiveServer(LiveAddress("127.0.0.1", 0), queue_size=2)
    try:
        for i in range(100):
            live.publish("/env0/plot", b'{"world": 0}', i)
        assert live.stats()["offered"] == 0 and live.stats()["sent"] == 0
        client = FoxgloveClient(live.url)
        live.open(["/env0/plot"])
        client.wait(lambda: live.stats()["subscriptions"] == 1, what="subscription")
        for i in range(5000):  # far faster than one thread can hand them to the server
            live.publish("/env0/plot", json.dumps({"world": 0, "step": i}).encode(), 1000 + i)
    finally:
        stats = live.close()
    client.close()
    assert stats["dropped"] > 0 and stats["sent"] > 0
    assert stats["offered"] == 5000 == stats["sent"] + stats["dropped"]


def test_a_client_that_stops_reading_never_blocks_the_producer():
    """A stalled viewer: subscribed, then never reads. 100 MB published to it must not block ``publish``."""
    from foxglove.messages import CompressedImage
    from websockets.sync.client import connect

    live = LiveServer(LiveAddress("127.0.0.1", 0), queue_size=64, client_backlog=16)
    try:
        live.open(["/env0/camera/top"])
        with connect(live.url, subprotocols=SUBPROTOCOLS, compression=None) as ws:
            channels = {}
            while not channels:
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels = {c["topic"]: c["id"] for c in msg["channels"]}
            sub = {"id": 0, "channelId": channels["/env0/camera/top"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            while live.stats()["subscriptions"] < 1:
                pass
            frame = CompressedImage(frame_id="env0", data=bytes(100_000), format="jpeg")
            for i in range(1000):
                live.publish("/env0/camera/top", frame, i)
            reader = FoxgloveClient(live.url)  # and the server still serves another viewer
            reader.wait(lambda: reader.topics, what="advertise")
            reader.close()
    finally:
        stats = live.close()
    assert stats["offered"] == 1000 == stats["sent"] + stats["dropped"]


# --------------------------------------------------------------------------------------------- a command
def _watched(args: list[str], port: int, seen, what: str) -> tuple:
    """``microbot ARGS --live 127.0.0.1:PORT`` with a viewer connected from its start: wait until ``seen(client)``
    while it runs (it must still run then: the viewer saw it run), then for its end. Returns the process, its
    stdout and stderr, and the (closed) client."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "microbot", *args, "--live", f"127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    client = None
    try:
        client = connect_with_retries(f"ws://127.0.0.1:{port}", proc)
        client.wait(lambda: seen(client) or proc.poll() is not None, timeout=600, what=what)
        assert proc.poll() is None, f"the run ended before the viewer saw {what}"
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
        if client is not None:
            client.close()
    return proc, out, err, client


@pytest.mark.slow
def test_follow_streams_to_a_viewer_while_it_runs(tmp_path):
    """``microbot follow ... --live``: a viewer receives plot rows before the command ends, one control period
    apart (paced at real time, not in one burst), stamped with the sim time; its log shows what the file holds
    (the episode's start included, however late it connected) and the file the follower's real end."""
    port = free_port()
    proc, out, err, client = _watched(["follow", "traj_scurve", "n=4", "max_steps=30", "reach_radius_um=1600",
                                       "--policy", "pid", "--out", str(tmp_path)], port,
                                      lambda c: len(c.received("/env0/plot")) >= 5, "plot rows")
    assert proc.returncode == 0, err[-2000:]
    assert f"live view: ws://127.0.0.1:{port}" in err
    assert "live view: the run is paced at real time, 50 ms (one control period) a step" in err
    rows, arrived = client.received("/env0/plot"), client.arrived("/env0/plot")
    assert arrived[-1] - arrived[0] >= 0.8 * 0.05 * (len(rows) - 1), "the rows came in a burst"
    for i, ((t, _), stamp) in enumerate(zip(rows, client.stamps("/env0/plot"))):
        # the first row after subscribing can come before the newer clock (the SDK's time and data queues are
        # apart): stamped with the clock of the subscription, 200-250 ms early here; every later one within a step
        assert stamp is not None and abs(stamp - t) <= (0.5e9 if i == 0 else 0.05e9), (i, stamp - t)
    first, rest = out.split("\n", 1)
    assert first == f"out: {tmp_path}"  # every command prints its output folder first
    summary = json.loads(rest)
    assert summary["live"]["sent"] > 0 and summary["live"]["dropped"] == 0
    rep = check_file(tmp_path / "traj_scurve.mcap")  # strict schemas, every frame placed at every seek time
    texts = [m.message for _, m in rep.decoded["/log"]]
    assert [m.message for _, m in client.decoded("/log")] == texts  # what the viewer's log shows
    assert texts[0].startswith("env0 episode 0 started to target")
    assert any("finished the trajectory (4 of 4 waypoints reached" in t for t in texts), texts
    assert not any("still running" in t for t in texts)


@pytest.mark.slow
def test_train_serves_its_evaluation_on_the_server_the_viewer_of_the_training_is_on(tmp_path):
    """Issue 42: ``microbot train ... --live`` closed its server when training ended and its evaluation opened a new
    one, done before a viewer's 3 s reconnect: ``eval.json`` said ``clients_max: 0``. Now one server serves the
    whole command: a viewer connected during training (this client never reconnects) receives every row the
    evaluation logs on ``/env0/plot`` (the layout's plots), and summary.json and eval.json both count it."""
    port, run = free_port(), tmp_path / "q"
    proc, out, err, client = _watched(["train", "quickstart", "ppo.total_frames=12800", "env.num_worlds=16",
                                       "ppo.minibatch_size=320", "eval.n=5", "eval.heatmap=false", "log.mcap_every=1",
                                       "log.tensorboard=false", "--run-dir", str(run), "--quiet"], port,
                                      lambda c: bool(c.received(TOPIC_TRAINING)), "training batches")
    assert proc.returncode == 0, err[-2000:]
    written = file_messages(run / "rollouts" / "eval.mcap")["/env0/plot"]  # the layout's plots' world
    got = [m for m in client.received("/env0/plot") if m in set(written)]
    assert got == written, "the viewer of the training did not get the evaluation's rows"
    trained, evaluated = (json.loads((run / name).read_text())["live"] for name in ("summary.json", "eval.json"))
    assert trained["clients_max"] == 1 and evaluated["clients_max"] == 1 and evaluated["sent"] > 0
    assert trained["address"] == evaluated["address"] == f"ws://127.0.0.1:{port}"


def connect_with_retries(url: str, proc, timeout: float = 300.0) -> FoxgloveClient:
    import time

    end = time.monotonic() + timeout
    while True:
        try:
            return FoxgloveClient(url, timeout=2)
        except OSError:
            if proc.poll() is not None or time.monotonic() > end:
                raise
            time.sleep(0.2)


def _stamp_ns(msg) -> int:
    """The header timestamp (ns) of a Foxglove protobuf message object, decoded from its bytes."""
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    s = msg.get_schema()
    decoded = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=s.name, encoding=s.encoding, data=s.data))
    stamp = decoded(msg.encode()).timestamp
    return stamp.seconds * 10**9 + stamp.nanos


def test_the_virtual_rigs_live_view_stamps_each_message_with_the_time_it_shows():
    """``rig virtual --live`` on a virtual clock: each camera frame at its capture time and each state at its own, on
    the rig's time (the live view's start plus simulated time, as the frames it serves carry it), not when it was
    sent; the plot rows' ``time_s`` is that simulated time."""
    from microbot.virtual_rig.device import VIEWS, VirtualRig, VirtualRigConfig

    rig = VirtualRig(VirtualRigConfig(clock="virtual", image_size=200, live=LiveAddress("127.0.0.1", 0))).start()
    try:
        sent, publish = defaultdict(list), rig.live.server.publish

        def spy(topic, msg, log_time, static=False):
            sent[topic].append((log_time, msg))
            publish(topic, msg, log_time, static)

        rig.live.server.publish = spy
        start = rig.live.start_ns
        truths = [rig.advance(0.1) for _ in range(4)]
        time.sleep(0.3)  # the wall clock moves on; the rig's does not
        truths.append(rig.advance(0.1))
    finally:
        rig.close()
    assert [t for t, _ in sent["/env0/plot"]] == [start + round(tr["t"] * 1e9) for tr in truths]
    assert [json.loads(m)["time_s"] for _, m in sent["/env0/plot"]] == pytest.approx([tr["t"] for tr in truths])
    for v in VIEWS:  # each frame at its capture time (the camera's delay and 1 / fps grid), its header too
        captured = [start + round(tr["frames"][v]["t"] * 1e9) for tr in truths]
        assert [t for t, _ in sent[f"/env0/camera/{v}"]] == captured, v
        assert [_stamp_ns(m) for _, m in sent[f"/env0/camera/{v}"]] == captured
        assert all(c < start + round(tr["t"] * 1e9) for c, tr in zip(captured, truths)), v  # older than the state
    assert [t for t, _ in sent[TOPIC_TF]] == [t for t, _ in sent["/env0/plot"]]


@pytest.mark.slow
def test_the_virtual_rig_streams_its_true_state_and_both_cameras(tmp_path):
    """``microbot rig virtual --live``: the MR's pose, the currents and both camera views, placed in the display
    frame by the newest message of each transform topic; no target (the rig has none)."""
    from microbot.virtual_rig.link import VirtualRigProcess

    port = free_port()
    with VirtualRigProcess(["--live", f"127.0.0.1:{port}"]) as rig:
        assert rig.live == f"ws://127.0.0.1:{port}"
        client = FoxgloveClient(rig.live)
        try:
            client.wait(lambda: all(len(client.received(t)) >= 3 for t in
                                    ("/env0/plot", TOPIC_TF, "/env0/camera/top", "/env0/camera/side")),
                        timeout=120, what="rig state and camera frames")
            rig.command("place 0.002 0.001 -0.003")
            client.wait(lambda: abs(client.decoded("/env0/plot")[-1][1]["mr_pos_m"][0] - 0.002) < 5e-4,
                        timeout=30, what="the MR where it was placed")
        finally:
            client.close()
    row = client.decoded("/env0/plot")[-1][1]
    assert {"currents_A", "mr_pos_m", "field_magnitude_mT"} <= set(row) and "distance_mm" not in row
    (_, scene), = client.decoded(TOPIC_SCENE_STATIC)
    assert "env0/target" not in {e.id for e in scene.entities} and "env0/mr" in {e.id for e in scene.entities}
    img = client.decoded("/env0/camera/top")[-1][1]
    assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8"
    index = defaultdict(list)
    for topic in (TOPIC_TF, TOPIC_TF_STATIC):
        for t, msg in client.decoded(topic):
            index[topic].append((t, "tf", tuple((tf.child_frame_id, tf.parent_frame_id) for tf in msg.transforms)))
    index[TOPIC_SCENE_STATIC].append((0, "uses", tuple(e.frame_id for e in scene.entities)))
    check_seek(index, max(t for t, _ in client.received(TOPIC_TF)), "rig live view")
