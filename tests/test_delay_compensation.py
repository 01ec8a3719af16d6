"""Delay compensation (``microbot.curriculum.delay``): the observed position moved on by the commands in flight over
the fitted loop delay, with sysid's quasi-static model, checked against that model written out by hand."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from microbot.curriculum.delay import DelayCompensation, LoopModel
from microbot.magnetics import load_field_model
from microbot.sim import MRParams

MR = MRParams()
FM = load_field_model("paper_centre")  # constant gradients: the hand-written velocity needs no interpolation
ALPHA, BETA, T = 9.3e-5 / 1.3, -6.4e-6 / 1.3, 0.05


def _velocity(axis: torch.Tensor, amps: torch.Tensor, beta: float = 0.0) -> torch.Tensor:
    _, grad = FM.field_and_gradient(torch.zeros(1, 3, dtype=torch.float64))
    a = axis / axis.norm()
    f = ALPHA * torch.einsum("ijc,i,c->j", grad[0].double(), a.double(), amps.double())
    f[2] += beta
    aa = torch.outer(a, a).double()
    drag = MR.drag_perpendicular * (torch.eye(3, dtype=torch.float64) - aa) + MR.drag_parallel * aa
    return torch.linalg.solve(drag, f)


def _step(t: DelayCompensation, action: torch.Tensor, observed: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    nxt = TensorDict({"mr_pos_observed": observed[None].float(), "mr_axis": axis[None].float()}, batch_size=[1])
    return t._step(TensorDict({"action": action[None]}, batch_size=[1]), nxt)["mr_pos_observed"][0].double()


@pytest.mark.parametrize("delay", [0.5, 1.0, 1.3])
def test_the_prediction_is_the_models_motion_over_the_delay(delay):
    model = LoopModel(delay, T, ALPHA, 0.0, (1.0,) * 8, MR)
    t = DelayCompensation(model, FM, i_max=8.0)
    axis, p = torch.tensor([0.0, 0.6, 0.8]), torch.tensor([1e-3, -2e-3, -1e-3])
    a1, a2 = torch.linspace(-0.5, 0.5, 8), torch.full((8,), 0.3)
    _step(t, a1, p, axis)
    got = _step(t, a2, p, axis) - p.double()
    k, r = int(delay), delay - int(delay)
    # the commands already sent, newest first: a2, a1; future step m acts (1 - r) I_{t+m-k} + r I_{t+m-k-1}
    sent = {0: a2 * 8.0, 1: a1 * 8.0}
    want = torch.zeros(3, dtype=torch.float64)
    for m in range(1, k + 2):
        for w, j in ((1 - r, k - m), (r, k + 1 - m)):
            if j >= 0 and w > 0:
                want += T * w * _velocity(axis, sent[j])
    assert torch.allclose(got, want, rtol=1e-4, atol=1e-9), (got, want)
    assert got.norm() > 1e-5  # it moved: not a test of zeros


def test_gravity_drifts_over_the_whole_delay_and_the_floor_stops_it():
    model = LoopModel(0.7, T, ALPHA, BETA, (1.0,) * 8, MR)
    t = DelayCompensation(model, FM, i_max=8.0)
    axis, p = torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, -1e-3])
    got = _step(t, torch.zeros(8), p, axis) - p.double()
    assert torch.allclose(got, 0.7 * T * _velocity(axis, torch.zeros(8), BETA), rtol=1e-4)
    floored = DelayCompensation(model, FM, i_max=8.0, lowest_z=-1e-3)
    assert float(_step(floored, torch.zeros(8), p, axis)[2]) == pytest.approx(-1e-3)


def test_a_reset_forgets_the_commands_in_flight_and_sysid_results_load():
    model = LoopModel(1.0, T, ALPHA, 0.0, (1.0,) * 8, MR)
    t = DelayCompensation(model, FM, i_max=8.0)
    axis, p = torch.tensor([0.0, 0.0, 1.0]), torch.zeros(3)
    _step(t, torch.full((8,), 0.5), p, axis)
    t._reset(TensorDict({}, batch_size=[1]), TensorDict({}, batch_size=[1]))
    assert torch.allclose(_step(t, torch.zeros(8), p, axis), p.double())
    fit = {"alpha": ALPHA, "beta": BETA, "field_gain": [1.0] * 8, "extra": {"latency_steps": 1.1}}
    assert LoopModel.from_sysid(fit).delay == 1.1
    with pytest.raises(ValueError, match="not a microbot sysid result"):
        LoopModel.from_sysid({"alpha": 1.0})
    with pytest.raises(ValueError, match="delay"):
        LoopModel(3.0, T, ALPHA, 0.0, (1.0,) * 8)
