"""``microbot reproduce``: every item of the paper reproduced with the RL policy (``microbot.apps.repro_items``),
resumable item by item, and ``OUT/report.md`` side by side with the paper (see ``microbot.apps.repro_base``).

Under ``torchrun`` the runs the items need (``RUNS``) are trained first on every rank; then the process group is
closed and rank 0 alone runs the items, which find their runs trained (the other ranks return None). ``OUT`` must
then be one folder that every rank sees (one machine, or a shared file system)."""
from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

from microbot import atomic
from microbot.apps.repro_base import SCALES, Context
from microbot.apps.repro_items import ITEMS, RUNS
from microbot.errors import RunDirError
from microbot.jsonio import read_json, write_json
from microbot.runs import distributed, space


@space.tells_failed_writes("free space, then run the same command again: it goes on from the items and runs that "
                           "are finished")
def reproduce(scale: str = "smoke", out: Path = Path("reproduction"), only: list[str] | None = None,
              runs: Path | None = None, device: str = "cpu", force: bool = False,
              log: Callable[[str], None] = print, seeds: list[int] | None = None,
              zoo_dir: Path | None = None) -> Path | None:
    """Run the items (all, or ``only``), then write ``out/report.md``; returns its path (None on ranks but 0).
    ``seeds`` replaces the scale's seeds of the trained runs (``<kind>-s<seed>``); ``zoo_dir`` reads the policies
    from that zoo instead (nothing is trained). An item done before is redone when the policies it reads change."""
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
    if seeds is not None and (not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0):
        raise ValueError(f"seeds must be distinct whole numbers >= 0, got {seeds}")
    unknown = sorted(set(only or []) - set(ITEMS))
    if unknown:
        raise ValueError(f"unknown item(s) {unknown}; choose from {', '.join(ITEMS)}")
    if zoo_dir is not None and runs is not None:
        raise ValueError("--zoo and --runs exclude each other: the policies come from one or the other")
    out = Path(out)
    if not distributed.is_main():
        log = lambda message: None  # rank 0 tells
    sizes = SCALES[scale] if seeds is None else dataclasses.replace(SCALES[scale], seeds=tuple(seeds))
    flags = (f" --runs {runs}" if runs else "") + (" --zoo" if zoo_dir is not None else "") + (
        f" --seeds {' '.join(map(str, seeds))}" if seeds is not None else "")
    ctx = Context(sizes, out, Path(runs) if runs else out / "runs", device, log, zoo=zoo_dir, flags=flags)
    for d in (out / "items", ctx.figures, ctx.mcap, ctx.runs):
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunDirError(f"cannot create the output folder {d}: {atomic.reason(e, d)}") from None
    todo = [name for name in ITEMS if not (only and name not in only)]
    if distributed.world_size() > 1:
        left = distributed.on_main(lambda: [n for n in todo if force or not (out / "items" / f"{n}.json").is_file()])
        for kind, n_seeds in (run for name in left for run in RUNS[name]):
            for seed in ctx.scale.seeds[:n_seeds]:
                ctx.run(kind, seed)  # every rank trains it (once: Context remembers the runs)
        main = distributed.is_main()
        distributed.shutdown()  # the items run in one process
        if not main:
            return None
    for name in todo:
        fn = ITEMS[name]
        path = out / "items" / f"{name}.json"
        inputs = _inputs(ctx, name)
        done = read_json(path)
        if isinstance(done, dict) and done.get("inputs") == inputs and not force:
            log(f"{name}: done before with the same policies (--force redoes it)")
            continue
        t = time.perf_counter()
        log(f"{name} ...")
        ctx.used = set()
        rows, figures = fn(ctx)
        write_json(path, {"item": name, "scale": scale, "seconds": round(time.perf_counter() - t, 1),
                          "inputs": inputs, "policies": sorted(ctx.used), "rows": [r.__dict__ for r in rows],
                          "figures": figures})
        log(f"{name}: {len(rows)} rows in {time.perf_counter() - t:.0f} s")
    return write_report(out, scale)


def _inputs(ctx: Context, item: str) -> dict:
    """What an item's result depends on: the scale, the seeds and the policies it reads (their fingerprints)."""
    kinds = {f"{kind}-s{seed}": ctx.fingerprint(kind, seed) for kind, count in RUNS[item]
             for seed in ctx.scale.seeds[:count]}
    return {"scale": ctx.scale.name, "seeds": list(ctx.scale.seeds), "policies": kinds}


def write_report(out: Path, scale: str) -> Path:
    """``out/report.md`` from every ``out/items/*.json`` (in the order of the items)."""
    lines = [f"# Reproduction report (scale {scale})", "",
             "| paper item | paper value | ours | n | policy | command |", "|---|---|---|---|---|---|"]
    figures, notes, seconds = [], [], {}
    for name in ITEMS:
        data = read_json(out / "items" / f"{name}.json")
        if not isinstance(data, dict):
            lines.append(f"| {name} | | not run | | | `microbot reproduce --scale {scale} --only {name}` |")
            continue
        seconds[name] = data.get("seconds")
        policies = ", ".join(data.get("policies", [])) or "none"
        for r in data["rows"]:
            lines.append(f"| {r['item']} | {r['paper']} | {r['ours']} | {r['n']} | {policies} | `{r['command']}` |")
            if r.get("note"):
                notes.append(f"- **{r['item']}**: {r['note']}")
        figures += data.get("figures", [])
    lines += ["", "## Why ours differs", "", *notes, "", "## Figures", ""]
    lines += [f"![{Path(f).stem}](figures/{Path(f).name})" for f in figures]
    lines += ["", "## Wall time per item (s)", "", json.dumps(seconds)]
    path = out / "report.md"
    atomic.write_text(path, "\n".join(lines) + "\n")
    return path
