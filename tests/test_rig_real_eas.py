"""RealEAS against the virtual rig (real processes: emulated firmware on a pty, MJPEG cameras on loopback, one
CPU sim world): spec equality with SimEAS, tracking vs the sim's truth, an episode of random actions, ROI exit ->
currents off -> recovery, operator fallback, PID to a target, camera loss -> safe stop; `microbot rig calibrate`.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch

from microbot.commands import main as cli_main
from microbot.envs.real_eas import RealEASConfig, RecoveryFailed, RigSafeStop
from microbot.runs import make_pid
from microbot.task import open_rig, with_observation
from microbot.virtual_rig.link import VirtualRigProcess
from microbot.vision.calibration import RigCalibration

FLOOR_Z = -0.0048  # MR lying on the floor (-5 mm) with its 0.2 mm radius
# a shared 2-core CI box stalls processes for a few 100 ms at times: a camera counts as lost after 1 s here
CFG = RealEASConfig(lost_wait_s=0.4, max_frame_age_s=1.0)


@pytest.fixture(scope="module")
def rig():
    r = VirtualRigProcess()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(scope="module")
def calibration(rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("rig") / "cal.yaml"
    assert cli_main(["rig", "calibrate", "--cameras", *rig.cameras, "--out", str(out)]) == 0
    return out


@pytest.fixture()
def env(rig, calibration):  # one host per serial port at a time, as on hardware: each test opens and closes its own
    e = open_rig(rig.port, rig.cameras, calibration, seed=0, config=CFG)
    try:
        yield e
    finally:
        e.close()


def _wait_currents(rig, expected, timeout=1.0):
    end = time.monotonic() + timeout
    while True:
        cur = np.array(rig.state()["currents"])
        if np.allclose(cur, expected, atol=0.05) or time.monotonic() > end:
            return cur
        time.sleep(0.02)


def test_calibrate_cli_fits_the_virtual_cameras(calibration):
    cal = RigCalibration.load(calibration)
    ideal = RigCalibration.ideal()  # what the virtual rig renders with
    pts = np.array([[0.0, 0.0], [0.009, -0.009], [-0.004, 0.0045]])
    for view in ("top", "side"):
        assert cal.views[view].residual_px < 0.2
        err = np.abs(cal.views[view].to_pixel(pts) - ideal.views[view].to_pixel(pts)).max()
        assert err < 0.3, (view, err)


def test_virtual_rig_refuses_bad_commands(rig):
    with pytest.raises(RuntimeError, match="unknown command"):
        rig.command("teleport 0 0 0")
    with pytest.raises(RuntimeError, match="finite"):
        rig.command("place nan 0 0")
    assert rig.alive() and rig.state()["cameras"] == {"top": True, "side": True}


def test_spec_equals_simeas(env):
    from microbot.envs import SimEAS

    sim = SimEAS(1)
    assert env.observation_spec == sim.observation_spec
    assert env.action_spec == sim.action_spec
    assert env.reward_spec == sim.reward_spec
    assert env.full_done_spec == sim.full_done_spec
    assert set(env.observation_spec.keys()) == set(sim.observation_spec.keys())
    # targets are drawn in one region on the rig and in the sim: the ROI above the floor plus the MR's radius
    assert torch.allclose(env.target_region.low(), sim.target_region.low(), atol=1e-9)
    assert torch.allclose(env.target_region.high(), sim.target_region.high(), atol=1e-9)
    with pytest.raises(ValueError, match="mr_radius"):
        RealEASConfig(mr_radius=0.0)


def test_tracked_position_matches_the_sims_truth(env, rig):
    rig.command(f"place 0.001 -0.0015 {FLOOR_Z} 0 1 0")
    time.sleep(0.15)
    td = env.reset()  # already in the start region: no homing
    truth = np.array(rig.state()["position"])
    assert np.abs(td["mr_pos"][0].numpy() - truth).max() < 1e-4  # 0.1 mm = ~3 px
    assert not td["out_of_roi"].item() and not td["done"].item()
    assert torch.equal(td["mr_pos_observed"], td["mr_pos"])  # the track is what a policy sees


def test_episode_of_random_actions(env, rig):
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    env.reset()
    n0 = len(env.stats.period)
    r = env.rollout(20, break_when_any_done=False)
    assert r.batch_size == torch.Size([1, 20])
    for key, shape in {"mr_pos_observed": 3, "mr_pos": 3, "currents": 8, "field": 3, "mr_axis": 3}.items():
        assert r["next", key].shape == (1, 20, shape) and torch.isfinite(r["next", key]).all()
    # every step drives what it was told (a halt ends the episode; rollout's auto-reset recovers and goes on)
    assert torch.allclose(r["next", "currents"][0], r["action"][0] * 8.0, atol=1e-4)
    # the field at the MR is the model's B for the commanded currents, and the axis follows it
    b = r["next", "field"][0]
    assert (b.norm(dim=-1) > 1e-4).all()
    assert torch.allclose(r["next", "mr_axis"][0], b / b.norm(dim=-1, keepdim=True), atol=1e-5)
    period = np.array(env.stats.period[n0:])
    assert abs(np.median(period) - 0.05) < 0.005  # the fixed-rate loop holds 20 Hz


def test_roi_exit_turns_currents_off_then_recovery_homes(env, rig):
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    td = env.reset()
    td["action"] = torch.full((1, 8), 0.05)
    td = env.step(td)["next"]
    assert not td["done"].item(), env.events[-1:]
    assert np.allclose(_wait_currents(rig, 0.4), 0.4, atol=0.05)  # the emulated firmware drives what we command
    rig.command(f"place 0.0115 0.001 {FLOOR_Z} 1 0 0")  # knocked out of the ROI (x > 10 mm)
    time.sleep(0.15)
    td["action"] = torch.full((1, 8), 0.05)
    out = env.step(td)["next"]
    assert out["out_of_roi"].item() and out["terminated"].item() and out["done"].item()
    assert torch.allclose(out["currents"], torch.full((1, 8), 0.4))  # what flowed during that period ...
    assert np.allclose(_wait_currents(rig, 0.0), 0.0, atol=0.05)  # ... and then the coils are off
    out["action"] = torch.full((1, 8), 0.5)  # a halted episode ignores actions
    assert (env.step(out)["next", "currents"] == 0).all()
    t0 = time.monotonic()
    td = env.reset()  # automatic recovery first
    assert time.monotonic() - t0 < env.cfg.recovery_timeout_s + 1
    assert env.in_start_region(td["mr_pos"][0].numpy()) and env.in_start_region(np.array(rig.state()["position"]))
    assert any("recovered" in e for _, e in env.events) and not td["done"].item()


def test_a_stalled_loop_lets_the_firmware_switch_the_coils_off(env, rig):
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    td = env.reset()
    td["action"] = torch.full((1, 8), -0.2)
    td = env.step(td)["next"]
    assert np.allclose(_wait_currents(rig, -1.6), -1.6, atol=0.05)
    time.sleep(env.cfg.hold_s + 0.3)  # nobody steps: the heartbeat stops, the 50 ms watchdog ramps to 0 A
    assert np.allclose(np.array(rig.state()["currents"]), 0.0, atol=0.05)
    td["action"] = torch.full((1, 8), -0.2)
    env.step(td)  # the next step drives again
    assert np.allclose(_wait_currents(rig, -1.6), -1.6, atol=0.05)


def test_lost_mr_asks_the_operator_only_when_recovery_fails(env, rig):
    rig.command(f"place 0 0.001 {FLOOR_Z} 1 0 0")
    rig.command("mr hide")  # occluded: neither camera sees it
    calls = []

    def operator(reason):
        calls.append(reason)
        rig.command("mr show")  # the operator clears the view
        time.sleep(0.15)

    try:
        time.sleep(0.15)
        with pytest.raises(RecoveryFailed, match="not seen"):
            env.reset()  # no operator: refuse
        assert np.allclose(_wait_currents(rig, 0.0), 0.0, atol=0.05)
        env.operator = operator
        td = env.reset()
    finally:
        rig.command("mr show")
    assert len(calls) == 1 and "not seen" in calls[0]
    assert env.in_start_region(td["mr_pos"][0].numpy())


def test_pid_reaches_toward_a_target(env, rig):
    rig.command(f"place -0.002 0 {FLOOR_Z} 1 0 0")
    td = env.reset()
    target = td["mr_pos"].clone() + torch.tensor([[0.004, 0.0, 0.002]])
    td["target_pos"] = target
    d0 = float((td["mr_pos"] - target).norm())
    r = env.rollout(40, make_pid(env), tensordict=td, auto_reset=False, break_when_any_done=False)
    d = r["next", "distance"][0, :, 0]
    assert not r["next", "done"].any()
    assert float(d[-1]) < 0.5 * d0, (d0, d[-5:].tolist())


def test_camera_loss_is_a_safe_stop(rig, calibration):
    e = open_rig(rig.port, rig.cameras, calibration, seed=1, config=CFG)
    try:
        rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
        td = e.reset()
        td["action"] = torch.full((1, 8), 0.3)
        td = e.step(td)["next"]
        assert np.allclose(_wait_currents(rig, 2.4), 2.4, atol=0.05)
        rig.command("camera side off")
        td["action"] = torch.full((1, 8), 0.3)
        with pytest.raises(RigSafeStop, match="side camera lost"):
            for _ in range(60):  # 3 s: the loss must be noticed within max_frame_age_s (1 s)
                td = e.step(td)["next"]
                td["action"] = torch.full((1, 8), 0.3)
        assert np.allclose(_wait_currents(rig, 0.0), 0.0, atol=0.05)
    finally:
        rig.command("camera side on")
        e.close()


def test_curriculum_stage_and_rollout_logger_with_camera_frames(rig, calibration, tmp_path):
    from microbot.curriculum import StageConfig, make_stage
    from microbot.logging.check import check_file
    from microbot.logging.schemas import camera_topic
    from microbot.recording import RolloutLogger

    e = open_rig(rig.port, rig.cameras, calibration, seed=2, pixels=True, config=CFG)
    try:
        rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
        time.sleep(0.15)
        stage = make_stage(e, StageConfig(max_steps=6, target="fixed_distance", terminate_on_exit=True))
        r = stage.rollout(6, make_pid(e), break_when_any_done=False)
        assert r["next", "pixels_top"].shape == (1, 6, 800, 800) and r["next", "pixels_top"].dtype == torch.uint8
        assert torch.allclose(r["distance"][0, 0], torch.tensor([4e-3]), atol=1e-5)  # the sampler's target at reset
        assert r["next", "step_count"][0, -1].item() == 6 and r["next", "truncated"][0, -1].item()
        with RolloutLogger(tmp_path / "rig.mcap", mode="rig", roi=e.roi) as lg:
            lg.log(r)
        assert lg.frames_logged == 6
        rep = check_file(lg.paths[0])
        for view in ("top", "side"):
            assert rep.by_topic[camera_topic(0, view)] == 6
    finally:
        e.close()


def test_latency_percentiles_are_measured(env, rig):
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    env.reset()
    env.rollout(10, break_when_any_done=False)
    p = env.stats.percentiles()
    assert set(p) == {"late", "latency", "frame_age", "period"}
    assert 0 <= p["late"]["p50"] < 0.01 and 0 < p["latency"]["p50"] < 0.05
    print(json.dumps(p))


def test_a_target_error_and_velocity_policy_drives_the_rig(env, rig, tmp_path):
    """A trained policy with extra observation terms runs on the rig unchanged: the observation builder makes its
    9 + 3 inputs from the rig's tracked position, as in sim."""
    from microbot.apps.navigation.follow import follow
    from microbot.apps.training.train import train
    from microbot.recipes import load_recipe
    from microbot.runs import load_policy

    terms = "env.obs.terms=[mr_pos,target_pos,velocity,target_error]"
    run = train(load_recipe("quickstart", ["env.field_model=paper", "env.num_worlds=4", "ppo.total_frames=16",
                                           "ppo.minibatch_size=16", "log.mcap=false", "log.tensorboard=false", terms]),
                run=tmp_path / "run", progress=False)
    source = load_policy(run)
    rig.command(f"place 0 0 {FLOOR_Z} 1 0 0")
    wrapped = with_observation(env, source.observation)
    td = wrapped.reset()
    assert td["observation"].shape == (1, 12)
    r = wrapped.rollout(4, source.make(env), tensordict=td, auto_reset=False, break_when_any_done=False)
    assert r["next", "observation"].shape == (1, 4, 12) and torch.isfinite(r["next", "currents"]).all()
    f = follow(env, source.make(env), [[0.0, 0.0, -0.002]], max_steps=3, control_period=env.cfg.control_period,
               observation=source.observation)
    assert f.steps.sum() == 3
