"""System identification on sim data with known hidden parameters (each recovered within 5 %)."""
from __future__ import annotations

import json

import pytest
import torch
import yaml

from microbot.apps.rig.sysid import fit, load_samples, samples_from_rollout, to_recipe_yaml
from microbot.commands import main as cli_main
from microbot.envs import SimEAS, SimEASConfig
from microbot.recipes import load_recipe
from microbot.sim import MRParams

MR = MRParams()
HIDDEN_GAIN = torch.tensor([1.06, 0.93, 1.0, 1.08, 0.95, 1.03, 0.91, 1.05])


def _rollout(moment_f: float, drag: float, buoy_f: float, steps: int = 30, n: int = 32, seed: int = 5,
             latency: int = 0, gain: torch.Tensor = HIDDEN_GAIN):
    env = SimEAS(n, seed=seed, config=SimEASConfig(field_model="paper", obs_noise_std=1e-5, max_latency=latency))
    env.set_params(moment=MR.moment * moment_f, drag_scale=drag, buoyancy=MR.buoyancy * buoy_f,
                   field_gain=gain.expand(n, 8), **({"latency": latency} if latency else {}))
    from tensordict.nn import TensorDictModule

    gen = torch.Generator().manual_seed(seed)
    held = {"k": 0, "a": None}

    def excite(obs):  # random currents, each set held for 3 control steps (a zero-order-hold excitation)
        if held["k"] % 3 == 0:
            held["a"] = torch.rand(obs.shape[0], 8, generator=gen) * 2 - 1
        held["k"] += 1
        return held["a"]

    policy = TensorDictModule(excite, in_keys=["mr_pos_observed"], out_keys=["action"])
    td = env.rollout(steps, policy, break_when_any_done=False)
    return env, td


@pytest.fixture(scope="module")
def hidden():
    return _rollout(1.12, 1.3, 1.0)


def _check(r, moment_f, drag, buoy_f):
    err = {"moment": r.moment / (MR.moment * moment_f) - 1, "drag_scale": r.drag_scale / drag - 1,
           "buoyancy": r.buoyancy / (MR.buoyancy * buoy_f) - 1,
           "net_weight": r.net_weight / (MR.weight - MR.buoyancy * buoy_f) - 1,
           "gain": max(abs(g / h - 1) for g, h in zip(r.field_gain, HIDDEN_GAIN.tolist(), strict=True))}
    print({k: f"{100 * v:+.2f} %" for k, v in err.items()}, f"residual {r.residual_rms * 1e6:.2f} um/s",
          f"({100 * r.residual_rel:.2f} %), field residual {r.field_residual_rel:.2e}, n={r.samples}")
    for k, v in err.items():  # buoyancy is derived (W - net weight): its error is ~5x the net weight's
        assert abs(v) < 0.05, (k, v)
    return err


def test_recovers_moment_drag_gain_with_net_weight_anchor(hidden):
    env, td = hidden
    r = fit(samples_from_rollout(td, 0.05), env.sim.grid, anchor="net_weight")
    _check(r, 1.12, 1.3, 1.0)
    assert r.samples > 150 and r.residual_rel < 0.05
    # the continuous field model (not the sim's baked grid) gives the same parameters
    r2 = fit(samples_from_rollout(td, 0.05), env.field_model, anchor="net_weight")
    _check(r2, 1.12, 1.3, 1.0)


def test_recovers_buoyancy_with_drag_anchor():
    env, td = _rollout(0.9, 0.8, 1.25, seed=9)
    r = fit(samples_from_rollout(td, 0.05), env.sim.grid, anchor="drag_scale", anchor_value=0.8)
    _check(r, 0.9, 0.8, 1.25)
    r = fit(samples_from_rollout(td, 0.05), env.sim.grid, anchor="moment", anchor_value=0.9 * MR.moment)
    _check(r, 0.9, 0.8, 1.25)


def test_wrong_anchor_scales_everything_and_residual_flags_model_error(hidden):
    env, td = hidden
    s = samples_from_rollout(td, 0.05)
    good = fit(s, env.sim.grid)
    off = fit(s, env.sim.grid, anchor="drag_scale", anchor_value=2.6)  # twice the truth
    assert off.moment / good.moment == pytest.approx(2.6 / good.drag_scale, rel=1e-6)
    assert off.residual_rms == pytest.approx(good.residual_rms, rel=1e-9)  # not identifiable: same fit
    from microbot.magnetics import load_field_model

    wrong = fit(s, load_field_model("paper_centre"))  # a wrong field model: the residual grows
    assert wrong.residual_rel > 2 * good.residual_rel


def test_mcap_round_trip_and_cli_writes_a_usable_recipe_fragment(hidden, tmp_path, monkeypatch):
    from microbot.recording import RolloutLogger

    env, td = hidden
    path = tmp_path / "rig.mcap"
    with RolloutLogger(path, mode="eval", worlds=32, control_period_s=0.05, overwrite=True) as log:
        log.log(td)
    from_mcap = load_samples([path])
    assert len(from_mcap) == td.numel()
    r = fit(from_mcap, env.sim.grid)
    _check(r, 1.12, 1.3, 1.0)
    rc = cli_main(["sysid", str(path), "--spread", "0.05", "--out", str(tmp_path / "fit")])
    assert rc == 0
    out = tmp_path / "fit" / "sysid.yaml"
    frag = yaml.safe_load(out.read_text())
    fit_json = json.loads((tmp_path / "fit" / "sysid.json").read_text())
    assert abs(fit_json["drag_scale"] / 1.3 - 1) < 0.05
    lo, hi = frag["randomize"]["drag_scale"]
    assert lo < 1.3 < hi
    recipe = tmp_path / "r.yaml"
    recipe.write_text(f"name: fitted\n{out.read_text()}")
    cfg = load_recipe(recipe)
    assert cfg.randomize.moment[0] < 1.12 < cfg.randomize.moment[1]
    # the fragment drives the sim: per-coil gains as fitted, within the spread
    from microbot.curriculum import DomainRandomization

    drawn = DomainRandomization(cfg.randomize).sample(env, 4)
    assert torch.allclose(drawn["field_gain"] / HIDDEN_GAIN, torch.ones(4, 8), atol=0.06)
    assert to_recipe_yaml(r).count("randomize:") == 1


def test_bad_input(tmp_path, hidden):
    env, td = hidden
    with pytest.raises(ValueError, match="anchor"):
        fit(samples_from_rollout(td), env.sim.grid, anchor="viscosity")
    with pytest.raises(FileNotFoundError, match="run directory"):
        load_samples([tmp_path])
    with pytest.raises(ValueError, match="at least 20"):
        fit(samples_from_rollout(td[:1, :5]), env.sim.grid)
    assert cli_main(["sysid", str(tmp_path / "none.mcap")]) == 2


def _as_a_rig_logs(env, td):
    """The rollout as a rig logs it: the *commanded* currents (a rig cannot see what its coils carry), each step
    with the step before's (0 A at the start), and no measured field (a rig's is its model's)."""
    cmd = td["action"] * env.cfg.i_max
    td.set(("next", "currents"), cmd)
    td.set("currents", torch.cat([torch.zeros_like(cmd[:, :1]), cmd[:, :-1]], 1))
    return td.exclude(("next", "field"))


@pytest.mark.parametrize("latency", [0, 1])
def test_the_loop_delay_is_found_from_the_commanded_currents(latency):
    env, td = _rollout(1.12, 1.3, 1.0, seed=11, latency=latency, gain=torch.ones(8))  # coils act `latency` late
    r = fit(samples_from_rollout(_as_a_rig_logs(env, td), 0.05), env.sim.grid)
    # the sim turns the MR within its first substep after a field jump: a sliver more than the whole step
    assert r.extra["latency_steps"] == pytest.approx(latency, abs=0.15), r.extra["latency_residual_rel"]
    assert r.moment == pytest.approx(MR.moment * 1.12, rel=0.05) and r.drag_scale == pytest.approx(1.3, rel=0.05)
    text = to_recipe_yaml(r)
    assert ("latency: [1, 1]" in text and "max_latency: 1" in text) == (latency == 1), text
    assert ("action_delay" in text) == (latency == 1)
    frag = yaml.safe_load(text)
    cfg = load_recipe("quickstart", [f"{k}={json.dumps(v)}" for k, v in
                                     {**{f"randomize.{a}": b for a, b in frag["randomize"].items()},
                                      **{f"env.{a}": b for a, b in frag.get("env", {}).items()}}.items()])
    assert (cfg.randomize.latency == [1, 1]) == (latency == 1)  # a valid recipe fragment either way
