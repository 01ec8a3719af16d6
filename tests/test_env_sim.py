"""SimEAS: the TorchRL contract (specs, partial resets, seeding) and the task semantics."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from microbot import spec as S
from microbot.envs import SimEAS, SimEASConfig

CFG = SimEASConfig(field_model="paper_centre")


@pytest.fixture(scope="module")
def env() -> SimEAS:
    return SimEAS(4, config=CFG, seed=1)


def test_check_env_specs(env):
    check_env_specs(env, seed=0)


def test_spec_is_the_shared_one(env):
    expected = S.observation_spec(env.batch_size, env.device)
    assert set(env.observation_spec.keys()) == set(expected.keys())
    for k in expected.keys():  # noqa: SIM118 - Composite: iterate its key view
        assert env.observation_spec[k] == expected[k], k
    assert env.action_spec == S.action_spec(env.batch_size, env.device)
    assert env.action_spec.space.low.min() == -1 and env.action_spec.space.high.max() == 1


def test_reset_and_step_keys_units(env):
    td = env.reset()
    # the policy's observation is the builder's (tests/test_observations.py)
    assert "observation" not in td.keys()  # noqa: SIM118 - a TensorDict's key check
    roi = env.roi
    assert roi.contains(td["mr_pos"]).all() and roi.contains(td["target_pos"]).all()
    assert torch.allclose(td["distance"], (td["mr_pos"] - td["target_pos"]).norm(dim=-1, keepdim=True))
    td["action"] = torch.full((4, 8), 0.5)
    out = env.step(td)["next"]
    assert torch.allclose(out["currents"], torch.full((4, 8), 0.5 * CFG.i_max))
    assert torch.allclose(out["reward"], -out["distance"])
    assert torch.equal(out["mr_pos_observed"], out["mr_pos"])  # no camera noise configured


def test_nan_and_out_of_range_actions_never_reach_coils(env):
    td = env.reset()
    a = torch.zeros(4, 8)
    a[0, 0], a[1, 1], a[2, 2], a[3, 3] = float("nan"), 5.0, -7.0, float("inf")
    td["action"] = a
    cur = env.step(td)["next", "currents"]
    assert torch.isfinite(cur).all() and cur.abs().max() <= CFG.i_max
    assert cur[0, 0] == 0 and cur[1, 1] == CFG.i_max and cur[2, 2] == -CFG.i_max


def test_partial_reset_keeps_other_worlds(env):
    td = env.reset()
    td["action"] = torch.zeros(4, 8)
    td = env.step(td)["next"]
    before = td["mr_pos"].clone()
    target_before = td["target_pos"].clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    td.set("_reset", mask)  # TorchRL partial reset: the caller passes the current state plus the mask
    out = env.reset(td)
    assert torch.equal(out["mr_pos"][1], before[1]) and torch.equal(out["mr_pos"][3], before[3])
    assert torch.equal(out["target_pos"][1], target_before[1])
    assert not torch.equal(out["mr_pos"][0], before[0])


def test_target_is_a_state_key(env):
    td = env.reset()
    new_target = torch.tensor([[0.001, 0.002, -0.001]] * 4)
    td["target_pos"] = new_target
    td["action"] = torch.zeros(4, 8)
    out = env.step(td)["next"]
    assert torch.allclose(out["target_pos"], new_target)
    assert torch.allclose(out["distance"], (out["mr_pos"] - new_target).norm(dim=-1, keepdim=True))


def test_seeding_reproduces_resets():
    a = SimEAS(3, config=CFG, seed=7).reset()
    b = SimEAS(3, config=CFG, seed=7).reset()
    assert torch.equal(a["mr_pos"], b["mr_pos"]) and torch.equal(a["target_pos"], b["target_pos"])


def test_out_of_roi_is_reported_not_terminal(env):
    td = env.reset()
    td["action"] = torch.zeros(4, 8)
    env.sim.qpos[:, 0] = 0.011  # just outside the ROI (x half-size 10 mm), inside the container
    out = env.step(td)["next"]
    assert out["out_of_roi"].all() and not out["done"].any()


def test_latency_delays_actions():
    env = SimEAS(2, config=SimEASConfig(field_model="paper_centre", max_latency=2), seed=0)
    env.set_params(latency=torch.tensor([0, 2]))
    td = env.reset()
    seen = []
    for k in range(3):
        td["action"] = torch.full((2, 8), 0.1 * (k + 1))
        td = env.step(td)["next"]
        seen.append(td["currents"][:, 0] / CFG.i_max)
    assert torch.allclose(torch.stack(seen)[:, 0], torch.tensor([0.1, 0.2, 0.3]))
    assert torch.allclose(torch.stack(seen)[:, 1], torch.tensor([0.0, 0.0, 0.1]))
    with pytest.raises(ValueError, match="latency"):
        env.set_params(latency=3)
    with pytest.raises(KeyError, match="unknown world parameter"):
        env.set_params(mass=1.0)


def test_a_fractional_action_delay_blends_the_command_before_into_each_period():
    env = SimEAS(3, config=SimEASConfig(field_model="paper_centre", max_latency=1), seed=0)
    env.set_params(action_delay=torch.tensor([0.0, 0.25, 1.0]), latency=torch.tensor([0, 1, 0]))
    td = env.reset()
    seen = []
    for k in range(3):
        td["action"] = torch.full((3, 8), 0.1 * (k + 1))
        td = env.step(td)["next"]
        seen.append(td["currents"][:, 0] / CFG.i_max)
    seen = torch.stack(seen)
    assert torch.allclose(seen[:, 0], torch.tensor([0.1, 0.2, 0.3]))
    assert torch.allclose(seen[:, 1], torch.tensor([0.0, 0.075, 0.175]))  # 1 step + 1/4: 0.75 a_{t-1} + 0.25 a_{t-2}
    assert torch.allclose(seen[:, 2], torch.tensor([0.0, 0.1, 0.2]))  # a whole period: the latency of one step
    with pytest.raises(ValueError, match="action_delay"):
        env.set_params(action_delay=1.5)


def test_observation_noise_and_quantum():
    env = SimEAS(64, config=SimEASConfig(field_model="paper_centre", obs_noise_std=50e-6), seed=0)
    td = env.reset()
    err = td["mr_pos_observed"] - td["mr_pos"]
    assert 30e-6 < err.std().item() < 70e-6
    q = SimEAS(4, config=SimEASConfig(field_model="paper_centre", obs_quantum=25e-6), seed=0).reset()
    steps = q["mr_pos_observed"] / 25e-6
    assert torch.allclose(steps, steps.round(), atol=1e-3)


def test_reset_starts_where_asked_and_reads_the_floor_from_the_scene():
    env = SimEAS(2, config=SimEASConfig(field_model="paper_centre"), seed=0)
    start = torch.tensor([[1e-3, -2e-3, 3e-3], [0.0, 0.0, 0.0]])
    td = env.reset(start_pos=start)
    assert torch.allclose(td["mr_pos"], start) and torch.allclose(td["mr_axis"], torch.tensor([[0.0, 0, 1]] * 2))
    assert env.floor_z == pytest.approx(-0.005)
    channel = SimEAS(1, config=SimEASConfig(field_model="paper_centre", scene="channel", start="floor"), seed=0)
    assert channel.floor_z == pytest.approx(-0.004)  # the channel's own floor, not a setting
    assert channel.reset()["mr_pos"][0, 2].item() == pytest.approx(-0.004 + channel.cfg.mr.radius, abs=1e-6)


def test_mr_size_comes_from_the_config():
    from microbot.sim import MRParams

    mr = MRParams(length=1.2e-3, diameter=3e-4)
    env = SimEAS(1, config=SimEASConfig(field_model="paper_centre", mr=mr), seed=0)
    m = env.sim.mjm
    assert tuple(m.geom_size[env.sim.geom, :2]) == pytest.approx((1.5e-4, 6e-4))
    assert m.body_mass[env.sim.body] == pytest.approx(mr.mass)
    assert env.sim.moment[0].item() == pytest.approx(mr.moment, rel=1e-6)
    td = env.reset()
    for _ in range(10):  # full random currents: the resized body collides and moves like the default one
        td["action"] = torch.rand(1, 8) * 2 - 1
        td = env.step(td)["next"]
        assert torch.isfinite(td["mr_pos"]).all() and td["mr_pos"].abs().max() < 0.013


def test_bad_config():
    with pytest.raises(ValueError, match="control_period"):
        SimEASConfig(control_period=0.05, physics_dt=0.02)
    with pytest.raises(ValueError, match="start"):
        SimEASConfig(start="ceiling")


def test_world_params_change_the_physics():
    """Per-world randomisation: doubling drag halves the sinking speed; doubling the moment doubles the force."""
    env = SimEAS(3, config=SimEASConfig(field_model="paper_centre"), seed=0)
    env.set_params(drag_scale=torch.tensor([1.0, 2.0, 1.0]), moment=torch.tensor([1e-4, 1e-4, 2e-4]))
    td = env.reset()
    sim = env.sim
    sim.reset(torch.ones(3, dtype=torch.bool), torch.tensor([[0.0, 0.0, 0.004]] * 3), torch.tensor([[1.0, 0, 0]] * 3))
    td["action"] = torch.zeros(3, 8)
    env.step(td)
    v = -sim.velocity[:, 2]
    assert (v[1] / v[0]).item() == pytest.approx(0.5, rel=0.05)
    td["action"] = torch.full((3, 8), 0.3)
    env.step(td)
    assert sim.force[2].norm().item() == pytest.approx(2 * sim.force[0].norm().item(), rel=0.05)


def test_corner_starts_lie_in_the_roi_corner_cubes_and_evaluation_starts_uniform():
    from microbot.recipes import load_recipe
    from microbot.task import evaluation_config

    env = SimEAS(512, seed=1, config=SimEASConfig(start_corner_fraction=1.0, start_corner_size=2e-3))
    pos = env.reset()["mr_pos"]
    lo, hi = env.target_region.low(), env.target_region.high()  # the ROI where the MR's centre can be
    near = torch.minimum(pos - lo, hi - pos)  # (W, 3) m to the nearer face, per axis
    assert ((near >= 0) & (near <= 2e-3 + 1e-7)).all()  # every coordinate within 2 mm of a face: a corner cube
    corners = {tuple(c) for c in (pos > env.roi.centre_t()).int().tolist()}
    assert len(corners) == 8  # all eight corners are drawn
    half = SimEAS(4096, seed=1, config=SimEASConfig(start_corner_fraction=0.5)).reset()["mr_pos"]
    in_corner = (torch.minimum(half - lo, hi - half) <= 2e-3).all(-1).float().mean()
    assert 0.45 < in_corner < 0.56  # half drawn there, and the uniform half's 1.6 %
    cfg = load_recipe("quickstart", ["env.start_corner_fraction=0.3"])
    assert cfg.env.start_corner_fraction == 0.3 and evaluation_config(cfg).env.start_corner_fraction == 0.0
    with pytest.raises(ValueError, match="start_corner_fraction"):
        SimEASConfig(start_corner_fraction=1.5)
