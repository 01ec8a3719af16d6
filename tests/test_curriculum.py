"""Curriculum transforms on SimEAS: each changes what it should, keeps the spec consistent, and composes."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from microbot import spec as S
from microbot.curriculum import (
    DenseDistanceReward,
    FinalDistanceReward,
    FixedDistanceTarget,
    ROIExitPenalty,
    ROIExitTermination,
    StageConfig,
    UniformTarget,
    WaypointTargets,
    make_stage,
)
from microbot.envs import SimEAS, SimEASConfig


@pytest.fixture(scope="module")
def base() -> SimEAS:
    return SimEAS(8, config=SimEASConfig(field_model="paper_centre"), seed=3)


def _zero_step(env, td):
    td["action"] = torch.zeros(*env.batch_size, 8)
    return env.step(td)


def test_plane_target_sampler(base):
    env = TransformedEnv(base, UniformTarget(z=-0.004))
    td = env.reset()
    assert torch.allclose(td["target_pos"][:, 2], torch.full((8,), -0.004))
    assert base.roi.contains(td["target_pos"]).all()
    assert torch.allclose(td["distance"], (td["mr_pos"] - td["target_pos"]).norm(dim=-1, keepdim=True))
    with pytest.raises(ValueError, match="outside the target region"):
        TransformedEnv(base, UniformTarget(z=0.02)).reset()
    with pytest.raises(ValueError, match="outside the target region"):  # in the ROI, below where the MR's centre goes
        TransformedEnv(base, UniformTarget(z=base.floor_z + 0.5 * base.cfg.mr.radius)).reset()


def test_targets_and_starts_lie_where_the_mr_centre_can_be():
    """Every start and target (the env's own, the uniform and the fixed-distance samplers') lies in the ROI at or
    above the floor plus the MR's radius: none in the bottom 0.2 mm slab, where no MR's centre can go; the region
    is the ROI with only its bottom raised."""
    env = SimEAS(4096, config=SimEASConfig(field_model="paper_centre", start_corner_fraction=0.5), seed=5)
    lowest = env.floor_z + env.cfg.mr.radius
    region = env.target_region
    assert float(region.low()[2]) == pytest.approx(lowest) and float(region.high()[2]) == pytest.approx(0.005)
    assert torch.allclose(region.low()[:2], env.roi.low()[:2]) and torch.allclose(region.high()[:2], env.roi.high()[:2])
    td = env.reset()
    for sampler in (None, UniformTarget(), FixedDistanceTarget(4e-3)):
        out = td if sampler is None else TransformedEnv(env, sampler).reset()
        for key in ("mr_pos", "target_pos"):
            z = out[key][:, 2]
            assert (z >= lowest - 1e-7).all() and env.roi.contains(out[key]).all(), (sampler, key)
        assert (out["target_pos"][:, 2] < lowest + 0.5e-3).any()  # the region's bottom is drawn, not avoided
    assert S.ROI().above(-0.006) == S.ROI()  # a height below the bottom changes nothing
    with pytest.raises(ValueError, match="top face"):
        S.ROI().above(0.005)


def test_fixed_distance_target(base):
    env = TransformedEnv(base, FixedDistanceTarget(4e-3))
    for _ in range(3):
        td = env.reset()
        assert torch.allclose(td["distance"], torch.full((8, 1), 4e-3), atol=1e-7)
        assert base.roi.contains(td["target_pos"]).all()
    # the target persists through steps (the env reads it back from the tensordict)
    out = _zero_step(env, td)["next"]
    assert torch.equal(out["target_pos"], td["target_pos"])


def test_fixed_distance_target_from_roi_corners():
    """MRs at the eight ROI corners with a single random try: most tries miss, yet every target is at the
    distance and inside the ROI (the farthest-corner fallback); a distance no point of the ROI allows is an error."""
    roi = S.ROI()
    lo, hi = roi.low(), roi.high()
    corners = torch.stack([torch.where(torch.tensor(b), hi, lo) for b in
                           [[(i >> k) & 1 == 1 for k in range(3)] for i in range(8)]])
    mr = corners.repeat(64, 1) * 0.999 + roi.centre_t() * 0.001  # just inside the box
    td = TensorDict({"mr_pos": mr}, [mr.shape[0]])
    mask = torch.ones(mr.shape[0], dtype=torch.bool)
    sampler = FixedDistanceTarget(4e-3, roi=roi, tries=1)
    t = sampler.sample(td, mask)
    assert torch.allclose((t - mr).norm(dim=-1), torch.full((mr.shape[0],), 4e-3), atol=1e-7)
    assert roi.contains(t).all()
    with pytest.raises(ValueError, match="half-diagonal"):
        FixedDistanceTarget(0.02, roi=roi).sample(td, mask)


def test_floor_fraction_draws_that_share_of_targets_by_the_floor():
    """With floor_fraction f, about f of the MRs that can reach the floor band get their target in it (the others'
    ~1/8 by chance), each still at the distance and in the region; f = 0 is the uniform sphere; f outside [0, 1]
    and a floor weight on non-fixed_distance targets are errors."""
    region = S.ROI().above(-0.0048)
    mr = region.denormalise(torch.rand(20000, 3) * 2 - 1)
    mr[:, 2] = -0.002  # 2.8 mm above the region's bottom: the 1 mm band lies on the 4 mm sphere
    td, mask = TensorDict({"mr_pos": mr}, [mr.shape[0]]), torch.ones(mr.shape[0], dtype=torch.bool)
    share = {}
    for f in (0.0, 0.5):
        t = FixedDistanceTarget(4e-3, roi=region, floor_fraction=f).sample(td, mask)
        assert torch.allclose((t - mr).norm(dim=-1), torch.full((mr.shape[0],), 4e-3), atol=1e-7)
        assert region.contains(t).all()
        share[f] = float((t[:, 2] <= -0.0038).float().mean())
    assert 0.12 < share[0.0] < 0.17  # the band's 1 mm of the 6.8 mm of the sphere's heights inside the region
    assert share[0.5] == pytest.approx(0.5 + 0.5 * share[0.0], abs=0.03)
    with pytest.raises(ValueError, match="floor_fraction"):
        FixedDistanceTarget(4e-3, floor_fraction=1.5)
    with pytest.raises(ValueError, match="target_floor_fraction"):
        StageConfig(target="uniform", target_floor_fraction=0.2)


def test_partial_reset_resamples_only_reset_worlds(base):
    env = TransformedEnv(base, UniformTarget())
    td = _zero_step(env, env.reset())["next"]
    before = td["target_pos"].clone()
    mask = torch.zeros(8, 1, dtype=torch.bool)
    mask[2] = True
    td.set("_reset", mask)
    out = env.reset(td)
    keep = ~mask[:, 0]
    assert torch.equal(out["target_pos"][keep], before[keep]) and not torch.equal(out["target_pos"][2], before[2])


def test_dense_and_final_rewards_and_penalty(base):
    env = TransformedEnv(base, Compose(StepCounter(max_steps=3), DenseDistanceReward(100.0)))
    out = _zero_step(env, env.reset())["next"]
    assert torch.allclose(out["reward"], -100.0 * out["distance"])
    env = TransformedEnv(base, Compose(StepCounter(max_steps=2), FinalDistanceReward(100.0)))
    td = env.reset()
    r1 = _zero_step(env, td)
    assert (r1["next", "reward"] == 0).all()
    r2 = _zero_step(env, r1["next"].exclude("reward"))["next"]
    assert r2["done"].all() and torch.allclose(r2["reward"], -100.0 * r2["distance"])
    env = TransformedEnv(base, Compose(DenseDistanceReward(1.0), ROIExitPenalty(50.0)))
    td = env.reset()
    base.sim.qpos[:4, 0] = 0.0115  # four worlds just outside the ROI
    out = _zero_step(env, td)["next"]
    assert torch.allclose(out["reward"][:4], -out["distance"][:4] - 50.0)
    assert torch.allclose(out["reward"][4:], -out["distance"][4:])


def test_log_progress_return_telescopes_to_log_error_ratio(base):
    """Summed over an episode, ln((d_{t-1}+eps)/(d_t+eps)) is ln((d_0+eps)/(d_T+eps)): only the final error counts."""
    from microbot.curriculum.rewards import LogProgressReward

    env = TransformedEnv(base, Compose(StepCounter(max_steps=3), LogProgressReward(2.0, epsilon=1e-5)))
    torch.manual_seed(0)
    r = env.rollout(3, break_when_any_done=False)  # random actions: the MR moves
    d0, dT = r["distance"][:, 0], r["next", "distance"][:, -1]
    assert (r["next", "distance"][:, -1] != r["distance"][:, 0]).all()
    expected = 2.0 * torch.log((d0 + 1e-5) / (dT + 1e-5))
    assert torch.allclose(r["next", "reward"].sum(1), expected, atol=1e-5)
    with pytest.raises(ValueError, match="epsilon"):
        LogProgressReward(1.0, epsilon=0.0)
    with pytest.raises(ValueError, match="reward_epsilon"):
        StageConfig(reward="log_progress", reward_epsilon=-1.0)


def test_roi_exit_terminates(base):
    env = TransformedEnv(base, ROIExitTermination())
    td = env.reset()
    base.sim.qpos[0, 1] = -0.0112
    out = _zero_step(env, td)["next"]
    assert out["terminated"][0] and out["done"][0] and not out["done"][1:].any()


def test_waypoints_advance_when_reached(base):
    wps = torch.tensor([[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.002, 0.002, 0.0]])
    env = TransformedEnv(base, WaypointTargets(wps, reach_radius=50e-6, max_steps=2))
    td = env.reset()
    assert torch.equal(td["target_pos"], wps[0].expand(8, 3)) and (td["waypoint_index"] == 0).all()
    td = _zero_step(env, td)["next"]
    assert (td["waypoint_index"] == 0).all()
    td = _zero_step(env, td)["next"]  # 2 steps on waypoint 0 -> next
    assert (td["waypoint_index"] == 1).all() and torch.equal(td["target_pos"], wps[1].expand(8, 3))
    assert torch.allclose(td["distance"], (td["mr_pos"] - td["target_pos"]).norm(dim=-1, keepdim=True))
    assert "waypoint_index" in env.observation_spec.keys()  # noqa: SIM118 - Composite defines no __contains__
    with pytest.raises(ValueError, match="waypoints"):
        WaypointTargets(torch.zeros(3))


@pytest.mark.parametrize("stage", [
    StageConfig(max_steps=5),
    StageConfig(max_steps=4, target="plane", terminate_on_exit=True, exit_penalty=100.0),
    StageConfig(max_steps=3, target="fixed_distance", reward="final", terminate_on_exit=True, exit_penalty=10.0),
    StageConfig(max_steps=3, target="fixed_distance", reward="log_progress", reward_scale=1.0),
])
def test_stages_pass_check_env_specs(base, stage):
    env = make_stage(base, stage)
    check_env_specs(env, seed=0)
    r = env.rollout(stage.max_steps + 2, break_when_any_done=False)
    count = r["next", "step_count"]
    assert (count <= stage.max_steps).all()  # the step counter ends every episode in time
    assert r["next", "done"][count == stage.max_steps].all()
    assert "episode_reward" in r["next"].keys()  # noqa: SIM118 - a TensorDict's key check


def test_stage_config_errors():
    with pytest.raises(ValueError, match="target"):
        StageConfig(target="moon")
    with pytest.raises(ValueError, match="max_steps"):
        StageConfig(max_steps=0)
