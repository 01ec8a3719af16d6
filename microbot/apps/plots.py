"""The apps' PNG figures (matplotlib, imported only here and only when a figure is drawn). Lengths in µm or mm
as the axis labels say; error scales that span decades are logarithmic."""
from __future__ import annotations

import io
from pathlib import Path

import torch

from microbot import atomic

HEIGHT_LABELS_MM = (-2.5, 0.0, 2.5)


def _pyplot():
    import matplotlib  # optional at import time: only figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, **kwargs) -> None:
    """``fig`` as a PNG (or ``path``'s format) drawn in memory, then written atomically (``microbot.atomic``): a full
    disk leaves the previous figure, not half of a new one, and is a ``WriteError`` naming the file."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    atomic.write_bytes(path, buffer.getvalue())


def evaluation(out: Path, history: list, heat: torch.Tensor | None, ttt: dict, untrained_um: float) -> None:
    """``distance_over_training.png``, ``heatmap_xy.png`` (log colour scale) and ``time_to_target.png``."""
    plt = _pyplot()
    if history:
        fig, ax = plt.subplots(figsize=(5, 3.2))
        f = [h["frames"] for h in history]
        ax.plot(f, [h["final_distance_um"] for h in history], label="training episodes (stochastic)")
        ax.axhline(untrained_um, color="grey", ls="--", label="untrained (eval targets)")
        ax.set_xlabel("frames"), ax.set_ylabel("final distance (µm)"), ax.set_yscale("log"), ax.legend()
        fig.tight_layout(), _save(fig, out / "distance_over_training.png", dpi=120), plt.close(fig)
    if heat is not None:
        heatmap(out / "heatmap_xy.png", heat * 1e6)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    m, s = torch.tensor(ttt["curve_mean_um"]), torch.tensor(ttt["curve_std_um"])
    ax.plot(ttt["t_s"], m), ax.fill_between(ttt["t_s"], (m - s).clamp_min(1), m + s, alpha=0.3)
    ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (µm)"), ax.set_yscale("log")
    ax.set_title("4 mm target"), fig.tight_layout(), _save(fig, out / "time_to_target.png", dpi=120), plt.close(fig)


def heatmap(path: Path, heat_um: torch.Tensor, title: str | None = None, paper_um: float | None = None) -> None:
    """Mean final error (µm) per xy cell at three heights, on a log colour scale shared by the panels (a few far-off
    cells would wash out a linear one); ``paper_um``: the paper's mean, written on the figure."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    values = heat_um.clamp_min(1.0)
    fig, axes = plt.subplots(1, values.shape[0], figsize=(4.2 * values.shape[0], 3.6), constrained_layout=True)
    norm = LogNorm(vmin=float(values.min()), vmax=max(float(values.max()), float(values.min()) * 1.01))
    for k, ax in enumerate(axes):
        im = ax.imshow(values[k].T, origin="lower", extent=(-10, 10, -10, 10), norm=norm, cmap="viridis")
        ax.set_title(f"z = {HEIGHT_LABELS_MM[k]} mm"), ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)")
    fig.colorbar(im, ax=axes, label="final error (µm, log scale)")
    text = f"mean {float(heat_um.mean()):.1f} µm"
    if paper_um is not None:
        text += f"; paper {paper_um:g} µm"
    fig.suptitle(f"{title + ': ' if title else ''}{text}")
    _save(fig, path, dpi=120), plt.close(fig)


def compare(out: Path, result: dict) -> None:
    """``compare_rise.png`` (paper Fig. 4a) and ``compare_min_distance.png`` (Fig. 4b)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    t = result["rise"]["t_s"]
    for name, colour in zip(result["controllers"], ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        m = torch.tensor(result["rise"][name]["curve_mean_um"])
        s = torch.tensor(result["rise"][name]["curve_std_um"])
        ax.plot(t, m / 1e3, color=colour, label=name.upper())
        ax.fill_between(t, ((m - s) / 1e3).clamp_min(0), (m + s) / 1e3, color=colour, alpha=0.25)
    ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (mm)")
    ax.set_title(f"{result['rise']['distance_mm']:g} mm target, n = {result['n']}"), ax.legend()
    fig.tight_layout(), _save(fig, out / "compare_rise.png", dpi=120), plt.close(fig)

    fig, ax = plt.subplots(figsize=(3.6, 3.2))
    names = result["controllers"]
    ax.boxplot([result["min_distance"][k]["values_um"] for k in names], showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), [n.upper() for n in names])
    ax.set_yscale("log"), ax.set_ylabel("minimum distance (µm)"), ax.set_title("random targets")
    fig.tight_layout(), _save(fig, out / "compare_min_distance.png", dpi=120), plt.close(fig)


def robustness(path: Path, result: dict) -> None:
    """Mean final error against the test parameter's factor on its nominal value."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    for name, ys in result["final_distance_um"].items():
        ax.plot(result["factors"], ys, marker="o", label=name)
    ax.axvline(1.0, color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("test parameter / training nominal"), ax.set_ylabel("mean final error (µm)"), ax.set_yscale("log")
    ax.set_title(f"robustness to parameter mismatch (n={result['n']})")
    ax.legend(fontsize=8)
    fig.tight_layout(), _save(fig, path), plt.close(fig)


def training_curve(path: Path, hist: list[tuple[int, float, str]], title: str) -> None:
    """Training episodes' final distance (µm, log) over frames, one colour per stage (paper Fig. 2c/3a)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for stage in dict.fromkeys(h[2] for h in hist):
        pts = [(f, d) for f, d, s in hist if s == stage and d == d and d is not None]
        if pts:
            ax.plot(*zip(*pts), label=stage)
    ax.set_xlabel("frames (stages one after another)"), ax.set_ylabel("final distance (µm)"), ax.set_yscale("log")
    ax.set_title(title), ax.legend(fontsize=7), fig.tight_layout(), _save(fig, path, dpi=120), plt.close(fig)


def trajectory(path: Path, waypoints_m, positions_m, title: str) -> None:
    """Waypoints and the MR's path (mm) seen from the top (x-y) and the side (x-z)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, (i, j, lab) in zip(axes, ((0, 1, "y"), (0, 2, "z"))):
        ax.plot(waypoints_m[:, i] * 1e3, waypoints_m[:, j] * 1e3, "o", ms=3, color="0.6", label="waypoints")
        ax.plot(positions_m[:, i] * 1e3, positions_m[:, j] * 1e3, lw=1, label="MR")
        ax.set_xlabel("x (mm)"), ax.set_ylabel(f"{lab} (mm)"), ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7), fig.suptitle(title), fig.tight_layout(), _save(fig, path, dpi=120), plt.close(fig)


def navigation(path: Path, path_mm, positions_mm, title: str, obstacles_mm=None) -> None:
    """The planned path and the MR's track (mm), top view; ``obstacles_mm``: circles (x, y, r) to draw."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for x, y, r in obstacles_mm or []:
        ax.add_patch(plt.Circle((x, y), r, color="tab:orange", alpha=0.4))
    ax.plot(path_mm[:, 0], path_mm[:, 1], "--", color="0.5", label="planned")
    ax.plot(positions_mm[:, 0], positions_mm[:, 1], lw=1, label="MR")
    ax.set_xlim(-10, 10), ax.set_ylim(-10, 10), ax.set_aspect("equal")
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)"), ax.set_title(title, fontsize=9), ax.legend(fontsize=7)
    fig.tight_layout(), _save(fig, path, dpi=120), plt.close(fig)


def bars(path: Path, labels: list[str], values: list[float], ylabel: str, title: str) -> None:
    """One bar per value (log axis when they span a decade)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 3.2))
    ax.bar(labels, values, color=["tab:blue", "tab:orange", "tab:green"][: len(values)])
    if min(values) > 0 and max(values) / min(values) > 10:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel), ax.set_title(title, fontsize=9), fig.tight_layout(), _save(fig, path, dpi=120)
    plt.close(fig)
