"""Bad input is refused before the heavy imports: the checks of ``microbot.preflight`` and the commands' light
``options`` modules answer in well under a second without importing torch, with one line that names the wrong
thing and the closest valid keys; the config tree's stored keys equal the classes'; no packaged recipe is refused;
and no error passes on a library's advice to load a file unsafely."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from microbot import preflight
from microbot.errors import ConfigError
from microbot.files.resources import data_dir

ROOT = Path(__file__).resolve().parents[1]


# what the light path never imports: torch and what needs it, the simulators, OpenCV, the MCAP readers, matplotlib
HEAVY = ("torch", "torchrl", "tensordict", "mujoco", "warp", "cv2", "mcap", "matplotlib", "foxglove")


def _cli(args: list[str], cwd: Path) -> tuple[int, str, list[str], float]:
    """``microbot ARGS`` in a fresh interpreter: exit status, stderr, the ``HEAVY`` modules it imported, wall time
    (s)."""
    code = ("import sys; from microbot.commands import main\ntry:\n    rc = main(sys.argv[1:])\n"
            "except SystemExit as e:\n    rc = e.code\n"
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr); raise SystemExit(rc)")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MICROBOT_LOGS": str(cwd / "logs")}
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=120)
    wall = time.perf_counter() - t
    *lines, imported = p.stderr.removesuffix("\n").split("\n")  # the last line: the modules (maybe none)
    return p.returncode, "\n".join(lines), [m for m in imported.split(",") if m], wall


@pytest.fixture()
def fake_run(tmp_path) -> Path:
    """A folder that looks like a run to the light checks (they look for a checkpoint, they do not read it)."""
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "final.pt").write_bytes(b"")
    return run


@pytest.mark.parametrize("args, needle", [
    (["train", "quickstart", "ppo.learning_rate=1e-3"], "unknown key 'ppo.learning_rate'; did you mean 'ppo.lr'?"),
    (["eval", "{run}", "n=500"], "unknown key 'n'; did you mean 'eval.n'?"),
    (["eval", "{run}", "eval.n=many"], "key 'eval.n': 'many' is not a whole number"),
    (["eval", "NOWHERE"], "checkpoint not found: NOWHERE"),
    (["eval", "zoo:no-such-policy"], "no policy 'no-such-policy' in the zoo"),
    (["train", "no_such_recipe"], "recipe 'no_such_recipe' not found"),
    (["train", "quickstrat"], "recipe 'quickstrat' not found; did you mean 'quickstart'?"),
    (["train", "rig/rig_chian", "--rig", "virtual"], "did you mean 'rig/rig_chain'?"),
    (["follow", "traj_spirl"], "trajectory recipe 'traj_spirl' not found; did you mean 'traj_spiral'?"),
    (["follow", "traj_spiral", "turn=3"], "did you mean 'turns'?"),
    (["navigate", "nav_two_cylinders", "--device", "tpu"], "device 'tpu': not a device"),
    (["compare", "pid"], "compare needs a trained run"),
    (["compare", "{run}", "--n", "0"], "--n must be > 0"),
    (["eval", "{run}", "--out", "{run}"], "is a run's own folder"),
    (["train", "quickstart", "--run-dir", "{run}"], "already holds a run"),
    (["reproduce", "--scale", "cpu"], "trains nothing here"),
    # values out of their declared range, a field model's rating, a device without a driver, files that are not MCAP
    (["eval", "{run}", "eval.n=-5"], "command line: eval.n must be >= 1, got -5"),
    (["train", "quickstart", "ppo.lr=-1"], "command line: ppo.lr must be > 0, got -1"),
    (["train", "quickstart", "env.start_corner_fraction=1.5"], "env.start_corner_fraction must be >= 0 and <= 1"),
    (["train", "quickstart", "env.obs.action_history=0"], "env.obs.action_history must be >= 1, got 0"),
    (["train", "chain_fast", "offpolicy.adam_beta1=1"], "offpolicy.adam_beta1 must be >= 0 and < 1, got 1"),
    (["navigate", "nav_dynamic", "z_mm=5"], "z_mm must be > -5 and < 5, got 5"),
    (["eval", "zoo:quickstart-s0", "env.i_max=20", "env.field_model=paper"], "env.i_max must be in (0, 8] A"),
    (["train", "quickstart", "env.i_max=20"], "command line: env.i_max must be in (0, 8] A"),
    (["train", "chain_fast", "log.checkpoint_every=0"], "log.checkpoint_every must be >= 1, got 0"),
    (["train", "quickstart", "--resume", "{run}", "env.num_worlds=0"], "env.num_worlds must be >= 1"),
    (["follow", "traj_spiral", "reach_radius_um=0"], "reach_radius_um must be > 0"),
    (["replay", "{run}/checkpoints/final.pt"], "not an MCAP file"),
    (["sysid", "{run}/checkpoints/final.mcap"], "not an MCAP file"),
    (["sysid", "{run}"], "no rollouts/*.mcap in this run directory"),
    (["sysid", "{run}/checkpoints"], "final.mcap: not an MCAP file"),
    (["navigate", "--write-scenes", "--out", "/no/such/dir"], "--out /no/such/dir: no such folder"),
    (["rig", "virtual", "--live", "host:port"], "the port must be a number"),
    (["policies", "evaluate", "quickstart-s0", "no-such-policy"], "no policy 'no-such-policy' in the zoo"),
    (["policies", "evaluate", "quickstart-s0", "--eval-n", "1"], "--eval-n must be >= 2"),
])
def test_bad_input_is_refused_at_once_without_torch(args, needle, tmp_path, fake_run):
    (fake_run / "checkpoints" / "final.mcap").write_bytes(b"not an mcap file")
    rc, err, imported, wall = _cli([a.format(run=fake_run) for a in args], tmp_path)
    assert rc == 2 and needle in err and "\n" not in err and "Traceback" not in err, err
    assert not imported, f"{args[0]} imported {imported} before refusing"
    assert wall < 5.0, f"{wall:.1f} s"  # ~0.3 s measured on 2 busy cores; the imports it skips take 8-12 s
    assert not (tmp_path / "logs").exists() and sorted(p.name for p in fake_run.rglob("*")) == [
        "checkpoints", "final.mcap", "final.pt"]


@pytest.mark.skipif(preflight.has_cuda_driver(), reason="needs a machine without the NVIDIA driver")
@pytest.mark.parametrize("args", [["eval", "zoo:quickstart-s0", "--device", "cuda"],
                                  ["train", "quickstart", "env.device=cuda:1"],
                                  ["follow", "traj_spiral", "--device", "cuda"],
                                  ["policies", "evaluate", "quickstart-s0", "--device", "cuda"]])
def test_a_cuda_device_without_a_driver_is_refused_at_once(args, tmp_path):
    rc, err, imported, _ = _cli(args, tmp_path)
    assert rc == 2 and "no CUDA device on this machine" in err and "\n" not in err, err
    assert not imported, f"{args[0]} imported {imported} before refusing"


SUB_COMMANDS = [["rig", "virtual"], ["rig", "calibrate"], ["hw", "sim"], ["hw", "build"], ["policies", "show"],
                ["policies", "add"], ["policies", "evaluate"]]


@pytest.mark.parametrize("args", [[name] for name in __import__("microbot.commands").commands.COMMANDS]
                         + SUB_COMMANDS, ids=" ".join)
def test_help_of_every_command_imports_nothing_heavy(args, tmp_path):
    """``--help`` of every sub-command (and their own sub-commands) answers without a heavy import, so in about the
    time of a bare interpreter (0.1 s against 5-40 s for the imports it skips on 2 busy cores)."""
    rc, err, imported, _ = _cli([*args, "--help"], tmp_path)
    assert rc == 0, err
    assert not imported, f"{' '.join(args)} --help imported {imported}"


def test_the_config_keys_file_equals_the_config_classes():
    from microbot.recipes import keys

    stored = json.loads(preflight.KEYS_FILE.read_text())
    assert stored == keys.tree(), "config_keys.json is stale: run `python -m microbot.recipes.keys`"


def test_a_learning_rate_out_of_range_is_refused_in_a_second_without_torch(tmp_path):
    """The issue's case: ``ppo.lr=-1`` took 28-30 s to be refused, after the heavy imports."""
    rc, err, imported, wall = _cli(["train", "quickstart", "ppo.lr=-1"], tmp_path)
    assert (rc, err) == (2, "microbot train: command line: ppo.lr must be > 0, got -1")
    assert not imported, f"imported {imported} before refusing"
    assert wall < 2.0, f"{wall:.2f} s"  # ~0.2 s measured, interpreter start included; the imports take 8-30 s


def _outside(limits: dict[str, float], kind: str) -> list[float]:
    """Values just outside a declared range (``config.bounded``), one per limit."""
    step = {"int": lambda lim: 1, "float": lambda lim: max(abs(lim), 1e-6) / 2}[kind]
    return [{"ge": lim - step(lim), "gt": lim, "le": lim + step(lim), "lt": lim}[op] for op, lim in limits.items()]


# the recipes each kind of config tree is probed on, and how the full loader reads one
_PROBED = {"train": ["quickstart"], "navigation": ["nav_two_cylinders"], "navigation_dynamic": ["nav_dynamic"],
           "trajectory": ["traj_spiral", "traj_scurve"]}
# single values the full loader refuses because of another key: the preflight leaves them to the classes
_SPANS_KEYS = {"env.mr.diameter": "must exceed diameter", "eval.distance": "half-diagonal",
               "stage.target_distance": "half-diagonal"}


def _refusals(kind: str, recipe: str, override: str) -> tuple[str | None, str | None]:
    """What the preflight and the full loader answer to one override of a recipe (None: accepted)."""
    from microbot.recipes import load_navigation, load_recipe, load_trajectory

    check = {"train": lambda: preflight.check_train_recipe(recipe, [override])}.get(
        kind, lambda: preflight.check_kind_recipe(kind.split("_")[0], recipe, [override]))
    load = {"train": load_recipe, "trajectory": load_trajectory}.get(kind, load_navigation)
    answers = []
    for step in (check, lambda: load(recipe, [override])):
        try:
            step()
            answers.append(None)
        except (ConfigError, ValueError) as e:
            answers.append(str(e))
    return answers[0], answers[1]


@pytest.mark.parametrize("kind", list(_PROBED))
def test_every_range_the_classes_hold_a_value_to_is_checked_before_the_imports(kind):
    """A value just outside each declared range is refused by the preflight naming its key, as the full loader
    refuses it; and no config class refuses a single value (-1, 0, 1.5) that the preflight lets through, but for the
    checks that span keys (``_SPANS_KEYS``): a range enforced in a ``__post_init__`` and not declared with
    ``config.bounded`` fails here."""
    declared, kinds = preflight.bounds(kind), preflight.keys(kind)
    assert {"ppo.lr", "env.start_corner_fraction", "env.start_corner_size", "env.obs.action_history",
            "env.obs.history"} <= set(preflight.bounds("train"))
    assert preflight.bounds("train")["env.start_corner_fraction"] == {"ge": 0, "le": 1}
    numeric = {k: v.rstrip("?") for k, v in kinds.items() if v.rstrip("?") in ("int", "float")}
    for recipe in _PROBED[kind]:
        for key, k in sorted(numeric.items()):
            values = _outside(declared[key], k) if key in declared else [-1, 0] + ([1.5] if k == "float" else [])
            for value in values:
                before, full = _refusals(kind, recipe, f"{key}={value!r}")
                if key in declared:
                    assert before is not None and f"{key} must be" in before and "\n" not in before, (key, value)
                    assert full and full.split(", got")[0] == before.split(", got")[0], (key, value, full)
                elif before is None and full is not None:
                    assert key in _SPANS_KEYS and _SPANS_KEYS[key] in full, (
                        f"{recipe}: {key}={value} is refused only after the imports ({full}): declare its range "
                        "with config.bounded")


def test_a_wrong_recipe_name_lists_every_recipe_a_user_can_name():
    """The list names the recipes of recipes/ and of recipes/rig/ (as rig/<name>), not the navigation or trajectory
    recipes (another command's), and every name listed resolves."""
    recipes = data_dir("recipes")
    with pytest.raises(ConfigError) as e:
        preflight.recipe_file("train", "no_such_recipe")
    listed = str(e.value).split("one of: ", 1)[1].rstrip(")").split(", ")
    assert listed == sorted([f.stem for f in recipes.glob("*.yaml")] + [f"rig/{f.stem}" for f in
                                                                         recipes.glob("rig/*.yaml")])
    assert "rig/rig_stage4_fixed_distance" in listed and not any(n.startswith(("navigation/", "nav_")) for n in listed)
    for name in listed:
        assert preflight.recipe_file("train", name).is_file()


def test_every_packaged_recipe_passes():
    recipes = data_dir("recipes")
    for f in sorted(recipes.glob("*.yaml")) + sorted(recipes.glob("rig/*.yaml")):
        preflight.check_train_recipe(f.relative_to(recipes).with_suffix("").as_posix())
    for kind, sub in (("navigation", "navigation"), ("trajectory", "trajectories")):
        for f in sorted((recipes / sub).glob("*.yaml")):
            preflight.check_kind_recipe(kind, f.stem)
    preflight.check_overrides("train", ["ppo.lr=1e-3", "env.obs.terms=[mr_pos,target_pos]", "init_from=null",
                                        "env.roi_size=[0.02,0.02,0.01]", "stage.max_steps=20"])


def test_a_recipe_file_with_a_wrong_key_names_the_file(tmp_path):
    bad = tmp_path / "mine.yaml"
    bad.write_text("name: mine\nppo:\n  learning_rate: 0.001\n")
    with pytest.raises(ConfigError, match=r"mine.yaml: unknown key 'ppo.learning_rate'; did you mean 'ppo.lr'\?"):
        preflight.check_train_recipe(bad)


def test_the_full_loader_suggests_the_same_keys():
    from microbot.recipes import load_recipe

    with pytest.raises(ConfigError, match=r"unknown key 'ppo.learning_rate'; did you mean 'ppo.lr'\?"):
        load_recipe("quickstart", ["ppo.learning_rate=1e-3"])
    with pytest.raises(ConfigError, match=r"unknown key 'env.mr.lenght'; did you mean 'env.mr.length'\?"):
        load_recipe("quickstart", ["env.mr.lenght=1e-3"])
    with pytest.raises(ConfigError, match=r"unknown key 'zzz'$"):  # nothing close: no guess
        load_recipe("quickstart", ["zzz=1"])


class _Exploit:
    def __reduce__(self):
        return (os.system, ("true",))


@pytest.mark.parametrize("content", ["mcap", "pickle", "noise"])
def test_no_error_passes_on_advice_to_load_unsafely(tmp_path, content, capsys):
    from microbot.commands import main as cli

    run = tmp_path / "run"
    (run / "rollouts").mkdir(parents=True)
    bad = run / "rollouts" / "train.mcap"
    if content == "mcap":
        bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(256))
    elif content == "pickle":
        torch.save({"actor": _Exploit(), "config": {}}, bad)
    else:
        bad.write_bytes(os.urandom(512))
    assert cli(["eval", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not a readable microbot checkpoint" in err and "weights_only" not in err and "False" not in err, err
    if content == "mcap":
        assert f"evaluate its run {run}" in err
