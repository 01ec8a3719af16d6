"""The apps' PNG figures (matplotlib, imported only here and only when a figure is drawn). Lengths in µm or mm
as the axis labels say; error scales that span decades are logarithmic."""
from __future__ import annotations

import io
import textwrap
from pathlib import Path

import numpy as np
import torch

from microbot.files import atomic

HEIGHT_LABELS_MM = (-2.5, 0.0, 2.5)


def _pyplot():
    import matplotlib  # optional at import time: only figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, **kwargs) -> None:
    """``fig`` as a PNG (or ``path``'s format) drawn in memory, then written atomically (``microbot.files.atomic``): a
    full
    disk leaves the previous figure, not half of a new one, and is a ``WriteError`` naming the file."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    atomic.write_bytes(path, buffer.getvalue())


def _array(values) -> np.ndarray:
    """A JSON list of numbers as floats (null: NaN, drawn as a gap)."""
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def evaluation(out: Path, history: list, heat: torch.Tensor | None, result: dict, rig: dict | None = None) -> None:
    """``distance_over_training.png``, ``heatmap_xy.png`` (log colour scale) and ``time_to_target.png`` from
    eval.json's content ``result``; ``rig``: a rig run's ``rig_eval.json`` (its figure headlines the rig's error)."""
    task = (f"{result['steps']} steps ({result['steps'] * result['control_period_s']:g} s) to "
            f"{_target_words(result)}")
    if history:
        distance_over_training(out / "distance_over_training.png", history, result, task, rig=rig)
    if heat is not None:
        h = result["heatmap"]
        note = (f"final error after {h['steps']} steps ({h['steps'] * result['control_period_s']:g} s) from random "
                f"starts, one target per cell centre over the whole ROI; the headline "
                f"{result['final_distance_um_mean']:.1f} µm is {task}")
        heatmap(out / "heatmap_xy.png", heat * 1e6, note=note)
    time_to_target(out / "time_to_target.png", result["time_to_target"], result["steps"],
                   result["control_period_s"])


def distance_over_training(path: Path, history: list, result: dict, task: str, rig: dict | None = None) -> None:
    """The training episodes' mean final distance per batch over the frames trained, with the evaluation of the
    trained policy (the headline, drawn on top) and of the untrained one; the legend below the axes, off the data.
    ``rig`` (a rig run's ``rig_eval.json``, its ``after`` measured): the headline is the trained policy's error on
    the rig, beside the starting policy's there and the simulation's evaluation (thin, for reference)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    pts = [(h["frames"], h["final_distance_um"]) for h in history
           if h.get("final_distance_um") is not None and np.isfinite(h["final_distance_um"])]
    where = "on the rig" if rig_headline(rig) is not None else "the stage's own task"
    ax.plot(*(zip(*pts) if pts else ([], [])), marker=".", lw=1, color="tab:blue", zorder=2,
            label=f"training episodes that ended in a batch (stochastic policy, {where}; "
                  f"{len(pts)} of {len(history)} batches had one)")
    lines = over_training_lines(result, rig)
    styles = {"headline": {"color": "tab:green", "lw": 2.4, "zorder": 4},
              "before": {"color": "0.45", "ls": "--", "lw": 1.2, "zorder": 3},
              "reference": {"color": "tab:purple", "ls": ":", "lw": 1.0, "zorder": 3}}
    for label, value, kind in lines:
        ax.axhline(value, label=label, **styles[kind])
    ys = [y for y in [*(y for _, y in pts), *(v for _, v, _ in lines)] if y is not None and np.isfinite(y) and y > 0]
    if ys:
        ax.set_ylim(min(ys) / 1.5, max(ys) * 1.5)  # every line inside, none on the frame
    ax.set_xlim(0, max(h["frames"] for h in history))
    ax.set_xlabel("frames trained"), ax.set_ylabel("mean final distance (µm)"), ax.set_yscale("log")
    head = rig_headline(rig)
    title = (f"final distance over training on the rig; rig evaluation: {head['n']} episodes, {task}"
             if head is not None else f"final distance over training; evaluation: {task}")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), frameon=False)
    _save(fig, path, dpi=120, bbox_inches="tight"), plt.close(fig)


def rig_headline(rig: dict | None, which: str = "after") -> dict | None:
    """A rig evaluation's error (``rig_eval.json``'s ``after`` or ``before``): the MR's true position where the rig
    knows it (a virtual rig), else the tracker's; ``{"mean", "std", "n", "what"}`` or None."""
    r = (rig or {}).get(which)
    if not r:
        return None
    for key, what in (("final_true_um", "true position"), ("final_tracked_um", "tracked position")):
        d = r.get(key)
        if d and d.get("mean") is not None and np.isfinite(d["mean"]):
            return {"mean": float(d["mean"]), "std": d.get("std"), "n": d.get("n"), "what": what}
    return None


def over_training_lines(result: dict, rig: dict | None = None) -> list[tuple[str, float, str]]:
    """The evaluation lines of ``distance_over_training``, the headline first: ``(label, µm, kind)``, kind one of
    ``headline``, ``before`` and ``reference``. A rig run (``rig`` with its ``after``): the rig's error after training
    (the headline), before it (the starting policy, if measured) and the simulation's evaluation; else the
    simulation's evaluation of the trained and the untrained policy."""
    trained, untrained = result["final_distance_um_mean"], result["untrained_final_distance_um_mean"]
    after = rig_headline(rig)
    if after is None:
        return [(f"trained, evaluation (n = {result['n']}): {trained:.1f} µm", trained, "headline"),
                (f"untrained, evaluation (n = {result['n']}): {untrained:.0f} µm", untrained, "before")]
    out = [(f"trained, on the rig ({after['what']}, n = {after['n']}): {after['mean']:.1f} µm", after["mean"],
            "headline")]
    before = rig_headline(rig, "before")
    if before is not None:
        out.append((f"starting policy, on the rig ({before['what']}, n = {before['n']}): {before['mean']:.1f} µm",
                    before["mean"], "before"))
    out.append((f"trained, in the simulation (n = {result['n']}, {_target_words(result)}): {trained:.1f} µm",
                trained, "reference"))
    return out


def _target_words(result: dict) -> str:
    if result.get("target") == "fixed_distance":
        return f"targets {result['distance_m'] * 1e3:g} mm away"
    return f"{result.get('target')} targets"


def time_to_target(path: Path, ttt: dict, eval_steps: int, dt: float) -> None:
    """Mean and median distance to a target ``ttt['distance_m']`` away over the episode, the middle half of the
    episodes (25-75 % band: a ± 1 std band's lower edge falls below zero on a log axis once the spread exceeds the
    mean; an eval.json written before the percentiles draws ± 1 std, clipped to the axes), the rise and reach
    thresholds, and the end of the headline evaluation (``eval_steps``) marked. The y range is the data's; the legend
    sits below the axes."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    t = ttt["t_s"]
    m = _array(ttt["curve_mean_um"])
    n = ttt["episodes"]
    if "curve_p25_um" in ttt:
        lo, hi = _array(ttt["curve_p25_um"]), _array(ttt["curve_p75_um"])
        band, shown = "25-75 % of the episodes (the middle half)", [m, lo, hi]
    else:
        s = _array(ttt["curve_std_um"])
        lo, hi = m - s, m + s
        band, shown = "± 1 std over the episodes (clipped to the axes)", [m]
    rise_um, reach_um = ttt["rise_threshold_m"] * 1e6, ttt["reach_radius_m"] * 1e6
    ax.plot(t, m, color="tab:blue", lw=1.6, zorder=3, label=f"mean over {n} episodes")
    if "curve_median_um" in ttt:  # the band's middle: a few far episodes can lift the mean above the band
        ax.plot(t, _array(ttt["curve_median_um"]), color="tab:blue", lw=0.9, ls="--", zorder=3,
                label="median over the episodes")
    ax.axhline(rise_um, color="tab:orange", ls="--", lw=0.8,
               label=f"rise: 10 % of the start ({ttt['rise']['count']} of {n} got there)")
    ax.axhline(reach_um, color="tab:green", ls=":", lw=0.8,
               label=f"reach: {reach_um:g} µm ({ttt['reach']['count']} of {n})")
    ax.axvline(eval_steps * dt, color="0.5", lw=0.8, label=f"end of the headline evaluation ({eval_steps} steps)")
    ys = np.concatenate([*shown, [rise_um, reach_um]])
    ys = ys[np.isfinite(ys) & (ys > 0)]
    bottom, top = ys.min() / 1.5, ys.max() * 1.5  # the data's range, not the band's floor
    ax.fill_between(t, np.clip(lo, bottom, top), np.clip(hi, bottom, top), color="tab:blue", alpha=0.25, lw=0,
                    zorder=2, label=band)
    ax.set_xlim(0, t[-1])
    ax.set_yscale("log"), ax.set_ylim(bottom, top)
    ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (µm, log)")
    ax.set_title(f"{ttt['distance_m'] * 1e3:g} mm target, {ttt['steps']} steps of {dt * 1e3:g} ms", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), frameon=False)
    _save(fig, path, dpi=120, bbox_inches="tight"), plt.close(fig)


def heatmap(path: Path, heat_um: torch.Tensor, title: str | None = None, paper_um: float | None = None,
            note: str | None = None) -> None:
    """Mean final error (µm) per xy cell at three heights, on a log colour scale shared by the panels (a few far-off
    cells would wash out a linear one); ``paper_um``: the paper's mean, written on the figure; ``note``: what was
    measured (steps, starts, targets), written under the title."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    heat_um = torch.as_tensor(heat_um).double().numpy()
    values = np.maximum(heat_um, 1.0)
    fig, axes = plt.subplots(1, values.shape[0], figsize=(4.2 * values.shape[0], 3.9), constrained_layout=True)
    norm = LogNorm(vmin=float(values.min()), vmax=max(float(values.max()), float(values.min()) * 1.01))
    for k, ax in enumerate(axes):
        im = ax.imshow(values[k].T, origin="lower", extent=(-10, 10, -10, 10), norm=norm, cmap="viridis")
        ax.set_title(f"targets at z = {HEIGHT_LABELS_MM[k]} mm (mean {float(heat_um[k].mean()):.0f} µm)",
                     fontsize=9)
        ax.set_xlabel("target x (mm)"), ax.set_ylabel("target y (mm)")
    fig.colorbar(im, ax=axes, label="final error (µm, log scale)")
    text = f"mean over the ROI {float(heat_um.mean()):.1f} µm"
    if paper_um is not None:
        text += f"; paper {paper_um:g} µm"
    fig.suptitle(f"{title + ': ' if title else ''}{text}" + (f"\n{note}" if note else ""), fontsize=9)
    _save(fig, path, dpi=120), plt.close(fig)


def compare(out: Path, result: dict) -> None:
    """``compare_rise.png`` (paper Fig. 4a) and ``compare_min_distance.png`` (Fig. 4b)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    t = result["rise"]["t_s"]
    for name, colour in zip(result["controllers"], ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        rise = result["rise"][name]
        m, s = _array(rise["curve_mean_um"]), _array(rise["curve_std_um"])
        got = rise["rise_reached"]
        ax.plot(t, m / 1e3, color=colour, label=f"{name.upper()} mean (rose in {got['count']} of {got['n']})")
        ax.fill_between(t, np.maximum((m - s) / 1e3, 0.0), (m + s) / 1e3, color=colour, alpha=0.2)
    ax.fill_between([], [], [], color="0.5", alpha=0.2, label="± 1 std over the episodes")
    ax.axhline(0.1 * result["rise"]["distance_mm"], color="0.4", ls="--", lw=0.8, label="rise: 10 % of the start")
    ax.set_xlim(0, t[-1]), ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (mm)")
    ax.set_title(f"{result['rise']['distance_mm']:g} mm target, {result['rise']['steps']} steps, same starts and "
                 f"targets, n = {result['n']}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout(), _save(fig, out / "compare_rise.png", dpi=120), plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    names = result["controllers"]
    ax.boxplot([result["min_distance"][k]["values_um"] for k in names], showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), [n.upper() for n in names])
    ax.set_yscale("log"), ax.set_ylabel("minimum distance over the episode (µm)")
    ax.set_title(f"random targets in the ROI, {result['min_distance']['steps']} steps, n = {result['n']}\n"
                 "box: quartiles, line: median, triangle: mean", fontsize=8)
    fig.tight_layout(), _save(fig, out / "compare_min_distance.png", dpi=120), plt.close(fig)


def robustness(path: Path, result: dict) -> None:
    """Mean final error against each parameter's factor on its nominal value: one panel per parameter (several
    parameters act alike, e.g. the moment and the field gain scale the force the same way, so one axis would hide
    one curve under another; a panel says when its values equal another's), same axes throughout."""
    plt = _pyplot()
    curves = result["final_distance_um"]
    fig, axes = plt.subplots(1, len(curves), figsize=(max(2.3 * len(curves) + 0.6, 7.0), 3.3), sharey=True,
                             squeeze=False)
    seen: dict[tuple, str] = {}
    for ax, (name, ys) in zip(axes[0], curves.items()):
        same = seen.setdefault(tuple(ys), name)
        ax.plot(result["factors"], ys, marker="o", ms=3)
        ax.axvline(1.0, color="0.7", lw=0.8, ls="--")
        ax.set_title(name if same == name else f"{name}\n(the same values as {same})", fontsize=8)
        ax.set_xlabel("test / nominal"), ax.set_yscale("log")
    axes[0][0].set_ylabel("mean final error (µm)")
    fig.suptitle(f"parameter mismatch: {result['n']} worlds per point, {result['steps']} steps to "
                 f"{_target_words(result)}\ndashed: the value the policy was trained with", fontsize=9)
    fig.tight_layout(), _save(fig, path, dpi=120), plt.close(fig)


def training_curve(path: Path, hist: list[tuple[int, float | None, str]], title: str) -> None:
    """Training episodes' final distance (µm, log) over frames (``hist``: (frames, distance or None, stage) per
    batch), one colour per stage, each stage's start marked (paper Fig. 2c/3a). Every stage is in the legend, with
    a marker even for a single point; one whose batches ended no episode says so there instead of a line."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    for k, stage in enumerate(dict.fromkeys(h[2] for h in hist)):
        rows = [(f, d) for f, d, s in hist if s == stage]
        pts = [(f, d) for f, d in rows if d is not None and d == d]
        colour = f"C{k}"
        ax.axvline(rows[0][0], color=colour, lw=0.6, ls=":")
        if pts:
            ax.plot(*zip(*pts), marker=".", ms=4, lw=1, color=colour,
                    label=f"{stage} ({len(pts)} of {len(rows)} batches)")
        else:
            ax.plot([], [], " ", label=f"{stage}: no episode ended in its {len(rows)} batches")
    ax.set_xlabel("frames (stages one after another; dotted: a stage starts)"), ax.set_ylabel("final distance (µm)")
    ax.set_yscale("log")
    ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _save(fig, path, dpi=120, bbox_inches="tight"), plt.close(fig)


def trajectory(path: Path, waypoints_m, positions_m, title: str) -> None:
    """The waypoints, joined in order as the path to follow, and the MR's path (mm), from the top (x-y) and the side
    (x-z); the first waypoint and the MR's start marked."""
    plt = _pyplot()
    wp, pos = np.asarray(waypoints_m) * 1e3, np.asarray(positions_m) * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.9))
    for ax, (i, j, lab) in zip(axes, ((0, 1, "y"), (0, 2, "z"))):
        ax.plot(wp[:, i], wp[:, j], "o-", ms=3, lw=0.8, color="0.55", zorder=3, label="waypoints, in order")
        ax.plot(*wp[0, [i, j]], "s", ms=6, mfc="none", color="0.3", label="first waypoint")
        ax.plot(pos[:, i], pos[:, j], lw=1.2, color="tab:blue", alpha=0.85, label="MR")
        ax.plot(*pos[0, [i, j]], "o", ms=4, color="tab:blue", label="MR start")
        ax.set_xlabel("x (mm)"), ax.set_ylabel(f"{lab} (mm)"), ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("top view (x-y)" if lab == "y" else "side view (x-z)", fontsize=8)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    fig.suptitle("\n".join(textwrap.wrap(title, 110)), fontsize=8)
    _save(fig, path, dpi=120, bbox_inches="tight"), plt.close(fig)


def navigation(path: Path, path_mm, positions_mm, title: str, scene=None,
               roi_mm=((-10.0, 10.0), (-10.0, 10.0), (-5.0, 5.0))) -> None:
    """The planned path and the MR's track (mm) from the top (x-y) and the side (x-z), over the solids of ``scene``
    (anything with ``occupied_at(points_m)``, e.g. a :class:`~microbot.planning.Scene` at margin 0) seen through
    the ROI: the darker a point, the more of the depth behind it (the ROI's height from the top, its y extent from
    the side) is solid, so a channel that climbs shows as a lighter band."""
    plt = _pyplot()
    path_mm, positions_mm = np.asarray(path_mm), np.asarray(positions_mm)
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), constrained_layout=True)
    im = None
    for ax, (i, j, k, view) in zip(axes, ((0, 1, 2, "top"), (0, 2, 1, "side"))):
        if scene is not None:
            im = _solids(ax, scene, roi_mm, i, j, k)
        ax.plot(path_mm[:, i], path_mm[:, j], "--", color="tab:orange", lw=1.2, label="planned path")
        ax.plot(positions_mm[:, i], positions_mm[:, j], lw=1.4, color="tab:blue", label="MR")
        ax.plot(*positions_mm[0, [i, j]], "o", color="tab:blue", ms=4, label="start")
        ax.plot(*path_mm[-1, [i, j]], "*", color="tab:red", ms=9, label="goal")
        ax.set_xlim(*roi_mm[i]), ax.set_ylim(*roi_mm[j]), ax.set_aspect("equal")
        ax.set_xlabel("x (mm)"), ax.set_ylabel(f"{'xyz'[j]} (mm)")
        ax.set_title(f"{view} view, through the ROI's {'xyz'[k]}", fontsize=8)
    axes[0].legend(fontsize=7, loc="lower left")
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.7, label="share of the depth that is solid")
    fig.suptitle(title, fontsize=9), _save(fig, path, dpi=120), plt.close(fig)


def moving_navigation(path: Path, positions_mm, targets_mm, scene_at, times_s, closest: int, title: str,
                      z_mm: float, roi_mm=((-10.0, 10.0), (-10.0, 10.0)), cells: int = 160) -> None:
    """Navigation among moving obstacles, from the top at the plane ``z_mm``: grey where the obstacles are for a
    share of the run's ``times_s`` (s, one per position; ``scene_at(t)``: the scene then, anything with
    ``occupied_at(points_m)``), the obstacles outlined in red where they were at step ``closest`` (the MR's closest
    approach) and the MR there, the MR's track and the targets the planner set each step (mm)."""
    closest_s = times_s[closest]
    from matplotlib.colors import LinearSegmentedColormap

    plt = _pyplot()
    pos, tgt = np.asarray(positions_mm), np.asarray(targets_mm).reshape(-1, 3)
    u, v = np.linspace(*roi_mm[0], cells), np.linspace(*roi_mm[1], cells)
    pts = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.full((1, 1), z_mm)), axis=-1) * 1e-3
    share = np.mean([scene_at(t).occupied_at(pts) for t in times_s], axis=0)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    greys = LinearSegmentedColormap.from_list("swept", ["white", "0.45"])
    im = ax.imshow(share, origin="lower", extent=(*roi_mm[0], *roi_mm[1]), cmap=greys, vmin=0.0, vmax=1.0,
                   interpolation="nearest")
    ax.contour(u, v, scene_at(closest_s).occupied_at(pts).astype(float), levels=[0.5], colors="tab:red",
               linewidths=1.2)
    ax.plot([], [], color="tab:red", lw=1.2, label=f"obstacles at the closest approach ({closest_s:.2f} s)")
    if len(tgt):
        ax.plot(tgt[:, 0], tgt[:, 1], ":", color="tab:orange", lw=1.2, label="target set by the planner, each step")
    ax.plot(pos[:, 0], pos[:, 1], lw=1.4, color="tab:blue", label="MR")
    ax.plot(*pos[0, :2], "o", color="tab:blue", ms=4, label="start")
    ax.plot(*pos[closest, :2], "o", ms=6, mfc="none", mec="tab:red", mew=1.5, label="MR at the closest approach")
    if len(tgt):
        ax.plot(*tgt[-1, :2], "*", color="tab:red", ms=9, label="last target")
    ax.set_xlim(*roi_mm[0]), ax.set_ylim(*roi_mm[1]), ax.set_aspect("equal")
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)")
    ax.set_title(f"{title}\ntop view at z = {z_mm:g} mm", fontsize=8)
    fig.colorbar(im, ax=ax, shrink=0.7, label="share of the run an obstacle is there")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.12), frameon=False)
    _save(fig, path, dpi=120, bbox_inches="tight"), plt.close(fig)


def _solids(ax, scene, roi_mm, i: int, j: int, k: int, cells: int = 160, depth: int = 21):
    """Shade the plane of axes i, j (mm) by the share of ``depth`` samples along axis k (over the ROI) that are
    solid in ``scene``; returns the image (for a colour bar)."""
    u, v = np.linspace(*roi_mm[i], cells), np.linspace(*roi_mm[j], cells)
    w = np.linspace(*roi_mm[k], depth)
    pts = np.zeros((cells, cells, depth, 3))
    pts[..., i] = u[None, :, None] * 1e-3
    pts[..., j] = v[:, None, None] * 1e-3
    pts[..., k] = w[None, None, :] * 1e-3
    share = scene.occupied_at(pts).mean(axis=-1)
    from matplotlib.colors import LinearSegmentedColormap

    greys = LinearSegmentedColormap.from_list("solid", ["white", "0.45"])  # a track stays visible on solid
    return ax.imshow(share, origin="lower", extent=(*roi_mm[i], *roi_mm[j]), cmap=greys, vmin=0.0, vmax=1.0,
                     interpolation="nearest", aspect="auto")


def bars(path: Path, labels: list[str], values: list[float], xlabel: str, title: str,
         reference: list[float] | None = None, reference_label: str = "") -> None:
    """One horizontal bar per value, its label beside it (wrapped), a log axis when they span a decade;
    ``reference``: one marker per bar (e.g. the same measurement in the sim), named ``reference_label``."""
    plt = _pyplot()
    n = len(values)
    fig, ax = plt.subplots(figsize=(6.4, 0.9 + 0.55 * n))
    y = list(range(n))[::-1]  # the first label on top
    ax.barh(y, values, color="tab:blue", height=0.6, label=xlabel if reference is not None else None)
    if reference is not None:
        ax.plot(reference, y, "D", color="tab:orange", label=reference_label)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.25 if n < 4 else -0.12), ncol=2,
                  frameon=False)
    ax.set_yticks(y, ["\n".join(textwrap.wrap(lab, 34)) for lab in labels], fontsize=8)
    every = [v for v in [*values, *(reference or [])] if v > 0]
    if every and max(every) / min(every) > 10:
        from matplotlib.ticker import NullFormatter

        ax.set_xscale("log")
        nice = [m * 10 ** e for e in range(-3, 7) for m in (1, 2, 5)]
        ax.set_xticks([t for t in nice if min(every) / 2 <= t <= max(every) * 2], minor=False)
        ax.xaxis.set_major_formatter(lambda t, _: f"{t:g}")
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(xlabel), ax.set_title(title, fontsize=9), ax.grid(axis="x", alpha=0.3)
    fig.tight_layout(), _save(fig, path, dpi=120)
    plt.close(fig)


def error_cdf(path: Path, groups: dict[str, list[list[float]]], title: str,
              marks: dict[str, float] | None = None) -> None:
    """The final-error distribution per group (a recipe): ``groups`` maps a label to one list of final errors (µm)
    per seed; each seed's empirical CDF drawn thin, in the group's colour, on a log error axis. ``marks``: vertical
    reference lines (label: µm), e.g. a paper's mean."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    every = [v for seeds in groups.values() for errors in seeds for v in errors if v > 0]
    every += [v for v in (marks or {}).values() if v > 0]
    for (label, seeds), colour in zip(groups.items(), colours):
        for k, errors in enumerate(seeds):
            x = np.sort(np.asarray(errors, float))
            ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post", color=colour, lw=1.2, alpha=0.85,
                    label=f"{label} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})" if k == 0 else None)
    for (label, um), style in zip((marks or {}).items(), ("--", ":", "-.")):
        ax.axvline(um, color="0.3", ls=style, lw=1, label=label)
    ax.set_xscale("log")
    if every:
        ax.set_xlim(min(every) / 1.5, max(every) * 1.5)
    ax.set_ylim(0, 1.0)
    ax.set_xlabel("final error (µm, log)"), ax.set_ylabel("fraction of targets at or below")
    ax.set_title(title, fontsize=9), ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.tight_layout(), _save(fig, path, dpi=120, bbox_inches="tight")
    plt.close(fig)
