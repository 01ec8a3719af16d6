"""The virtual rig's plant matrix (issue 40): each named plant loads by name and from the command line, differs from
the realistic mismatch where its docstring says, and one has a loop delay of at least 1.5 control periods."""
from __future__ import annotations

from dataclasses import fields

import pytest

from microbot.virtual_rig.plant import IDEAL, MATRIX, REALISTIC, load_plant, loop_delay_periods


def test_the_matrix_holds_the_realistic_plant_and_three_that_differ_in_delay_moment_drag_and_gains():
    assert MATRIX["realistic"] is REALISTIC and len(MATRIX) >= 4
    for name, plant in MATRIX.items():
        assert load_plant(name) == plant
    differ = {name: {f.name for f in fields(REALISTIC) if getattr(p, f.name) != getattr(REALISTIC, f.name)}
              for name, p in MATRIX.items() if name != "realistic"}
    assert all(differ.values()), differ
    assert set().union(*differ.values()) >= {"moment_scale", "drag_scale", "coil_gain_std", "command_delay_s",
                                            "camera_delay_s", "coil_tau_s"}
    delays = {name: loop_delay_periods(p) for name, p in MATRIX.items()}
    assert max(delays.values()) >= 1.5 and min(delays.values()) < loop_delay_periods(REALISTIC), delays


def test_the_loop_delay_is_the_sum_of_dead_time_camera_delay_and_coil_lag_in_periods():
    assert loop_delay_periods(IDEAL) == 0.0
    assert loop_delay_periods(REALISTIC) == pytest.approx((0.010 + 0.020 + 0.015) / 0.05)
    assert loop_delay_periods(MATRIX["laggy"], period_s=0.1) == pytest.approx(0.5 * loop_delay_periods(MATRIX["laggy"]))


def test_a_plant_name_not_in_the_matrix_is_refused_naming_the_ones_there(tmp_path):
    with pytest.raises(ValueError, match="no such file .*realistic, slow, laggy, strong, ideal"):
        load_plant("sloww")
    from microbot.apps.rig.compare import plant_row

    with pytest.raises(ValueError, match="plant 'sloww': not a named plant"):
        plant_row("zoo:quickstart-s0", "sloww")
