"""The Foxglove/Lichtblick layouts shipped in ``assets/foxglove/`` (regenerate: ``python -m microbot.logging.layout``):
``microbot-layout.json`` for simulated runs (train, eval, follow, navigate) and ``microbot-rig-layout.json`` for the
rig (the same panels plus both camera views), so no camera panel waits for a topic its kind of file never has. The
simulated runs' layout also plots the training's scalars (``/training``, one message per batch: final distance and
return), beside the log; those two panels stay empty for the other runs, whose files have no training.

Every key is one the viewer's panels read: the 3D panel's ``RendererConfig`` (``cameraState``, ``followTf``,
``followMode``, ``scene`` with ``scene.transforms.axisScale``, per-frame settings under the top-level
``transforms`` as ``frame:<id>``, per-topic settings under ``topics``), the Plot panel's ``PlotConfig``, the Log
panel's ``Config`` and the Image panel's ``imageMode``. ``tests/viewer`` checks them against the accepted key
lists taken from the viewer's source, and reads every kind of project MCAP with the viewer's own schema parser.
Written as plain dicts in the layout file format the apps import (``configById`` + a mosaic ``layout`` tree).
Open a run: Foxglove or Lichtblick -> open the .mcap; then Layouts -> Import from file -> this JSON.

What a person sees first: the whole ROI framed from above at an angle (the MR with its halo and the target's
crosshair a few tens of pixels across in a half-screen panel), the coils as coloured rings without labels (each in
its colour in the coil-current plot), and plot legends beside the plots, where they hide no data.

The layout file holds panel settings only, so the README's "Watching a run in Foxglove" says why an evaluation
file raises Lichtblick's "High frequency topics (> 60 Hz)" alert: every world's episode start and end on
``/episodes`` (and ``/log``) at the file's first and last instant, 200 messages within 1 s for 100 worlds; ``/tf``
and the per-world topics run at the 20 Hz control rate.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from microbot.spec import ROI

from .scene import COIL_COLOURS
from .schemas import (
    DISPLAY_FRAME,
    TOPIC_LOG,
    TOPIC_SCENE_OBSTACLES,
    TOPIC_SCENE_PATH,
    TOPIC_SCENE_STATIC,
    TOPIC_TRAINING,
    camera_topic,
    env_frame,
    plot_topic,
)

ASSET = Path(__file__).resolve().parents[2] / "assets" / "foxglove" / "microbot-layout.json"
RIG_ASSET = ASSET.with_name("microbot-rig-layout.json")
WORLD = 0  # world 0 is always among the logged worlds (the sample is strided from 0)
RIG_CAMERAS = ("top", "side")  # RealEAS's camera keys pixels_top / pixels_side, the virtual rig's views
# camera distance as a multiple of the ROI's largest side: at 1.7 (34 mm for 20 mm) and a 45 degree field of view
# the ROI fills the panel; the coils, 50+ mm out, stay at its edges
CAMERA_DISTANCE_PER_SIDE = 1.7
AXIS_SCALE = 0.0025  # frame axes 0.5 mm long (the viewer's unit axis is 0.2 m): smaller than the 0.8 mm MR
LEGEND_WIDTH_PX = 90  # the coil-current plot's legend sidebar
TITLE_KEYS = ("foxglovePanelTitle", "lichtblickPanelTitle")  # Foxglove's and Lichtblick's custom-title key


def _titled(cfg: dict[str, Any], title: str) -> dict[str, Any]:
    return {**cfg, **dict.fromkeys(TITLE_KEYS, title)}


def _series(field: str, label: str, color: str, topic: str = plot_topic(WORLD)) -> dict[str, Any]:
    return {"value": f"{topic}.{field}", "enabled": True, "color": color, "label": label,
            "timestampMethod": "receiveTime"}


def _plot(title: str, series: list[dict[str, Any]]) -> dict[str, Any]:
    """One Plot panel. One series: no legend (the title names it). Several: the legend in a narrow sidebar beside
    the plot, names only (a floating legend covered a third of the data; one on top left the plot a strip)."""
    legend = {"showLegend": False} if len(series) == 1 else {
        "showLegend": True, "legendDisplay": "left", "sidebarDimension": LEGEND_WIDTH_PX}
    return _titled({"paths": series, **legend, "showPlotValuesInLegend": False, "showXAxisLabels": True,
                    "showYAxisLabels": True, "isSynced": True, "xAxisVal": "timestamp"}, title)


def three_d_config(roi: ROI | None = None) -> dict[str, Any]:
    """The 3D panel: the whole ROI in view, small frame axes (no labels), the scene topics shown."""
    roi = roi or ROI()
    side = max(roi.size)
    return _titled({
        "cameraState": {"distance": CAMERA_DISTANCE_PER_SIDE * side, "perspective": True, "phi": 50.0,
                        "thetaOffset": 35.0, "target": list(roi.centre), "targetOffset": [0.0, 0.0, 0.0],
                        "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": side * 5e-3,
                        "far": side * 100.0},
        "followTf": DISPLAY_FRAME,
        "followMode": "follow-none",
        "scene": {"backgroundColor": "#15171c", "labelScaleFactor": 1.0,
                  "transforms": {"showLabel": False, "axisScale": AXIS_SCALE, "lineWidth": 0.5,
                                 "lineColor": "#3a404a"}},
        # the display frame and world 0's frame sit at the ROI centre: their axes would only clutter it
        "transforms": {f"frame:{DISPLAY_FRAME}": {"visible": False}, f"frame:{env_frame(WORLD)}": {"visible": False}},
        "topics": {t: {"visible": True} for t in (TOPIC_SCENE_STATIC, TOPIC_SCENE_OBSTACLES, TOPIC_SCENE_PATH)},
        "layers": {},
    }, "Workspace")


def training_configs() -> dict[str, dict[str, Any]]:
    """The training's scalars, one point per batch (``/training``) on the log's time: the batch's mean final
    distance and return of the episodes that ended in it (a line over the training, as frames go by)."""
    return {
        "Plot!train_distance": _plot("Training: final distance (um) per batch", [
            _series("final_distance_um", "final distance (um)", "#2ca02c", TOPIC_TRAINING)]),
        "Plot!train_return": _plot("Training: episode return per batch", [
            _series("episode_return", "return", "#9467bd", TOPIC_TRAINING)]),
    }


def panel_configs(roi: ROI | None = None, cameras: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """Panel id -> config (an ``Image!<camera>`` panel per name in ``cameras``, the training's plots without
    cameras); the id's prefix before ``!`` is the panel type."""
    env = f"env{WORLD}"
    return {
        "3D!workspace": three_d_config(roi),
        "Plot!distance": _plot(f"Distance to target (mm), {env}",
                               [_series("distance_mm", "distance (mm)", "#2ca02c")]),
        "Plot!currents": _plot(f"Coil currents (A), {env}",
                               [_series(f"currents_A[{c}]", f"coil {c}", COIL_COLOURS[c]) for c in range(8)]),
        "Plot!field": _plot(f"|B| at the MR (mT), {env}",
                            [_series("field_magnitude_mT", "|B| (mT)", "#1f77b4")]),
        "Plot!reward": _plot(f"Reward per step, {env}", [_series("reward", "reward", "#ff7f0e")]),
        "RosOut!log": _titled({"searchTerms": [], "minLogLevel": 1, "topicToRender": TOPIC_LOG}, "Log"),
    } | {f"Image!{c}": _titled({"imageMode": {"imageTopic": camera_topic(WORLD, c)}}, f"Camera ({c}), {env}")
         for c in cameras} | (training_configs() if not cameras else {})


def build_layout(roi: ROI | None = None, cameras: tuple[str, ...] = ()) -> dict[str, Any]:
    """The layout as Foxglove and Lichtblick import it; ``cameras`` (e.g. ``RIG_CAMERAS``) adds their views beside
    the log, or without them the training's plots are there."""
    plots = {"first": "Plot!distance", "second": {
        "first": "Plot!currents", "second": {"first": "Plot!field", "second": "Plot!reward", "direction": "column"},
        "direction": "column", "splitPercentage": 40}, "direction": "column", "splitPercentage": 25}
    bottom: Any = "RosOut!log"
    if not cameras:
        bottom = {"first": "RosOut!log", "second": {"first": "Plot!train_distance", "second": "Plot!train_return",
                                                    "direction": "row"}, "direction": "row", "splitPercentage": 40}
    for i, c in enumerate(cameras):
        bottom = {"first": bottom, "second": f"Image!{c}", "direction": "row",
                  "splitPercentage": round(100 * (i + 1) / (i + 2))}
    return {
        "configById": panel_configs(roi, cameras),
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "first": {"first": "3D!workspace", "second": plots, "direction": "row", "splitPercentage": 55},
            "second": bottom,
            "direction": "column",
            "splitPercentage": 72 if not cameras else 62,
        },
    }


def layout_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic the layout's panels read (for the check that the logger writes them all)."""
    topics: set[str] = set()
    for cfg in layout["configById"].values():
        topics.update(cfg.get("topics", {}))
        for p in cfg.get("paths", []):
            topics.add(p["value"].split(".", 1)[0])
        if "topicToRender" in cfg:
            topics.add(cfg["topicToRender"])
        if "imageTopic" in cfg.get("imageMode", {}):
            topics.add(cfg["imageMode"]["imageTopic"])
    return topics


def render(cameras: tuple[str, ...] = ()) -> str:
    return json.dumps(build_layout(cameras=cameras), indent=2) + "\n"


def main() -> None:
    ASSET.parent.mkdir(parents=True, exist_ok=True)
    for path, cameras in ((ASSET, ()), (RIG_ASSET, RIG_CAMERAS)):
        path.write_text(render(cameras))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
