"""How the apps' JSON results state numbers: every rate with its count and base, a ratio only where both sides rest
on enough episodes (else null with the reason), and values rounded to what they resolve. Every key of every result
is defined in ``RESULTS.md``.

Resolutions: lengths 0.1 µm (``*_um``: 1 decimal; ``*_mm``: 4 decimals; ``*_m``: 7), times 1 ms (``*_s``: 3
decimals; a control step is 50 ms), fractions 4 decimals, ratios 3 significant figures.
"""
from __future__ import annotations

import math
from collections.abc import Iterable

MIN_EPISODES = 5  # a mean over fewer episodes than this is not set against another in a ratio


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


def um(x: float | None) -> float | None:
    """A length in µm, to 0.1 µm (None for a value that is not a finite number)."""
    return round(float(x), 1) if _finite(x) else None


def mm(x: float | None) -> float | None:
    """A length in mm, to 0.1 µm."""
    return round(float(x), 4) if _finite(x) else None


def metres(x: float | None) -> float | None:
    """A length in m, to 0.1 µm."""
    return round(float(x), 7) if _finite(x) else None


def seconds(x: float | None) -> float | None:
    """A time in s, to 1 ms."""
    return round(float(x), 3) if _finite(x) else None


def sig(x: float | None, digits: int = 3) -> float | None:
    """``x`` to ``digits`` significant figures."""
    if not _finite(x):
        return None
    return 0.0 if x == 0 else round(float(x), digits - 1 - int(math.floor(math.log10(abs(x)))))


def ums(xs: Iterable[float]) -> list[float | None]:
    return [um(x) for x in xs]


def rate(count: int, n: int) -> dict:
    """``{"count", "n", "fraction"}``: how many of ``n`` episodes (fraction null when ``n`` is 0)."""
    return {"count": int(count), "n": int(n), "fraction": round(count / n, 4) if n else None}


def ratio(a: float | None, b: float | None, a_n: int, b_n: int, a_name: str, b_name: str,
          least: int = MIN_EPISODES) -> dict:
    """``{"value", "reason"}``: the ratio of two means, each over ``a_n`` / ``b_n`` episodes; null, with the reason,
    when either side rests on fewer than ``least`` episodes or is not a positive number."""
    short = [f"{name} over {n}" for name, n in ((a_name, a_n), (b_name, b_n)) if n < least]
    if short:
        return {"value": None, "reason": f"fewer than {least} episodes: {' and '.join(short)}"}
    if not (_finite(a) and _finite(b) and b > 0):
        return {"value": None, "reason": f"{b_name}'s mean is not a positive number"}
    return {"value": sig(a / b), "reason": None}
