"""Recipes: every shipped recipe validates; bad keys, types and ranges are one-line errors naming key and file."""
from __future__ import annotations

import pytest

from microbot.recipes import RECIPES_DIR, ChainConfig, RecipeError, TrainConfig, load_recipe, stage_configs


@pytest.mark.parametrize("path", sorted(RECIPES_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_recipes_validate(path):
    cfg = load_recipe(path)
    assert isinstance(cfg, (TrainConfig, ChainConfig))
    if isinstance(cfg, ChainConfig):
        assert all(isinstance(c, TrainConfig) for c in stage_configs(cfg))


def test_paper_curriculum_values():
    s = {n: load_recipe(n).stage for n in ("stage1_sim", "stage2_2d", "stage3_3d", "stage4_fixed_distance")}
    assert [v.max_steps for v in s.values()] == [500, 200, 200, 20]
    assert [v.exit_penalty for v in s.values()] == [0.0, 100.0, 50.0, 10.0]
    assert [v.target for v in s.values()] == ["uniform", "plane", "uniform", "fixed_distance"]
    assert s["stage2_2d"].target_z == pytest.approx(-0.004)  # 1 mm above the floor at -5 mm
    assert s["stage4_fixed_distance"].reward == "final" and s["stage4_fixed_distance"].target_distance == 0.004
    assert load_recipe("chain").chain == ["stage1_sim", "stage2_2d", "stage3_3d", "stage4_fixed_distance"]


def test_overrides_apply():
    cfg = load_recipe("quickstart", ["ppo.lr=1e-3", "env.num_worlds=8"])
    assert cfg.ppo.lr == 1e-3 and cfg.env.num_worlds == 8


def test_chain_stage_overrides_apply_to_their_stage_only():
    chain = ChainConfig(name="c", chain=["stage1_sim", "stage4_fixed_distance"], overrides=["ppo.lr=1e-3"],
                        stage_overrides={"stage4_fixed_distance": ["ppo.total_frames=123", "ppo.lr=2e-3"]})
    s1, s4 = stage_configs(chain)
    assert s1.ppo.lr == 1e-3 and s1.ppo.total_frames == load_recipe("stage1_sim").ppo.total_frames
    assert s4.ppo.lr == 2e-3 and s4.ppo.total_frames == 123
    cli = stage_configs(load_recipe("chain_fast", ["ppo.total_frames=77"]))  # the command line wins
    assert [c.ppo.total_frames for c in cli] == [77] * 4
    with pytest.raises(RecipeError, match="stage9"):
        stage_configs(ChainConfig(name="c", chain=["stage1_sim"], stage_overrides={"stage9": ["ppo.lr=1"]}))


def _write(tmp_path, text):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, needle", [
    ("name: x\nppo:\n  lrr: 0.1\n", "ppo.lrr"),
    ("name: x\nppo:\n  lr: fast\n", "ppo.lr"),
    ("name: x\nppo:\n  lr: -1.0\n", "ppo.lr"),
    ("name: x\nstage:\n  max_steps: 0\n", "stage.max_steps"),
    ("name: x\nenv:\n  device: tpu\n", "env.device"),
    ("name: x\nstage:\n  target: moon\n", "stage.target"),
])
def test_bad_recipe_is_one_line_error_naming_key_and_file(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(RecipeError) as e:
        load_recipe(p)
    msg = str(e.value)
    assert "\n" not in msg and needle in msg and str(p) in msg


def test_bad_override_names_command_line():
    with pytest.raises(RecipeError, match="command line.*ppo.nope"):
        load_recipe("quickstart", ["ppo.nope=1"])
    with pytest.raises(RecipeError, match="not key=value"):
        load_recipe("quickstart", ["ppo.lr"])
    with pytest.raises(RecipeError, match="not found"):
        load_recipe("no_such_recipe")
