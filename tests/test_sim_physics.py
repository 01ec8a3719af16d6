"""The batched simulation against the closed forms of physics.md (CPU, Warp's cpu device)."""
from __future__ import annotations

import math

import pytest
import torch

from microbot.magnetics import ConstantActuation, dipole_wrench, field_at, gradient_at, load_field_model
from microbot.sim import BatchedSim, MRParams, MujocoSim, SimConfig

MR = MRParams()
FLOOR = -0.005

@pytest.fixture(scope="module", params=[BatchedSim, MujocoSim], ids=["warp", "mujoco"])
def Sim(request):
    """Each test runs on both physics backends (MuJoCo-Warp and MuJoCo's C engine)."""
    return request.param


def _probe_model() -> ConstantActuation:
    """Coil 0: uniform Bz 1 T/A. Coil 1: uniform Bx 1 T/A. Coil 2: dBz/dz = 1 T/(m A) (traceless, symmetric)."""
    f = torch.zeros(3, 8, dtype=torch.float64)
    g = torch.zeros(3, 3, 8, dtype=torch.float64)
    f[2, 0] = 1.0
    f[0, 1] = 1.0
    g[0, 0, 2], g[1, 1, 2], g[2, 2, 2] = -0.5, -0.5, 1.0
    return ConstantActuation(f, g, name="probe")


@pytest.fixture(scope="module")
def sim(Sim) -> BatchedSim:
    return Sim(4, _probe_model(), SimConfig(physics_dt=0.01, control_period=0.05))


def _reset(sim, pos, axis):
    n = sim.num_worlds
    sim.reset(torch.ones(n, dtype=torch.bool), torch.as_tensor(pos, dtype=torch.float32).expand(n, 3),
              torch.as_tensor(axis, dtype=torch.float32).expand(n, 3))


def test_sinking_speed_matches_stokes(sim):
    # world 0, 1: axis horizontal (drag f_perp); world 2, 3: vertical (drag f_par); no field
    n = sim.num_worlds
    axes = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, 1.0]])
    sim.reset(torch.ones(n, dtype=torch.bool), torch.tensor([[0.0, 0.0, 0.004]] * n), axes)
    sim.currents.zero_()
    sim.step()
    sim.step()
    vz = -sim.velocity[:, 2]
    net = MR.weight - MR.buoyancy
    expected = torch.tensor([net / MR.drag_perpendicular] * 2 + [net / MR.drag_parallel] * 2)
    assert torch.allclose(vz.double(), expected.double(), rtol=0.10)
    assert expected[0] == pytest.approx(3.2e-3, rel=0.05)  # physics.md: ≈ 3.2 mm/s


def test_rests_on_floor(sim):
    _reset(sim, [0.002, -0.003, -0.004], [1.0, 0.0, 0.0])
    sim.currents.zero_()
    for _ in range(8):  # 0.4 s: falls the last ~0.8 mm and settles
        sim.step()
    z = sim.position[:, 2]
    assert torch.allclose(z, torch.full_like(z, FLOOR + MR.radius), atol=2e-5)
    assert sim.velocity.norm(dim=1).max() < 1e-4


@pytest.mark.parametrize("ratio, rises", [(1.15, True), (0.85, False)])
def test_levitation_threshold(sim, ratio, rises):
    g_lev = MR.levitation_gradient
    # (rho - rho_f) g / M, independent of size: physics.md's ~61 mT/m is for M = 1.05 MA/m; 58 mT/m at the
    # paper's moment (M = 1.104 MA/m); 56-67 mT/m over NdFeB's 0.95-1.15 MA/m
    assert g_lev == pytest.approx((MR.density - MR.fluid_density) * 9.81 / MR.magnetisation)
    assert 55e-3 < g_lev < 68e-3 and MR.moment == pytest.approx(11.1e-5, rel=1e-3)
    _reset(sim, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    sim.currents.zero_()
    sim.currents[:, 0] = 10e-3  # 10 mT up holds the MR vertical
    sim.currents[:, 2] = ratio * g_lev
    z0 = sim.position[:, 2].clone()
    for _ in range(4):
        sim.step()
    dz = sim.position[:, 2] - z0
    if rises:
        assert (dz > 1e-5).all()
    else:
        assert (dz < -1e-5).all()


def test_aligns_with_field_within_50ms(sim):
    _reset(sim, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    sim.currents.zero_()
    sim.currents[:, 1] = 10e-3  # 10 mT along x, MR starts along z (90°)
    sim.step()  # one 50 ms control step
    angle = torch.rad2deg(torch.acos(sim.axis[:, 0].clamp(-1, 1)))
    assert (angle < 5.0).all()


def test_rotation_follows_overdamped_closed_form(Sim):
    """Weak field: the angle obeys f_r dθ/dt = -|m||B| sin θ, i.e. tan(θ/2) = tan(θ0/2) exp(-|m||B| t / f_r)."""
    sim = Sim(1, _probe_model(), SimConfig(physics_dt=0.002, control_period=0.01))
    b = 0.05e-3  # 50 uT along x: time constant f_r / (|m| B) ≈ 72 ms
    theta0 = math.radians(80)
    _reset(sim, [0.0, 0.0, 0.0], [math.cos(theta0), 0.0, math.sin(theta0)])
    sim.currents.zero_()
    sim.currents[:, 1] = b
    rate = MR.moment * b / MR.drag_rotation
    for k in range(1, 9):
        sim.step()
        t = k * 0.01
        expected = 2 * math.atan(math.tan(theta0 / 2) * math.exp(-rate * t))
        got = math.acos(max(-1.0, min(1.0, sim.axis[0, 0].item())))
        assert got == pytest.approx(expected, abs=math.radians(1.0))


def test_wrench_equals_dipole_formula_from_field_model(Sim):
    model = load_field_model("octomag")
    sim = Sim(3, model, SimConfig(physics_dt=0.01, control_period=0.01))
    pos = torch.tensor([[0.003, -0.002, 0.001], [-0.006, 0.004, -0.003], [0.0, 0.007, 0.002]])
    axis = torch.nn.functional.normalize(torch.tensor([[0.3, 0.4, 0.8], [1.0, 0.0, 0.0], [-0.2, 0.9, 0.1]]), dim=1)
    sim.reset(torch.ones(3, dtype=torch.bool), pos, axis)
    cur = (torch.rand(3, 8) - 0.5) * 16
    sim.currents.copy_(cur)
    sim.reset(torch.zeros(3, dtype=torch.bool), pos, axis)  # no world reset: recomputes the wrench only
    f, g = model.field_and_gradient(sim.position.double())
    b, grad = field_at(f, cur.double()), gradient_at(g, cur.double())
    m = MR.moment * sim.axis.double()
    force, torque = dipole_wrench(m, b, grad)
    assert torch.allclose(sim.field.double(), b, rtol=2e-3, atol=1e-6 * b.norm().item())
    assert torch.allclose(sim.force.double(), force, rtol=1e-2, atol=1e-2 * force.norm(dim=1).max().item())
    assert torch.allclose(sim.torque.double(), torque, rtol=2e-3, atol=2e-3 * torque.norm(dim=1).max().item())
    # the applied force on an MR at rest and aligned with B is the dipole force plus buoyancy
    aligned = torch.nn.functional.normalize(b, dim=1).float()
    sim.reset(torch.ones(3, dtype=torch.bool), pos, aligned)
    sim.currents.copy_(cur)
    sim.reset(torch.zeros(3, dtype=torch.bool), pos, aligned)
    force, _ = dipole_wrench(MR.moment * sim.axis.double(), b, grad)
    applied = sim.xfrc[:, sim.body, :3].double()
    assert torch.allclose(applied - force, torch.tensor([0, 0, MR.buoyancy], dtype=torch.float64).expand(3, 3),
                          atol=1e-2 * force.norm(dim=1).max().item())


def test_force_uses_the_realigned_axis_after_a_field_flip(Sim):
    """After the field reverses, the MR turns in ~1 ms; over a 10 ms step the force must follow the new axis."""
    sim = Sim(1, _probe_model(), SimConfig(physics_dt=0.01, control_period=0.01))
    _reset(sim, [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])  # pointing down, field up: turns over at once
    sim.currents.zero_()
    sim.currents[:, 0] = 10e-3  # 10 mT up
    sim.currents[:, 2] = 0.2  # dBz/dz = 0.2 T/m: pulls an up-pointing MR up
    sim.reset(torch.zeros(1, dtype=torch.bool), sim.position.clone(), sim.axis.clone())
    applied_z = sim.xfrc[0, sim.body, 2].item() - MR.buoyancy
    assert applied_z > 0.5 * MR.moment * 0.2  # pulled up (the stale, down-pointing axis would push down)


def test_physics_dt_bound():
    with pytest.raises(ValueError, match="physics_dt"):
        SimConfig(physics_dt=0.05)
    with pytest.raises(ValueError, match="control_period"):
        SimConfig(control_period=0.0)
    with pytest.raises(ValueError, match="multiple of physics_dt"):
        SimConfig(physics_dt=0.01, control_period=0.025)
    assert SimConfig(physics_dt=0.01, control_period=0.05).substeps == 5


def test_solver_iterations_reach_the_model_and_bad_ones_are_refused(Sim):
    sim = Sim(1, _probe_model(), SimConfig(solver_iterations=3, ls_iterations=2))
    assert (sim.mjm.opt.iterations, sim.mjm.opt.ls_iterations) == (3, 2)
    for bad in (0, 2.5, -1):
        with pytest.raises(ValueError, match="solver_iterations"):
            SimConfig(solver_iterations=bad)
