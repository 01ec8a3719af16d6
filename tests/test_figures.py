"""Each figure shows what its name says, nothing clipped and no legend on the data: the figures are drawn (Agg)
and their artists read back before they are saved (``plots._save``), so a legend over the lines, a title or label
outside the saved area, a stage missing from a legend or an entry without a line, or waypoints as loose dots fail
here; the replay plots' time axis says what it is, and ``navigate`` writes its figure (also among moving
obstacles)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from microbot.apps import plots

RESULT = {"steps": 20, "control_period_s": 0.05, "target": "fixed_distance", "distance_m": 4e-3, "n": 100,
          "final_distance_um_mean": 248.6, "untrained_final_distance_um_mean": 5200.0}


@pytest.fixture()
def drawn(monkeypatch):
    """The figures ``plots`` saves: (figure, savefig kwargs), drawn and still open."""
    import matplotlib.pyplot as plt

    figures = []

    def keep(fig, path, **kwargs):
        fig.canvas.draw()
        figures.append((fig, kwargs))

    monkeypatch.setattr(plots, "_save", keep)
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    yield figures
    for fig, _ in figures:
        plt.close(fig)


def _shown(fig, kwargs, artist) -> bool:
    """Whether ``artist`` lies inside what is saved: the figure, or with ``bbox_inches="tight"`` all of it."""
    if kwargs.get("bbox_inches") == "tight":
        return True
    box, r = artist.get_window_extent(fig.canvas.get_renderer()), fig.bbox
    return box.x0 >= r.x0 - 1 and box.y0 >= r.y0 - 1 and box.x1 <= r.x1 + 1 and box.y1 <= r.y1 + 1


def _readable_axes(drawn):
    """The one figure drawn: its legend off the data, its labels, title and legend inside what is saved; its axes."""
    (fig, kwargs), = drawn
    ax = fig.axes[0]
    _legend_off_the_data(fig, ax)
    for text in (ax.yaxis.label, ax.xaxis.label, ax.title, ax.get_legend()):
        assert _shown(fig, kwargs, text), f"clipped: {getattr(text, 'get_text', lambda: 'legend')()}"
    return ax


def _legend_off_the_data(fig, ax) -> None:
    leg = ax.get_legend() or fig.legends[0]
    box, data = leg.get_window_extent(fig.canvas.get_renderer()), ax.get_window_extent(fig.canvas.get_renderer())
    assert not box.overlaps(data), "the legend covers the data"


def test_distance_over_training_shows_the_headline_and_keeps_its_legend_off_the_lines(drawn):
    history = [{"frames": 1000 * (k + 1), "final_distance_um": 5000.0 * math.exp(-k / 8) + 300} for k in range(40)]
    history[3]["final_distance_um"] = None  # a batch in which no episode ended
    plots.distance_over_training(Path("x.png"), history, RESULT, "20 steps (1 s) to targets 4 mm away")
    ax = _readable_axes(drawn)
    lo, hi = ax.get_ylim()
    for line in ax.get_lines():
        y = np.asarray(line.get_ydata(), float)
        assert np.all((y >= lo) & (y <= hi)), f"{line.get_label()} outside the axes"
    headline = next(ln for ln in ax.get_lines() if ln.get_label().startswith("trained"))
    assert headline.get_zorder() == max(ln.get_zorder() for ln in ax.get_lines()), "the headline is drawn under"
    assert "248.6 µm" in headline.get_label()


def _ttt(percentiles: bool) -> dict:
    """A time-to-target result as eval.json holds it: 100 episodes falling from 4 mm to ~40 µm, a few left far off
    (their std then exceeds the mean, so mean - std is below zero)."""
    rng = np.random.default_rng(0)
    t = np.arange(1, 61) * 0.05
    floor = np.where(np.arange(100) < 8, 2000.0, 40.0)[:, None] * rng.lognormal(0, 0.4, (100, 1))
    d = np.maximum(4000.0 * np.exp(-t / 0.15)[None], floor) * rng.lognormal(0, 0.1, (100, 60))
    ttt = {"distance_m": 4e-3, "steps": 60, "episodes": 100, "t_s": t.tolist(), "curve_mean_um": d.mean(0).tolist(),
           "curve_std_um": d.std(0, ddof=1).tolist(), "rise_threshold_m": 4e-4, "rise": {"count": 92, "n": 100},
           "reach_radius_m": 5e-5, "reach": {"count": 40, "n": 100}}
    if percentiles:
        ttt |= {f"curve_{k}_um": np.percentile(d, q, axis=0).tolist() for k, q in (("p25", 25), ("median", 50),
                                                                                   ("p75", 75))}
    return ttt


@pytest.mark.parametrize("percentiles", [True, False], ids=["percentiles", "an older eval.json: std only"])
def test_time_to_target_draws_a_spread_a_log_axis_shows_and_keeps_its_legend_off_the_data(drawn, percentiles):
    """The issue's figure: on its log axis the ± 1 std band fell to ~1 µm (mean - std < 0), pulling the axis down
    to it, and the legend sat on the data. The y range is now the data's, the band inside it, the legend below."""
    ttt = _ttt(percentiles)
    assert min(np.subtract(ttt["curve_mean_um"], ttt["curve_std_um"])) < 0  # the case that broke the old band
    plots.time_to_target(Path("t.png"), ttt, 20, 0.05)
    ax = _readable_axes(drawn)
    lo, hi = ax.get_ylim()
    data = [ttt["curve_mean_um"], *([ttt["curve_p25_um"], ttt["curve_p75_um"]] if percentiles else []), [50.0]]
    assert lo >= min(map(min, data)) / 2 and lo >= 10.0, f"the axis reaches down to {lo:.3g} µm, below the data"
    for line in ax.get_lines():
        if line.get_label().startswith("end of the headline"):
            continue  # a vertical line, its y in axes units
        y = np.asarray(line.get_ydata(), float)
        assert np.all((y >= lo) & (y <= hi)), f"{line.get_label()} outside the axes"
    band, = ax.collections
    edge = band.get_paths()[0].vertices[:, 1]
    assert np.all((edge >= lo * 0.999) & (edge <= hi * 1.001)), "the band leaves the axes"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(("25-75 %" if percentiles else "± 1 std") in label for label in labels), labels
    assert any(label.startswith("median") for label in labels) == percentiles


def test_a_rig_runs_distance_over_training_headlines_the_rigs_error_not_the_simulations(drawn):
    history = [{"frames": 10 * (k + 1), "final_distance_um": 400.0 - 5 * k} for k in range(6)]
    rig = {"before": {"final_true_um": {"mean": 51.0, "std": 9.0, "n": 30}},
           "after": {"final_true_um": {"mean": 178.0, "std": 40.0, "n": 30}, "final_tracked_um": {"mean": 1.0}}}
    plots.distance_over_training(Path("x.png"), history, {**RESULT, "final_distance_um_mean": 30.7}, "20 steps",
                                 rig=rig)
    (fig, kwargs), = drawn
    ax = fig.axes[0]
    _legend_off_the_data(fig, ax)
    top = max(ax.get_lines(), key=lambda ln: (ln.get_zorder(), ln.get_linewidth()))
    assert "on the rig" in top.get_label() and "178.0 µm" in top.get_label(), top.get_label()
    assert list(top.get_ydata()) == [178.0, 178.0]
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert any("starting policy, on the rig" in x and "51.0 µm" in x for x in labels), labels
    assert any("in the simulation" in x and "30.7 µm" in x for x in labels), labels  # beside it, not the headline
    assert "on the rig" in ax.get_title()
    lo, hi = ax.get_ylim()
    assert lo < 30.7 and hi > 400
    # a tracked rig (no true position): the tracker's error is the headline
    tracked = {"after": {"final_true_um": None, "final_tracked_um": {"mean": 90.0, "std": 1.0, "n": 5}}}
    assert plots.over_training_lines(RESULT, tracked)[0][:2] == ("trained, on the rig (tracked position, n = 5): "
                                                                "90.0 µm", 90.0)
    assert plots.over_training_lines(RESULT, None)[0][1] == 248.6  # a sim run: the simulation's evaluation


def test_training_curves_name_every_stage_and_draw_every_entry(drawn):
    hist = [(1000, 5000.0, "1-stage1_sim")]  # one batch: a point, drawn as a marker
    hist += [(1000 * k, 3000.0 / k, "2-stage2_2d") for k in range(2, 30)]
    hist += [(30000 + 1000 * k, None, "3-stage3_3d") for k in range(4)]  # no episode ended
    title = ("ours: training episodes' final distance (stochastic policy, each stage's own task; one point per "
             "batch that ended episodes)")
    plots.training_curve(Path("t.png"), hist, title)
    (fig, kwargs), = drawn
    ax = fig.axes[0]
    _legend_off_the_data(fig, ax)
    assert _shown(fig, kwargs, ax.title) and _shown(fig, kwargs, ax.get_legend())
    entries = [t.get_text() for t in ax.get_legend().get_texts()]
    for stage in ("1-stage1_sim", "2-stage2_2d", "3-stage3_3d"):
        assert any(text.startswith(stage) for text in entries), f"{stage} is not in the legend"
    for text in entries:
        line = next(ln for ln in ax.get_lines() if ln.get_label() == text)
        visible = len(line.get_xdata()) > 1 and line.get_linestyle() != "None" or line.get_marker() not in ("", "None")
        assert visible or "no episode ended" in text, f"legend entry {text!r} has nothing drawn"


def test_trajectory_waypoints_are_joined_in_order(drawn):
    t = np.linspace(0, 2 * np.pi, 12)
    wps = np.stack([4e-3 * np.cos(t), 4e-3 * np.sin(t), np.linspace(-3e-3, 3e-3, 12)], axis=1)
    plots.trajectory(Path("s.png"), wps, wps + 1e-5, "Fig. 3d spiral: 12 waypoints")
    (fig, kwargs), = drawn
    for ax in fig.axes:
        line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("waypoints"))
        assert line.get_linestyle() not in ("None", ""), "the waypoints are loose dots, not a path"
        assert len(line.get_xdata()) == len(wps)
    assert _shown(fig, kwargs, fig._suptitle)


def test_replay_plots_say_a_training_log_runs_on_the_training_s_sim_time():
    from microbot.logging.replay import time_axis

    assert "training sim time (s) per world; sampled rollouts" in time_axis({"mode": "train", "clock": "sim"})
    assert time_axis({"mode": "eval", "clock": "sim"}) == "sim time (s)"
    assert "host clock" in time_axis({"mode": "rig", "clock": "wall"})


def test_navigate_writes_its_figure_among_moving_obstacles(tmp_path, capsys):
    from microbot.commands import main as cli
    from microbot.recipes.navigation import load_navigation

    cfg = load_navigation("nav_dynamic")
    p = tmp_path / "short.yaml"
    fields = {k: v for k, v in cfg.__dict__.items() if not k.startswith("_")}
    p.write_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in {**fields, "name": "short", "max_steps": 8}.items()))
    assert cli(["navigate", str(p), "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    png = (tmp_path / "short.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert cli(["navigate", str(p), "--out", str(tmp_path)]) == 2  # the figure counts among what --out holds
    assert "short.png" in capsys.readouterr().err


def test_the_error_cdf_draws_every_seed_and_the_marks_inside_its_log_axis(drawn):
    rng = np.random.default_rng(1)
    groups = {"old": [list(rng.lognormal(3.4, 0.6, 200)) for _ in range(3)],
              "new": [list(rng.lognormal(2.9, 0.5, 200)) for _ in range(3)]}
    plots.error_cdf(Path("c.png"), groups, "final error", marks={"paper 29.8 µm": 29.8, "1 mm": 1000.0})
    (fig, kwargs), = drawn
    ax = fig.axes[0]
    _legend_off_the_data(fig, ax)
    assert ax.get_xscale() == "log"
    lines = ax.get_lines()
    steps = [ln for ln in lines if len(ln.get_xdata()) == 200]
    assert len(steps) == 6  # one per seed
    for ln in steps:  # a CDF: rises to 1 over the sorted errors
        y = np.asarray(ln.get_ydata())
        assert np.all(np.diff(y) >= 0) and y[-1] == 1.0 and np.all(np.diff(ln.get_xdata()) >= 0)
    lo, hi = ax.get_xlim()
    for um in (29.8, 1000.0):  # every mark on the axis, not past its end
        assert lo < um < hi
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:2] == ["old (3 seeds)", "new (3 seeds)"] and "1 mm" in labels
