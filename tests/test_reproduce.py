"""``microbot reproduce --scale smoke``: every item of the paper runs end to end on a CPU in minutes (tiny
policies trained once and reused), writes its rows and figures, the report has every row, and a second run resumes
(items already done are not redone)."""
from __future__ import annotations

import json

import pytest

from microbot.apps.repro_items import ITEMS
from microbot.commands import main as cli


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    assert cli(["reproduce", "--scale", "smoke", "--out", str(out)]) == 0
    return out


def test_every_item_has_rows_and_the_report_has_them(smoke):
    report = (smoke / "report.md").read_text()
    for name in ITEMS:
        data = json.loads((smoke / "items" / f"{name}.json").read_text())
        assert data["rows"], name
        for row in data["rows"]:
            assert row["item"] in report and row["paper"] and row["ours"], (name, row)
            assert row["ours"] != "not run", (name, row)  # smoke trains every policy it needs
    assert "| paper item | paper value | ours | n | policy | command |" in report


def test_figures_and_rollouts_are_written(smoke):
    figures = [f for n in ITEMS for f in json.loads((smoke / "items" / f"{n}.json").read_text())["figures"]]
    assert len(figures) >= 12
    for f in figures:
        assert (smoke / "figures" / f).stat().st_size > 5000, f
    mcaps = list((smoke / "mcap").glob("*.mcap"))
    assert any("eval-ours" in p.name for p in mcaps) and any("traj_spiral" in p.name for p in mcaps)
    assert any("nav_vessel_phantom" in p.name for p in mcaps)


def test_a_second_run_resumes_item_by_item(smoke, capsys):
    stamp = (smoke / "items" / "ablation.json").stat().st_mtime
    assert cli(["reproduce", "--scale", "smoke", "--out", str(smoke), "--only", "ablation"]) == 0
    assert (smoke / "items" / "ablation.json").stat().st_mtime == stamp
    assert "done before" in capsys.readouterr().err


def test_bad_arguments(tmp_path, capsys):
    assert cli(["reproduce", "--out", str(tmp_path), "--only", "fig99"]) == 2
    assert "unknown item" in capsys.readouterr().err
    assert cli(["reproduce", "--out", str(tmp_path), "--seeds", "1", "1"]) == 2
    assert "seeds must be distinct" in capsys.readouterr().err
    assert not (tmp_path / "items").exists()  # refused before anything is written


def test_seeds_name_the_runs_an_item_reads(smoke, tmp_path, capsys):
    """``--seeds 5``: the items look for ``<kind>-s5`` in ``--runs`` (none there: at scale cpu nothing trains)."""
    assert cli(["reproduce", "--scale", "cpu", "--out", str(tmp_path), "--runs", str(smoke / "runs"),
                "--seeds", "5", "--only", "rl_vs_pid"]) == 0
    assert "ours-s5: not trained here" in capsys.readouterr().err


def test_a_single_run_is_not_taken_for_a_curriculum(smoke, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "ours-s0").symlink_to(smoke / "runs" / "ablation-s0")  # step 4 alone: one run, no chain
    assert cli(["reproduce", "--scale", "cpu", "--out", str(tmp_path / "out"), "--runs", str(runs),
                "--only", "curriculum_ours"]) == 0
    assert "is a single run, not a chain" in capsys.readouterr().err
    rows = json.loads((tmp_path / "out" / "items" / "curriculum_ours.json").read_text())["rows"]
    assert [r["ours"] for r in rows] == ["not run"]
