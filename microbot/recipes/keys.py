"""The config tree's keys as data, for the checks the command line runs before it imports the config classes
(``microbot.preflight``): per kind of recipe, every dotted key and its kind (``microbot.config.key_kinds``), and the
declared range of those that have one (``microbot.config.key_bounds``).

The classes are the truth; ``microbot/config_keys.json`` is their copy that loads without torch or the simulator.
``python -m microbot.recipes.keys`` rewrites it, and ``tests/test_preflight.py`` keeps it equal to the classes.
"""
from __future__ import annotations

import json
from pathlib import Path

from microbot import config
from microbot.recipes.navigation import DynamicNavConfig, NavConfig
from microbot.recipes.train import ChainConfig, TrainConfig
from microbot.recipes.trajectory import TrajectoryConfig

CLASSES = {"train": TrainConfig, "chain": ChainConfig, "navigation": NavConfig, "navigation_dynamic": DynamicNavConfig,
           "trajectory": TrajectoryConfig}
FILE = Path(__file__).resolve().parents[1] / "config_keys.json"


def tree() -> dict[str, dict]:
    """``kinds``: kind of recipe -> dotted key -> kind of value; ``bounds``: kind of recipe -> dotted key -> its
    declared range (``config.bounded``); from the config classes."""
    return {"kinds": {name: config.key_kinds(cls) for name, cls in CLASSES.items()},
            "bounds": {name: config.key_bounds(cls) for name, cls in CLASSES.items()}}


def write(path: Path = FILE) -> Path:
    path.write_text(json.dumps(tree(), indent=1, sort_keys=True) + "\n")
    return path


if __name__ == "__main__":
    print(f"wrote {write()}")
