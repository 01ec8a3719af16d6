"""A disk that fills up, turns read-only or loses the run folder mid-run: training, evaluation and reproduce end with
one line that names the file and the cause (exit 74), leave no ``*.tmp``, keep the last complete checkpoint and
every finished file, and ``--resume`` (or running again) continues once there is space.

Everywhere: a patched writer (``microbot.files.atomic``'s and the MCAP segment file's writes fail once the fake disk is
full, after half of their bytes reached it). Where the machine lets an unprivileged user mount (``unshare``), the
same on a real tmpfs that a filler file fills up mid-run.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from microbot.apps.training.scalars import Scalars
from microbot.commands import main as cli
from microbot.errors import WriteError
from microbot.files import atomic
from microbot.logging.writer import SegmentFile
from microbot.runs import load_checkpoint

TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=32", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
        "log.tensorboard=false", "log.checkpoint_every=1", "log.mcap_every=1"]
FRAMES_PER_BATCH = 16  # env.num_worlds x ppo.rollout_steps


class FakeDisk:
    """Room for ``room`` more files of ``microbot.files.atomic``; then every write (those files and MCAP segments) fails
    with ``code`` after half of its bytes were written, as on a real full disk. ``free()`` makes room again."""

    def __init__(self, monkeypatch, room: int, code: int = errno.ENOSPC):
        self.room, self.code, self.failures = room, code, 0
        real_put, real_write = atomic._put, SegmentFile.write

        def put(tmp: Path, data: bytes) -> None:
            if self.room <= 0:
                real_put(tmp, data[: len(data) // 2])
                self._fail(str(tmp))
            self.room -= 1
            real_put(tmp, data)

        def write(segment: SegmentFile, data) -> int:
            if self.room <= 0:
                segment.error = OSError(self.code, os.strerror(self.code))
                raise segment.error
            return real_write(segment, data)

        monkeypatch.setattr(atomic, "_put", put)
        monkeypatch.setattr(SegmentFile, "write", write)

    def _fail(self, name: str):
        self.failures += 1
        raise OSError(self.code, os.strerror(self.code), name)

    def free(self) -> None:
        self.room = 10**9


def _one_line(capsys, rc: int, *needles: str, progress: bool = False) -> str:
    """The error line (after the progress lines a command like reproduce prints, with ``progress``)."""
    err = capsys.readouterr().err.strip()
    assert rc == 74, err
    assert "Traceback" not in err and (progress or "\n" not in err), err
    line = err.splitlines()[-1]
    assert sum(x.startswith("microbot ") for x in err.splitlines()) == 1, err
    for needle in needles:
        assert needle in line, (needle, err)
    return line


def _no_temporaries(folder: Path) -> None:
    assert not list(folder.rglob("*.tmp")), list(folder.rglob("*.tmp"))


def _train(run: Path, *extra: str) -> list[str]:
    return ["train", "quickstart", *TINY, *extra, "--run-dir", str(run), "--no-eval", "--quiet"]


# --- the writer itself ------------------------------------------------------------------------------------------
def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path, monkeypatch):
    path = tmp_path / "eval.json"
    path.write_text("old")
    FakeDisk(monkeypatch, room=0)
    with pytest.raises(WriteError, match=f"cannot write {path}: no space left on device"):
        atomic.write_text(path, "new" * 1000)
    assert path.read_text() == "old"
    _no_temporaries(tmp_path)


def test_a_read_only_file_system_is_named(tmp_path, monkeypatch):
    FakeDisk(monkeypatch, room=0, code=errno.EROFS)
    with pytest.raises(WriteError, match="read-only file system"):
        atomic.write_bytes(tmp_path / "a.bin", b"x")
    _no_temporaries(tmp_path)


def test_a_vanished_folder_is_named_and_not_made_again(tmp_path):
    gone = tmp_path / "run"
    with pytest.raises(WriteError, match=f"the folder {gone} no longer exists"):
        atomic.write_bytes(gone / "checkpoints" / "latest.pt", b"x")
    assert not gone.exists()


def test_a_file_another_process_wrote_is_moved_into_place_whole(tmp_path):
    """``move_into_place`` (a rig evaluation's MCAP, written at its temporary name by a writer process): the new file
    replaces the old one; one that cannot be moved leaves the old one and names it."""
    path = tmp_path / "rig_after.mcap"
    path.write_text("old")
    atomic.temporary(path).write_text("new")
    atomic.move_into_place(atomic.temporary(path), path)
    assert path.read_text() == "new"
    _no_temporaries(tmp_path)
    with pytest.raises(WriteError, match=f"cannot write {path}: "):
        atomic.move_into_place(atomic.temporary(path), path)  # gone (a failed write removed it)
    assert path.read_text() == "new"


# --- training -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("code, cause", [(errno.ENOSPC, "no space left on device"),
                                         (errno.EROFS, "read-only file system")])
def test_training_on_a_disk_that_fills_up_and_resume(tmp_path, monkeypatch, capsys, code, cause):
    run = tmp_path / "r"
    disk = FakeDisk(monkeypatch, room=3, code=code)  # config.yaml and two checkpoints fit
    err = _one_line(capsys, cli(_train(run, "ppo.total_frames=128")), f"{run / 'checkpoints' / 'latest.pt'}: {cause}",
                    f"kept {run / 'checkpoints' / 'latest.pt'} ({2 * FRAMES_PER_BATCH} frames)",
                    f"continue with microbot train --resume {run}")
    assert err.startswith("microbot train: cannot write") and disk.failures >= 1
    _no_temporaries(run)
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ck["state"]["frames"] == 2 * FRAMES_PER_BATCH and not (run / "checkpoints" / "final.pt").exists()
    assert (run / "config.yaml").is_file() and not (run / "summary.json").exists()  # no half-written summary
    disk.free()
    assert cli(["train", "quickstart", *TINY, "ppo.total_frames=128", "--resume", str(run), "--no-eval",
                "--quiet"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["frames"] == 128 and (run / "checkpoints" / "final.pt").is_file()
    assert [h["frames"] for h in summary["history"]][:2] == [16, 32]  # the kept checkpoint's history goes on
    _no_temporaries(run)


def test_a_full_disk_before_the_first_checkpoint(tmp_path, monkeypatch, capsys):
    run = tmp_path / "r"
    FakeDisk(monkeypatch, room=1)  # config.yaml only
    _one_line(capsys, cli(_train(run)), "no checkpoint was complete yet", "start again", "--overwrite")
    _no_temporaries(run)


def test_a_run_folder_that_vanishes_mid_run(tmp_path, monkeypatch, capsys):
    import microbot.apps.training.train as app

    run, real, calls = tmp_path / "r", app.save_atomic, {"n": 0}

    def save(obj, path):
        calls["n"] += 1
        if calls["n"] == 2:
            shutil.rmtree(run)  # an unmounted disk, a cleaned-up scratch folder
        real(obj, path)

    monkeypatch.setattr(app, "save_atomic", save)
    _one_line(capsys, cli(_train(run, "ppo.total_frames=64")), f"the folder {run} no longer exists")
    assert not run.exists()  # not made again, maybe on another disk


def test_a_chain_says_to_resume_the_chain(tmp_path, monkeypatch, capsys):
    chain = tmp_path / "c.yaml"
    chain.write_text("name: c\nchain: [quickstart, quickstart]\n")
    run = tmp_path / "chain"
    # stage 1: config.yaml, latest.pt after each of 2 batches and at the end, final.pt, summary.json; stage 2: its
    # config.yaml and its first checkpoint; then the disk is full
    disk = FakeDisk(monkeypatch, room=8)
    _one_line(capsys, cli(["train", str(chain), *TINY, "--run-dir", str(run), "--no-eval", "--quiet"]),
              f"cannot write {run / '2-quickstart' / 'checkpoints' / 'latest.pt'}", f"({FRAMES_PER_BATCH} frames)",
              f"continue with microbot train {chain} --resume {run}")
    disk.free()
    assert cli(["train", str(chain), *TINY, "--resume", str(run), "--no-eval", "--quiet"]) == 0
    assert (run / "2-quickstart" / "checkpoints" / "final.pt").is_file()


def test_tensorboard_on_a_folder_that_vanishes(tmp_path, capfd):
    """The event writer's thread fails quietly; the next call warns once (or raises with log.required)."""
    lenient = Scalars(tmp_path / "a", required=False)
    lenient.add_scalar("x", 1.0, 0)
    lenient.flush()
    shutil.rmtree(tmp_path / "a")
    with pytest.warns(RuntimeWarning, match=f"TensorBoard scalars turned off: .*the folder {tmp_path / 'a'} no longer"):
        lenient.add_scalar("x", 2.0, 1)
        lenient.flush()
    lenient.add_scalar("x", 3.0, 2)  # off: nothing more, no second warning
    lenient.close()
    strict = Scalars(tmp_path / "b", required=True)
    strict.flush()
    shutil.rmtree(tmp_path / "b")
    strict.add_scalar("x", 1.0, 0)
    with pytest.raises(WriteError, match=f"cannot write TensorBoard scalars to {tmp_path / 'b'}"):
        strict.flush()
    strict.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception in thread" not in err, err


# --- evaluation and reproduce ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("trained") / "r"
    assert cli(_train(run)) == 0
    return run


def test_evaluation_on_a_full_disk(trained, tmp_path, monkeypatch, capsys):
    out = tmp_path / "eval"
    weights = (trained / "checkpoints" / "final.pt").read_bytes()
    disk = FakeDisk(monkeypatch, room=1)  # eval.json; then the first figure fails
    _one_line(capsys, cli(["eval", str(trained), "--out", str(out)]), "distance_over_training.png",
              "no space left on device", f"evaluate again (microbot eval {trained})")
    assert json.loads((out / "eval.json").read_text())["n"] == 2  # the finished file is kept
    assert not (out / "distance_over_training.png").exists()
    _no_temporaries(out)
    assert (trained / "checkpoints" / "final.pt").read_bytes() == weights
    disk.free()  # evaluate again: the folder holds the first attempt's eval.json, replaced on purpose
    assert cli(["eval", str(trained), "--out", str(out), "--overwrite"]) == 0
    assert (out / "time_to_target.png").stat().st_size > 1000


def test_reproduce_on_a_full_disk(tmp_path, monkeypatch, capsys):
    out = tmp_path / "repro"
    args = ["reproduce", "--scale", "smoke", "--out", str(out), "--only", "other_mr"]
    assert cli(args) == 0  # trains the item's tiny run; then the item is redone on a full disk
    (out / "report.md").unlink(), (out / "items" / "other_mr.json").unlink()
    capsys.readouterr()
    disk = FakeDisk(monkeypatch, room=1)  # the item's JSON; the report does not fit
    _one_line(capsys, cli(args), f"cannot write {out / 'report.md'}: no space left on device",
              "run the same command again", progress=True)
    assert (out / "items" / "other_mr.json").is_file() and not (out / "report.md").exists()
    _no_temporaries(out)
    disk.free()
    assert cli(args) == 0
    assert "done before" in capsys.readouterr().err and (out / "report.md").is_file()


def test_reproduce_that_trains_on_a_disk_that_fills_up(tmp_path, monkeypatch, capsys):
    """The run an item trains stops at a full disk, and running the command again resumes it."""
    out = tmp_path / "repro"
    args = ["reproduce", "--scale", "smoke", "--out", str(out), "--only", "other_mr"]
    disk = FakeDisk(monkeypatch, room=2)  # the first stage's config.yaml and first checkpoint
    line = _one_line(capsys, cli(args), "/checkpoints/", ".pt: no space left on device", "frames)",
                     "run the same command again", progress=True)
    assert "--resume" not in line  # reproduce resumes by itself
    stage = next((out / "runs").rglob("latest.pt"))
    frames = load_checkpoint(stage)["state"]["frames"]
    _no_temporaries(out)
    disk.free()
    assert cli(args) == 0
    assert load_checkpoint(stage.parent / "final.pt")["state"]["history"][0]["frames"] <= frames
    assert (out / "report.md").is_file()


# --- a real file system -----------------------------------------------------------------------------------------
def _can_mount(tmp_path: Path) -> bool:
    probe = tmp_path / "probe"
    probe.mkdir()
    try:
        r = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {probe}"],
                           capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


SCRIPT = """
set -u
mount -t tmpfs -o size=16m tmpfs "$D"
"$PY" -m microbot train quickstart $ARGS --run-dir "$D/run" > "$LOG/out1" 2> "$LOG/err1" &
pid=$!
while [ ! -f "$D/run/checkpoints/latest.pt" ] && kill -0 $pid 2>/dev/null; do sleep 0.1; done
dd if=/dev/zero of="$D/filler" bs=64k 2>/dev/null
wait $pid; echo "rc1=$?"
echo "tmp=$(find "$D/run" -name '*.tmp' | wc -l)"
"$PY" -c "from microbot.runs import load_checkpoint as f; print('frames=%d' % f('$D/run')['state']['frames'])"
rm "$D/filler"
"$PY" -m microbot train quickstart $ARGS --resume "$D/run" > "$LOG/out2" 2> "$LOG/err2"; echo "rc2=$?"
"$PY" -c "import json; print('summary=%d' % json.load(open('$D/run/summary.json'))['frames'])"
echo "---err1"; cat "$LOG/err1"; echo "---err2"; tail -3 "$LOG/err2"
"""


@pytest.mark.slow
def test_a_real_disk_that_fills_up_mid_run(tmp_path):
    """Training on a 16 MiB tmpfs that a filler file fills after the first checkpoint: exit 74, one line naming the
    checkpoint, no *.tmp, the kept checkpoint loadable; with the filler gone, --resume finishes the run."""
    if not _can_mount(tmp_path):
        pytest.skip("this machine does not let the test mount a tmpfs (unshare -rm)")
    d, log = tmp_path / "fs", tmp_path / "log"
    d.mkdir(), log.mkdir()
    args = " ".join([*TINY, "log.tensorboard=true", "ppo.total_frames=480", "--no-eval", "--quiet"])
    env = {**os.environ, "D": str(d), "LOG": str(log), "PY": sys.executable, "ARGS": args, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    r = subprocess.run(["unshare", "-rm", "sh", "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=800)
    out = r.stdout
    assert "rc1=74" in out and "tmp=0" in out and "rc2=0" in out and "summary=480" in out, out + r.stderr
    err1 = out.split("---err1", 1)[1].split("---err2", 1)[0].strip().splitlines()
    assert "Traceback" not in out, out
    last = err1[-1]
    assert last.startswith("microbot train: cannot write") and "no space left on device" in last, out
    frames = int(out.split("frames=", 1)[1].split()[0])
    assert 0 < frames < 480 and f"({frames} frames)" in last and "--resume" in last, out


def test_a_killed_runs_temporaries_are_removed_before_it_goes_on_and_its_whole_files_kept(tmp_path):
    """What a SIGKILL can leave (a checkpoint, a result, a rig evaluation's log at their temporary names) goes
    before a run continues; finished files and the training's own MCAP segments stay."""
    from microbot.files.atomic import temporary
    from microbot.runs.space import remove_temporaries

    whole = [tmp_path / "summary.json", tmp_path / "checkpoints" / "latest.pt",
             tmp_path / "rollouts" / "rig_before.mcap", tmp_path / "rollouts" / "train-seg000.mcap"]
    for p in whole:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    left = [temporary(p) for p in whole[:3]]
    for p in left:
        p.write_bytes(b"half")
    assert sorted(remove_temporaries(tmp_path)) == sorted(left)
    assert all(p.is_file() for p in whole) and not any(p.exists() for p in left)
