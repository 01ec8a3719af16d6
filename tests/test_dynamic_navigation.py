"""Navigation among moving virtual obstacles in sim: the PID follows D* Lite's online replans (one world, CPU).

The recipe's margins (check 0.5 mm, tracking 0.75 mm) are documented in recipes/navigation/nav_dynamic.yaml: over
the 12 phases of the obstacles' period the MR came at most 0.33 mm inside the planning dilation.
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from microbot.apps.navigation.dynamic import _clearance, _entered, navigate_dynamic
from microbot.commands import main as cli_main
from microbot.errors import ConfigError
from microbot.planning import lookahead_point
from microbot.recipes import DynamicNavConfig, NavConfig, load_navigation


def load_dynamic_recipe(name):
    cfg = load_navigation(name)
    assert isinstance(cfg, DynamicNavConfig)
    return cfg


@pytest.fixture(scope="module")
def cfg():
    return load_dynamic_recipe("nav_dynamic")


def crosses_straight_line(c: DynamicNavConfig, t0: float, t1: float) -> bool:
    """Whether a moving obstacle (at the check margin) covers a cell of the straight start-goal line in [t0, t1]."""
    scene = c.scene_with_margin(c.check_margin_m)
    line = np.linspace(c.point_m(c.start_mm), c.point_m(c.goal_mm), 200)
    for t in np.arange(t0, t1, 0.1):
        occ = scene.occupancy_at(float(t))
        if any(occ[c.frame.m_to_cell(p[:2])] for p in line):
            return True
    return False


def test_lookahead_point_closed_form():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(lookahead_point(path, 0.5), [0.5, 0.0])
    np.testing.assert_allclose(lookahead_point(path, 1.5), [1.0, 0.5])
    np.testing.assert_allclose(lookahead_point(path, 10.0), [1.0, 2.0])  # beyond the end: the end
    np.testing.assert_allclose(lookahead_point(path[:1], 1.0), [0.0, 0.0])


def test_clearance_and_entered_cells_at_the_obstacles_poses(cfg):
    geo, check = cfg.scene_with_margin(0.0), cfg.scene_with_margin(cfg.check_margin_m)
    t = 3.7
    moving = geo.scene_at(t).obstacles[1]  # first moving cylinder, where it is at t
    c = np.array([moving.p0_m[0], moving.p0_m[1], 0.0])
    r = cfg.obstacle_radius_mm * 1e-3
    p = c + np.array([r + 0.3e-3, 0.0, 0.0])  # 0.3 mm from its surface, along x (the static one is far)
    assert _clearance(geo, p, t) == pytest.approx(0.3e-3, abs=1e-12)
    assert _entered(check, cfg.frame, p, t)  # inside the 0.5 mm check dilation
    p_far = c + np.array([r + 1.0e-3, 0.0, 0.0])
    assert not _entered(check, cfg.frame, p_far, t)
    assert _clearance(geo, c, t) == 0.0
    # the same point, a quarter period later, is clear: the obstacle moved on
    assert not _entered(check, cfg.frame, p, t + cfg.period_s / 4)


def test_bad_dynamic_recipes(tmp_path):
    p = tmp_path / "d.yaml"
    p.write_text("name: d\nkind: dynamic\nhorizn_s: 0.5\n")
    with pytest.raises(ConfigError, match=r"d\.yaml.*horizn_s"):
        load_dynamic_recipe(p)
    for text, key in [("grid: [80, 80, 40]", "grid"), ("check_margin_mm: -0.1", "check_margin_mm"),
                      ("start_mm: [-12.0, 0.0]", "start_mm"), ("horizon_s: 0", "horizon_s"),
                      ("scene: two_cylinders", "scene"), ("replan: maybe", "replan"), ("max_steps: 0", "max_steps"),
                      ("period_s: .nan", "period_s")]:
        p.write_text(f"name: d\nkind: dynamic\n{text}\n")
        with pytest.raises(ConfigError, match=rf"d\.yaml.*{key}"):
            load_dynamic_recipe(p)
    assert isinstance(load_navigation("nav_two_cylinders"), NavConfig)  # one loader for both kinds
    with pytest.raises(ConfigError, match=r"command line: .*horizon_s"):
        load_navigation("nav_dynamic", ["horizon_s=0"])
    # a start the planner cannot leave (inside the static cylinder's planning dilation) fails before any sim
    with pytest.raises(ValueError, match=r"start .* occupied .* planning margin"):
        navigate_dynamic(DynamicNavConfig(name="d", start_mm=[0.0, 4.0]))


def test_pid_reaches_goal_replanning_around_moving_obstacles(cfg, tmp_path):
    r = navigate_dynamic(cfg, mcap=tmp_path / "dyn.mcap")
    json.dumps(r)
    assert crosses_straight_line(cfg, cfg.t0_s, cfg.t0_s + r["steps"] * 0.05)  # obstacles do cross its way
    assert r["success"] and 0 < r["time_s"] <= cfg.max_steps * 0.05
    assert r["final_distance_mm"] < cfg.goal_radius_mm
    assert r["blocked_replans"] >= 1 and r["replans"] >= r["blocked_replans"]  # D* Lite replanned around them
    assert r["entered_occupied_cells"] == 0 and not r["collided"]  # never in a dilated cell, at its time
    assert r["clearance_mm_min"] > cfg.check_margin_mm
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from microbot.logging.replay import run_start_ns
    from microbot.logging.schemas import (
        TOPIC_SCENE_OBSTACLES,
        TOPIC_SCENE_PATH,
        TOPIC_TF,
    )

    moving = cfg.scene_with_margin(0.0).moving
    start_ns = run_start_ns(tmp_path / "dyn.mcap")  # log times are the run's wall-clock start plus sim time
    topics, decode, checked = [], None, 0
    with open(tmp_path / "dyn.mcap", "rb") as f:
        for schema, ch, m in make_reader(f).iter_messages():
            topics.append(ch.topic)
            if ch.topic != TOPIC_SCENE_OBSTACLES:
                continue
            decode = decode or DecoderFactory().decoder_for(ch.message_encoding, schema)
            cylinders = decode(m.data).entities[0].cylinders  # static one first, then the moving ones
            for cyl, ob in zip(cylinders[1:], moving):  # drawn where the scene has them at that log time
                expect = ob.at(cfg.t0_s + (m.log_time - start_ns) * 1e-9).p0_m
                assert (cyl.pose.position.x, cyl.pose.position.y) == pytest.approx(expect[:2], abs=1e-9)
                checked += 1
    assert checked >= 2 * r["steps"]  # one obstacle update per step: the obstacles move in the log
    assert topics.count(TOPIC_SCENE_PATH) > 1 and topics.count(TOPIC_TF) >= r["steps"]


def test_without_replanning_the_t0_plan_runs_into_the_obstacles(cfg):
    """The same run following the plan made at t0 only: the moving cylinders cut it and the MR enters their cells."""
    r = navigate_dynamic(replace(cfg, replan=False))
    assert r["replans"] == 0
    assert r["entered_occupied_cells"] > 0 and r["clearance_mm_min"] < cfg.check_margin_mm


def test_navigation_cli_runs_a_dynamic_recipe(tmp_path, capsys):
    p = tmp_path / "short.yaml"
    text = load_dynamic_recipe("nav_dynamic")
    fields = {**text.__dict__, "name": "short", "max_steps": 3}
    p.write_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in fields.items()))
    assert cli_main(["navigate", str(p), "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "short.json").read_text())
    assert res["steps"] == 3 and not res["success"] and (tmp_path / "short.mcap").is_file()
    assert '"name": "short"' in capsys.readouterr().out
