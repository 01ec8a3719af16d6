"""``microbot reproduce``: every item of the paper reproduced with the RL policy (``microbot.apps.reproduce.items``),
resumable item by item, and ``OUT/report.md`` side by side with the paper (see ``microbot.apps.reproduce.base``; a
smoke report checks the pipeline only and sets nothing beside the paper).

Under ``torchrun`` the runs the items need (``RUNS``) are trained first on every rank; then the process group is
closed and rank 0 alone runs the items, which find their runs trained (the other ranks return None). ``OUT`` must
then be one folder that every rank sees (one machine, or a shared file system).

SIGINT/SIGTERM in an item (on a virtual rig or off it) end the reproduction with one line (``ReproductionStopped``):
the signal, the coils at 0 A if a rig stopped, and the same reproduction in ``OUT``, which keeps the finished items."""
from __future__ import annotations

import contextlib
import dataclasses
import shlex
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from microbot.apps.reproduce.base import ZOO_ENTRIES, Context, fill_hint, trains_here
from microbot.apps.reproduce.items import ITEMS
from microbot.apps.reproduce.plan import RUNS, SCALES, Scale, refusal
from microbot.apps.rig_session import RigSignalled
from microbot.apps.training.train import Interrupted
from microbot.errors import RunDirError, UserError
from microbot.files import atomic
from microbot.files.jsonio import read_json, write_json
from microbot.runs import distributed, new_run_dir, space, zoo

SMOKE_HEADER = ("Scale smoke checks that every item's pipeline runs end to end, with policies trained for a few dozen "
                "frames and evaluations of a few episodes. Its numbers say nothing about the method and are not set "
                "beside the paper's; `--scale full` (or `--scale cpu --runs DIR`) gives results.")


@space.tells_failed_writes("run the same command again: it goes on from the items and runs that "
                           "are finished")
def reproduce(scale: str = "smoke", out: Path | None = None, only: list[str] | None = None,
              runs: Path | None = None, device: str = "cpu", force: bool = False,
              log: Callable[[str], None] = print, seeds: list[int] | None = None,
              zoo_dir: Path | None = None, on_out: Callable[[Path], None] | None = None) -> Path | None:
    """Run the items (all, or ``only``), then write ``out/report.md``; returns its path (None on ranks but 0).
    ``out`` (default: a new ``reproduce-<scale>-<time>`` folder under the logs root) keeps the items done, so the
    same ``out`` resumes. ``seeds`` replaces the scale's seeds of the trained runs (``<kind>-s<seed>``); ``zoo_dir``
    reads the policies from that zoo instead (nothing is trained). An item done before is redone when its inputs
    (scale, seeds, the policies it reads) change. A reproduction whose items need runs it lacks and cannot train is
    refused before anything is written; from the zoo, only if no item has any of its entries (an item whose entries
    are missing reports so, with the GPU part that fills them, and is redone once they land). ``on_out`` is told the
    folder first (rank 0)."""
    check(scale, only, runs, seeds, zoo_dir)
    if not distributed.is_main():
        log = lambda message: None  # rank 0 tells
    sizes = SCALES[scale] if seeds is None else dataclasses.replace(SCALES[scale], seeds=tuple(seeds))
    flags = (f" --runs {runs}" if runs else "") + (" --zoo" if zoo_dir is not None else "") + (
        f" --seeds {' '.join(map(str, seeds))}" if seeds is not None else "")
    todo = [name for name in ITEMS if not (only and name not in only)]
    runs_dir = Path(runs) if runs else (Path(out) / "runs" if out is not None else None)
    distributed.on_main(_refuse_missing, sizes, todo, runs_dir, zoo_dir)
    out = Path(out) if out is not None else distributed.on_main(new_run_dir, f"reproduce-{scale}")
    ctx = Context(sizes, out, runs_dir or out / "runs", device, log, zoo=zoo_dir, flags=flags)
    if on_out is not None and distributed.is_main():
        on_out(out)
    for d in (out / "items", ctx.figures, ctx.mcap, ctx.runs):
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunDirError(f"cannot create the output folder {d}: {atomic.reason(e, d)}") from None
    if distributed.world_size() > 1:
        left = distributed.on_main(lambda: [n for n in todo if force or not (out / "items" / f"{n}.json").is_file()])
        for kind, n_seeds in (run for name in left for run in RUNS[name]):
            for seed in ctx.scale.seeds[:n_seeds]:
                ctx.run(kind, seed)  # every rank trains it (once: Context remembers the runs)
        main = distributed.is_main()
        distributed.shutdown()  # the items run in one process
        if not main:
            return None
    again = _again(scale, only, out, flags, device)
    with _raise_on_sigterm():
        for name in todo:
            with _stop_told(name, again):
                _item(ctx, name, force)
    return write_report(ctx)


class ReproductionStopped(UserError):
    """A reproduction stopped by SIGINT/SIGTERM in an item (any rig it had open closed with the coils at 0 A): the
    items finished before are kept, the same command with ``--out`` goes on; exit 128 + the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class _Terminated(BaseException):
    """SIGTERM in an item, raised where the item is (as SIGINT raises KeyboardInterrupt)."""

    signum = signal.SIGTERM


def _again(scale: str, only: list[str] | None, out: Path, flags: str, device: str) -> str:
    """The command that goes on with this reproduction in ``out`` (its finished items kept; no ``--force``)."""
    return " ".join(["microbot reproduce --scale", scale, *(["--only", *only] if only else []), "--out",
                     shlex.quote(str(out))]) + flags + (f" --device {device}" if device != "cpu" else "")


@contextlib.contextmanager
def _raise_on_sigterm() -> Iterator[None]:
    """SIGTERM stops the items as SIGINT does (an exception where they are, so every file and rig they hold is
    closed, and one line is told); the rig sessions and trainings inside handle both themselves while they run."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _stop_told(item: str, again: str) -> Iterator[None]:
    """A signal that stops ``item`` (on a rig: ``RigSignalled``, training's ``Interrupted``; off it: SIGINT's
    KeyboardInterrupt, SIGTERM's ``_Terminated``) ends as one ``ReproductionStopped`` line: the signal, the coils at
    0 A if a rig stopped, and ``again``, how to go on (not the rig command's own resume, which the report's folder
    does not need)."""
    try:
        yield
    except (RigSignalled, Interrupted, _Terminated, KeyboardInterrupt) as e:
        signum = getattr(e, "signum", signal.SIGINT)
        rig = isinstance(e, RigSignalled) or getattr(e, "on_rig", False)
        raise ReproductionStopped(f"{item}: stopped by {signal.Signals(signum).name}"
                                  f"{'; the coils are at 0 A' if rig else ''}; the items finished before are kept: "
                                  f"continue with {again}", signum) from None


def check(scale: str, only: list[str] | None, runs: Path | None, seeds: list[int] | None,
          zoo_dir: Path | None) -> None:
    """The arguments alone (a ValueError naming the wrong one)."""
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
    if seeds is not None and (not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0):
        raise ValueError(f"seeds must be distinct whole numbers >= 0, got {seeds}")
    unknown = sorted(set(only or []) - set(ITEMS))
    if unknown:
        raise ValueError(f"unknown item(s) {unknown}; choose from {', '.join(ITEMS)}")
    if zoo_dir is not None and runs is not None:
        raise ValueError("--zoo and --runs exclude each other: the policies come from one or the other")
    if runs is not None and not Path(runs).is_dir():
        raise ValueError(f"--runs {runs}: no such folder")


def _refuse_missing(scale: Scale, todo: list[str], runs: Path | None, zoo_dir: Path | None) -> None:
    """Refuse (a ValueError) when the items need runs that are neither there nor trained at this scale here."""
    if zoo_dir is not None:
        have = set(zoo.names(zoo_dir))

        wanted = [(kind, s) for item in todo for kind, count in RUNS[item] for s in scale.seeds[:count]]
        missing = [(kind, s) for kind, s in wanted if not any(f"{n}-s{s}" in have for n in ZOO_ENTRIES[kind])]
        # the report names what the zoo lacks, row by row (issue 23); refused only when the zoo has none of it
        if wanted and len(missing) == len(wanted):
            kinds = dict.fromkeys(kind for kind, _ in missing)
            fills = "; ".join(fill_hint(k) for k in kinds)
            names = ", ".join(dict.fromkeys(f"{ZOO_ENTRIES[k][0]}-s{s}" for k, s in missing))
            raise ValueError(f"the zoo ({zoo_dir}) has none of {names}, which these items read; {fills} trains it "
                             "and adds the entry")
        return
    why = None if trains_here(scale) else refusal(scale.name, todo, scale.seeds, runs)
    if why:
        raise ValueError(why)


def _item(ctx: Context, name: str, force: bool) -> None:
    """Run one item unless it was done before with the same inputs; write ``OUT/items/<name>.json``."""
    path = ctx.out / "items" / f"{name}.json"
    inputs = _inputs(ctx, name)
    done = read_json(path)
    if isinstance(done, dict) and done.get("inputs") == inputs and not force:
        ctx.log(f"{name}: done before with the same inputs (--force redoes it)")
        return
    t = time.perf_counter()
    ctx.log(f"{name} ...")
    ctx.used = set()
    rows, figures = ITEMS[name](ctx)
    inputs = _inputs(ctx, name)  # the policies as the item read them (those it trained exist only now)
    write_json(path, {"item": name, "scale": ctx.scale.name, "seconds": round(time.perf_counter() - t, 1),
                      "inputs": inputs, "policies": sorted(ctx.used), "rows": [r.__dict__ for r in rows],
                      "figures": figures})
    ctx.log(f"{name}: {len(rows)} rows in {time.perf_counter() - t:.0f} s")


def _inputs(ctx: Context, item: str) -> dict:
    """What an item's result depends on: the scale, the seeds and the policies it reads (their fingerprints)."""
    kinds = {f"{kind}-s{seed}": ctx.fingerprint(kind, seed) for kind, count in RUNS[item]
             for seed in ctx.scale.seeds[:count]}
    return {"scale": ctx.scale.name, "seeds": list(ctx.scale.seeds), "policies": kinds}


def write_report(ctx: Context) -> Path:
    """``OUT/report.md`` from every ``OUT/items/*.json`` (in the order of the items). A smoke report says it checks
    the pipeline and sets nothing beside the paper."""
    out, scale = ctx.out, ctx.scale.name
    smoke = ctx.scale.tiny
    head = "| paper item | ours | n | policy | command |" if smoke else \
        "| paper item | paper value | ours | n | policy | command |"
    lines = [f"# Reproduction report (scale {scale})", "", *([SMOKE_HEADER, ""] if smoke else []), head,
             "|" + "---|" * (head.count("|") - 1)]
    notes, figures, seconds = [], [], []
    for name in ITEMS:
        data = read_json(out / "items" / f"{name}.json")
        if not isinstance(data, dict):
            lines.append(_row(smoke, name, "", "not run", "", "", ctx.command(name)))
            continue
        seconds.append(f"| {name} | {data.get('seconds')} |")
        policies = ", ".join(data.get("policies", [])) or "none"
        for r in data["rows"]:
            lines.append(_row(smoke, r["item"], r["paper"], r["ours"], r["n"], policies, r["command"]))
            if r.get("note") and not smoke:
                notes.append(f"- **{r['item']}**: {r['note']}")
        figures += data.get("figures", [])
    if notes:
        lines += ["", "## Why ours differs", "", *notes]
    lines += ["", "## Figures", "", *[f"![{Path(f).stem}](figures/{Path(f).name})" for f in figures]]
    lines += ["", "## Wall time per item", "", "| item | s |", "|---|---|", *seconds]
    path = out / "report.md"
    atomic.write_text(path, "\n".join(lines) + "\n")
    return path


def _row(smoke: bool, item: str, paper: str, ours: str, n: str, policies: str, command: str) -> str:
    cells = [item, ours, n, policies, f"`{command}`"] if smoke else [item, paper, ours, n, policies, f"`{command}`"]
    return "| " + " | ".join(cells) + " |"
