"""The opt-in observation extensions: PositionHistory (velocity estimate / position stack) and TargetError."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from microbot import spec as S
from microbot.control.ppo import PPOConfig, make_actor
from microbot.curriculum.observations import PositionHistory, TargetError
from microbot.envs import SimEAS, SimEASConfig


def _env(mode: str, k: int = 3, n: int = 4, **kw) -> TransformedEnv:
    return TransformedEnv(SimEAS(n, seed=3, config=SimEASConfig(**kw)), PositionHistory(k=k, mode=mode, velocity_scale=1e-2))


@pytest.mark.parametrize("mode,k,size", [("velocity", 3, 9), ("history", 4, 15)])
def test_spec_grows_and_checks(mode, k, size):
    env = _env(mode, k)
    assert env.observation_spec["observation"].shape == (4, size)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "observation"].shape == (4, 3, size)
    # the first 6 floats are still the microbot observation
    base = env.base_env
    assert torch.allclose(td["next", "observation"][:, -1, :3], base.roi.normalise(td["next", "mr_pos"][:, -1]))


def test_velocity_estimate_matches_sinking_speed():
    env = _env("velocity", k=3)
    td = env.reset()
    assert td["observation"][:, 6:].abs().max() == 0  # at reset: no motion known
    env.base_env.sim.qpos[:, 2] = 0.004  # high enough not to reach the floor in 4 steps
    zero = torch.zeros(4, 8)
    for _ in range(4):
        td = env.step(td.set("action", zero))["next"]
    v_true = env.base_env.sim.velocity.float()
    v_est = td["observation"][:, 6:] * 1e-2
    assert v_true[:, 2].max() < -3e-3  # sinking at ~3.5 mm/s
    assert torch.allclose(v_est, v_true, atol=2e-5)


def test_history_stacks_previous_observed_positions():
    env = _env("history", k=3, obs_noise_std=1e-5)
    td = env.reset()
    prev = [td["observation"][:, :3].clone()] * 2
    zero = torch.zeros(4, 8)
    for _ in range(4):
        td = env.step(td.set("action", zero))["next"]
        obs = td["observation"]
        assert torch.equal(obs[:, 3:6], td["observation"][:, 3:6])
        assert torch.equal(obs[:, 6:9], prev[-1]) and torch.equal(obs[:, 9:12], prev[-2])
        prev.append(obs[:, :3].clone())


def test_partial_reset_clears_only_reset_worlds():
    env = _env("velocity", k=2)
    td = env.reset()
    zero = torch.zeros(4, 8)
    td = env.step(td.set("action", zero))["next"]
    mask = torch.tensor([True, False, True, False])
    td.set("_reset", mask[:, None])
    out = env.reset(td)
    assert out["observation"][mask, 6:].abs().max() == 0
    assert out["observation"][~mask, 8].abs().min() > 0  # still sinking


def test_policy_input_follows_spec():
    env = _env("history", k=3)
    n_in = env.observation_spec["observation"].shape[-1]
    actor = make_actor(PPOConfig(hidden=[16]), in_features=n_in)
    td = env.rollout(2, actor)
    assert td["action"].shape == (4, 2, 8)
    with pytest.raises(RuntimeError):
        env.rollout(1, make_actor(PPOConfig(hidden=[16])))  # 6 inputs cannot read 12
    with pytest.raises(ValueError, match="in_features"):
        make_actor(PPOConfig(), in_features=0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="k must"):
        PositionHistory(k=1)
    with pytest.raises(ValueError, match="mode"):
        PositionHistory(mode="acceleration")
    env = _env("velocity")
    env.append_transform(PositionHistory())
    with pytest.raises(ValueError, match="6-float"):
        env.observation_spec  # noqa: B018 - applied twice: the spec is checked
    with pytest.raises(ValueError, match="applied twice"):
        env.reset()


@pytest.mark.parametrize("ext,k,err", [("none", 3, False), ("velocity", 3, False), ("history", 4, False),
                                       ("none", 3, True), ("velocity", 3, True)])
def test_observation_size_from_recipe_matches_env(ext, k, err):
    from microbot.recipes import load_recipe
    from microbot.train import build_env, observation_size

    cfg = load_recipe("quickstart", ["env.field_model=paper_centre", f"env.obs_extension={ext}", f"env.obs_history={k}",
                                     f"env.obs_target_error={str(err).lower()}"])
    env = build_env(cfg, torch.device("cpu"), num_worlds=2)
    assert env.observation_spec["observation"].shape[-1] == observation_size(cfg)


def test_target_error_closed_form_and_spec():
    scale = 2e-5
    env = TransformedEnv(SimEAS(4, seed=5, config=SimEASConfig(obs_noise_std=1e-5)), TargetError(scale=scale))
    assert env.observation_spec["observation"].shape == (4, 9)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    roi = env.base_env.roi
    obs = td["next", "observation"]
    e = roi.denormalise(obs[..., 3:6]) - roi.denormalise(obs[..., :3])  # m, from the observed positions
    span = torch.tensor(roi.size)
    want = torch.sign(e) * torch.log(1 + e.abs() / scale) / torch.log(1 + span / scale)
    assert torch.allclose(obs[..., 6:], want, atol=1e-5)
    assert obs[..., 6:].abs().max() <= 1.0
    # a 30 um error along x reads log(2.5) / log(1001) in a 20 mm ROI
    one = torch.zeros(1, 6)
    one[0, 3] = 3e-5 / roi.half()[0]
    assert TargetError(scale, roi=roi).error(one)[0, 0].item() == pytest.approx(0.1326, abs=1e-4)


def test_target_error_after_velocity_keeps_both():
    env = _env("velocity")
    env.append_transform(TargetError())
    torch.manual_seed(0)
    td = env.rollout(3, break_when_any_done=False)
    assert td["next", "observation"].shape == (4, 3, 12)
    plain = _env("velocity")  # same seeds, no TargetError: the first 9 floats are unchanged
    torch.manual_seed(0)
    ref = plain.rollout(3, break_when_any_done=False)
    assert torch.allclose(td["next", "observation"][..., :9], ref["next", "observation"], atol=1e-6)
    with pytest.raises(ValueError, match="scale"):
        TargetError(scale=0)


def test_widening_maps_observation_blocks_by_name():
    """A [microbot, target_error] policy widened to [microbot, velocity, target_error] keeps its function."""
    from microbot.train import load_widened

    src, dst = [("microbot", 6), ("target_error", 3)], [("microbot", 6), ("velocity", 3), ("target_error", 3)]
    a9, a12 = make_actor(PPOConfig(), in_features=9), make_actor(PPOConfig(), in_features=12)
    load_widened(a12, a9.state_dict(), src, dst)
    obs = torch.rand(5, 9) * 2 - 1
    vel = torch.rand(5, 3)
    net9, net12 = a9.module[0].module.net, a12.module[0].module.net
    assert torch.allclose(net9(obs), net12(torch.cat([obs[:, :6], vel, obs[:, 6:]], -1)), atol=1e-6)
    with pytest.raises(ValueError, match="target_error, which this run's lacks"):
        load_widened(a12, a9.state_dict(), src, [("microbot", 6), ("velocity", 3), ("history3", 3)])
    with pytest.raises(ValueError, match="do not match"):
        load_widened(a12, a9.state_dict(), [("microbot", 6)], dst)


def test_observation_layout_follows_build_env_order():
    from microbot.recipes import load_recipe
    from microbot.train import build_env, observation_layout

    cfg = load_recipe("quickstart", ["env.field_model=paper_centre", "env.obs_extension=velocity",
                                     "env.obs_target_error=true", "env.obs_velocity_scale=0.01"])
    assert observation_layout(cfg) == [("microbot", 6), ("velocity", 3), ("target_error", 3)]
    env = build_env(cfg, torch.device("cpu"), num_worlds=3)
    obs = env.reset()["observation"]
    err = TargetError(roi=env.base_env.roi).error(obs)
    assert torch.allclose(obs[:, 9:12], err) and obs[:, 6:9].abs().max() == 0  # velocity 0 at reset


def test_heatmap_targets_written_after_reset_refresh_the_target_error():
    from microbot.evaluate import _eval_stage, _rollout
    from microbot.recipes import load_recipe

    cfg = load_recipe("quickstart", ["env.field_model=paper_centre", "env.obs_target_error=true"])
    actor = make_actor(cfg.ppo, in_features=9)
    targets = torch.tensor([[0.004, -0.003, 0.001], [-0.006, 0.002, -0.002]])
    r = _rollout(cfg, actor, _eval_stage(cfg), 2, 2, 0, torch.device("cpu"), targets=targets)
    obs = r["observation"][:, 0]
    roi = S.ROI()
    assert torch.allclose(obs[:, 3:6], roi.normalise(targets))
    assert torch.allclose(obs[:, 6:9], TargetError(roi=roi).error(obs))


def test_resume_refuses_a_different_observation_layout(tmp_path):
    from microbot.recipes import load_recipe
    from microbot.train import train

    tiny = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.total_frames=80", "ppo.minibatch_size=80",
            "log.mcap=false"]
    (tmp_path / "run").mkdir()
    run = train(load_recipe("quickstart", tiny), run=tmp_path / "run", progress=False)
    written = (run / "config.yaml").read_text()
    with pytest.raises(ValueError, match=r"--resume .*\('target_error', 3\).*env.obs_target_error"):
        train(load_recipe("quickstart", [*tiny, "env.obs_target_error=true", "ppo.total_frames=160"]), run=run,
              resume=True, progress=False)
    assert (run / "config.yaml").read_text() == written  # a refused resume loses nothing
