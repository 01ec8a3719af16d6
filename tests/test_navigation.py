"""Navigation: planner + smoothing + waypoint follower + PID in the two-cylinder scene, logged to MCAP; the route on
the map from a top-camera image."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from microbot.apps.navigation.static import navigate
from microbot.errors import ConfigError
from microbot.planning import clearance, load_scene_spec, plan_route, resample_path
from microbot.recipes import NavConfig, load_navigation
from microbot.recipes.navigation import navigation_dir


def plan(spec, cfg):
    return plan_route(spec, tuple(cfg.grid), cfg.plan_margin_mm * 1e-3, cfg.spacing_mm * 1e-3, cfg.planner)


@pytest.mark.parametrize("path", sorted(p for p in navigation_dir().glob("*.yaml")
                                        if "kind: dynamic" not in p.read_text()),
                         ids=lambda p: p.stem)  # dynamic recipes: tests/test_dynamic_navigation.py
def test_shipped_navigation_recipes_plan(path):
    cfg = load_navigation(path)
    spec = load_scene_spec(cfg.scene)
    _, _, wps = plan(spec, cfg)
    assert np.allclose(wps[0], spec.start_m) and np.allclose(wps[-1], spec.goal_m)
    assert np.all(np.linalg.norm(np.diff(wps, axis=0), axis=1) <= cfg.spacing_mm * 1e-3 + 1e-12)
    dense = resample_path(wps, 0.1e-3)  # the whole smoothed path keeps the scene's own safety margin
    assert clearance(spec.with_margin(0.0), dense).min() > spec.scene.margin_m


def test_two_cylinders_path_goes_around_the_cylinders():
    cfg = load_navigation("nav_two_cylinders")
    spec = load_scene_spec(cfg.scene)
    _, cells, wps = plan(spec, cfg)
    straight = np.linalg.norm(np.subtract(spec.goal_m, spec.start_m))
    length = np.sum(np.linalg.norm(np.diff(wps, axis=0), axis=1))
    assert length > straight + 1e-3  # the straight line is blocked
    _, cells_d, _ = plan(spec, replace(cfg, planner="dstar"))
    from microbot.planning import path_cost

    grid, _, _ = plan(spec, cfg)
    assert path_cost(cells_d, spacing=grid.spacing) == pytest.approx(path_cost(cells, spacing=grid.spacing), abs=1e-12)


def test_bad_navigation_recipe(tmp_path):
    p = tmp_path / "n.yaml"
    p.write_text("name: n\nscene: two_cylinders\nplaner: astar\n")
    with pytest.raises(ConfigError, match=r"n\.yaml.*planer"):
        load_navigation(p)
    p.write_text("name: n\nscene: two_cylinders\nplanner: rrt\n")
    with pytest.raises(ConfigError, match=r"n\.yaml.*planner"):
        load_navigation(p)
    p.write_text("name: n\nscene: no_such_scene\n")
    with pytest.raises(ConfigError, match=r"n\.yaml: scene: .*no_such_scene"):
        load_navigation(p)
    with pytest.raises(ConfigError, match=r"command line: .*max_steps"):  # dotted overrides, one loader
        load_navigation("nav_two_cylinders", ["max_steps=0"])
    cfg = NavConfig(name="n", scene="two_cylinders", plan_margin_mm=4.0)
    with pytest.raises(ValueError, match="plan margin"):
        plan(load_scene_spec("two_cylinders"), cfg)


def test_pid_astar_navigates_two_cylinders(tmp_path):
    """The PID's steady error in this sim is ~0.5-1 mm, so the recipe plans with a 1.5 mm margin (0.5 mm safety +
    1 mm tracking) and counts a waypoint reached within 1 mm; the MR is checked against the 0.5-mm-dilated grid."""
    cfg = load_navigation("nav_two_cylinders")
    spec = load_scene_spec(cfg.scene)
    r = navigate(spec, cfg, mcap=tmp_path / "nav.mcap")
    assert r["success"] == [True] and r["time_s"][0] is not None and r["time_s"][0] > 0
    assert r["entered_occupied_cells"] == 0 and r["left_roi_steps"] == 0
    assert r["check_margin_mm"] == pytest.approx(0.5)
    assert r["clearance_mm_min"][0] > 0.5  # the MR's centre never came within the safety margin of a cylinder
    assert r["follower"]["finished"]["fraction"] == 1.0
    json.dumps(r)  # JSON-ready
    from mcap.reader import make_reader

    from microbot.logging.schemas import (
        TOPIC_SCENE_OBSTACLES,
        TOPIC_SCENE_PATH,
        TOPIC_TF,
    )

    with open(tmp_path / "nav.mcap", "rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
    assert TOPIC_SCENE_PATH in topics and TOPIC_SCENE_OBSTACLES in topics
    assert topics.count(TOPIC_TF) >= r["steps"]


def test_checkpoint_policy_drives_on_its_own_field_model(tmp_path):
    from microbot.apps.training.train import train
    from microbot.recipes import load_recipe

    tiny = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
            "ppo.epochs=1", "ppo.total_frames=16", "eval.heatmap=false", "log.mcap=false", "log.tensorboard=false"]
    run = train(load_recipe("quickstart", tiny), run=tmp_path, progress=False)
    cfg = replace(load_navigation("nav_two_cylinders"), field_model="paper", max_steps=2)
    r = navigate(load_scene_spec(cfg.scene), cfg, policy=run)
    assert r["field_model"] == "paper_centre"  # not the recipe's: the policy was trained on the run's
    assert r["steps"] <= 2 * r["waypoints"] and r["follower"]["finished"]["fraction"] == 1.0


# --- the 2D map from a top-camera image (paper Fig. 6d-f; microbot.apps.reproduce.rig) -------------------------------
def _image_map_crop():
    from microbot.apps.reproduce.rig import painted_top_view, roi_crop
    from microbot.vision.calibration import RigCalibration

    calibration = RigCalibration.ideal()
    return roi_crop(painted_top_view(calibration), calibration)


def test_the_image_map_route_keeps_the_followers_allowance_from_the_dilated_map():
    """The route is planned with a tracking allowance beyond the map it is checked against (as the navigation
    recipes plan with more margin than they check), so it never threads the 0.5-mm gap between the two dilated
    discs, where the quickstart policy's ~0.25 mm of error entered 221 occupied cells."""
    from microbot.apps.reproduce.rig import image_map_route

    grid, wps = image_map_route(_image_map_crop(), margin_m=1.0e-3, tracking_m=0.5e-3)
    frame = grid.frame
    centres, half = frame.cell_to_m(np.argwhere(grid.occupancy)), 0.5 * np.asarray(frame.cell_m)
    dense = resample_path(wps, 0.05e-3)[:, :2]
    # distance from every point of the route to the nearest occupied cell (a square), m
    gap = np.linalg.norm(np.maximum(np.abs(dense[:, None] - centres[None]) - half, 0.0), axis=-1).min()
    assert gap >= 0.45e-3  # the 0.5-mm allowance, to within the image's pixels (planned on the map itself: 0)


def test_a_policy_with_a_quarter_millimetre_error_enters_no_occupied_cell_of_the_image_map(tmp_path):
    from microbot.apps.reproduce.base import Context
    from microbot.apps.reproduce.plan import SCALES
    from microbot.apps.reproduce.rig import image_map_navigation

    ctx = Context(scale=SCALES["cpu"], out=tmp_path, runs=tmp_path / "runs", log=lambda _: None)
    ctx.figures.mkdir(parents=True)
    r = image_map_navigation(ctx, "zoo:quickstart-s0")  # 225 um mean final error on 4-mm targets
    assert r["success"] == 1.0 and r["entered"] == 0 and r["clearance_mm"] > 1.0
