"""Crash safety and I/O failures: a SIGKILLed writer leaves readable chunks; full disk / bad paths are clear errors."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jsonschema
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory

from microbot.logging import LiveViewError, LoggingError, WriterDied
from microbot.logging.contract_env import synthetic_rollout
from microbot.logging.replay import summarize
from microbot.recording import RolloutLogger

ROOT = Path(__file__).resolve().parents[1]

WRITER = r"""
import sys
from microbot.recording import RolloutLogger
from microbot.logging.contract_env import ContractEnv
env = ContractEnv(num_worlds=8, max_steps=15, seed=0)
lg = RolloutLogger(sys.argv[1], chunk_size=16 * 1024, flush_interval_s=0.1, process_every=8)
td = env.reset()
print("ready", flush=True)
while True:
    td.set("action", env.action_spec.rand())
    stepped, td = env.step_and_maybe_reset(td)
    lg.log(stepped)
"""

FSIZE = r"""
import resource, signal, sys
from microbot.logging import LiveViewError, LoggingError, WriterDied
from microbot.recording import RolloutLogger
from microbot.logging.contract_env import ContractEnv
env = ContractEnv(num_worlds=4, max_steps=15, seed=0)
td = env.reset()
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit write() fails with EFBIG instead of a signal
resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))
lg = RolloutLogger(sys.argv[1], required=sys.argv[2] == "1", chunk_size=8192, process_every=4)
done = 0
try:
    for _ in range(2000):
        td.set("action", env.action_spec.rand())
        stepped, td = env.step_and_maybe_reset(td)
        lg.log(stepped)
        done += 1
    lg.close()
except LoggingError as e:
    print("LoggingError:", e, "after", done, "steps", flush=True)
    sys.exit(3)
print("finished", done, "steps; failed:", lg.failed, flush=True)
"""


def _env():
    return {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def kill_writer(path: Path, min_bytes: int) -> None:
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, env=_env())
    try:
        assert p.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 90
        while (not path.exists() or path.stat().st_size < min_bytes) and time.monotonic() < deadline:
            assert p.poll() is None, "writer died on its own"
            time.sleep(0.02)
        assert path.stat().st_size >= min_bytes
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()


def stream_read(path: Path):
    """All messages the streaming reader gets (CRCs checked), and whether it stopped at a torn record."""
    msgs, torn = [], False
    with open(path, "rb") as f:
        try:
            for item in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                msgs.append(item)
        except McapError:
            torn = True
    return msgs, torn


@pytest.mark.parametrize("min_bytes", [0, 120_000])
def test_sigkilled_writer_leaves_readable_chunks(tmp_path, min_bytes):
    path = tmp_path / "killed.mcap"
    kill_writer(path, min_bytes)
    with open(path, "rb") as f:  # the writer never wrote its summary
        try:
            summary = make_reader(f).get_summary()
        except McapError:
            summary = None
    assert summary is None
    msgs, _ = stream_read(path)
    if min_bytes:
        assert len(msgs) > 100
        with open(path, "rb") as f:  # whole chunks, each one's CRC checked, until the torn tail
            chunks = 0
            try:
                for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                    if isinstance(rec, Chunk):
                        breakup_chunk(rec, validate_crc=True)  # raises CRCValidationError on a bad chunk
                        chunks += 1
            except McapError:
                pass
        assert chunks >= 2
    factory, validators = DecoderFactory(), {}
    for schema, channel, msg in msgs:  # every recovered message decodes and is valid
        if channel.message_encoding == "json":
            # strictly against the file's own schema: a value not known is left out, never null
            v = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            v.validate(json.loads(msg.data))
        else:
            assert factory.decoder_for(channel.message_encoding, schema)(msg.data) is not None
    run = summarize([path])
    assert not run.complete and run.truncated_files == [str(path)]
    assert run.messages == len(msgs)


def test_full_disk_is_a_clear_error():
    with pytest.raises(LoggingError, match=r"/dev/full failed: No space left on device \(disk full\)"):
        RolloutLogger("/dev/full", overwrite=True)


def test_optional_logging_lets_training_go_on():
    td = synthetic_rollout(4, 3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lg = RolloutLogger("/dev/full", overwrite=True, required=False)
        lg.log(td)  # a no-op now
        lg.close()
    assert isinstance(lg.failed, LoggingError)
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == [
        f"rollout logging turned off: {lg.failed}; the run goes on without it (required=False)"]


def test_optional_logging_with_a_live_view_goes_on_without_both(tmp_path):
    """``required=False`` holds with a live view too: a log that cannot be opened warns and the run goes on, the
    live view (which serves what the log writes) off with it; a live view that cannot start is an error."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lg = RolloutLogger("/dev/full", overwrite=True, required=False, live="127.0.0.1:0")
        lg.log(synthetic_rollout(2, 3))
        lg.close()
    assert isinstance(lg.failed, LoggingError) and lg.live_stats is None
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == [
        f"rollout logging turned off: {lg.failed}; the live view, which serves what the log writes, is off too; "
        "the run goes on without it (required=False)"]
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(LiveViewError, match="cannot start the live view server"):
            RolloutLogger(tmp_path / "x.mcap", required=False, live=f"127.0.0.1:{s.getsockname()[1]}")


def test_a_dead_writer_process_is_reported_as_what_it_is(tmp_path):
    """The background writer killed (the OOM killer, a stray kill): a ``WriterDied`` naming the signal, which a
    command reports as a lost writer (exit 75, no advice to free space), not as a full disk (74)."""
    from microbot.errors import WriteError
    from microbot.runs.space import as_write_error

    lg = RolloutLogger(tmp_path / "bg.mcap", background=True, process_every=1)
    td = synthetic_rollout(4, 20)
    lg.log(td[:, 0])
    lg.flush()
    lg._sink.proc.send_signal(signal.SIGKILL)
    lg._sink.proc.wait()
    with pytest.raises(WriterDied, match=r"the MCAP writer process died \(killed by signal 9 \(SIGKILL\)\)") as e:
        for t in range(1, 20):
            lg.log(td[:, t])
        lg.close()
    err = as_write_error(e.value).but(kept="kept X", hint="continue with --resume RUN")
    assert isinstance(err, WriteError) and err.exit_status == 75
    assert str(err) == f"{e.value}; kept X; continue with --resume RUN"
    disk = as_write_error(LoggingError("writing MCAP log x failed: No space left on device (disk full)"))
    assert disk.exit_status == 74 and "free space, then continue" in str(disk.but(hint="continue with --resume R"))


@pytest.mark.parametrize("required", [True, False])
def test_write_failure_mid_run(tmp_path, required):
    path = tmp_path / "big.mcap"
    r = subprocess.run([sys.executable, "-c", FSIZE, str(path), "1" if required else "0"], capture_output=True,
                       env=_env(), timeout=300)
    out = r.stdout.decode()
    if required:
        assert r.returncode == 3, r.stderr.decode()[-2000:]
        assert "LoggingError: writing MCAP log" in out and "File too large (file size limit)" in out
        assert " after 2000 steps" not in out
    else:
        assert r.returncode == 0, r.stderr.decode()[-2000:]
        assert "finished 2000 steps; failed: writing MCAP log" in out
        assert "rollout logging turned off" in r.stderr.decode()
    assert path.stat().st_size <= 60_000


def test_unwritable_and_existing_paths(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(LoggingError, match="cannot create the folder of MCAP log file .*a_file/run.mcap"):
        RolloutLogger(blocker / "run.mcap")
    with pytest.raises(LoggingError, match="cannot open MCAP log file /proc/microbot-test.mcap"):
        RolloutLogger("/proc/microbot-test.mcap")
    with pytest.raises(LoggingError, match="already exists"):
        RolloutLogger(blocker)
    lg = RolloutLogger(tmp_path / "ok.mcap")
    lg.close()
    lg.close()  # twice is fine
    with pytest.raises(LoggingError, match="is closed"):
        lg.log(synthetic_rollout(2, 2))


BG_WRITER = WRITER.replace("process_every=8)", "process_every=8, background=True)")


def test_background_writer_matches_inline(tmp_path):
    td = synthetic_rollout(8, 25, done_at=[(2, 9), (6, 20)], seed=1)
    for bg in (False, True):
        with RolloutLogger(tmp_path / f"{bg}.mcap", background=bg, start_time_ns=0) as lg:
            for t in range(25):
                lg.log(td[:, t])
            lg.warn("a warning from the training loop")
            lg.set_path([[0, 0, 0], [0.001, 0, 0]])
        assert lg.paths == [tmp_path / f"{bg}.mcap"] and lg.worlds == [0, 2, 4, 6]
    from microbot.logging.check import check_file

    a, b = check_file(tmp_path / "False.mcap"), check_file(tmp_path / "True.mcap")
    assert a.by_topic == b.by_topic
    for topic in a.by_topic:  # protobuf classes differ per file: compare their text form
        assert [str(m) for _, m in a.decoded[topic]] == [str(m) for _, m in b.decoded[topic]], topic


def test_background_writer_finishes_the_file_when_training_is_killed(tmp_path):
    path = tmp_path / "bg.mcap"
    p = subprocess.Popen([sys.executable, "-c", BG_WRITER, str(path)], stdout=subprocess.PIPE, env=_env())
    try:
        assert p.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 90
        while path.stat().st_size < 60_000 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the worker sees end-of-file on its pipe and closes the file
        with open(path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except McapError:
                summary = None
        if summary is not None:
            break
        time.sleep(0.2)
    assert summary is not None and summary.statistics.message_count > 100
    assert summarize([path]).complete


def test_background_writer_reports_write_failures(tmp_path):
    with pytest.raises(LoggingError, match=r"/dev/full failed: No space left on device \(disk full\)"):
        RolloutLogger("/dev/full", overwrite=True, background=True)
    path = tmp_path / "big.mcap"
    r = subprocess.run([sys.executable, "-c", FSIZE.replace("process_every=4)", "process_every=4, background=True)"),
                        str(path), "1"], capture_output=True, env=_env(), timeout=300)
    assert r.returncode == 3, r.stderr.decode()[-2000:]
    assert "File too large (file size limit)" in r.stdout.decode()
