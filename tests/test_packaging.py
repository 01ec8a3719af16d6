"""Packaging: the wheel carries the recipes, scenes, field tables, layout and firmware sources, and an installed wheel
trains and evaluates from another folder, writing its run under that folder's ./logs (nothing into the source)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=16", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
        "log.tensorboard=false"]


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "microbot").rglob("__init__.py")}
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of what a source distribution holds (no build/ leftovers, no local outputs)."""
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "build", "*.egg-info", "*.elf", "*.hex", "*.o")
    for item in ("pyproject.toml", "README.md", "microbot", "recipes", "assets", "hw", "policies"):
        (shutil.copytree if (ROOT / item).is_dir() else shutil.copy)(ROOT / item, src / item, **(
            {"ignore": ignore} if (ROOT / item).is_dir() else {}))
    res = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(src)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (whl,) = out.glob("microbot-*.whl")
    return whl


def test_wheel_carries_the_package_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for rel in ("microbot/_data/recipes/quickstart.yaml", "microbot/_data/recipes/navigation/nav_two_cylinders.yaml",
                "microbot/_data/recipes/trajectories/traj_spiral.yaml", "microbot/_data/assets/scenes/workspace.xml",
                "microbot/_data/assets/fields/paper_coils.yaml", "microbot/_data/assets/foxglove/microbot-layout.json",
                "microbot/_data/assets/foxglove/microbot-rig-layout.json",
                "microbot/_data/hw/firmware/coils.c", "microbot/_data/hw/Makefile", "microbot/config_keys.json"):
        assert rel in names, rel
    for entry in sorted(p for p in (ROOT / "policies").iterdir() if (p / "card.json").is_file()):  # the zoo
        for f in entry.iterdir():
            assert f"microbot/_data/policies/{entry.name}/{f.name}" in names, f
    assert not any(n.startswith(("tests/", "logs/", "benchmarks/")) or "/build/" in n for n in names)


def test_installed_wheel_trains_and_evaluates_from_another_folder(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300)
    site = Path(subprocess.run([str(venv / "bin" / "python"), "-c",
                                "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    with zipfile.ZipFile(wheel) as z:  # install = unpack into site-packages (what pip does for a pure wheel)
        z.extractall(site)
    # the dependencies come from this test's environment (a path entry, not a site dir: its editable finder for
    # the source checkout is not activated), so the fresh venv imports microbot only from the wheel
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MICROBOT_LOGS")}
    py = str(venv / "bin" / "python")
    where = subprocess.run([py, "-c", "import microbot, microbot.files.resources as r; print(microbot.__file__); "
                            "print(r.data_dir('recipes'))"], cwd=work, env=env, capture_output=True, text=True)
    assert where.returncode == 0, where.stderr[-3000:]
    mod, recipes = where.stdout.split()
    assert mod.startswith(str(site)) and recipes.startswith(str(site)), where.stdout
    res = subprocess.run([py, "-m", "microbot", "train", "quickstart", *TINY, "--quiet"], cwd=work, env=env,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    runs = list((work / "logs").glob("quickstart-*"))
    assert len(runs) == 1 and (runs[0] / "checkpoints" / "final.pt").is_file()
    e = json.loads((runs[0] / "eval.json").read_text())
    assert e["n"] == 2 and e["final_distance_um_mean"] > 0
    # the zoo ships inside the wheel: listed, and a policy of it drives the follower from here
    zoo = subprocess.run([py, "-m", "microbot", "policies"], cwd=work, env=env, capture_output=True, text=True,
                         timeout=300)
    assert zoo.returncode == 0, zoo.stderr[-3000:]
    shipped = sorted(p.name for p in (ROOT / "policies").iterdir() if (p / "card.json").is_file())
    assert shipped and all(name in zoo.stdout for name in shipped), zoo.stdout
    res = subprocess.run([py, "-m", "microbot", "follow", "traj_spiral", "n=3", "max_steps=2", "--policy",
                          f"zoo:{shipped[0]}", "--out", str(work / "follow")], cwd=work, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
