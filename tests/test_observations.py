"""The policy's observation, built in one place from named terms (ObservationBuilder): closed forms, spec, resets,
layouts, widening by name, and targets written anywhere always reaching the observation."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from microbot import spec as S
from microbot.control.ppo import PPOConfig, make_actor
from microbot.curriculum import FixedTargets, ObservationBuilder, ObservationConfig, UniformTarget
from microbot.curriculum.observations import log_error
from microbot.envs import SimEAS, SimEASConfig
from microbot.errors import ConfigError
from microbot.recipes import load_recipe
from microbot.task import build_env, with_observation


def _env(terms, k: int = 3, n: int = 4, **kw):
    obs = ObservationConfig(terms=list(terms), history=k, velocity_scale=1e-2)
    return with_observation(SimEAS(n, seed=3, config=SimEASConfig(**kw)), obs)


@pytest.mark.parametrize("terms,k,size", [(["mr_pos", "target_pos", "velocity"], 3, 9),
                                          (["mr_pos", "target_pos", "history"], 4, 15),
                                          (["mr_pos", "target_pos"], 3, 6), (["target_error"], 3, 3)])
def test_spec_follows_the_terms_and_checks(terms, k, size):
    env = _env(terms, k)
    assert env.observation_spec["observation"].shape == (4, size)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "observation"].shape == (4, 3, size)


def test_position_terms_are_the_roi_scaled_observed_positions():
    env = _env(["mr_pos", "target_pos"], obs_noise_std=1e-5)
    td = env.rollout(3)["next"]
    roi = env.base_env.roi
    assert torch.allclose(td["observation"][..., :3], roi.normalise(td["mr_pos_observed"]))
    assert torch.allclose(td["observation"][..., 3:6], roi.normalise(td["target_pos"]))
    assert not torch.equal(td["mr_pos_observed"], td["mr_pos"])  # the camera noise is what the policy sees


def test_velocity_estimate_matches_sinking_speed():
    env = _env(["mr_pos", "target_pos", "velocity"], k=3)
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
    env = _env(["mr_pos", "target_pos", "history"], k=3, obs_noise_std=1e-5)
    td = env.reset()
    prev = [td["observation"][:, :3].clone()] * 2
    zero = torch.zeros(4, 8)
    for _ in range(4):
        td = env.step(td.set("action", zero))["next"]
        obs = td["observation"]
        assert torch.equal(obs[:, 6:9], prev[-1]) and torch.equal(obs[:, 9:12], prev[-2])
        prev.append(obs[:, :3].clone())


def test_actions_term_holds_the_last_actions_sent_newest_first():
    obs = ObservationConfig(terms=["mr_pos", "actions"], action_history=2)
    env = with_observation(SimEAS(4, seed=3), obs)
    assert env.observation_spec["observation"].shape == (4, 3 + 16)
    check_env_specs(env)
    td = env.reset()
    assert td["observation"][:, 3:].abs().max() == 0  # an episode starts with the coils off
    sent = []
    for k in range(3):
        a = torch.full((4, 8), 0.25 * (k + 1))
        a[0, 0] = float("nan") if k == 1 else 3.0  # NaN is 0 and a command past the bound is clamped, as the env does
        td = env.step(td.set("action", a))["next"]
        sent.insert(0, torch.nan_to_num(a, nan=0.0).clamp(-1, 1))
        want = torch.cat([sent[0], sent[1] if len(sent) > 1 else torch.zeros(4, 8)], -1)
        assert torch.equal(td["observation"][:, 3:], want)
    td.set("_reset", torch.tensor([True, False, False, True])[:, None])
    out = env.reset(td)
    assert out["observation"][[0, 3], 3:].abs().max() == 0
    assert torch.equal(out["observation"][1, 3:], td["observation"][1, 3:])  # the other worlds keep theirs


def test_partial_reset_clears_only_reset_worlds():
    env = _env(["mr_pos", "target_pos", "velocity"], k=2)
    td = env.reset()
    zero = torch.zeros(4, 8)
    td = env.step(td.set("action", zero))["next"]
    mask = torch.tensor([True, False, True, False])
    td.set("_reset", mask[:, None])
    out = env.reset(td)
    assert out["observation"][mask, 6:].abs().max() == 0
    assert out["observation"][~mask, 8].abs().min() > 0  # still sinking


def test_policy_input_follows_spec():
    env = _env(["mr_pos", "target_pos", "history"], k=3)
    n_in = env.observation_spec["observation"].shape[-1]
    actor = make_actor(PPOConfig(hidden=[16]), in_features=n_in)
    td = env.rollout(2, actor)
    assert td["action"].shape == (4, 2, 8)
    with pytest.raises(RuntimeError):
        env.rollout(1, make_actor(PPOConfig(hidden=[16])))  # 6 inputs cannot read 12
    with pytest.raises(ValueError, match="in_features"):
        make_actor(PPOConfig(), in_features=0)


def test_bad_observation_configs():
    for bad, match in (({"terms": ["mr_pos", "acceleration"]}, "terms"), ({"terms": []}, "terms"),
                       ({"terms": ["mr_pos", "mr_pos"]}, "repeat"), ({"history": 1}, "history"),
                       ({"action_history": 0}, "action_history"),
                       ({"error_scale": 0.0}, "error_scale")):
        with pytest.raises(ValueError, match=match):
            ObservationConfig(**bad)
    with pytest.raises(ConfigError, match=r"command line: env\.obs\.terms must"):
        load_recipe("quickstart", ["env.obs.terms=[mr_pos,speed]"])
    env = _env(["mr_pos"])
    env.append_transform(ObservationBuilder())
    with pytest.raises(ValueError, match="applied twice"):
        env.observation_spec  # noqa: B018 - the spec is checked


@pytest.mark.parametrize("terms", [["mr_pos", "target_pos"], ["mr_pos", "target_pos", "velocity"],
                                   ["mr_pos", "target_pos", "history"], ["mr_pos", "target_pos", "target_error"],
                                   ["mr_pos", "target_pos", "velocity", "target_error"]])
def test_layout_from_recipe_matches_the_env(terms):
    cfg = load_recipe("quickstart", ["env.field_model=paper_centre", f"env.obs.terms=[{','.join(terms)}]",
                                     "env.obs.history=4"])
    env = build_env(cfg, torch.device("cpu"), num_worlds=2)
    assert env.observation_spec["observation"].shape[-1] == cfg.env.obs.width
    assert [name for name, _ in cfg.env.obs.layout()] == terms


def test_target_error_closed_form_and_spec():
    scale = 2e-5
    env = with_observation(SimEAS(4, seed=5, config=SimEASConfig(obs_noise_std=1e-5)),
                           ObservationConfig(terms=["mr_pos", "target_pos", "target_error"], error_scale=scale))
    assert env.observation_spec["observation"].shape == (4, 9)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    roi = env.base_env.roi
    nxt = td["next"]
    e = nxt["target_pos"] - nxt["mr_pos_observed"]  # m, from what the camera reported
    span = torch.tensor(roi.size)
    want = torch.sign(e) * torch.log(1 + e.abs() / scale) / torch.log(1 + span / scale)
    assert torch.allclose(nxt["observation"][..., 6:], want, atol=1e-5)
    assert nxt["observation"][..., 6:].abs().max() <= 1.0
    # a 30 um error along x reads log(2.5) / log(1001) in a 20 mm ROI
    one = torch.tensor([[3e-5, 0.0, 0.0]])
    assert log_error(one, scale, torch.tensor(roi.size))[0, 0].item() == pytest.approx(0.1326, abs=1e-4)


def test_terms_do_not_depend_on_each_other():
    """Adding target_error after velocity leaves the first 9 floats unchanged."""
    a = _env(["mr_pos", "target_pos", "velocity", "target_error"])
    torch.manual_seed(0)
    td = a.rollout(3, break_when_any_done=False)
    b = _env(["mr_pos", "target_pos", "velocity"])
    torch.manual_seed(0)
    ref = b.rollout(3, break_when_any_done=False)
    assert td["next", "observation"].shape == (4, 3, 12)
    assert torch.allclose(td["next", "observation"][..., :9], ref["next", "observation"], atol=1e-6)


def test_targets_written_by_a_sampler_reach_the_observation_at_once():
    """A target sampler only writes target_pos; the builder (last) makes the observation agree on the same step."""
    targets = torch.tensor([[0.004, -0.003, 0.001], [-0.006, 0.002, -0.002]])
    obs = ObservationConfig(terms=["mr_pos", "target_pos", "target_error"])
    env = with_observation(SimEAS(2, seed=1), obs, [FixedTargets(targets)])
    td = env.reset()
    roi = env.base_env.roi
    assert torch.allclose(td["observation"][:, 3:6], roi.normalise(targets))
    want = log_error(targets - td["mr_pos_observed"], obs.error_scale, torch.tensor(roi.size))
    assert torch.allclose(td["observation"][:, 6:9], want, atol=1e-6)
    assert torch.allclose(td["distance"], S.distance(td["mr_pos"], targets))
    uniform = with_observation(SimEAS(2, seed=1), obs, [UniformTarget()])
    u = uniform.reset()
    assert torch.allclose(u["observation"][:, 3:6], roi.normalise(u["target_pos"]))


def test_widening_maps_observation_terms_by_name():
    """A [mr_pos, target_pos, target_error] policy widened to [.., velocity, target_error] keeps its function."""
    from microbot.runs import load_widened

    src = [("mr_pos", 3), ("target_pos", 3), ("target_error", 3)]
    dst = [("mr_pos", 3), ("target_pos", 3), ("velocity", 3), ("target_error", 3)]
    a9, a12 = make_actor(PPOConfig(), in_features=9), make_actor(PPOConfig(), in_features=12)
    load_widened(a12, a9.state_dict(), src, dst)
    obs = torch.rand(5, 9) * 2 - 1
    vel = torch.rand(5, 3)
    net9, net12 = a9.module[0].module.net, a12.module[0].module.net
    assert torch.allclose(net9(obs), net12(torch.cat([obs[:, :6], vel, obs[:, 6:]], -1)), atol=1e-6)
    with pytest.raises(ValueError, match="target_error, which this run's lacks"):
        load_widened(a12, a9.state_dict(), src, [("mr_pos", 3), ("target_pos", 3), ("velocity", 3), ("history", 3)])
    with pytest.raises(ValueError, match="do not match"):
        load_widened(a12, a9.state_dict(), [("mr_pos", 3), ("target_pos", 3)], dst)


def test_resume_refuses_a_different_observation_layout(tmp_path):
    from microbot.apps.training.train import train
    from microbot.errors import UserError

    tiny = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.total_frames=80", "ppo.minibatch_size=80",
            "log.mcap=false"]
    (tmp_path / "run").mkdir()
    run = train(load_recipe("quickstart", tiny), run=tmp_path / "run", progress=False)
    written = (run / "config.yaml").read_text()
    with pytest.raises(UserError, match=r"--resume .*\('velocity', 3\).*env.obs.terms"):
        train(load_recipe("quickstart", [*tiny, "env.obs.terms=[mr_pos,target_pos,target_error,velocity]",
                                         "ppo.total_frames=160"]), run=run, resume=True, progress=False)
    assert (run / "config.yaml").read_text() == written  # a refused resume loses nothing


def test_old_checkpoint_configs_map_onto_terms():
    """A checkpoint written with the flat env.obs_* keys reads back as the same observation, in the same order."""
    from microbot.runs import migrate_config

    old = {"name": "x", "env": {"obs_extension": "velocity", "obs_history": 4, "obs_target_error": True,
                                "obs_velocity_scale": 0.01, "floor_z": -0.005}}
    new = migrate_config(old)["env"]
    assert new["obs"] == {"terms": ["mr_pos", "target_pos", "velocity", "target_error"], "history": 4,
                          "velocity_scale": 0.01}
    assert "floor_z" not in new and "obs_extension" not in new


# --- the critic's own terms (an asymmetric actor-critic) --------------------------------------------------------
def _critic_env(n: int = 3, **kw):
    obs = ObservationConfig(terms=["mr_pos", "target_pos"], critic_terms=["plant"])
    return with_observation(SimEAS(n, seed=3, config=SimEASConfig(max_latency=2, **kw)), obs)


def test_the_plant_term_is_the_worlds_true_parameters_in_closed_form():
    """Latency 1 + action_delay 0.5 with max_latency 2 -> 1.5 / 3 = 0.5; moment x 0.8 -> -0.2; drag 1.3 -> 0.3;
    gain g -> g - 1 per coil; a world left nominal -> zeros. The policy's observation is the critic's first part."""
    env = _critic_env()
    base = env.base_env
    nominal = base.sim.cfg.mr.moment
    gain = torch.linspace(0.9, 1.25, 8)
    mask = torch.tensor([True, True, False])
    base.set_params(mask, latency=1, action_delay=0.5, moment=0.8 * nominal, drag_scale=1.3, field_gain=gain)
    want = torch.cat([torch.tensor([0.5, -0.2, 0.3]), gain - 1])
    td = env.reset()
    for step in range(2):
        crit = td["critic_observation"]
        assert crit.shape == (3, 6 + 11)
        assert torch.equal(crit[:, :6], td["observation"])
        assert torch.allclose(crit[:2, 6:], want.expand(2, 11), atol=1e-6), step
        assert crit[2, 6:].abs().max() == 0  # the nominal plant
        td = env.step(td.set("action", torch.zeros(3, 8)))["next"]
    base.set_params(latency=2, action_delay=1.0)  # the longest loop delay -> 1
    assert torch.allclose(base.plant_state()[:, 0], torch.ones(3))


def test_critic_observation_is_in_the_spec_only_with_critic_terms():
    env = _critic_env()
    spec = env.observation_spec
    assert spec["critic_observation"].shape == (3, 17) and spec["observation"].shape == (3, 6)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "critic_observation"].shape == (3, 3, 17)
    plain = _env(["mr_pos", "target_pos"], n=3)
    assert "critic_observation" not in plain.observation_spec.keys()  # noqa: SIM118 - no __contains__
    assert "critic_observation" not in plain.rollout(2)["next"].keys()  # noqa: SIM118 - a TensorDict's keys
    cfg = ObservationConfig(terms=["mr_pos", "target_pos"], critic_terms=["velocity", "plant"])
    assert cfg.critic_layout() == [("mr_pos", 3), ("target_pos", 3), ("velocity", 3), ("plant", 11)]
    assert cfg.critic_width == 20 and cfg.width == 6 and cfg.policy().critic_terms == []
    assert ObservationConfig().critic_width == 6 and ObservationConfig().critic_key == "observation"


def _fake_rig():
    """A RealEAS with no rig behind it (specs and plant_state only: nothing is read or driven)."""
    from microbot.envs.real_eas import RealEAS
    from microbot.hw.driver import CoilDriver
    from microbot.vision.calibration import RigCalibration
    from microbot.vision.sources import CameraError, FrameSource

    class Camera(FrameSource):
        def read(self, max_age_s=None):
            raise CameraError("no camera")

        def close(self) -> None:
            pass

    class Driver(CoilDriver):
        def __init__(self):
            pass

        def open(self) -> None:
            pass

    return RealEAS(Driver(), [Camera(), Camera()], RigCalibration.ideal(), seed=0)


def test_the_rig_gives_the_nominal_plant_with_the_sims_spec():
    rig = _fake_rig()
    assert torch.equal(rig.plant_state(), torch.zeros(1, 11))
    cfg = ObservationConfig(terms=["mr_pos", "target_pos"], critic_terms=["plant"])
    real, sim = with_observation(rig, cfg), with_observation(SimEAS(1), cfg)
    assert real.observation_spec["critic_observation"] == sim.observation_spec["critic_observation"]
    assert real.observation_spec["observation"] == sim.observation_spec["observation"]


def test_plant_is_the_critics_only():
    with pytest.raises(ValueError, match="only the critic may see it"):
        ObservationConfig(terms=["mr_pos", "plant"])
    with pytest.raises(ConfigError, match=r"env\.obs\.terms: plant .*env\.obs\.critic_terms"):
        load_recipe("quickstart", ["env.obs.terms=[mr_pos,target_pos,plant]"])
    for bad, match in ((["speed"], "critic_terms must be"), (["plant", "plant"], "repeat"),
                       (["mr_pos"], "repeat")):
        with pytest.raises(ValueError, match=match):
            ObservationConfig(terms=["mr_pos", "target_pos"], critic_terms=bad)
