"""Waypoint follower and trajectories: closed-form trajectories, exact switching counts on a toy env, PID in sim."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Binary, Composite
from torchrl.envs import EnvBase

from microbot import spec as S
from microbot.apps.navigation.follow import follow
from microbot.errors import ConfigError
from microbot.planning.trajectories import check_inside, s_curve, spiral
from microbot.recipes import TrajectoryConfig, load_trajectory, trajectories_dir


# --- trajectories ---------------------------------------------------------------------------------------------
def test_spiral_closed_form():
    w = spiral(21, radius=3e-3, turns=1.5, z_start=-2e-3, z_end=4e-3, centre=(1e-3, -1e-3))
    r = np.hypot(w[:, 0] - 1e-3, w[:, 1] + 1e-3)
    assert np.allclose(r, 3e-3) and np.allclose(w[:, 2], np.linspace(-2e-3, 4e-3, 21))
    phi = np.unwrap(np.arctan2(w[:, 1] + 1e-3, w[:, 0] - 1e-3))
    assert phi[-1] - phi[0] == pytest.approx(2 * np.pi * 1.5)


def test_s_curve_is_planar_and_spans_its_length():
    w = s_curve(41, length=14e-3, amplitude=4e-3, z=-4e-3)
    assert np.all(w[:, 2] == pytest.approx(-4e-3))
    assert w[0, 0] == pytest.approx(-7e-3) and w[-1, 0] == pytest.approx(7e-3)
    assert np.max(np.abs(w[:, 1])) == pytest.approx(4e-3, rel=1e-2)
    assert w[10, 1] > 0 > w[30, 1]  # one S: up, then down


@pytest.mark.parametrize("make", [lambda: spiral(10, radius=12e-3), lambda: spiral(10, z_end=6e-3),
                                  lambda: s_curve(10, length=30e-3), lambda: s_curve(10, z=-6e-3)])
def test_trajectory_outside_roi_is_refused(make):
    with pytest.raises(ValueError, match="outside the ROI"):
        make()


def test_check_inside_rejects_bad_shapes():
    with pytest.raises(ValueError, match="finite"):
        check_inside(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        check_inside(np.array([[0.0, np.nan, 0.0]]))


@pytest.mark.parametrize("path", sorted(trajectories_dir().glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_trajectory_recipes(path):
    cfg = load_trajectory(path)
    w = cfg.waypoints()
    assert w.shape == (cfg.n, 3) and cfg.reach_radius == pytest.approx(50e-6) and cfg.max_steps == 100
    check_inside(w)
    if cfg.kind == "s_curve" or (cfg.kind == "circle" and cfg.plane == "xy"):
        assert np.ptp(w[:, 2]) == 0  # z held
    elif cfg.kind == "circle":
        assert np.ptp(w[:, 1]) == 0 and np.ptp(w[:, 2]) > 7e-3  # y held: up and down against gravity
    else:
        assert np.ptp(w[:, 2]) > 0 and np.ptp(w[:, 0]) > 0 and np.ptp(w[:, 1]) > 0


def test_the_paper_trajectories_are_shipped():
    assert {load_trajectory(n).kind for n in ("traj_spiral", "traj_scurve")} == {"spiral", "s_curve"}
    hover, gravity = load_trajectory("traj_hover"), load_trajectory("traj_gravity")
    assert (hover.kind, hover.plane, gravity.kind, gravity.plane) == ("circle", "xy", "circle", "xz")


def test_bad_trajectory_recipe_names_key_and_file(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("name: t\nkind: spiral\nradiuss_mm: 3\n")
    with pytest.raises(ConfigError, match=r"t\.yaml.*radiuss_mm"):
        load_trajectory(p)
    p.write_text("name: t\nkind: loop\n")
    with pytest.raises(ConfigError, match=r"t\.yaml.*kind"):
        load_trajectory(p)
    p.write_text("name: t\nkind: spiral\nradius_mm: 11\n")
    with pytest.raises(ConfigError, match="outside the ROI"):
        load_trajectory(p)
    with pytest.raises(ConfigError, match="traj_spiral"):
        load_trajectory("no_such_trajectory")
    # overrides use the same loader
    with pytest.raises(ConfigError, match=r"command line: spiral point 0 \(12, 0, -3\) mm is outside the ROI"):
        load_trajectory("traj_spiral", ["radius_mm=12"])
    assert load_trajectory("traj_spiral", ["n=5"]).waypoints().shape == (5, 3)
    assert TrajectoryConfig(name="x", kind="s_curve").waypoints().shape == (40, 3)


# --- follower on a toy env with exact dynamics -------------------------------------------------------------------
class HalfwayEnv(EnvBase):
    """Toy env with the microbot spec: the MR moves by ``gain`` x action[:3] x ROI half-size each step."""

    batch_locked = True

    def __init__(self, num_worlds: int = 2, gain: float = 0.5):
        super().__init__(batch_size=torch.Size([num_worlds]))
        self.roi, self.gain = S.ROI(), gain
        self.cfg = type("Cfg", (), {"control_period": 0.05})()
        S.set_specs(self)
        self.full_done_spec = Composite(
            {k: Binary(n=1, shape=(num_worlds, 1), dtype=torch.bool) for k in ("done", "terminated", "truncated")},
            shape=self.batch_size)
        self.pos = torch.zeros(num_worlds, 3)

    def _obs(self, target):
        W = self.batch_size[0]
        done = torch.zeros(W, 1, dtype=torch.bool)
        return TensorDict({
            **S.state(self.pos.clone(), self.pos.clone(), target.clone(), self.roi), "currents": torch.zeros(W, 8),
            "mr_axis": torch.tensor([[0.0, 0, 1]]).expand(W, 3).clone(),
            "field": torch.zeros(W, 3), "done": done, "terminated": done.clone(), "truncated": done.clone(),
        }, batch_size=self.batch_size)

    def _reset(self, td=None, start_pos=None, **kw):
        self.pos = torch.zeros(self.batch_size[0], 3) if start_pos is None else start_pos.clone()
        return self._obs(torch.zeros_like(self.pos))

    def _step(self, td):
        self.pos = self.pos + self.gain * td["action"][:, :3] * self.roi.half()
        out = self._obs(td["target_pos"])
        out.set("reward", -out["distance"])
        return out

    def _set_seed(self, seed):
        pass


def _towards(obs):  # a "policy": the normalised error vector, padded to 8 outputs
    return torch.cat([obs[..., 3:] - obs[..., :3], torch.zeros(*obs.shape[:-1], 5)], -1)


class Towards(torch.nn.Module):
    def forward(self, observation):
        return _towards(observation)


class Still(torch.nn.Module):
    def forward(self, observation):
        return torch.zeros(*observation.shape[:-1], 8)


WPS = np.array([[4e-3, 0, 0], [4e-3, 4e-3, 0], [0, 4e-3, 2e-3]])


def test_follower_steps_match_the_geometric_closed_form():
    env = HalfwayEnv(gain=0.5)  # halves the distance every step
    pol = TensorDictModule(Towards(), in_keys=["observation"], out_keys=["action"])
    r = follow(env, pol, WPS, reach_radius=50e-6, max_steps=100, control_period=0.05)
    d0 = np.linalg.norm(np.diff(np.vstack([[0, 0, 0], WPS]), axis=0), axis=1)
    # after reaching waypoint k the MR sits within 50 um of it, so the next start is d0[k] up to that error
    n = [math.ceil(math.log(50e-6 / d) / math.log(0.5) - 1e-9) for d in d0]
    assert r.finished.all() and r.reached.all()
    assert r.steps[0].tolist() == pytest.approx(n, abs=1)
    assert r.steps[0, 0].item() == n[0]  # first leg starts exactly at the origin
    assert (r.error < 50e-6).all() and (r.error >= r.min_distance - 1e-9).all()
    assert r.rollout.shape == (2, int(r.steps[0].sum()))
    assert r.reach_time_s[0].sum().item() == pytest.approx(0.05 * r.steps[0].sum().item())
    assert (r.index[0, : n[0]] == 0).all() and r.index[0, n[0]] == 1  # the transform switched right then
    assert r.summary()["reached"]["fraction"] == 1.0


def test_follower_gives_up_a_waypoint_after_max_steps():
    env = HalfwayEnv()
    pol = TensorDictModule(Still(), in_keys=["observation"], out_keys=["action"])
    r = follow(env, pol, WPS, reach_radius=50e-6, max_steps=7, control_period=0.05)
    assert r.steps.tolist() == [[7, 7, 7]] * 2 and not r.reached.any() and r.finished.all()
    assert r.error[0].tolist() == pytest.approx(np.linalg.norm(WPS, axis=1).tolist(), rel=1e-6)  # MR never moved
    assert r.rollout.shape == (2, 21)


def test_follower_max_total_steps_leaves_worlds_unfinished():
    env = HalfwayEnv()
    pol = TensorDictModule(Still(), in_keys=["observation"], out_keys=["action"])
    r = follow(env, pol, WPS, max_steps=7, max_total_steps=10, control_period=0.05)
    assert not r.finished.any() and r.steps[0].tolist() == [7, 3, 0]
    assert math.isnan(r.error[0, 2]) and r.error[0, 1] == pytest.approx(np.linalg.norm(WPS[1]), rel=1e-6)


def test_follower_bad_input():
    env = HalfwayEnv()
    pol = TensorDictModule(Still(), in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="waypoints"):
        follow(env, pol, np.zeros((3, 2)), control_period=0.05)
    with pytest.raises(ValueError, match="reach_radius"):
        follow(env, pol, WPS, reach_radius=0.0, control_period=0.05)
    with pytest.raises(ValueError, match="outside the ROI"):
        follow(env, pol, WPS, start=(0, 0, 0.02), control_period=0.05)


def test_follower_starts_where_asked():
    env = HalfwayEnv()
    pol = TensorDictModule(Still(), in_keys=["observation"], out_keys=["action"])
    r = follow(env, pol, WPS, max_steps=2, start=(1e-3, 2e-3, -1e-3), control_period=0.05)
    assert torch.allclose(r.positions[:, 0], torch.tensor([[1e-3, 2e-3, -1e-3]] * 2))


# --- the PID follows a spiral in sim -----------------------------------------------------------------------------
def test_pid_follows_a_spiral_in_sim():
    """The PID's steady error in this sim is ~0.5-1.5 mm (see the report), so the reach radius is generous."""
    from microbot.envs import SimEAS, SimEASConfig
    from microbot.runs import make_pid

    base = SimEAS(2, config=SimEASConfig(field_model="paper_centre"), seed=0)
    pol = make_pid(base)
    wps = spiral(5, radius=3e-3, turns=0.75, z_start=-2e-3, z_end=2e-3)
    r = follow(base, pol, wps, reach_radius=1.6e-3, max_steps=40, start=wps[0])
    assert r.finished.all() and r.reached.all()
    assert r.steps[:, 0].tolist() == [1, 1]  # started on the first waypoint
    assert (r.steps[:, 1:] < 40).all()  # each 2.3-mm leg was covered before the cap
    legs = np.linalg.norm(np.diff(wps, axis=0), axis=1)
    moved = (r.positions[:, -1] - r.positions[:, 0]).norm(dim=-1)
    assert (moved > 0.5 * np.linalg.norm(wps[-1] - wps[0])).all() and legs.min() > 2e-3


def test_run_trajectory_recipe_logs_the_path(tmp_path):
    from dataclasses import replace

    from microbot.apps.navigation.follow import run_trajectory

    cfg = replace(load_trajectory("traj_scurve"), n=4, reach_radius_um=1600.0, max_steps=30)
    r = run_trajectory(cfg, mcap=str(tmp_path / "t.mcap"))
    assert r.finished.all() and r.waypoints.shape == (4, 3)
    assert np.allclose(r.waypoints.numpy(), cfg.waypoints(), atol=1e-7)
    from mcap.reader import make_reader

    from microbot.logging.schemas import TOPIC_SCENE_PATH

    with open(tmp_path / "t.mcap", "rb") as f:
        assert TOPIC_SCENE_PATH in {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
