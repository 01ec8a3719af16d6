"""The protocol tests, run against both backends: the real firmware ELF in simavr (coils modelled as R-L
loads behind G2 drivers) and the pure-Python emulator, each on a pseudo-terminal, through ``CoilDriver``
(or a raw link where the driver would refuse to send the frame). Time bounds are checked on the backend's
own clock (simulated cycles / emulator ticks, from its trace); wall-clock timeouts are guards only."""
from __future__ import annotations

import os
import struct
import time
import tty

import numpy as np
import pytest

from microbot.hw import protocol as P
from microbot.hw.driver import CoilDriver, CoilDriverError
from microbot.hw.firmware_model import StreamDecoder
from microbot.hw.simavr import wait_for
from tests.hw.rigs import GUARD_S, Collector, RawLink, fw, make_rig, rig, settle_time  # noqa: F401 (fixtures)

pytestmark = pytest.mark.timeout(300)

SETTLE_S = 0.025          # a set-point is reached within this after the firmware took it


def tol(target) -> np.ndarray:
    """Tracking tolerance (A): the firmware's ADC step (~54 mA) and PI ripple, plus 2 %."""
    return 0.08 + 0.02 * np.abs(np.asarray(target, dtype=float))


def driver(rig, **kw) -> CoilDriver:
    kw.setdefault("heartbeat_s", 0.01)
    kw.setdefault("hello_request_after_s", 0.5)
    return CoilDriver(rig.port, **kw)


def check_reached(rig, t_cmd: float, target, window: float = 0.08) -> None:
    target = np.asarray(target, dtype=float)
    tr = rig.wait_trace(t_cmd + window)
    t, cur = tr.between(t_cmd, t_cmd + window)
    assert t.size > 0.5 * window * 1000, f"trace too sparse: {t.size} samples"
    for c in range(8):
        ts = settle_time(t, cur[:, c], target[c], tol(target[c]))
        assert ts is not None, f"{rig.kind} coil {c}: never within {tol(target[c]):.3f} A of {target[c]} A " \
                               f"(last {cur[-1, c]:.3f} A)"
        assert ts - t_cmd <= SETTLE_S, f"{rig.kind} coil {c}: {target[c]} A took {1e3 * (ts - t_cmd):.1f} ms"


def test_hello_ping_and_idle_status(rig):
    with driver(rig) as d:
        assert d.hello.protocol == P.PROTOCOL_VERSION and d.hello.n_coils == 8 and d.hello.i_max == 8.0
        t1 = d.ping()
        wait_for(lambda: d.ping() > t1 + 20, GUARD_S)
        assert d.ping() > t1 + 20                      # the firmware's tick runs
        s = d.status()
        assert not s.stopped and not s.faults.any() and np.all(s.currents == 0) and np.all(s.setpoints == 0)
    tr = rig.trace()
    assert np.all(tr.currents == 0)                    # nothing ever drove a coil


def test_setpoints_reached_bipolar(rig):
    target = np.array([3.0, -3.0, 1.0, 0.0, 5.0, -5.0, 8.0, -2.5])
    with driver(rig) as d:
        assert np.array_equal(d.set_currents(target), target)
        t_cmd = rig.time_of_tick(d.setpoint_tick_ms)
        check_reached(rig, t_cmd, target)
        s = d.status()                                 # the firmware's own view agrees
        assert np.all(np.abs(s.currents - target) <= tol(target)), s.currents
        assert np.array_equal(s.setpoints, target)
        # reverse every coil
        d.set_currents(-target)
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), -target)


def test_host_and_firmware_clamp(rig):
    with driver(rig) as d:
        sent = d.set_currents([12.0, -12.0, 8.5, -0.5, 0, 0, 0, 0])
        assert sent.tolist() == [8.0, -8.0, 8.0, -0.5, 0, 0, 0, 0]
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), sent)
        with pytest.raises(ValueError, match=r"coil\(s\) \[3\]"):
            d.set_currents([0, 0, 0, np.nan, 0, 0, 0, 0])
        assert np.array_equal(d.status().setpoints, sent)   # the NaN never left the host
    link = RawLink(rig.port)                           # what a host without a clamp would send
    try:
        ack = link.transact(P.Msg.SET_CURRENTS, struct.pack("<8h", 12000, -32768, 32767, 0, 0, 0, 0, 100))
        assert ack.type == P.Msg.ACK and P.Ack.parse(ack.body).clamped
        t_cmd = rig.time_of_tick(P.Ack.parse(ack.body).tick_ms)
        check_reached(rig, t_cmd, [8, -8, 8, 0, 0, 0, 0, 0.1], window=0.04)
        tr = rig.wait_trace(t_cmd + 0.04)
        assert np.abs(tr.currents).max() <= 8.0 + tol(8.0)
        # a configured lower limit is enforced by the firmware too
        zero = link.transact(P.Msg.SET_CURRENTS, bytes(16))
        assert zero.type == P.Msg.ACK
        wait_for(lambda: not link.status().setpoints.any(), GUARD_S)
        assert link.transact(P.Msg.SET_CONFIG, P.DriverConfig(limit=3.0).body()).type == P.Msg.ACK
        ack = P.Ack.parse(link.transact(P.Msg.SET_CURRENTS, struct.pack("<8h", 5000, -5000, 0, 0, 0, 0, 0, 0)).body)
        assert ack.clamped
        check_reached(rig, rig.time_of_tick(ack.tick_ms), [3, -3, 0, 0, 0, 0, 0, 0], window=0.04)
        nak = link.transact(P.Msg.SET_CONFIG, P.DriverConfig(limit=9.0).body())   # cannot raise the ceiling
        assert nak.type == P.Msg.NAK
    finally:
        link.close()


def test_stop_wins_and_latches(rig):
    target = np.full(8, 4.0) * np.array([1, -1] * 4)
    with driver(rig) as d:
        d.set_currents(target)
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), target)
        t_stop = rig.time_of_tick(d.stop())
        tr = rig.wait_trace(t_stop + 0.05)
        t, cur = tr.between(t_stop, t_stop + 0.05)
        off = np.flatnonzero(np.abs(cur).max(axis=1) <= 0.02)
        assert off.size, "STOP must cut every coil"
        # from the STOP frame's arrival (its closing delimiter, the last to reach the UART before the cut): up to
        # ~1.7 ms until the main loop, busy with the tick's 8 current loops, decodes it, the ~0.5 ms freewheel
        # from 4 A, and the 1 ms trace sample (0.9-2.7 ms seen over 20 runs)
        rx = tr.rx_delims[tr.rx_delims < t[off[0]]]
        assert t[off[0]] - rx.max() <= 0.003, "STOP must cut every coil within 3 ms of arriving"
        # the ack's tick maps to trace time ~2 ms early (the tick starts after the firmware's init) and is 1 ms
        # coarse (3.0-4.4 ms seen): a bound from it only shows that STOP did not wait for anything
        assert t[off[0]] - t_stop <= 0.006, "STOP must cut every coil within a few ms"
        assert np.all(np.abs(cur[off[0]:]) <= 0.02)
        with pytest.raises(CoilDriverError, match="STOPPED"):
            d.set_currents(np.ones(8))
        s = d.status()
        assert s.stopped and not s.setpoints.any()
        d.arm()
        assert not d.status().stopped
        d.set_currents(np.full(8, 2.0))
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), np.full(8, 2.0))


def test_watchdog_zeroes_every_coil_within_100ms_of_silence(rig):
    link = RawLink(rig.port)
    try:
        target = np.array([4.0, -4.0] * 4)
        ack = link.transact(P.Msg.SET_CURRENTS, P.set_currents_body(target))
        t_last = rig.time_of_tick(P.Ack.parse(ack.body).tick_ms)   # the last valid frame: now silence
        tr = rig.wait_trace(t_last + 0.25)
        t, cur = tr.between(t_last, t_last + 0.25)
        mag = np.abs(cur).max(axis=1)
        on_early = (t > t_last + 0.02) & (t < t_last + 0.045)
        assert np.all(np.abs(cur[on_early] - target) <= tol(target)), "the watchdog fired early"
        still_on = np.flatnonzero(mag > 0.02)
        t_zero = t[still_on[-1] + 1]
        assert t_zero - t_last <= 0.100, f"{rig.kind}: coils at 0 A only {1e3 * (t_zero - t_last):.1f} ms later"
        assert t_zero - t_last >= 0.050, "ramp began before the 50 ms timeout"
        s = link.status()
        assert s.watchdog_tripped and not s.setpoints.any()
        # a valid command re-arms it
        ack = link.transact(P.Msg.SET_CURRENTS, P.set_currents_body(np.full(8, 1.5)))
        assert ack.type == P.Msg.ACK and not link.status().watchdog_tripped
    finally:
        link.close()


def test_heartbeat_holds_currents_while_host_lives_and_hold_s_lets_go(rig):
    with driver(rig) as d:
        trips = d.status().counters["wdt_trips"]
        d.set_currents(np.full(8, 3.0))                   # once
        t_cmd = rig.time_of_tick(d.setpoint_tick_ms)
        tr = rig.wait_trace(t_cmd + 0.4)
        _, cur = tr.between(t_cmd + SETTLE_S, t_cmd + 0.4)
        assert np.all(np.abs(cur - 3.0) <= tol(3.0)), "the heartbeat must keep the watchdog quiet"
        assert d.status().counters["wdt_trips"] == trips
    with driver(rig, hold_s=0.05) as d:                   # a control loop that stops calling set_currents
        d.set_currents(np.full(8, 3.0))
        t_cmd = rig.time_of_tick(d.setpoint_tick_ms)
        def all_off():   # read the trace, don't poll the firmware: every valid frame feeds its watchdog
            tr = rig.trace()
            return tr.t.size and tr.t[-1] > t_cmd + 0.1 and np.all(np.abs(tr.currents[-1]) <= 0.02)

        off = wait_for(all_off, GUARD_S)
        assert off, "coils still on after the heartbeat stopped"
        s = d.status()
        assert s.watchdog_tripped and not s.setpoints.any()


def test_fault_pin_turns_its_coil_off_until_armed(rig):
    target = np.full(8, 3.0)
    with driver(rig) as d:
        d.set_currents(target)
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), target)
        rig.set_fault(2, True)
        assert wait_for(lambda: d.status().faults[2], GUARD_S)
        s = d.status()
        assert s.faults.tolist() == [False, False, True] + [False] * 5 and s.fault_pins[2]
        t_seen = rig.time_of_tick(s.tick_ms)
        tr = rig.wait_trace(t_seen + 0.02)
        last = tr.currents[-1]
        assert abs(last[2]) <= 0.02 and np.all(np.abs(np.delete(last, 2) - 3.0) <= tol(3.0))
        with pytest.raises(CoilDriverError, match="FAULT_ACTIVE"):
            d.arm()
        rig.set_fault(2, False)
        assert wait_for(lambda: not d.status().fault_pins[2], GUARD_S)
        assert d.status().faults[2]                       # latched until armed
        d.arm()
        d.set_currents(target)
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), target)


def test_thermal_budget_folds_back(rig):
    # I_cont 4 A, budget 4 A^2 s: at 7 A the budget lasts 4 / (7^2 - 4^2) = 121 ms, then 3.5 A (7/8 I_cont)
    # until half the budget has cooled off at 4^2 - 3.5^2 = 3.75 A^2: 0.53 s
    with driver(rig, config=P.DriverConfig(i_cont=4.0, budget=4.0)) as d:
        assert d.read_config().budget == 4.0
        target = np.array([7.0, 2.0, 0, 0, 0, 0, 0, 0])
        d.set_currents(target)
        t_cmd = rig.time_of_tick(d.setpoint_tick_ms)
        tr = rig.wait_trace(t_cmd + 0.25)
        t, cur = tr.between(t_cmd, t_cmd + 0.25)
        folded = np.flatnonzero(cur[:, 0] < 5.0)
        folded = folded[t[folded] > t_cmd + SETTLE_S]
        assert folded.size, "coil 0 never folded back"
        t_fold = t[folded[0]] - t_cmd
        assert 0.105 <= t_fold <= 0.145, f"fold-back after {1e3 * t_fold:.1f} ms, expected ~121 ms"
        late = t > t_cmd + t_fold + SETTLE_S
        dev = np.abs(cur[late, 0] - 3.5)
        assert np.all(dev <= tol(3.5)), f"held at 3.5 A? worst {cur[late, 0][dev.argmax()]:.3f} A at " \
                                        f"{1e3 * (t[late][dev.argmax()] - t_cmd):.1f} ms"
        assert np.all(np.abs(cur[:, 1][t > t_cmd + SETTLE_S] - 2.0) <= tol(2.0))   # below I_cont: untouched
        s = d.status()
        assert s.thermal_limited.tolist() == [True] + [False] * 7 and s.thermal[0] > 0.5


def test_corrupt_truncated_oversized_unknown_frames_counted_and_dropped(rig):
    link = RawLink(rig.port)
    try:
        base = link.status().counters
        raw = bytes([P.Msg.SET_CURRENTS, 40]) + struct.pack("<8h", *[3000] * 8)
        good = P.encode_frame(P.Msg.SET_CURRENTS, 41, raw[2:])
        from cobs import cobs
        bad_crc = cobs.encode(raw + struct.pack("<H", P.crc16(raw) ^ 0x0001)) + b"\x00"
        link.ser.write(bad_crc)                                            # corrupt
        link.ser.write(good[:-4] + b"\x00")                                # truncated
        link.ser.write(bytes([0xFF]) + bytes(range(1, 255)) + b"\x00")    # oversized
        link.send(0x55, b"", seq=77)                                       # unknown type
        link.send(P.Msg.SET_CURRENTS, bytes(15), seq=78)                   # wrong length
        link.send(P.Msg.STOP, b"\x01", seq=79)                             # wrong length, even for STOP
        naks = [link.expect(lambda f, s=s: f.seq == s) for s in (77, 78, 79)]
        assert [(f.type, P.NakReply.parse(f.body).code) for f in naks] == [
            (P.Msg.NAK, P.Nak.UNKNOWN_TYPE), (P.Msg.NAK, P.Nak.BAD_LENGTH), (P.Msg.NAK, P.Nak.BAD_LENGTH)]
        s = link.status()
        delta = {k: s.counters[k] - base[k] for k in base}
        assert delta == {"frames_ok": 1, "err_crc": 1, "err_cobs": 1, "err_oversize": 1, "err_length": 2,
                         "err_type": 1, "rx_overflow": 0, "wdt_trips": delta["wdt_trips"], "tx_dropped": 0}
        assert not s.setpoints.any() and not s.stopped            # none of them was acted on
        assert link.frames == [] and link.errors == []            # and nothing else came back
    finally:
        link.close()
    assert np.all(rig.trace().currents == 0)


def fuzz_frames(n: int, seed: int = 5):
    """n frames, none a valid command: random bytes, damaged / truncated real frames, oversized frames, and
    CRC-valid frames of unknown type or wrong length (the only ones that earn a NAK). Returns the byte
    stream and the NAKs expected as (seq, refused type, code), in order."""
    rng = np.random.default_rng(seed)
    dev = StreamDecoder()
    out = bytearray()
    expect = []
    known = set(P.REQUEST_BODY_LEN) | {P.Msg.TEST_HANG}
    unknown = [t for t in range(256) if t not in known]
    seq = 0
    count = 0
    while count < n:
        count += 1
        r = rng.random()
        if r < 0.08:                                   # CRC-valid but unknown type or wrong length: NAK
            seq = seq % 255 + 1
            if rng.random() < 0.5:
                t = int(rng.choice(unknown))
                body = rng.integers(0, 256, rng.integers(0, 12)).astype(np.uint8).tobytes()
                code = P.Nak.UNKNOWN_TYPE
            else:
                t = int(rng.choice(list(P.REQUEST_BODY_LEN)))
                want = P.REQUEST_BODY_LEN[P.Msg(t)]
                ln = int(rng.integers(0, 20))
                if ln == want:
                    ln += 1
                body = rng.integers(0, 256, ln).astype(np.uint8).tobytes()
                code = P.Nak.BAD_LENGTH
            out += P.encode_frame(t, seq, body)
            expect.append((seq, t, code))
            continue
        if r < 0.45:                                   # random non-zero bytes
            enc = rng.integers(1, 256, rng.integers(1, 25)).astype(np.uint8).tobytes()
        elif r < 0.97:                                 # a real command, damaged or truncated
            t = int(rng.choice(list(P.REQUEST_BODY_LEN)))
            body = rng.integers(0, 256, P.REQUEST_BODY_LEN[P.Msg(t)]).astype(np.uint8).tobytes()
            enc = bytearray(P.encode_frame(t, int(rng.integers(256)), body)[:-1])
            if rng.random() < 0.5 and len(enc) > 2:
                enc = enc[: int(rng.integers(1, len(enc)))]
            else:
                for _ in range(int(rng.integers(1, 4))):
                    j = int(rng.integers(len(enc)))
                    enc[j] = (enc[j] ^ (1 << int(rng.integers(8)))) or 1
            enc = bytes(enc)
        else:                                          # oversized
            enc = rng.integers(1, 256, rng.integers(66, 100)).astype(np.uint8).tobytes()
        results = [x for b in enc + b"\x00" if (x := dev.feed(b)) is not None]
        if results and results[0][0] == "frame":       # by chance a valid frame: not what we want here
            count -= 1
            continue
        out += enc + b"\x00"
    return bytes(out), expect


@pytest.fixture(params=["simavr", "emulator"])
def fast_rig(request, tmp_path):
    """Like ``rig``, with simavr unpaced (the fuzz stream is ~30 s of line time at 500 kbit/s)."""
    fw = request.getfixturevalue("fw") if request.param == "simavr" else None
    kw = {"speed": 0.0} if request.param == "simavr" else {"speed": 1.0}
    r = make_rig(request.param, fw, tmp_path, **kw)
    yield r
    rc = r.close()
    assert rc in (0, None), f"{r.kind} exited with {rc}"


def test_fuzz_100k_frames_no_crash_no_unexpected_output_still_responsive(fast_rig):
    rig = fast_rig
    stream, expect = fuzz_frames(100_000)
    assert stream.count(0) == 100_000
    link = RawLink(rig.port)
    try:
        base = link.status().counters
        link.ser.timeout = 0.05
        got = Collector(link.ser)
        got.start()
        t0 = time.monotonic()
        for i in range(0, len(stream), 4096):
            link.ser.write(stream[i:i + 4096])
        link.ser.flush()
        ok = wait_for(lambda: got.data.count(0) >= len(expect), 240)
        got.stop.set()
        got.join()
        wall = time.monotonic() - t0
        assert ok, f"{rig.kind}: {got.data.count(0)} of {len(expect)} NAKs after {wall:.0f} s"
        replies = P.Deframer().feed(bytes(got.data))
        assert all(isinstance(f, P.Frame) for f in replies), "garbage on the line"
        assert [(f.seq, *struct.unpack("<BB", f.body)) for f in replies] == expect
        assert all(f.type == P.Msg.NAK for f in replies)
        link.ser.timeout = 0.01
        assert link.transact(P.Msg.PING).type == P.Msg.ACK        # still responsive
        s = link.status()
        d = {k: s.counters[k] - base[k] for k in base}
        n_nak = len(expect)
        assert d["err_type"] + d["err_length"] == n_nak
        assert d["err_crc"] + d["err_cobs"] + d["err_oversize"] == 100_000 - n_nak
        assert d["rx_overflow"] == 0 and d["tx_dropped"] == 0 and d["frames_ok"] == 2   # PING, GET_STATUS
        assert not s.setpoints.any() and not s.stopped
        ack = link.transact(P.Msg.SET_CURRENTS, P.set_currents_body(np.full(8, 2.0)))
        assert ack.type == P.Msg.ACK
    finally:
        link.close()
    assert rig.alive(), f"{rig.kind} died"
    assert rig.trace().reset_reasons.tolist() == [0, 1]          # never reset (no crash, no watchdog)
    print(f"{rig.kind}: 100000 frames ({len(stream)} bytes) in {wall:.1f} s wall")


def test_url_handlers_spy_and_loop(rig, tmp_path):
    log = tmp_path / "spy.txt"
    with CoilDriver(f"spy://{rig.port}?file={log}", heartbeat_s=0.01) as d:
        # The point here is the spy:// URL handler. On a starved CPU the 10 ms heartbeat can miss the 50 ms link
        # watchdog, which (correctly) drops the set-point; set it again then, a few times at most.
        for _ in range(5):
            d.set_currents(np.full(8, 1.0))
            if d.status().setpoints.tolist() == [1.0] * 8:
                break
        assert d.status().setpoints.tolist() == [1.0] * 8
    assert log.stat().st_size > 0 and "TX" in log.read_text(errors="replace").upper()
    with pytest.raises(CoilDriverError, match="no HELLO from loop://"):   # a port with no firmware behind it
        CoilDriver("loop://", hello_timeout_s=0.3, hello_request_after_s=0.0).open()


@pytest.mark.parametrize("kind", ["simavr", "emulator"])
def test_reconnect_after_usb_drop_with_currents_off(kind, request, tmp_path):
    fw = request.getfixturevalue("fw") if kind == "simavr" else None
    link = tmp_path / "ttyCOIL"                                  # like a udev /dev/serial/by-id link
    for sub in ("a", "b"):
        os.makedirs(tmp_path / sub)
    first = make_rig(kind, fw, tmp_path / "a")
    os.symlink(first.port, link)
    second = None
    try:
        with CoilDriver(str(link), heartbeat_s=0.01, reconnect_interval_s=0.05) as d:
            d.set_currents(np.full(8, 3.0))
            first.close()                                        # the board vanishes
            assert wait_for(lambda: not d.connected, GUARD_S)
            with pytest.raises(CoilDriverError, match="not connected"):
                d.set_currents(np.full(8, 3.0))
            second = make_rig(kind, fw, tmp_path / "b")          # and comes back
            os.unlink(link)
            os.symlink(second.port, link)
            assert wait_for(lambda: d.connected, GUARD_S)
            assert d.reconnects == 1
            s = d.status()
            assert not s.setpoints.any(), "after a drop the currents stay off until commanded again"
            tr = second.wait_trace(second.time_of_tick(s.tick_ms) + 0.05)
            assert np.all(tr.currents == 0)
            d.set_currents(np.full(8, 2.0))
            check_reached(second, second.time_of_tick(d.setpoint_tick_ms), np.full(8, 2.0))
    finally:
        first.close()
        if second is not None:
            second.close()


def test_set_currents_is_rate_limited_and_latest_wins(rig):
    with driver(rig, max_rate_hz=100.0) as d:
        base = d.status().counters["frames_ok"]
        t0 = time.monotonic()
        for k in range(400):                          # as fast as Python goes: ~400 calls in a few ms
            d.set_currents(np.full(8, 0.01 * k), wait=False)
        last = d.set_currents(np.array([1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0]))
        elapsed = time.monotonic() - t0
        s = d.status()
        assert np.array_equal(s.setpoints, last)      # coalesced: the newest set-point is the one applied
        sent = s.counters["frames_ok"] - base - 1     # minus this GET_STATUS
        assert sent <= 100.0 * elapsed + 3, f"{sent} frames in {elapsed:.3f} s at max_rate_hz=100"


def fill_with_garbage(port: str, seconds: float = 1.0, seed: int = 7) -> int:
    """Be an earlier client that writes garbage (no delimiter: one endless unfinished frame) as fast as the
    port takes it for a while, then goes away; returns the bytes written (tens of kB stay queued)."""
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        tty.setraw(fd)
        junk = np.random.default_rng(seed).integers(1, 256, 1 << 20).astype(np.uint8).tobytes()
        sent, end = 0, time.monotonic() + seconds
        while time.monotonic() < end and sent < len(junk):
            try:
                sent += os.write(fd, junk[sent:sent + 4096])
            except BlockingIOError:
                time.sleep(0.005)
    finally:
        os.close(fd)
    return sent


@pytest.mark.parametrize("config", [None, P.DriverConfig(limit=6.0)], ids=["no-config", "config"])
def test_fresh_driver_resynchronises_after_garbage_on_the_line(rig, config):
    """After an earlier client's garbage, the first request of a new CoilDriver succeeds: the config it sends
    at connect, or its first GET_STATUS."""
    assert fill_with_garbage(rig.port) > 4096
    with driver(rig, config=config) as d:
        s = d.status()
        assert not s.stopped and not s.setpoints.any()
        assert d.read_config().limit == (config.limit if config else 8.0)
        d.set_currents(np.full(8, 2.0))
        check_reached(rig, rig.time_of_tick(d.setpoint_tick_ms), np.full(8, 2.0))
