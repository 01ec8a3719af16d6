"""Duct flow (microbot.sim.flow) against closed forms, and a free MR in the flow of the channel scene."""
from __future__ import annotations

import pytest
import torch

from microbot.magnetics import ConstantActuation
from microbot.sim import BatchedSim, MRParams, MujocoSim, SimConfig
from microbot.sim.flow import (
    SQUARE_CENTRE_TO_MEAN,
    DuctFlow,
    FlowConfig,
    duct_shape,
    duct_shape_mean,
    pulse_shape,
    truncation_bound,
)

CHANNEL = "channel"
MR = MRParams()

@pytest.fixture(scope="module", params=[BatchedSim, MujocoSim], ids=["warp", "mujoco"])
def Sim(request):
    """Each test runs on both physics backends (MuJoCo-Warp and MuJoCo's C engine)."""
    return request.param


def _cross_section_mean(flow: DuctFlow, n: int = 400) -> float:
    """Midpoint-rule mean of the profile over the duct cross-section (x = centre)."""
    a, b = flow.cfg.width / 2, flow.cfg.height / 2
    y = (torch.arange(n, dtype=torch.float64) + 0.5) / n * 2 * a - a
    z = (torch.arange(n, dtype=torch.float64) + 0.5) / n * 2 * b - b
    yy, zz = torch.meshgrid(y, z, indexing="ij")
    pos = torch.stack([torch.zeros_like(yy), yy, zz], -1).reshape(-1, 3)
    return flow.profile(pos).double().mean().item()


@pytest.mark.parametrize("width,height", [(8e-3, 8e-3), (8e-3, 2e-3), (3e-3, 6e-3)])
def test_cross_section_mean_is_the_set_mean(width, height):
    flow = DuctFlow(FlowConfig(mean_velocity=1e-3, width=width, height=height, rpm=0), num_worlds=1)
    assert _cross_section_mean(flow) == pytest.approx(1.0, rel=2e-4)
    pos = torch.tensor([[0.0, 0.0, 0.0]])
    v = flow.velocity(pos, torch.zeros(1))
    assert v[0, 1:].abs().max() == 0  # along the axis only


def test_square_centre_to_mean_ratio():
    flow = DuctFlow(FlowConfig(rpm=0), num_worlds=1)
    centre = flow.profile(torch.zeros(1, 3)).item()
    assert centre == pytest.approx(2.096, abs=1.5e-3)
    assert centre == pytest.approx(SQUARE_CENTRE_TO_MEAN, rel=1e-3)


def test_parallel_plate_limit():
    # a very wide duct is plane Poiseuille flow between its near walls: u_max / u_mean = 1.5
    flow = DuctFlow(FlowConfig(width=0.2, height=2e-3, rpm=0, n_terms=400), num_worlds=1)
    assert flow.profile(torch.zeros(1, 3)).item() == pytest.approx(1.5, rel=0.01)


def test_no_slip_and_outside_is_still():
    flow = DuctFlow(FlowConfig(rpm=0), num_worlds=1)
    walls = torch.tensor([[0.0, 4e-3, 0.0], [0.0, 0.0, -4e-3], [0.0, -4e-3, 1e-3], [0.0, 2e-3, 4e-3]])
    assert flow.profile(walls).abs().max() < 1e-3
    assert flow.profile(torch.tensor([[0.0, 5e-3, 0.0], [0.0, 0.0, -4.5e-3]])).abs().max() == 0


def test_truncation_bound_holds():
    y = torch.linspace(-3.9e-3, 3.9e-3, 41, dtype=torch.float64)
    z = torch.linspace(-3.9e-3, 3.9e-3, 41, dtype=torch.float64)
    yy, zz = torch.meshgrid(y, z, indexing="ij")
    ref = duct_shape(yy, zz, 4e-3, 4e-3, n_terms=2000)
    for n in (1, 5, 20):
        err = (duct_shape(yy, zz, 4e-3, 4e-3, n_terms=n) - ref).abs().max().item()
        assert err <= truncation_bound(n)
    assert duct_shape_mean(4e-3, 4e-3, 2000) == pytest.approx(duct_shape_mean(4e-3, 4e-3, 20), rel=2e-5)


@pytest.mark.parametrize("duty,backflow", [(0.6, 0.1), (0.3, 0.25), (1.0, 0.0)])
def test_pump_modulation_period_and_mean(duty, backflow):
    cfg = FlowConfig(mean_velocity=1e-3, rollers=3, rpm=20.0, duty=duty, backflow=backflow)
    assert cfg.frequency == pytest.approx(1.0)  # 3 rollers x 20 rpm / 60
    flow = DuctFlow(cfg, num_worlds=1)
    period = 1.0 / cfg.frequency
    t = (torch.arange(20000, dtype=torch.float64) + 0.5) / 20000 * period
    g = flow.modulation(t.float())
    assert g.double().mean().item() == pytest.approx(1.0, rel=1e-4)
    assert torch.allclose(flow.modulation((t + period).float()), g, atol=1e-4)
    if duty < 1:
        assert g.min().item() == pytest.approx(-backflow, rel=1e-3)  # backflow peak
        assert not torch.allclose(flow.modulation((t + period / 2).float()), g, atol=1e-2)
    # the dominant frequency of the waveform is the pulse frequency
    spectrum = torch.fft.rfft(torch.cat([g, g]).double() - 1.0).abs()
    assert int(spectrum.argmax()) == 2  # two periods in the window


def test_pulse_phase_shifts_per_world():
    flow = DuctFlow(FlowConfig(mean_velocity=1e-3), num_worlds=2)
    flow.phase[1] = 0.25
    t = torch.tensor([0.25, 0.0])  # world 1 a quarter period ahead: same factor at t=0 as world 0 at T/4
    f = flow.modulation(t / flow.cfg.frequency)
    assert f[0].item() == pytest.approx(f[1].item(), rel=1e-5)
    assert pulse_shape(torch.tensor([0.3]), 0.6, 0.1).item() > 0


def test_bad_flow_config():
    with pytest.raises(ValueError, match="axis"):
        FlowConfig(axis="w")
    with pytest.raises(ValueError, match="duty"):
        FlowConfig(duty=0.0)
    with pytest.raises(ValueError, match="width"):
        FlowConfig(width=-1.0)
    with pytest.raises(ValueError, match="backflow"):
        FlowConfig(duty=1.0, backflow=0.1)


def _still_model() -> ConstantActuation:
    return ConstantActuation(torch.zeros(3, 8, dtype=torch.float64), torch.zeros(3, 3, 8, dtype=torch.float64))


@pytest.fixture(scope="module")
def channel_sim(Sim) -> BatchedSim:
    flow = FlowConfig(mean_velocity=1e-3, rpm=0.0)
    sim = Sim(4, _still_model(), SimConfig(physics_dt=0.01, control_period=0.05, scene=CHANNEL, flow=flow))
    sim.buoyancy.fill_(MR.weight)  # neutrally buoyant
    return sim


def test_free_neutral_mr_drifts_at_local_flow_speed(channel_sim):
    sim = channel_sim
    pos = torch.tensor([[-6e-3, 0.0, 0.0], [-6e-3, 2e-3, 0.0], [-6e-3, 0.0, -2.5e-3], [-6e-3, 1.5e-3, 1.5e-3]])
    # axes along and across the flow: the drift speed must not depend on the anisotropic drag
    axes = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0], [1.0, 1.0, 0]])
    sim.reset(torch.ones(4, dtype=torch.bool), pos, axes)
    sim.currents.zero_()
    sim.drag_scale.copy_(torch.tensor([1.0, 1.0, 2.0, 0.5]))
    sim.apply_params()
    for _ in range(4):
        sim.step()
    local = sim.flow.velocity(sim.position, sim.time)
    assert local[:, 0].min() > 0.3e-3
    assert torch.allclose(sim.velocity[:, 0].float(), local[:, 0].float(), rtol=0.01)
    assert sim.velocity[:, 1:].abs().max() < 1e-6
    assert sim.velocity[0, 0].item() == pytest.approx(SQUARE_CENTRE_TO_MEAN * 1e-3, rel=0.01)  # centre
    sim.drag_scale.fill_(1.0)
    sim.apply_params()


def test_pulsing_flow_carries_mr_the_mean_distance_per_period(Sim):
    flow = FlowConfig(mean_velocity=1e-3, rollers=2, rpm=30.0, duty=0.5, backflow=0.2)  # 1 Hz
    sim = Sim(2, _still_model(), SimConfig(physics_dt=0.01, control_period=0.05, scene=CHANNEL, flow=flow))
    sim.buoyancy.fill_(MR.weight)
    sim.flow.phase.copy_(torch.tensor([0.0, 0.5]))
    start = torch.tensor([[-4e-3, 0.0, 0.0]] * 2)
    sim.reset(torch.ones(2, dtype=torch.bool), start, torch.tensor([[0, 0, 1.0]] * 2))
    xs = []
    for _ in range(20):  # one period of 1 s in 50-ms control steps
        sim.step()
        xs.append(sim.position[:, 0].clone())
    travelled = sim.position[:, 0] - start[:, 0]
    expected = SQUARE_CENTRE_TO_MEAN * 1e-3 * 1.0  # centre speed x period
    assert torch.allclose(travelled, torch.full_like(travelled, expected), rtol=0.03)
    steps = torch.diff(torch.stack(xs), dim=0)
    assert (steps < 0).any() and (steps > 0).any()  # it pulses, with backflow
    assert not torch.allclose(steps[:, 0], steps[:, 1])  # per-world phase
