"""``microbot reproduce --scale smoke``: every item of the paper runs end to end on a CPU in minutes (tiny
policies trained once and reused), writes its rows and figures, the report has every row and says it checks the
pipeline only, a second run resumes (items already done are not redone) unless the runs it reads change, and a
scale that trains nothing refuses, before writing anything, when the runs its items read are not there."""
from __future__ import annotations

import json
import shutil

import pytest

from microbot.apps.reproduce.items import ITEMS
from microbot.apps.reproduce.plan import RUNS
from microbot.apps.reproduce.report import SMOKE_HEADER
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
            assert "±" not in row["ours"], row  # one seed: no spread to show
            assert f"--out {smoke}" in row["command"], row  # the command reproduces the row
            assert f"--only {name} " in row["command"], row  # ... naming its own item
    # a smoke report checks the pipeline: it says so and sets nothing beside the paper
    assert SMOKE_HEADER in report and "| paper item | ours | n | policy | command |" in report
    assert "paper value" not in report and "Why ours differs" not in report and "(rig, n = 20)" not in report
    assert "| item | s |" in report  # wall times as a table


def test_items_and_their_runs_agree():
    assert list(ITEMS) == list(RUNS)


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


def test_an_item_is_redone_when_the_runs_it_reads_change(smoke, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(smoke / "runs", runs, symlinks=True)
    assert cli(["reproduce", "--scale", "smoke", "--out", str(smoke), "--runs", str(runs), "--only", "ablation"]) == 0
    assert "done before" not in capsys.readouterr().err
    data = json.loads((smoke / "items" / "ablation.json").read_text())
    assert all(str(runs) in fp for fp in data["inputs"]["policies"].values())
    assert all(f"--runs {runs}" in r["command"] for r in data["rows"])


def test_bad_arguments(tmp_path, capsys):
    assert cli(["reproduce", "--out", str(tmp_path), "--only", "fig99"]) == 2
    assert "unknown item" in capsys.readouterr().err
    assert cli(["reproduce", "--out", str(tmp_path), "--seeds", "1", "1"]) == 2
    assert "seeds must be distinct" in capsys.readouterr().err
    assert not (tmp_path / "items").exists()  # refused before anything is written


def test_a_scale_that_trains_nothing_refuses_runs_it_lacks(smoke, tmp_path, capsys):
    """``--seeds 5``: the items read ``<kind>-s5`` from ``--runs``; none is there and scale cpu trains nothing, so
    it refuses at once (one line naming the run) and writes nothing, rather than recording rows of nothing."""
    out = tmp_path / "out"
    assert cli(["reproduce", "--scale", "cpu", "--out", str(out), "--runs", str(smoke / "runs"),
                "--seeds", "5", "--only", "rl_vs_pid"]) == 2
    err = capsys.readouterr().err.strip()
    assert "ours-s5" in err and "--runs" in err and "\n" not in err and not out.exists()
    assert cli(["reproduce", "--scale", "cpu", "--out", str(out)]) == 2  # no --runs, nothing in OUT/runs
    assert "ours-s0" in capsys.readouterr().err and not out.exists()


def test_a_single_run_is_not_taken_for_a_curriculum(smoke, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "ours-s0").symlink_to(smoke / "runs" / "ablation-s0")  # step 4 alone: one run, no chain
    assert cli(["reproduce", "--scale", "cpu", "--out", str(tmp_path / "out"), "--runs", str(runs),
                "--only", "curriculum_ours"]) == 0
    assert "is a single run, not a chain" in capsys.readouterr().err
    rows = json.loads((tmp_path / "out" / "items" / "curriculum_ours.json").read_text())["rows"]
    assert [r["ours"] for r in rows] == ["not run"]
