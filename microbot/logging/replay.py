"""``microbot replay FILE.mcap``: what a logged run holds, without Foxglove; optional distance/currents PNGs.

Reads with the ``mcap`` package. A complete file is read through its summary (statistics, chunk indexes); a file
whose writer was killed has no summary, so it is read front to back up to the last complete chunk and reported
as truncated.
"""
from __future__ import annotations

import argparse
import json
import math
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from microbot.preflight import is_mcap

from .check import CheckError, check_file
from .schemas import TOPIC_EPISODES, TOPIC_LOG

WARNING = 3  # foxglove.Log level: WARNING = 3, ERROR = 4, FATAL = 5


class NotMcapError(McapError):
    """The file is not an MCAP file at all (empty, too short, other content); the message names it."""


def require_mcap(path: str | Path) -> None:
    """Raise ``NotMcapError`` unless ``path`` starts with the MCAP magic (``FileNotFoundError`` if missing)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no MCAP file at {p}")
    if not is_mcap(p):
        raise NotMcapError(f"{p}: not an MCAP file")


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    encoding: str
    messages: int = 0


@dataclass
class Episode:
    world: int
    episode: int
    steps: int | None = None
    final_distance_m: float | None = None
    ret: float | None = None
    terminated: bool = False
    truncated: bool = False
    interrupted: bool = False
    ended: bool = False


@dataclass
class RunSummary:
    paths: list[Path]
    complete: bool = True  # every file had its summary section (writer closed properly)
    truncated_files: list[str] = field(default_factory=list)
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    episodes: dict[tuple[int, int], Episode] = field(default_factory=dict)
    warnings: int = 0
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) * 1e-9

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels.values())

    def ended(self) -> list[Episode]:
        return [e for e in self.episodes.values() if e.ended]


def iter_messages(path: Path, topics: Iterable[str] | None = None, status: dict | None = None) -> Iterator:
    """(schema, channel, message) of one MCAP file, CRCs checked; tolerates a truncated (killed) file.

    ``status["complete"]`` is set False when the file has no summary and was read up to its last complete chunk.
    """
    status = {} if status is None else status
    require_mcap(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
        except McapError:
            summary = None
        if summary is not None and summary.statistics is not None:
            status["complete"] = True
            yield from reader.iter_messages(topics=topics, log_time_order=True)
            return
    status["complete"] = False
    with open(path, "rb") as f:
        it = NonSeekingReader(f, validate_crcs=True).iter_messages(topics=topics, log_time_order=False)
        try:
            yield from it
        except (McapError, EOFError, ValueError, struct.error):
            return  # the chunk being written when the writer died: everything before it was read


def summarize(paths: Iterable[str | Path]) -> RunSummary:
    """Channels, message counts, time span, episodes and final distances of one or more segment files."""
    paths = [Path(p) for p in paths]
    for p in paths:
        require_mcap(p)
    from mcap_protobuf.decoder import DecoderFactory

    factory, decoders = DecoderFactory(), {}
    run = RunSummary(paths)
    for p in paths:
        status: dict = {}
        for schema, channel, msg in iter_messages(p, status=status):
            info = run.channels.get(channel.topic)
            if info is None:
                info = run.channels[channel.topic] = ChannelInfo(channel.topic, schema.name if schema else "",
                                                                 channel.message_encoding)
            info.messages += 1
            run.start_ns = msg.log_time if run.start_ns is None else min(run.start_ns, msg.log_time)
            run.end_ns = msg.log_time if run.end_ns is None else max(run.end_ns, msg.log_time)
            if channel.topic == TOPIC_EPISODES:
                _episode_event(run, json.loads(msg.data))
            elif channel.topic == TOPIC_LOG and schema is not None and schema.name == "foxglove.Log":
                run.warnings += _log_level(decoders, factory, schema, channel, msg.data) >= WARNING
        if not status.get("complete", False):
            run.complete = False
            run.truncated_files.append(str(p))
        else:
            run.metadata.update(_metadata(p))
    return run


def _episode_event(run: RunSummary, ev: dict) -> None:
    key = (ev["world"], ev["episode"])
    ep = run.episodes.setdefault(key, Episode(ev["world"], ev["episode"]))
    if ev["event"] == "end":
        ep.ended, ep.steps, ep.final_distance_m, ep.ret = True, ev["steps"], ev["distance_m"], ev["return"]
        ep.terminated, ep.truncated, ep.interrupted = ev["terminated"], ev["truncated"], ev.get("interrupted", False)


def _log_level(decoders: dict, factory, schema, channel, data: bytes) -> int:
    """Level of a foxglove.Log message (protobuf, decoded from the file's own schema)."""
    dec = decoders.get(channel.id)
    if dec is None:
        dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
    return int(dec(data).level)


def _metadata(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        try:
            return {k: v for m in make_reader(f).iter_metadata() for k, v in m.metadata.items()}
        except McapError:
            return {}


def run_start_ns(path: str | Path) -> int:
    """Log time (ns) of simulated time 0 of the run in ``path`` (its ``microbot.run`` metadata; 0 for files
    written before log times carried the run's date): ``(log_time - run_start_ns(path)) * 1e-9`` is sim time."""
    require_mcap(path)
    return int(_metadata(Path(path)).get("start_time_ns", 0))


def format_summary(run: RunSummary) -> str:
    lines = [f"files: {', '.join(str(p) for p in run.paths)}"]
    if not run.complete:
        lines.append(f"TRUNCATED (writer did not close; read up to the last complete chunk): "
                     f"{', '.join(run.truncated_files)}")
    for k in ("mode", "clock", "num_worlds", "logged_worlds", "control_period_s"):
        if k in run.metadata:
            lines.append(f"{k}: {run.metadata[k]}")
    lines.append(f"duration: {run.duration_s:.3f} s, {run.messages} messages on {len(run.channels)} channels")
    width = max((len(t) for t in run.channels), default=5)
    for t in sorted(run.channels):
        c = run.channels[t]
        lines.append(f"  {t:<{width}}  {c.messages:>8}  {c.schema} ({c.encoding})")
    ended = run.ended()
    running = len(run.episodes) - len(ended)
    lines.append(f"episodes: {len(ended)} ended ({sum(e.terminated for e in ended)} terminated, "
                 f"{sum(e.truncated for e in ended)} truncated, {sum(e.interrupted for e in ended)} interrupted), "
                 f"{running} unfinished; warnings: {run.warnings}")
    finals = [e.final_distance_m for e in ended if e.final_distance_m is not None]
    if finals:
        s = sorted(finals)
        med = s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])
        lines.append(f"final distance: mean {1e3 * sum(s) / len(s):.3f} mm, median {1e3 * med:.3f} mm, "
                     f"min {1e3 * s[0]:.3f} mm, max {1e3 * s[-1]:.3f} mm")
        by_world: dict[int, list[str]] = defaultdict(list)
        for e in sorted(ended, key=lambda e: (e.world, e.episode)):
            d = "nan" if e.final_distance_m is None else f"{1e3 * e.final_distance_m:.3f}"
            by_world[e.world].append(d)
        for w, ds in by_world.items():
            shown = ds if len(ds) <= 12 else ds[:6] + ["..."] + ds[-5:]
            lines.append(f"  env{w} final distances (mm): {' '.join(shown)}")
    return "\n".join(lines)


def plot_series(paths: Iterable[str | Path], world: int | None = None) -> dict[int, dict[str, list]]:
    """Per world: ``time_s``, ``distance_mm`` and ``currents_A`` (lists) from the ``/env<w>/plot`` channels."""
    series: dict[int, dict[str, list]] = {}
    for p in paths:
        for _, channel, msg in iter_messages(Path(p)):
            if not (channel.topic.startswith("/env") and channel.topic.endswith("/plot")):
                continue
            d = json.loads(msg.data)
            if world is not None and d["world"] != world:
                continue
            s = series.setdefault(d["world"], {"time_s": [], "distance_mm": [], "currents_A": []})
            s["time_s"].append(d["time_s"])
            s["distance_mm"].append(math.nan if d["distance_mm"] is None else d["distance_mm"])
            s["currents_A"].append([math.nan if c is None else c for c in d["currents_A"]])
    return series


def write_plots(paths: Iterable[str | Path], out_dir: str | Path, world: int | None = None) -> list[Path]:
    """Write ``distance.png`` (all logged worlds) and ``currents.png`` (one world) into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = [Path(p) for p in paths]
    series = plot_series(paths)
    if not series:
        raise ValueError("no /env<w>/plot messages in the given files: nothing to plot")
    if world is not None and world not in series:
        raise ValueError(f"world {world} was not logged; logged worlds: {sorted(series)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    axis = time_axis(_metadata(paths[0]))
    fig, ax = plt.subplots(figsize=(9, 4))
    for w, s in sorted(series.items()):
        t, (d,) = break_gaps(s["time_s"], np.asarray(s["distance_mm"], dtype=float)[:, None])
        ax.plot(t, d[:, 0], lw=1, label=f"env{w}")
    ax.set(xlabel=axis, ylabel="distance to target (mm)", title="MR-target distance")
    ax.legend(loc="upper right", fontsize="small", ncol=2)
    fig.tight_layout()
    fig.savefig(out / "distance.png", dpi=120)
    plt.close(fig)
    w = min(series) if world is None else world
    _currents_strip(plt, series[w], w, out / "currents.png", axis)
    return [out / "distance.png", out / "currents.png"]


def time_axis(metadata: dict[str, str]) -> str:
    """What the plots' time axis is, from a file's ``microbot.run`` metadata (``mode``, ``clock``): a training log
    holds sampled rollouts (a few worlds of one batch in ``log.mcap_every``) at the training's own sim time (per
    world: the batches not logged move it on too, leaving gaps between the rollouts)."""
    if metadata.get("clock") == "wall":
        return "time since the start (s, host clock)"
    if metadata.get("mode") == "train":
        return "training sim time (s) per world; sampled rollouts, one batch in log.mcap_every"
    return "sim time (s)"


def step_of(t: np.ndarray) -> float:
    """The control step of a series of times (s): the median of its positive differences (1 s without any)."""
    d = np.diff(t)
    return float(np.median(d[d > 0])) if (d > 0).any() else 1.0


def break_gaps(time_s, values: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """``time_s`` (steps,) and ``values`` (steps, n) with a NaN row one step after each gap of more than 1.5 steps
    (a training log's batches that were not logged), so a line or a strip shows the gap instead of bridging it."""
    t = np.asarray(time_s, dtype=float)
    dt = step_of(t)
    after = np.flatnonzero(np.diff(t) > 1.5 * dt) + 1
    nan = np.full((len(after), values.shape[1]), np.nan)
    return np.insert(t, after, t[after - 1] + dt), [np.insert(values, after, nan, axis=0)]


def _currents_strip(plt, s: dict, world: int, path: Path, axis: str = "sim time (s)") -> None:
    """The eight coil currents of one world as a heat strip: one row per coil over time (blank where nothing was
    logged), a diverging colour scale symmetric about 0 A (eight step lines on one axis hide one another)."""
    t0 = np.asarray(s["time_s"], dtype=float)
    dt = step_of(t0)
    t, (cur,) = break_gaps(t0, np.asarray(s["currents_A"], dtype=float).reshape(t0.size, -1))
    cur = np.ma.masked_invalid(cur.T)  # (coils, steps)
    top = max(float(np.abs(cur).max()) if cur.count() else 0.0, 1e-3)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    edges = np.append(t - dt / 2, t[-1] + dt / 2)
    im = ax.pcolormesh(edges, np.arange(cur.shape[0] + 1) - 0.5, cur, cmap="RdBu_r", vmin=-top, vmax=top)
    ax.invert_yaxis()
    ax.set_yticks(range(cur.shape[0]), [f"coil {c}" for c in range(cur.shape[0])], fontsize=7)
    ax.set(xlabel=axis, title=f"coil currents, env{world} (each cell: one control step)")
    fig.colorbar(im, ax=ax, label="current (A)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    try:
        summary = summarize(args.files)
    except (OSError, McapError, EOFError, ValueError, struct.error) as e:  # one line, never a traceback
        print(f"microbot replay: {e}")
        return 2
    print(format_summary(summary))
    if args.check:
        bad = 0
        for p in args.files:
            try:
                rep = check_file(p, keep=False)
                print(f"check {p}: OK ({rep.messages} messages in {rep.chunks} chunks, {rep.json_validated} JSON "
                      f"validated, {rep.frames_checked} frame uses resolved)")
            except (CheckError, McapError) as e:
                bad += 1
                print(f"check {p}: FAILED: {e}")
        if bad:
            return 1
    if args.plots:
        try:
            for p in write_plots(args.files, args.plots, args.world):
                print(f"wrote {p}")
        except ValueError as e:
            print(f"microbot replay: {e}")
            return 2
    return 0
