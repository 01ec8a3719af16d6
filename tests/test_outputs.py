"""One output convention: every command run in an empty folder prints the folder it writes as its first line and
writes nothing outside it; a run's record (config, summary, evaluation, checkpoints, figures) is written only by the
training that made it and stays byte-identical through eval, compare, follow, navigate and robustness; an ``--out``
folder that is a run's own is refused, and what an earlier command left there is replaced only with ``--overwrite``
(leaving no stale figure beside new results)."""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pytest

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.training.train import train
from microbot.commands import main as cli
from microbot.recipes import load_recipe

TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=16", "eval.n=3", "eval.steps=3", "eval.heatmap_steps=2",
        "log.tensorboard=false"]


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


DOCUMENTED = set(re.findall(r"`([^`]+)`", (Path(__file__).resolve().parents[1] / "RESULTS.md").read_text()))


def _keys(obj) -> set[str]:
    """Every key of the mappings in a JSON document."""
    if isinstance(obj, dict):
        return set(obj).union(*(_keys(v) for v in obj.values()))
    if isinstance(obj, list):
        return set().union(*(_keys(v) for v in obj))
    return set()


def _printed_folder(capsys) -> Path:
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("out: "), first
    return Path(first[len("out: "):])


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("empty")


@pytest.fixture()
def in_home(home, monkeypatch):
    monkeypatch.chdir(home)
    monkeypatch.delenv("MICROBOT_LOGS", raising=False)
    return home


@pytest.fixture(scope="module")
def run(home) -> Path:
    """A finished run under ``home/logs`` (the default logs root of that working folder), evaluated by its
    training (heat map and all)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(home)
        mp.delenv("MICROBOT_LOGS", raising=False)
        folder = train(load_recipe("quickstart", TINY), progress=False)
        evaluate(folder, record=True)
    return folder


@pytest.mark.parametrize("args", [
    ["eval", "{run}", "eval.n=2", "eval.heatmap=false"],
    ["compare", "{run}", "--n", "2", "--steps", "3", "--random-steps", "3"],
    ["follow", "traj_spiral", "n=3", "max_steps=2", "--policy", "{run}"],
    ["navigate", "nav_two_cylinders", "max_steps=1", "--policy", "{run}"],
    ["robustness", "{run}", "--n", "2", "--params", "moment", "--factors", "0.5", "1"],
], ids=lambda a: a[0])
def test_a_command_writes_only_under_the_folder_it_printed_and_keeps_the_record(args, run, in_home, capsys):
    record = _files(run)
    before = _files(in_home)
    assert cli([a.format(run=run) for a in args]) == 0
    out = _printed_folder(capsys)
    assert out.parent == in_home / "logs" and out.name.startswith(f"{args[0]}-") and out != run
    new = _files(in_home).keys() - before.keys()
    assert new and all((in_home / k).resolve().is_relative_to(out.resolve()) for k in new), new
    assert _files(run) == record  # byte-identical: nothing of the run's record rewritten or added
    for result in out.glob("*.json"):
        undefined = _keys(json.loads(result.read_text())) - DOCUMENTED
        assert not undefined, f"{result.name}: keys not defined in RESULTS.md: {sorted(undefined)}"


def test_a_new_evaluation_says_what_it_evaluated_and_keeps_its_own_settings(run, in_home, capsys):
    assert cli(["eval", str(run), "eval.n=2", "eval.heatmap=false", "--no-figures"]) == 0
    out = _printed_folder(capsys)
    e = json.loads((out / "eval.json").read_text())
    assert e["n"] == 2 and e["heatmap"] is None and e["source"] == str(run)
    assert not (out / "heatmap_xy.png").exists()  # no figure from another evaluation beside it
    assert json.loads((run / "eval.json").read_text())["n"] == 3 and (run / "heatmap_xy.png").is_file()


def test_out_refuses_a_run_folder_and_replaces_only_with_overwrite(run, in_home, tmp_path, capsys):
    record = _files(run)
    assert cli(["eval", str(run), "--out", str(run)]) == 2
    assert "run's own folder" in capsys.readouterr().err and _files(run) == record
    out = tmp_path / "mine"
    assert cli(["eval", str(run), "eval.n=2", "--out", str(out)]) == 0
    assert _printed_folder(capsys) == out and (out / "heatmap_xy.png").is_file()
    first = _files(out)
    assert cli(["eval", str(run), "eval.n=2", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and _files(out) == first
    assert cli(["eval", str(run), "eval.n=2", "eval.heatmap=false", "--out", str(out), "--overwrite"]) == 0
    capsys.readouterr()
    assert not (out / "heatmap_xy.png").exists()  # the old figure went with the old results
    assert json.loads((out / "eval.json").read_text())["heatmap"] is None


def test_train_prints_its_run_folder_first(in_home, capsys):
    assert cli(["train", "quickstart", *TINY, "--no-eval", "--quiet", "--run-dir", "logs/mine"]) == 0
    assert _printed_folder(capsys) == Path("logs/mine")
    assert (in_home / "logs" / "mine" / "checkpoints" / "final.pt").is_file()
