"""Safe under bad input, faults and preemption: no code runs from a checkpoint, every user error is one line and
exit status 2 with nothing written, a finished run is never overwritten, resume keeps every log segment, a signal
checkpoints and closes the MCAP, a non-finite loss keeps the last good checkpoint."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mcap.reader import make_reader

from microbot.apps.training.train import TrainingDiverged, train
from microbot.commands import main as cli
from microbot.recipes import load_recipe
from microbot.runs import load_checkpoint

TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=32", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
        "log.tensorboard=false", "log.checkpoint_every=1", "log.mcap_every=1"]


class Exploit:
    """Unpickling this runs ``touch <marker>``: what a crafted checkpoint would do to an unsafe loader."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return train(load_recipe("quickstart", TINY), run=tmp_path_factory.mktemp("run"), progress=False)


@pytest.fixture()
def logs(tmp_path, monkeypatch):
    """Runs go under tmp_path/logs; a test asserts nothing was created there."""
    root = tmp_path / "logs"
    monkeypatch.setenv("MICROBOT_LOGS", str(root))
    return root


def _one_line_error(capsys, rc: int, needle: str) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert needle in err and "\n" not in err and "Traceback" not in err, err
    return err


# --- security ------------------------------------------------------------------------------------------------
def test_a_crafted_checkpoint_runs_no_code_anywhere(tmp_path, run_dir, capsys, logs):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"actor": Exploit(marker), "config": {}}, evil)
    assert _one_line_error(capsys, cli(["eval", str(evil)]), "not a readable microbot checkpoint")
    _one_line_error(capsys, cli(["compare", str(evil)]), "not a readable microbot checkpoint")
    _one_line_error(capsys, cli(["sysid", str(evil)]), "not a rollout")
    _one_line_error(capsys, cli(["follow", "traj_spiral", "--policy", str(evil), "--out", str(tmp_path)]),
                    "not a readable")
    _one_line_error(capsys, cli(["train", "quickstart", *TINY, f"init_from={evil}"]), "not a readable")
    resumed = tmp_path / "resumed"
    (resumed / "checkpoints").mkdir(parents=True)
    (resumed / "checkpoints" / "latest.pt").write_bytes(evil.read_bytes())
    _one_line_error(capsys, cli(["train", "quickstart", *TINY, "--resume", str(resumed)]), "not a readable")
    assert not marker.exists() and not logs.exists()


@pytest.mark.parametrize("content, needle", [
    (b"", "not a readable microbot checkpoint"),
    (os.urandom(4096), "not a readable microbot checkpoint"),
    ("truncated", "not a readable microbot checkpoint"),
    ("no config", "not a microbot checkpoint"),
])
def test_bad_checkpoints_are_one_line(tmp_path, run_dir, capsys, content, needle):
    bad = tmp_path / "bad.pt"
    good = (run_dir / "checkpoints" / "final.pt").read_bytes()
    if content == "truncated":
        bad.write_bytes(good[: len(good) // 2])
    elif content == "no config":
        torch.save({"actor": {}}, bad)
    else:
        bad.write_bytes(content)
    _one_line_error(capsys, cli(["eval", str(bad)]), needle)


# --- one line for every user error, before anything is written -------------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (["train", "quickstart", "env.field_model=nowhere"], "env.field_model"),
    (["train", "quickstart", "env.start=ceiling"], "env.start"),
    (["train", "stage1_sim", "env.wall_contacts=false"], "env.wall_contacts=false needs"),
    (["train", "quickstart", "stage.target_distance=0.05"], "stage.target_distance"),
    (["train", "quickstart", "env.i_max=1e9"], "env.i_max must be in (0, 8] A"),
    (["train", "quickstart", "ppo.lr"], "not key=value"),
    (["train", "no_such_recipe"], "not found"),
    (["train", "chain_fast", "stage.max_steps=0"], "command line: stage.max_steps must be >= 1, got 0"),  # preflight
    (["train", "chain_fast", "stage.target_distance=0.05"], "stage 'stage4_fixed_distance'"),  # names its stage
    (["eval", "NOWHERE"], "checkpoint not found"),
])
def test_user_errors_are_one_line_and_write_nothing(capsys, logs, args, needle):
    _one_line_error(capsys, cli(args), needle)
    assert not logs.exists()


def test_chain_errors_are_found_before_the_first_stage_runs(tmp_path, capsys, logs):
    chain = tmp_path / "c.yaml"
    chain.write_text("name: c\nchain: [quickstart, no_such_stage]\n")
    _one_line_error(capsys, cli(["train", str(chain), *TINY]), "no_such_stage")
    chain.write_text("name: c\nchain: [quickstart, stage4_fixed_distance]\n"
                     "stage_overrides:\n  stage4_fixed_distance: [stage.target_distance=0.5]\n")
    _one_line_error(capsys, cli(["train", str(chain), *TINY]), "stage 'stage4_fixed_distance'")
    assert not logs.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_device_that_is_not_there(run_dir, capsys, logs):
    _one_line_error(capsys, cli(["train", "quickstart", *TINY, "env.device=cuda"]), "no CUDA device")
    _one_line_error(capsys, cli(["eval", str(run_dir), "--device", "cuda:7"]), "cuda:7")
    _one_line_error(capsys, cli(["eval", str(run_dir), "--device", "tpu"]), "tpu")
    _one_line_error(capsys, cli(["eval", str(run_dir), "eval.n=0"]), "eval.n")
    assert not logs.exists()


def test_logs_folder_that_is_a_file(tmp_path, capsys, monkeypatch):
    f = tmp_path / "afile"
    f.write_text("x")
    monkeypatch.setenv("MICROBOT_LOGS", str(f))
    _one_line_error(capsys, cli(["train", "quickstart", *TINY]), "MICROBOT_LOGS")


def test_resume_with_another_observation_is_refused(run_dir, capsys):
    before = (run_dir / "config.yaml").read_text()
    _one_line_error(capsys, cli(["train", "quickstart", *TINY, "env.obs.terms=[mr_pos,target_pos,velocity]",
                                 "--resume", str(run_dir)]), "policy observation")
    assert (run_dir / "config.yaml").read_text() == before


def test_output_folders_that_do_not_exist(tmp_path, capsys):
    _one_line_error(capsys, cli(["rig", "calibrate", "--cameras", "a", "b", "--out", str(tmp_path / "no" / "c.json")]),
                    "does not exist")


@pytest.mark.parametrize("content", [b"", os.urandom(64), b'{"json": true}', b"\x89MCAP"])
def test_replay_of_a_file_that_is_not_mcap(tmp_path, capsys, content):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    rc = cli(["replay", str(p)])
    out = capsys.readouterr()
    assert rc == 2 and "not an MCAP file" in out.out + out.err and "Traceback" not in out.out + out.err


# --- run data is never lost -------------------------------------------------------------------------------------
def test_a_finished_run_is_not_replaced_without_overwrite(tmp_path, capsys):
    run = tmp_path / "r"
    assert cli(["train", "quickstart", *TINY, "--run-dir", str(run), "--no-eval", "--quiet"]) == 0
    capsys.readouterr()
    weights = (run / "checkpoints" / "final.pt").read_bytes()
    _one_line_error(capsys, cli(["train", "quickstart", *TINY, "--run-dir", str(run), "--quiet"]), "--overwrite")
    assert (run / "checkpoints" / "final.pt").read_bytes() == weights
    (run / "eval.json").write_text("{}")
    assert cli(["train", "quickstart", *TINY, "seed=1", "--run-dir", str(run), "--overwrite", "--no-eval",
                "--quiet"]) == 0
    assert not (run / "eval.json").exists()  # the old evaluation does not sit beside the new weights


def _files(folder: Path) -> dict[Path, tuple[bytes, int]]:
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_finished_run_refuses_resume_and_changes_nothing(tmp_path, capsys):
    """``--resume`` of a finished run: one line, exit 2, every file byte for byte and its mtime as it was (no new
    log segment, no TensorBoard file, no rewritten checkpoint or evaluation). Overrides may follow ``--resume RUN``;
    with more frames asked for, the run goes on."""
    run = tmp_path / "r"
    assert cli(["train", "quickstart", *TINY, "--run-dir", str(run), "--quiet"]) == 0
    capsys.readouterr()
    before = _files(run)
    _one_line_error(capsys, cli(["train", "quickstart", "--resume", str(run), *TINY, "--quiet"]),
                    f"--resume {run}: the run is finished (32 of ppo.total_frames=32 frames)")
    assert _files(run) == before
    assert cli(["train", "quickstart", "--resume", str(run), *TINY, "ppo.total_frames=64", "--no-eval",
                "--quiet"]) == 0
    assert json.loads((run / "summary.json").read_text())["frames"] == 64


def test_resume_without_a_recipe_goes_on_with_the_runs_own_settings(tmp_path):
    run, other = tmp_path / "r", tmp_path / "other"
    assert cli(["train", "quickstart", *TINY, "seed=3", "ppo.lr=3e-4", "ppo.total_frames=64", "--run-dir", str(run),
                "--no-eval", "--quiet"]) == 0
    shutil.copytree(run, other)
    assert cli(["train", "--resume", str(run), "ppo.total_frames=96", "--no-eval", "--quiet"]) == 0
    cfg = load_checkpoint(run / "checkpoints" / "final.pt")["config"]
    assert (cfg["seed"], cfg["ppo"]["lr"], cfg["ppo"]["total_frames"]) == (3, 3e-4, 96)
    assert json.loads((run / "summary.json").read_text())["frames"] == 96
    with pytest.warns(UserWarning, match=r"changes ppo\.lr, ppo\.total_frames, seed from the run's own config"):
        train(load_recipe("quickstart", [*TINY, "ppo.total_frames=96"]), run=other, resume=True, progress=False)


def test_train_without_a_recipe_needs_resume_and_a_run_with_its_config(tmp_path, capsys):
    assert cli(["train", "--no-eval"]) == 2
    assert "train needs a recipe" in capsys.readouterr().err
    (tmp_path / "chain" / "checkpoints").mkdir(parents=True)
    assert cli(["train", "--resume", str(tmp_path / "chain")]) == 2
    assert "no config.yaml there" in capsys.readouterr().err and not (tmp_path / "chain" / "config.yaml").exists()


def test_resume_keeps_every_log_segment_and_the_wall_time(tmp_path):
    run = train(load_recipe("quickstart", TINY), run=tmp_path / "r", progress=False)
    first = sorted(p.name for p in (run / "rollouts").glob("train*.mcap"))
    size = (run / "rollouts" / "train.mcap").stat().st_size
    wall = json.loads((run / "summary.json").read_text())["wall_s"]
    train(load_recipe("quickstart", [*TINY, "ppo.total_frames=64"]), run=run, resume=True, progress=False)
    after = sorted(p.name for p in (run / "rollouts").glob("train*.mcap"))
    assert first == ["train.mcap"] and after == ["train-seg001.mcap", "train.mcap"]
    assert (run / "rollouts" / "train.mcap").stat().st_size == size  # the earlier episodes are still there
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 64 and s["wall_s"] > wall and load_checkpoint(run)["state"]["segments"] == 2


def test_a_signal_checkpoints_closes_the_log_and_resume_continues(tmp_path):
    run = tmp_path / "r"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    long = [*TINY, "ppo.total_frames=100000"]
    p = subprocess.Popen([sys.executable, "-m", "microbot", "train", "quickstart", *long, "--run-dir", str(run),
                          "--quiet", "--no-eval"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (run / "checkpoints" / "latest.pt").is_file():
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read() if p.poll() is not None else ""
            time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=300)
    finally:
        p.kill()
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "--resume" in err and "Traceback" not in err
    s = json.loads((run / "summary.json").read_text())
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert s["interrupted"] and s["frames"] == ck["state"]["frames"] > 0
    assert not (run / "checkpoints" / "final.pt").exists()
    with open(run / "rollouts" / "train.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None  # closed with its index, not only streamable
    frames = ck["state"]["frames"]
    train(load_recipe("quickstart", [*TINY, f"ppo.total_frames={frames + 32}"]), run=run, resume=True,
          progress=False)
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == frames + 32 and not s["interrupted"] and (run / "checkpoints" / "final.pt").is_file()


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    import microbot.apps.training.train as app

    real, calls = app.learn, {"n": 0}

    def diverging(batch, gae, update, p):
        calls["n"] += 1
        out = real(batch, gae, update, p)
        return {**out, "loss_objective": float("nan")} if calls["n"] == 2 else out

    monkeypatch.setattr(app, "learn", diverging)
    run = tmp_path / "r"
    with pytest.raises(TrainingDiverged, match="non-finite loss"):
        train(load_recipe("quickstart", TINY), run=run, progress=False)
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ck["state"]["batches"] == 1 and not (run / "checkpoints" / "final.pt").exists()
    assert all(torch.isfinite(v).all() for v in ck["actor"].values())


def test_the_virtual_rig_runs_as_a_background_job_without_stdin():
    """`microbot rig virtual --commands none` reads no stdin (at EOF for a background job or a service) and stops
    only on a signal; with the default (stdin) an EOF on stdin stops it."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "microbot", "rig", "virtual", "--commands", "none"], env=env,
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(p.stdout.readline())
        assert info["port"].startswith("/dev/") and len(info["cameras"]) == 2
        time.sleep(2.0)
        assert p.poll() is None  # still serving with stdin at EOF
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=60) == 0
    finally:
        p.kill()
