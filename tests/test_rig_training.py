"""Training on the (virtual) rig, as safety code: a run on a lock-step virtual rig started apart from the trainer
(``rig virtual --clock virtual --control``), stopped by SIGTERM and then SIGKILL mid-episode and resumed each time.

Checked after each stop: the coil driver's output falls to 0 A at once (SIGTERM: the host commands it; SIGKILL: the
firmware's watchdog, the host being dead), the checkpoint loads, frames are counted once over all three parts, and
every part's MCAP log reads back (the killed part's closed by its writer process). Also: a lost MR that homing cannot
find stops the run with one line (exit 75) and a checkpoint; the virtual clock is deterministic; the plant's coil
lag is the first-order lag with dead time it says."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from microbot.commands import main as cli_main
from microbot.logging.replay import summarize
from microbot.runs import load_checkpoint, load_policy
from microbot.virtual_rig.link import VirtualRigProcess
from microbot.virtual_rig.plant import IDEAL, CoilLag, PlantConfig, load_plant

FLOOR_Z = -0.0048
TINY = ["stage.max_steps=5", "ppo.rollout_steps=10", "ppo.minibatch_size=10", "ppo.epochs=1", "ppo.total_frames=60",
        "ppo.critic_warmup_frames=20", "rig.warmup_worlds=2", "rig.eval_before=false", "eval.n=1", "eval.steps=5",
        "log.tensorboard=false", "seed=0"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = VirtualRigProcess(["--clock", "virtual", "--control", "127.0.0.1:0"])
    try:
        r.calibration = tmp_path_factory.mktemp("rig") / "cal.json"  # fitted once, as on a real rig
        assert cli_main(["rig", "calibrate", "--cameras", *r.cameras, "--out", str(r.calibration)]) == 0
        yield r
    finally:
        r.close()


def _trainer(rig, run: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "microbot", "train", "rig/rig_stage4_fixed_distance", *TINY,
                             "--rig", rig.port, "--cameras", *rig.cameras, "--rig-control", rig.control,
                             "--calibration", str(rig.calibration), "--quiet", "--no-eval", *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _batches(run: Path) -> int:
    try:
        return load_checkpoint(run / "checkpoints" / "latest.pt")["state"]["batches"]
    except Exception:  # not written yet (or being replaced)
        return 0


def _stop_mid_episode(rig, p: subprocess.Popen, run: Path, sig: int, after_batches: int) -> float:
    """Wait for ``after_batches`` checkpointed batches, then for the coils to be driven, then send ``sig``;
    returns the time of the signal."""
    deadline = time.monotonic() + 400
    while _batches(run) < after_batches:
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1][-3000:]
        time.sleep(0.1)
    while not np.abs(rig.state()["driver_currents"]).max() > 0.05:  # mid-episode (or homing): coils on
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1][-3000:]
    t = time.monotonic()
    p.send_signal(sig)
    return t


def _zero_within(rig, t0: float, limit_s: float) -> float:
    """Seconds after ``t0`` when every coil of the driver read 0 A; then it must stay there for 0.5 s."""
    while True:
        cur = np.abs(rig.state()["driver_currents"]).max()
        now = time.monotonic()
        if cur < 1e-3:
            break
        assert now - t0 < limit_s, f"coils still at {cur:.2f} A {now - t0:.2f} s after the stop"
    at = now - t0
    end = now + 0.5
    while time.monotonic() < end:
        assert np.abs(rig.state()["driver_currents"]).max() < 1e-3
    return at


def test_a_rig_run_stopped_twice_mid_episode_resumes_with_every_frame_counted_once(rig, tmp_path):
    run = tmp_path / "r"
    p = _trainer(rig, run, "--run-dir", str(run))
    t = _stop_mid_episode(rig, p, run, signal.SIGTERM, after_batches=1)
    assert _zero_within(rig, t, 2.0) < 2.0  # the host switches them off itself
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "stopped by SIGTERM" in err and f"--resume {run}" in err and "Traceback" not in err
    first = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["interrupted"] and summary["frames"] == first["frames"] > 0 and summary["rig"]["periods"] > 0

    p = _trainer(rig, run, "--resume", str(run))
    t = _stop_mid_episode(rig, p, run, signal.SIGKILL, after_batches=first["batches"] + 1)
    p.wait(timeout=30)
    assert _zero_within(rig, t, 0.5) < 0.5  # the host is dead: the firmware's 50 ms watchdog ramps them down
    second = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    assert second["frames"] > first["frames"] and second["rig"]["periods"] > first["rig"]["periods"]

    p = _trainer(rig, run, "--resume", str(run))
    _, err = p.communicate(timeout=400)
    assert p.returncode == 0, err[-3000:]
    s = json.loads((run / "summary.json").read_text())
    frames = [h["frames"] for h in s["history"]]
    assert s["frames"] == 60 and frames == list(range(10, 61, 10)), frames  # the killed partial batch is not in
    assert not s["interrupted"] and s["resumes"]
    assert load_policy(run).observation.layout() == load_policy("zoo:chain_fast-s0").observation.layout()
    segments = sorted((run / "rollouts").glob("train*.mcap"))
    assert [q.name for q in segments] == ["train-seg001.mcap", "train-seg002.mcap", "train.mcap"]
    for q in segments:  # every part reads back whole, the killed one closed by its writer process
        part = summarize([q])
        assert part.complete and part.messages > 0 and part.ended(), q.name


def test_a_lost_mr_that_homing_cannot_find_stops_the_run_with_a_checkpoint(rig, tmp_path):
    run = tmp_path / "r"
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    p = _trainer(rig, run, "--run-dir", str(run), "ppo.total_frames=1000")
    try:
        deadline = time.monotonic() + 400
        while _batches(run) < 1:
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()[1][-3000:]
            time.sleep(0.1)
        rig.command("mr hide")  # an occlusion that does not clear: the episode halts, homing finds nothing
        _, err = p.communicate(timeout=300)
    finally:
        p.kill()
        rig.command("mr show")
    lines = [x for x in err.strip().splitlines() if x.startswith("microbot train:")]
    assert p.returncode == 75, err[-3000:]
    assert len(lines) == 1 and "rig stopped" in lines[0] and "MR" in lines[0] and "--resume" in lines[0]
    assert "Traceback" not in err
    assert np.abs(rig.state()["driver_currents"]).max() < 1e-3
    assert load_checkpoint(run / "checkpoints" / "latest.pt")["state"]["batches"] >= 1


def test_the_virtual_clock_is_deterministic_and_lags_the_coils_as_configured(tmp_path):
    plant = load_plant("ideal", coil_tau_s=0.02, command_delay_s=0.01)
    runs = []
    for _ in range(2):
        with VirtualRigProcess(["--clock", "virtual", "--plant", "ideal", "--coil-tau-s", "0.02",
                                "--command-delay-s", "0.01"]) as r:
            from microbot.hw.driver import CoilDriver

            with CoilDriver(r.port, max_current=8.0) as drv:
                r.command(f"place 0 0 {FLOOR_Z} 1 0 0")
                amps = np.array([2.0, -1.0, 0.5, 0.0, 1.5, -2.0, 0.0, 1.0])
                drv.set_currents(amps)
                time.sleep(0.01)  # the emulator's 1 ms ticks (tau 0.1 ms on a virtual clock): settled
                got = [np.array(r.advance(0.01)["position"]) for _ in range(10)]
                plant_now = np.array(r.state()["currents"])
            runs.append(np.stack(got))
    assert np.array_equal(runs[0], runs[1])  # the same commands give the same world, whatever the load
    lag = CoilLag(plant, 0.01)
    for _ in range(10):
        lag.step(amps)
    expected = amps * (1 - math.exp(-0.09 / 0.02))  # 1 step of dead time, then 9 steps of the lag
    assert np.allclose(plant_now, expected, atol=2e-3), (plant_now, expected)  # the protocol's mA steps
    assert np.allclose(lag.current, expected, rtol=1e-9)


def test_plant_settings_are_checked_and_the_ideal_plant_is_the_training_sim(tmp_path):
    assert IDEAL.moment_scale == IDEAL.drag_scale == 1 and not IDEAL.gains().std()
    g = PlantConfig(seed=3).gains()
    assert g.shape == (8,) and 0 < g.std() < 0.2 and np.array_equal(g, PlantConfig(seed=3).gains())
    with pytest.raises(ValueError, match="moment_scale"):
        PlantConfig(moment_scale=0)
    with pytest.raises(ValueError, match="coil_gains"):
        PlantConfig(coil_gains=(1.0, 2.0))
    bad = tmp_path / "p.yaml"
    bad.write_text("moment_scael: 0.9\n")
    with pytest.raises(ValueError, match="unknown key.*moment_scael"):
        load_plant(bad)
    good = tmp_path / "q.yaml"
    good.write_text("moment_scale: 0.9\ncoil_gains: [1, 1, 1, 1, 1, 1, 1, 1.1]\n")
    p = load_plant(good, drag_scale=1.5)
    assert p.moment_scale == 0.9 and p.drag_scale == 1.5 and p.gains()[-1] == pytest.approx(1.1)


def test_the_plants_coil_geometry_moves_the_field_by_what_its_tolerance_allows():
    from microbot.magnetics import load_field_model
    from microbot.virtual_rig.plant import plant_field_model

    pts = torch.tensor([[0.0, 0.0, 0.0], [0.005, -0.004, -0.002]])
    nominal = load_field_model("paper").field(pts)
    same = plant_field_model(IDEAL).field(pts)
    moved = plant_field_model(load_plant("realistic")).field(pts)
    assert torch.equal(same, nominal)
    rel = ((moved - nominal).norm(dim=1) / nominal.norm(dim=1)).max()
    assert 1e-3 < float(rel) < 0.1  # 0.5 mm / 0.5 deg on coils ~90 mm away: percent, not tens of percent


def test_eval_on_the_rig_reports_the_true_error_and_logs_the_episodes(rig, tmp_path):
    from microbot.sim import MRParams

    mr = MRParams()
    out = tmp_path / "e"
    common = ["--rig", rig.port, "--cameras", *rig.cameras, "--rig-control", rig.control,
              "--calibration", str(rig.calibration)]
    assert cli_main(["eval", "zoo:chain_fast-s0", "eval.n=3", *common, "--out", str(out)]) == 0
    r = json.loads((out / "rig_eval.json").read_text())
    assert r["n"] == 3 and r["final_true_um"]["n"] == 3 and r["sim_same_targets_um"]["n"] == 3
    assert r["tracker"]["all"]["rms_3d_um"] < 20 and r["rig_periods"] >= 3 * 20 and r["compensated_with"] is None
    log = summarize([out / "rollouts" / "rig_eval.mcap"])
    assert log.complete and len(log.ended()) == 3
    fit = tmp_path / "sysid.json"  # the nominal MR's model, as sysid would write it, with a loop delay of 1.1
    fit.write_text(json.dumps({"alpha": mr.moment, "beta": mr.buoyancy - mr.weight, "field_gain": [1.0] * 8,
                               "samples": 1000, "residual_rel": 0.33,
                               "extra": {"latency_steps": 1.1}}))
    assert cli_main(["eval", "zoo:chain_fast-s0", "eval.n=2", *common, "--compensate", str(fit), "--out",
                     str(tmp_path / "c")]) == 0
    assert json.loads((tmp_path / "c" / "rig_eval.json").read_text())["compensated_with"] == str(fit)
    assert cli_main(["eval", "zoo:chain_fast-s0", "--compensate", str(fit)]) == 2  # it needs a rig


def test_the_compensation_path_alone_reuses_what_it_measured(tmp_path):
    """benchmarks/rig_training.py --compensation-only: the policy on the rig, sysid on that log, the compensated run;
    a second call measures nothing again (resumable) and returns the same row."""
    from microbot.apps.rig.compare import compensate_seed, table

    tiny = ["eval.n=2", "eval.steps=6"]
    row = compensate_seed(tmp_path, 0, "zoo:chain_fast-s0", tiny)
    before = tmp_path / "before-s0" / "rig_eval.json"
    assert before.is_file() and row["before_um"]["n"] == 2 and row["clock"] == "virtual"
    assert row["rig_trained_um"] is None and row["sysid_retrained_um"] is None
    fitted = (tmp_path / "sysid-s0" / "sysid.json").is_file()
    assert fitted != (row["sysid_error"] is not None)  # fitted, or the row says why not
    # a fit from 2 episodes of 6 steps rests on too little to compensate with (preflight.check_compensation)
    assert (row["sysid_compensated_um"] is not None) == (fitted and not row["compensation_refused"])
    assert not fitted or "transitions, fewer than the 200" in row["compensation_refused"]
    stamp = before.stat().st_mtime_ns
    assert compensate_seed(tmp_path, 0, "zoo:chain_fast-s0", tiny) == row
    assert before.stat().st_mtime_ns == stamp
    text = table([row])
    assert "| fine-tuned on the rig | not run | - |" in text and "delay compensation" in text


def test_an_off_policy_learner_on_the_rig_learns_between_whole_episodes_with_the_coils_off(tmp_path, monkeypatch):
    """``rig/rig_offpolicy`` (TD3+BC, RLPD-style) on a lock-step virtual rig: the prior is filled and the critics
    pretrained in the sim before the first rig episode; each batch is one whole episode; every gradient step comes
    after the coils were switched off; the rig's counters and the prior's pretraining are in summary.json, and the
    trained actor loads as any policy."""
    from microbot.apps.rig.compare import VIRTUAL
    from microbot.apps.rig.train import train_on_rig
    from microbot.apps.rig_session import RigSession
    from microbot.apps.training.offpolicy import Learner
    from microbot.recipes import load_recipe

    events: list[str] = []
    after, learn, fill = RigSession.after_batch, Learner.learn, Learner.fill_prior

    def spy_after(self, counters, batch):
        events.append("pause")
        return after(self, counters, batch)

    def spy_learn(self, steps, first, critic_only=False):
        events.append("learn")
        return learn(self, steps, first, critic_only)

    def spy_fill(self, env, report=print, stop=None):
        events.append("prior")
        return fill(self, env, report, stop)

    monkeypatch.setattr(RigSession, "after_batch", spy_after)
    monkeypatch.setattr(Learner, "learn", spy_learn)
    monkeypatch.setattr(Learner, "fill_prior", spy_fill)
    cfg = load_recipe("rig/rig_offpolicy", [
        "stage.max_steps=5", "offpolicy.steps_per_batch=5", "offpolicy.total_frames=15", "offpolicy.prior_frames=20",
        "offpolicy.prior_worlds=2", "offpolicy.critic_pretrain_steps=4", "offpolicy.batch_size=8",
        "rig.eval_before=false", "log.tensorboard=false", "eval.n=1", "eval.steps=5"])
    run = train_on_rig(cfg, VIRTUAL, run=tmp_path / "r", progress=False, evaluate=False)
    assert events == ["prior", "pause", "learn", "pause", "learn", "pause", "learn"]
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 15 and [h["frames"] for h in s["history"]] == [5, 10, 15]
    assert s["history"][-1]["grad_steps"] == 15 and s["rig"]["episodes"] == 3
    assert s["critic_pretrain"]["steps"] == 4 and math.isfinite(s["critic_pretrain"]["loss_qvalue"])
    assert load_policy(run).config.algo == "td3bc"


def _rig_log_topics(path: Path) -> tuple[dict, int]:
    """The topics of a rig evaluation's MCAP (whole: index, summary; checked) and its ended episodes."""
    from microbot.logging.check import check_file
    from microbot.logging.schemas import mr_tracked_frame

    run = summarize([path])
    assert run.complete, path
    rep = check_file(path, keep=True)
    assert all(mr_tracked_frame(0) in {tf.child_frame_id for tf in m.transforms} for _, m in rep.decoded["/tf"])
    return dict(rep.by_topic), len(run.ended())


def test_the_trained_policys_rig_evaluation_is_logged_as_the_starting_policys_and_replaced_whole(rig, tmp_path,
                                                                                                monkeypatch):
    """``train --rig``'s evaluation after training logs its episodes (``rollouts/rig_after.mcap``) as the one before
    does (``rig_before.mcap``: both camera views, the tracked MR), each named in rig_eval.json and in the line that
    starts it. A signal in the evaluation after training closes its log whole (the episodes so far); the ``--resume``
    that evaluates again replaces it whole: the old file stays under the name until the new one is closed."""
    import microbot.apps.rig.train as rig_train
    from microbot.apps.rig_session import RigSignalled, RigSpec
    from microbot.logging.schemas import camera_topic
    from microbot.recipes import load_recipe

    def stray(signum, frame):  # SIGTERM's default would end pytest itself
        raise AssertionError("SIGTERM reached no handler of the rig session")

    previous = signal.signal(signal.SIGTERM, stray)
    tiny = [o for o in TINY if not o.startswith(("rig.eval_before=", "eval.n=", "ppo.total_frames="))]
    cfg = load_recipe("rig/rig_stage4_fixed_distance", [*tiny, "ppo.total_frames=20", "rig.eval_before=true",
                                                        "eval.n=2", "log.rig_camera_every=2"])
    spec = RigSpec(rig.port, cameras=rig.cameras, calibration=str(rig.calibration), control=rig.control)
    run = tmp_path / "r"
    rollouts, after = run / "rollouts", run / "rollouts" / "rig_after.mcap"
    told: list[str] = []
    try:
        rig_train.train_on_rig(cfg, spec, run=run, progress=False, log=told.append)
        r = json.loads((run / "rig_eval.json").read_text())
        assert r["before"]["mcap"] == "rollouts/rig_before.mcap" and r["after"]["mcap"] == "rollouts/rig_after.mcap"
        assert any(x.startswith("rig: evaluating the trained policy") and str(after) in x for x in told), told
        assert any(x.startswith("rig: evaluating the starting policy") and str(rollouts / "rig_before.mcap") in x
                   for x in told), told
        topics, episodes = _rig_log_topics(after)
        first, n = _rig_log_topics(rollouts / "rig_before.mcap")
        assert episodes == n == 2 and set(topics) == set(first), (sorted(topics), sorted(first))
        assert all(topics[camera_topic(0, v)] >= 2 for v in ("top", "side")), topics
        assert sorted(p.name for p in rollouts.iterdir() if not p.name.startswith("train")) == \
            ["rig_after.mcap", "rig_before.mcap"]  # no temporary file left

        # the evaluation after training again (--resume of a trained run without it), stopped by SIGTERM in it
        real = rig_train.evaluate_on_rig
        seen = {}

        def watched(source, env, mcap=None, signal_after=None, **kw):
            inode = after.stat().st_ino
            log = mcap.log

            def logged(td):
                log(td)
                assert after.stat().st_ino == inode and summarize([after]).complete  # the old file, whole
                assert mcap.base_path != after
                seen["logged"] = seen.get("logged", 0) + 1
                if seen["logged"] == signal_after:
                    os.kill(os.getpid(), signal.SIGTERM)

            mcap.log = logged
            return real(source, env, mcap=mcap, **kw)

        (run / "rig_eval.json").unlink()
        monkeypatch.setattr(rig_train, "evaluate_on_rig", lambda *a, **k: watched(*a, signal_after=1, **k))
        with pytest.raises(RigSignalled, match="stopped by SIGTERM"):
            rig_train.train_on_rig(cfg, spec, run=run, resume=True, progress=False, log=told.append)
        assert seen["logged"] == 1 and not (run / "rig_eval.json").exists()
        assert _rig_log_topics(after)[1] == 1  # the stopped evaluation's episode, its file whole
        assert not list(rollouts.glob("*.tmp"))

        monkeypatch.setattr(rig_train, "evaluate_on_rig", lambda *a, **k: watched(*a, **k))
        rig_train.train_on_rig(cfg, spec, run=run, resume=True, progress=False, log=told.append)
        assert seen["logged"] == 3 and _rig_log_topics(after)[1] == 2 and not list(rollouts.glob("*.tmp"))
        assert json.loads((run / "rig_eval.json").read_text())["after"]["mcap"] == "rollouts/rig_after.mcap"
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_rig_run_whose_critic_sees_the_plant_starts_from_a_zoo_policy_without_a_critic(tmp_path):
    """``env.obs.critic_terms=[plant]`` on a (virtual) rig from a zoo policy, which holds no critic: a fresh critic
    over the policy's 9 inputs and the plant's 11 (zeros on the rig and in the nominal warm-up sim) is warmed up in
    the sim and trained between the rig's episodes; the actor stays the policy's 9 inputs wide."""
    from microbot.apps.rig.compare import VIRTUAL
    from microbot.apps.rig.train import train_on_rig
    from microbot.recipes import load_recipe

    cfg = load_recipe("rig/rig_stage4_fixed_distance", [*TINY, "ppo.total_frames=20", "env.obs.critic_terms=[plant]"])
    run = train_on_rig(cfg, VIRTUAL, run=tmp_path / "r", progress=False, evaluate=False)
    ck = load_checkpoint(run)
    first = [next(v for v in ck[k].values() if v.ndim == 2) for k in ("actor", "critic")]
    assert first[0].shape[1] == 9 and first[1].shape[1] == 20
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 20 and s["critic_warmup"]["frames"] >= 20
