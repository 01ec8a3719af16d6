"""Domain randomisation at reset, the flow recipes end to end (retrain from a 6-input checkpoint), robustness curve."""
from __future__ import annotations

import json

import pytest
import torch
from torchrl.envs import TransformedEnv

from microbot.apps.evaluation.robustness import robustness_curve
from microbot.apps.training.train import train
from microbot.curriculum import DomainRandomization, RandomizeConfig
from microbot.envs import SimEAS, SimEASConfig
from microbot.errors import ConfigError as RecipeError
from microbot.recipes import load_recipe
from microbot.runs import load_checkpoint
from microbot.sim import MRParams
from microbot.task import build_env

MR = MRParams()
TINY = ["env.field_model=paper_centre", "env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=32", "eval.n=4", "eval.heatmap=false", "eval.steps=3",
        "log.mcap=false", "log.tensorboard=false"]


def _env(cfg: RandomizeConfig, n: int = 64, max_latency: int = 3) -> TransformedEnv:
    base = SimEAS(n, seed=1, config=SimEASConfig(field_model="paper_centre", max_latency=max_latency))
    return TransformedEnv(base, DomainRandomization(cfg, seed=7))


RANGES = RandomizeConfig(moment=[0.8, 1.2], drag_scale=[0.5, 2.0], buoyancy=[0.9, 1.1], field_gain=[0.95, 1.05],
                         latency=[0, 2], obs_noise=[0.0, 2e-5], friction=[0.1, 0.6])


def _params(base) -> dict[str, torch.Tensor]:
    s = base.sim
    return {"moment": s.moment.clone(), "drag_scale": s.drag_scale.clone(), "buoyancy": s.buoyancy.clone(),
            "field_gain": s.gain.clone(), "latency": base.latency.clone(), "obs_noise": base.obs_noise[:, 0].clone(),
            "friction": s.friction.clone()}


def test_reset_draws_per_world_parameters_in_range():
    env = _env(RANGES)
    env.reset()
    p = _params(env.base_env)
    lims = {"moment": [0.8 * MR.moment, 1.2 * MR.moment], "buoyancy": [0.9 * MR.buoyancy, 1.1 * MR.buoyancy],
            "drag_scale": [0.5, 2.0], "field_gain": [0.95, 1.05], "latency": [0, 2], "obs_noise": [0.0, 2e-5],
            "friction": [0.1, 0.6]}
    for k, (lo, hi) in lims.items():
        v = p[k].double()
        assert v.min() >= lo * (1 - 1e-6) and v.max() <= hi * (1 + 1e-6), k
        assert v.std() > 0.15 * (hi - lo) / 12**0.5, k  # spread over the range, not a constant
    assert p["latency"].unique().numel() == 3
    assert p["field_gain"].std(dim=1).min() > 0  # per coil
    # MuJoCo sees the new drag and friction
    dmp = env.base_env.sim.dof_damping[:, 0].double()
    assert torch.allclose(dmp, p["drag_scale"].double() * MR.drag_perpendicular, rtol=1e-5)
    assert torch.allclose(env.base_env.sim.geom_friction[:, 0, 0].double(), p["friction"].double(), rtol=1e-6)


def test_partial_reset_redraws_only_reset_worlds_and_seed_reproduces():
    env = _env(RANGES, n=16)
    td = env.reset()
    before = _params(env.base_env)
    mask = torch.zeros(16, dtype=torch.bool)
    mask[::3] = True
    td.set("_reset", mask[:, None])
    env.reset(td)
    after = _params(env.base_env)
    for k in before:
        assert torch.equal(before[k][~mask], after[k][~mask]), k
        assert not torch.equal(before[k][mask], after[k][mask]), k
    again = _env(RANGES, n=16)
    again.reset()
    assert torch.equal(_params(again.base_env)["moment"], before["moment"])


def test_randomised_drag_changes_sinking():
    env = _env(RandomizeConfig(drag_scale=[0.5, 2.0]), n=16)
    td = env.reset()
    env.base_env.sim.qpos[:, 2] = 0.004
    for _ in range(2):
        td = env.step(td.set("action", torch.zeros(16, 8)))["next"]
    vz = -env.base_env.sim.velocity[:, 2]
    s = env.base_env.sim.drag_scale
    assert torch.allclose(vz * s, (vz * s).mean().expand(16), rtol=0.02)  # v ∝ 1 / drag


def test_field_gain_nominal_sets_per_coil_gains():
    g = [1.1, 0.9, 1.0, 1.05, 0.95, 1.0, 1.2, 0.8]
    env = _env(RandomizeConfig(field_gain_nominal=g), n=4)
    env.reset()
    assert torch.allclose(env.base_env.sim.gain, torch.tensor(g).expand(4, 8))
    env = _env(RandomizeConfig(field_gain_nominal=g, field_gain=[0.9, 1.1]), n=64)
    env.reset()
    ratio = env.base_env.sim.gain / torch.tensor(g)
    assert ratio.min() >= 0.9 - 1e-6 and ratio.max() <= 1.1 + 1e-6 and ratio.std() > 0.03
    with pytest.raises(ValueError, match="field_gain_nominal"):
        _env(RandomizeConfig(field_gain_nominal=[1.0, 1.0]), n=2).reset()
    with pytest.raises(ValueError, match="field_gain_nominal"):
        RandomizeConfig(field_gain_nominal=[1.0, -1.0])


def test_bad_ranges():
    with pytest.raises(ValueError, match="moment"):
        RandomizeConfig(moment=[1.2, 0.8])
    with pytest.raises(ValueError, match="drag_scale"):
        RandomizeConfig(drag_scale=[0.0, 1.0])
    with pytest.raises(ValueError, match="latency"):
        RandomizeConfig(latency=[0, 1.5])
    with pytest.raises(ValueError, match="max_latency"):
        _env(RandomizeConfig(latency=[0, 5]), n=2, max_latency=2).reset()
    with pytest.raises(ValueError, match="flow"):
        _env(RandomizeConfig(flow_mean=[0.0, 1e-3]), n=2).reset()
    with pytest.raises(RecipeError, match="randomize.friction"):
        load_recipe("quickstart", ["randomize.friction=[0.5,0.1]"])
    with pytest.raises(RecipeError, match="scene"):
        load_recipe("quickstart", ["env.scene=nowhere"])
    with pytest.raises(RecipeError, match="env.obs.terms"):
        load_recipe("quickstart", ["env.obs.terms=[mr_pos,acceleration]"])
    with pytest.raises(RecipeError, match="max_latency"):  # across sections: refused at the recipe
        load_recipe("quickstart", ["randomize.latency=[0,3]"])
    with pytest.raises(RecipeError, match="needs a flow"):
        load_recipe("quickstart", ["randomize.flow_mean=[0.0,1e-3]"])


def test_flow_recipe_env_is_the_channel_with_flow():
    cfg = load_recipe("flow_1p5mm_s",
                      TINY + ["env.obs.terms=[mr_pos,target_pos,velocity]", "randomize.flow_mean=[1.0e-3,2.0e-3]"])
    env = build_env(cfg, torch.device("cpu"), num_worlds=8)
    base = env.base_env
    assert base.sim.flow is not None and base.roi.size == (0.018, 0.007, 0.007)
    assert env.observation_spec["observation"].shape == (8, 9)
    td = env.reset()
    assert base.sim.flow.mean_velocity.min() >= 1e-3 and base.sim.flow.mean_velocity.std() > 0
    assert base.sim.flow.phase.std() > 0  # pump phase drawn per world
    td = env.rollout(3, tensordict=td, auto_reset=False)
    assert base.sim.flow_velocity[:, 0].abs().max() > 0


@pytest.fixture(scope="module")
def flow_run(tmp_path_factory):
    """Stage-4-like 6-input run, then the 1 mm/s flow recipe with the velocity extension starting from it."""
    stage4 = train(load_recipe("stage4_fixed_distance", TINY), run=tmp_path_factory.mktemp("s4"), progress=False)
    cfg = load_recipe("flow_1mm_s", TINY + [f"init_from={stage4}", "env.obs.terms=[mr_pos,target_pos,velocity]"])
    return stage4, train(cfg, run=tmp_path_factory.mktemp("flow"), progress=False)


def test_flow_retrain_widens_the_stage4_actor(flow_run):
    stage4, flow = flow_run
    w6 = load_checkpoint(stage4)["actor"]
    w9 = load_checkpoint(flow)["actor"]
    k = next(k for k, v in w9.items() if v.ndim == 2 and v.shape[1] == 9)
    assert w6[k].shape[1] == 6
    # the widened net computes exactly what the 6-input one did, whatever the extra inputs hold
    from microbot.control.ppo import PPOConfig, make_actor
    from microbot.runs import load_widened

    a6, a9 = make_actor(PPOConfig(), in_features=6), make_actor(PPOConfig(), in_features=9)
    a6.load_state_dict(w6)
    load_widened(a9, w6, [("mr_pos", 3), ("target_pos", 3)], [("mr_pos", 3), ("target_pos", 3), ("velocity", 3)])
    obs = torch.rand(5, 6) * 2 - 1
    net6, net9 = a6.module[0].module.net, a9.module[0].module.net
    assert torch.allclose(net6(obs), net9(torch.cat([obs, torch.rand(5, 3)], -1)), atol=1e-6)


def test_robustness_curve_png(flow_run, tmp_path):
    stage4, _ = flow_run
    res = robustness_curve(stage4, ["moment", "drag_scale"], [0.5, 1.0, 2.0], tmp_path, n=8)
    assert (tmp_path / "robustness.png").stat().st_size > 5000
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert data == json.loads(json.dumps(res))
    ys = res["final_distance_um"]["moment"]
    assert len(ys) == 3 and len(set(ys)) == 3 and min(ys) > 0  # the mismatch changes the outcome
    with pytest.raises(ValueError, match="robustness parameter"):
        robustness_curve(stage4, ["mass"], [1.0], tmp_path)
