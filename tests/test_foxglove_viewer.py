"""Every kind of MCAP file the project writes, and the shipped layout, read the way Foxglove/Lichtblick read them.

``tests/viewer/viewer-check.mjs`` runs the viewer's own channel parser (``parseChannel`` / ``parseJsonSchema`` of
its mcap-support package, loaded from the @foxglove/studio-base bundle on npm) over every channel and message, and
checks the layout's panel settings against the keys the 3D, Plot, Log and Image panels read (lists in
``tests/viewer/panel-keys.mjs``, with where they came from). Needs node; the npm dependencies are installed by
``.ci/run`` (``npm ci`` in ``tests/viewer``) or, if missing, by this test.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from microbot.logging.layout import ASSET, RIG_ASSET, RIG_CAMERAS, build_layout
from tests.kinds import write_project_files

ROOT = Path(__file__).resolve().parents[1]
VIEWER = ROOT / "tests" / "viewer"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="node is not installed: the viewer-parser check runs under node")

@pytest.fixture(scope="module")
def viewer_ready():
    if not (VIEWER / "node_modules" / "@foxglove" / "studio-base").is_dir():
        npm = shutil.which("npm")
        assert npm, "node is here but npm is not: install the viewer check's deps with `npm ci` in tests/viewer"
        r = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=VIEWER, capture_output=True, timeout=900)
        assert r.returncode == 0, f"npm ci in tests/viewer failed: {r.stderr.decode()[-2000:]}"
    return VIEWER


def run_check(files, layout: Path | None = None) -> dict:
    args = [NODE, str(VIEWER / "viewer-check.mjs")] + (["--layout", str(layout)] if layout else [])
    r = subprocess.run(args + [str(f) for f in files], capture_output=True, timeout=600)
    assert r.returncode in (0, 1), r.stderr.decode()[-3000:]
    report = json.loads(r.stdout)
    assert report["ok"] == (r.returncode == 0)
    return report


def all_errors(report: dict) -> list[str]:
    return report["layout_errors"] + [f"{f['path']}: {e}" for f in report["files"] for e in f["errors"]]


@pytest.fixture(scope="module")
def project_files(tmp_path_factory):
    """One MCAP file (or run of segments) of each kind the project writes, by the project's own logger."""
    return write_project_files(tmp_path_factory.mktemp("kinds"))


def test_every_file_kind_and_the_layout_read_as_the_viewer_reads_them(viewer_ready, project_files):
    paths = [p for ps in project_files.values() for p in ps]
    sim = [p for kind, ps in project_files.items() if kind != "rig" for p in ps]
    report = run_check(sim, ASSET)  # the simulated runs' layout: every panel's topic is in those files
    assert report["ok"], "\n".join(all_errors(report))
    rig = run_check(project_files["rig"] + project_files["navigation"], RIG_ASSET)  # the rig's: its cameras too
    assert rig["ok"], "\n".join(all_errors(rig))
    report = run_check(paths)
    assert "studio-base" in report["viewer"]
    by_path = {Path(f["path"]): f for f in report["files"]}
    assert set(by_path) == set(paths)
    for kind, ps in project_files.items():
        for p in ps:
            chans = {c["topic"]: c for c in by_path[p]["channels"]}
            assert {"/tf", "/tf_static", "/scene/static", "/env0/plot", "/episodes", "/log"} <= set(chans), (kind, p)
            assert all(c["messages"] > 0 for c in chans.values()), (kind, p)
            plot = chans["/env0/plot"]["datatypes"]["microbot.StepPlot"]
            assert {"distance_mm", "currents_A", "field_magnitude_mT", "reward", "time_s"} <= set(plot)
    files = {kind: {c["topic"]: c for c in by_path[ps[0]]["channels"]} for kind, ps in project_files.items()}
    assert {"/scene/obstacles", "/scene/path"} <= set(files["navigation"])
    assert "/scene/path" in files["follower"]
    assert {"/env0/camera/top", "/env1/camera/side"} <= set(files["rig"])
    assert "mr_pos_observed_m" in files["rig"]["/env0/plot"]["datatypes"]["microbot.StepPlot"]


def test_the_check_fails_on_a_union_type_an_untyped_enum_and_a_missing_index(viewer_ready, tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        for topic, name, props, data in [
            ("/env0/plot", "microbot.StepPlot", {"distance_m": {"type": ["number", "null"]}}, b'{"distance_m": 1}'),
            ("/episodes", "microbot.EpisodeEvent", {"event": {"enum": ["start", "end"]}}, b'{"event": "end"}'),
        ]:
            sid = w.register_schema(name, "jsonschema", json.dumps({"type": "object", "properties": props}).encode())
            w.add_message(w.register_channel(topic, "json", sid), log_time=1, data=data, publish_time=1)
        w.finish()
    errors = all_errors(run_check([path]))
    assert any('/env0/plot: Unsupported type ["number","null"] for distance_m' in e for e in errors), errors
    assert any("/episodes: Unsupported type undefined for event" in e for e in errors), errors
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[:-200])  # no summary: the viewer's indexed reader refuses it
    assert any("cannot read as an indexed MCAP file" in e for e in all_errors(run_check([torn])))


@pytest.mark.parametrize("edit, expect", [
    (lambda c: c["3D!workspace"]["scene"]["transforms"].update(axisSize=0.002),
     "3D!workspace.scene.transforms.axisSize: not a setting this panel reads"),
    (lambda c: c["3D!workspace"]["scene"]["transforms"].update(visible=False),
     "3D!workspace.scene.transforms.visible: not a setting this panel reads"),
    (lambda c: c["Plot!distance"].update(yAxisLabel="mm"), "Plot!distance.yAxisLabel: not a setting this panel reads"),
    (lambda c: c["Plot!reward"]["paths"][0].update(value="/env0/plot.reward_total"),
     "/env0/plot.reward_total: type microbot.StepPlot has no field reward_total"),
    (lambda c: c["Plot!currents"]["paths"][0].update(value="/env0/plot.currents_A"),
     "currents_A is an array: index it"),
    (lambda c: c["RosOut!log"].update(minLevel=2), "RosOut!log.minLevel: not a setting this panel reads"),
    (lambda c: c["Image!top"]["imageMode"].update(topic="/env0/camera/top"),
     "Image!top.imageMode.topic: not a setting this panel reads"),
    (lambda c: c["3D!workspace"]["transforms"].update({"env0/mr": {"visible": False}}),
     "3D!workspace.transforms.env0/mr: key does not match"),
    (lambda c: c["3D!workspace"].update(followMode="follow"), '3D!workspace.followMode: "follow" is not one of'),
])
def test_the_check_fails_on_a_layout_key_the_panels_do_not_read(viewer_ready, project_files, tmp_path, edit, expect):
    layout = build_layout(cameras=RIG_CAMERAS)
    edit(layout["configById"])
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(layout))
    errors = run_check(project_files["rig"] + project_files["eval"], path)["layout_errors"]
    assert any(expect in e for e in errors), errors
