"""JSON results as strict JSON (a non-finite number is written as null), written atomically
(``microbot.files.atomic``)."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from microbot.files import atomic


def strict(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, inf) replaced by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as strict JSON to ``path`` (via a temporary file and a rename: never half-written; a failed write
    is a ``WriteError`` naming the file and the cause, and leaves the old file as it was)."""
    atomic.write_text(path, json.dumps(strict(obj), indent=1, allow_nan=False))


def read_json(path: Path) -> Any | None:
    """The JSON in ``path``, or None if it is missing or not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None
