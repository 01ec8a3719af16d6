"""``microbot replay FILE.mcap ...``: what a logged run holds, without Foxglove; optional PNG plots and a check.
Arguments in ``microbot.commands.options.replay``."""
from __future__ import annotations

from microbot.logging.replay import run

__all__ = ["run"]
