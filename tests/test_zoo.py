"""The policy zoo: ``microbot policies add`` makes an entry (weights + card with provenance and a held-out
evaluation) from a run, a chain or a packed run; ``zoo:NAME`` loads it in every app, in the world it was trained in;
bad input is one error that changes nothing; and every entry shipped in ``policies/`` loads, has a complete card and
re-evaluates on this CPU in agreement with its card."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from microbot.apps import zoo as zoo_app
from microbot.apps.evaluation.evaluate import final_distances
from microbot.apps.training.chain import train_chain
from microbot.apps.training.train import train
from microbot.apps.zoo import add, held_out
from microbot.commands import main as cli
from microbot.errors import CheckpointError, RunDirError
from microbot.recipes import ChainConfig, load_recipe
from microbot.runs import actor_from, checkpoint_config, load_checkpoint, load_policy, zoo

ROOT = Path(__file__).resolve().parents[1]
TINY = ["env.field_model=paper", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=16", "eval.n=4", "eval.heatmap=false", "eval.steps=3",
        "log.mcap=false", "log.tensorboard=false", "env.device=cpu"]
CARD_KEYS = {"format", "name", "policy", "training", "eval", "added", "stages"}
TRAINING_KEYS = {"recipe", "overrides", "seed", "frames", "wall_s", "machine", "versions", "commit", "device",
                 "device_name", "physics"}
EVAL_KEYS = {"n", "seed", "steps", "target", "distance_m", "final_distance_um", "within_50um", "time_to_target",
             "untrained_final_distance_um_mean", "device"}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    return train(load_recipe("quickstart", [*TINY, "env.obs.terms=[mr_pos,target_pos,target_error]"]),
                 run=tmp_path_factory.mktemp("run") / "q", progress=False,
                 origin={"recipe": "quickstart", "overrides": TINY})


@pytest.fixture(scope="module")
def entry(run, tmp_path_factory) -> Path:
    return add(run, "quickstart-s0", into=tmp_path_factory.mktemp("zoo"), log=lambda m: None)


def test_an_entry_holds_tensors_only_and_a_complete_card(entry, run):
    card = zoo.read_card(entry)
    assert set(card) >= CARD_KEYS and set(card["training"]) >= TRAINING_KEYS and set(card["eval"]) >= EVAL_KEYS
    t, e = card["training"], card["eval"]
    assert t["recipe"] == "quickstart" and t["overrides"] == TINY and t["seed"] == 0 and t["frames"] == 16
    assert t["physics"] == "mujoco"  # env.backend auto on a CPU: the C engine, named on the card
    assert t["versions"]["torch"] == torch.__version__.split("+")[0] or t["versions"]["torch"] == torch.__version__
    assert card["policy"]["observation"] == ["mr_pos", "target_pos", "target_error"]
    assert card["policy"]["field_model"] == "paper" and card["policy"]["observation_width"] == 9
    d = e["final_distance_um"]
    assert e["n"] == 4 and e["seed"] == 12345 and d["median"] <= d["p95"] <= d["max"] and d["std"] > 0
    assert e["within_50um"]["n"] == 4 and 0 <= e["within_50um"]["count"] <= 4
    weights = torch.load(entry / "actor.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in weights.values())
    assert (entry / "actor.pt").stat().st_size <= zoo.MAX_BYTES
    # the entry's weights are the run's actor, exactly
    ck = load_checkpoint(run)
    assert all(torch.equal(weights[k], v) for k, v in ck["actor"].items())


def test_the_card_records_the_evaluation_it_ran(entry):
    """Re-running the card's evaluation (same episodes, seed, device) gives the card's numbers."""
    card = zoo.read_card(entry)
    ck = load_checkpoint(f"{entry}")
    cfg = checkpoint_config(ck)
    d = final_distances(cfg, actor_from(cfg, ck["actor"]), "cpu").double() * 1e6
    assert float(d.mean()) == pytest.approx(card["eval"]["final_distance_um"]["mean"], abs=0.01)


def test_zoo_name_runs_in_the_apps_and_writes_outside_the_zoo(entry, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(zoo.ZOO_ENV, str(entry.parent))
    monkeypatch.setenv("MICROBOT_LOGS", str(tmp_path / "logs"))
    before = sorted(p.name for p in entry.iterdir())
    source = load_policy("zoo:quickstart-s0")
    assert source.observation.width == 9 and source.field_model == "paper" and not source.is_pid
    assert cli(["eval", "zoo:quickstart-s0", "eval.n=2", "--no-figures"]) == 0
    (out,) = (tmp_path / "logs").glob("eval-quickstart-s0-*")
    assert json.loads((out / "eval.json").read_text())["n"] == 2
    assert cli(["follow", "traj_spiral", "n=3", "max_steps=2", "--policy", "zoo:quickstart-s0",
                "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "traj_spiral.json").read_text())["policy"] == "zoo:quickstart-s0"
    assert cli(["compare", "zoo:quickstart-s0", "--n", "2", "--steps", "3", "--random-steps", "3",
                "--no-figures"]) == 0
    assert list((tmp_path / "logs").glob("compare-quickstart-s0-*/compare.json"))
    assert sorted(p.name for p in entry.iterdir()) == before  # nothing written into the zoo
    assert cli(["policies"]) == 0
    listed = capsys.readouterr().out
    assert "quickstart-s0" in listed and "n=4" in listed


def test_a_chain_keeps_every_stage_and_a_packed_run_adds_the_same(tmp_path):
    chain = ChainConfig(name="c2", chain=["stage2_2d", "stage4_fixed_distance"], overrides=TINY)
    stages = train_chain(chain, run=tmp_path / "c2", progress=False, origin={"recipe": "c2", "overrides": []})
    e = add(tmp_path / "c2", "c2-s0", into=tmp_path / "zoo", log=lambda m: None)
    card = zoo.read_card(e)
    assert [s["name"] for s in card["stages"]] == ["stage2_2d", "stage4_fixed_distance"]
    assert [s["file"] for s in card["stages"]] == ["stage1.pt", "actor.pt"]
    first = load_checkpoint(e / "stage1.pt")
    assert checkpoint_config(first).name == "stage2_2d" and first["zoo"] == {"name": "c2-s0", "stage": 0}
    # as run folders again (reproduce reads those): every stage, in order, with its config and history
    last = zoo.materialise(e, tmp_path / "again")
    assert last.name == "2-stage4_fixed_distance" and (tmp_path / "again" / "1-stage2_2d" / "config.yaml").is_file()
    mine, theirs = load_checkpoint(last)["actor"], load_checkpoint(stages[-1])["actor"]
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    packed = tmp_path / "c2.tar.gz"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "pack_runs.py"), str(packed), str(tmp_path / "c2")],
                   check=True, capture_output=True, timeout=120)
    p = add(packed, "c2-packed", into=tmp_path / "zoo", log=lambda m: None)
    assert zoo.read_card(p)["eval"] == {**card["eval"], "wall_s": zoo.read_card(p)["eval"]["wall_s"],
                                        "machine": card["eval"]["machine"]}
    assert [s["sha256"] for s in zoo.read_card(p)["stages"]] == [s["sha256"] for s in card["stages"]]


def test_bad_input_is_one_error_that_changes_nothing(entry, run, tmp_path, capsys):
    snapshot = {p.name: p.read_bytes() for p in entry.iterdir()}
    with pytest.raises(RunDirError, match="already exists"):
        add(run, entry.name, into=entry.parent, log=lambda m: None)
    with pytest.raises(CheckpointError, match="name"):
        add(run, "../escape", into=entry.parent, log=lambda m: None)
    with pytest.raises(CheckpointError, match="no finished run"):
        add(tmp_path, "empty", into=entry.parent, log=lambda m: None)
    assert {p.name: p.read_bytes() for p in entry.iterdir()} == snapshot
    assert not [p for p in entry.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left behind
    assert cli(["policies", "show", "no-such-policy", "--zoo", str(entry.parent)]) == 2
    assert "no policy 'no-such-policy'" in capsys.readouterr().err
    # --zoo before the action names the same zoo as after it (evaluate must never rewrite another zoo's cards)
    assert cli(["policies", "--zoo", str(entry.parent), "show", "no-such-policy"]) == 2
    assert f"no policy 'no-such-policy' in the zoo ({entry.parent})" in capsys.readouterr().err
    assert cli(["policies", "--zoo", str(entry.parent), "evaluate", "no-such-policy"]) == 2
    assert f"({entry.parent})" in capsys.readouterr().err


def test_a_changed_weights_file_is_refused(entry, tmp_path):
    bad = tmp_path / "zoo" / entry.name
    shutil.copytree(entry, bad)
    w = torch.load(bad / "actor.pt", weights_only=True)
    next(iter(w.values())).add_(1.0)
    torch.save(w, bad / "actor.pt")
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(bad)


def _copy(entry: Path, tmp_path: Path) -> Path:
    """A copy of the module's entry in a zoo of its own (re-evaluation rewrites its card)."""
    dest = tmp_path / "zoo" / entry.name
    shutil.copytree(entry, dest)
    return dest


def test_evaluate_replaces_the_eval_and_keeps_the_old_one(entry, tmp_path, capsys):
    """``policies evaluate`` runs the card's held-out evaluation again (here on 3 episodes, not the card's 4): the
    new ``eval`` is what ``held_out`` gives for the entry, the old one heads ``eval_history``, and the weights and
    their checksum are as they were; ``list`` and ``show`` read the rewritten card."""
    e = _copy(entry, tmp_path)
    before, weights = zoo.read_card(e), (e / "actor.pt").read_bytes()
    assert cli(["policies", "evaluate", entry.name, "--eval-n", "3", "--zoo", str(e.parent)]) == 0
    out = capsys.readouterr().out
    card = zoo.read_card(e)
    new, (old,) = card["eval"], card["eval_history"]
    assert f"held-out mean {before['eval']['final_distance_um']['mean']:.1f} → {new['final_distance_um']['mean']:.1f}" \
        in out and "n=3," in out
    assert {k: v for k, v in old.items() if not k.startswith("replaced")} == before["eval"]
    assert old["replaced"] == new["reevaluated"]["date"] and old["replaced_by_commit"]["sha"]
    assert set(new["reevaluated"]) >= {"date", "commit", "argv", "versions", "physics"}
    assert new["reevaluated"]["physics"] == "mujoco" and new["device"] == "cpu"
    ck = load_checkpoint(e)
    cfg = checkpoint_config(ck)
    again = held_out(replace(cfg, eval=replace(cfg.eval, n=3)), ck["actor"], torch.device("cpu"))
    assert {k: v for k, v in new.items() if k not in ("wall_s", "reevaluated")} == \
        {k: v for k, v in again.items() if k != "wall_s"}
    assert (e / "actor.pt").read_bytes() == weights and card["stages"] == before["stages"]
    assert {k: v for k, v in card.items() if k not in ("eval", "eval_history")} == \
        {k: v for k, v in before.items() if k != "eval"}
    assert sorted(p.name for p in e.iterdir()) == sorted(p.name for p in entry.iterdir())  # no temporary file
    # one entry named twice is evaluated once; n: as many as the card's evaluation, now 3
    assert zoo_app.reevaluate([f"zoo:{entry.name}", entry.name], into=e.parent, log=lambda m: None) == [e]
    card = zoo.read_card(e)
    assert card["eval"]["n"] == 3 and [h["n"] for h in card["eval_history"]] == [4, 3]
    assert cli(["policies", "--zoo", str(e.parent)]) == 0 and cli(["policies", "show", entry.name, "--zoo",
                                                                   str(e.parent)]) == 0
    assert "n=3," in capsys.readouterr().out


def test_evaluate_checks_every_name_first(entry, tmp_path, capsys):
    """An unknown name among known ones, or ``--eval-n`` below 2, is one error (exit 2) that rewrites no card."""
    e = _copy(entry, tmp_path)
    card = (e / zoo.CARD).read_bytes()
    assert cli(["policies", "evaluate", entry.name, "no-such-policy", "--zoo", str(e.parent)]) == 2
    assert "no policy 'no-such-policy'" in capsys.readouterr().err
    assert cli(["policies", "evaluate", entry.name, "--eval-n", "1", "--zoo", str(e.parent)]) == 2
    assert "--eval-n must be >= 2" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="no-such-policy"):
        zoo_app.reevaluate([entry.name, "no-such-policy"], into=e.parent, log=lambda m: None)
    assert (e / zoo.CARD).read_bytes() == card  # refused without torch: tests/test_preflight.py


def test_a_failed_evaluation_leaves_the_card_as_it_was(entry, tmp_path, monkeypatch):
    e = _copy(entry, tmp_path)
    card = (e / zoo.CARD).read_bytes()

    def broken(*args, **kwargs):
        raise RuntimeError("the simulator fell over")

    monkeypatch.setattr(zoo_app, "held_out", broken)
    with pytest.raises(RuntimeError, match="fell over"):
        zoo_app.reevaluate([entry.name], into=e.parent, n=2, log=lambda m: None)
    assert (e / zoo.CARD).read_bytes() == card
    assert sorted(p.name for p in e.iterdir()) == sorted(p.name for p in entry.iterdir())


# --- the shipped zoo ---------------------------------------------------------------------------------------------
SHIPPED = zoo.names(ROOT / "policies")
RECHECK_N = 16  # held-out episodes re-evaluated per entry on this CPU


def test_the_zoo_ships_policies():
    assert SHIPPED, "policies/ holds no entry"


def test_the_listing_names_each_shipped_entry_by_its_recipe_now():
    """An entry named after a recipe is listed under that recipe's name: the ablation_cpu entries, trained as the
    earlier precise_cpu (issue 42), are listed as ablation_cpu with where they came from beside it, their
    provenance (recipe, argv, stage) as it was."""
    from microbot.commands.policies import _line

    recipes = {p.stem for p in (ROOT / "recipes").glob("*.yaml")}
    for name in SHIPPED:
        card = zoo.read_card(ROOT / "policies" / name)
        t, line = card["training"], _line(card)
        listed = line.split("targets)  ", 1)[1].split(" seed ", 1)[0]
        if name.rsplit("-s", 1)[0] in recipes:
            assert listed == name.rsplit("-s", 1)[0], line
        if t.get("recipe_now"):
            assert t["recipe_now"] in recipes and f"trained as {t['recipe']} seed {t['seed']}," in line, line
            assert t["recipe"] in t["argv"] and card["stages"][-1]["name"] == t["recipe"], "provenance changed"
    renamed = [n for n in SHIPPED if n.startswith("ablation_cpu-s")]
    assert renamed and all("ablation_cpu seed" in _line(zoo.read_card(ROOT / "policies" / n)) and
                           "the earlier precise_cpu recipe (constant learning rate)" in
                           _line(zoo.read_card(ROOT / "policies" / n)) for n in renamed)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_entry_loads_and_agrees_with_its_card(name):
    folder = ROOT / "policies" / name
    card = zoo.read_card(folder)
    assert card["name"] == name and set(card) >= CARD_KEYS
    assert set(card["training"]) >= TRAINING_KEYS and set(card["eval"]) >= EVAL_KEYS
    assert card["training"]["commit"]["sha"], "a shipped policy names the commit that trained it"
    assert sorted(p.name for p in folder.iterdir()) == sorted([zoo.CARD, *(s["file"] for s in card["stages"])])
    for stage in card["stages"]:
        assert (folder / stage["file"]).stat().st_size <= zoo.MAX_BYTES
        load_checkpoint(folder / stage["file"])  # tensors only, checksum as on the card
    ck = load_checkpoint(f"{zoo.PREFIX}{name}" if folder.parent == zoo.root() else folder)
    cfg = checkpoint_config(ck)
    assert cfg.env.obs.terms == card["policy"]["observation"] and cfg.seed == card["training"]["seed"]
    small = replace(cfg, env=replace(cfg.env, device="cpu"), eval=replace(cfg.eval, n=RECHECK_N))
    d = final_distances(small, actor_from(small, ck["actor"]), "cpu").double() * 1e6
    e = card["eval"]["final_distance_um"]
    # the mean of RECHECK_N episodes of the same task lies within 3 standard errors of the card's mean
    assert abs(float(d.mean()) - e["mean"]) <= 3 * e["std"] / RECHECK_N ** 0.5, (float(d.mean()), e)


def test_reproduce_reads_the_zoo_and_names_each_entry(tmp_path, capsys):
    """``reproduce --zoo``: ``ours`` reads ``chain_fast-s<seed>`` (here a tiny two-stage chain), every row names the
    entry, an item whose kind the zoo lacks reports it with the GPU part that fills it (and is refused at once,
    nothing written, when it is the only item asked), and an item is redone when its entry changes."""
    chain = ChainConfig(name="chain_fast", chain=["stage2_2d", "stage4_fixed_distance"], overrides=TINY)
    train_chain(chain, run=tmp_path / "cf", progress=False)
    add(tmp_path / "cf", "chain_fast-s0", into=tmp_path / "zoo", log=lambda m: None)
    out = tmp_path / "out"
    args = ["reproduce", "--scale", "smoke", "--out", str(out), "--zoo", str(tmp_path / "zoo"), "--only"]
    assert cli([*args, "curriculum_paper"]) == 2
    err = capsys.readouterr().err
    assert "chain-s0" in err and "gpu_session.sh OUT paper:<seed>" in err and not out.exists()
    assert cli([*args, "curriculum_ours", "curriculum_paper"]) == 0
    report = (out / "report.md").read_text()
    ours = json.loads((out / "items" / "curriculum_ours.json").read_text())
    assert ours["policies"] == ["zoo:chain_fast-s0"] and all(r["ours"] != "not run" for r in ours["rows"])
    assert "zoo:chain_fast-s0" in report and "--zoo" in ours["rows"][0]["command"]
    paper = json.loads((out / "items" / "curriculum_paper.json").read_text())
    assert paper["rows"][0]["ours"] == "not run" and "gpu_session.sh OUT paper:<seed>" in paper["rows"][0]["note"]
    assert not (out / "runs").exists() or not any((out / "runs").iterdir())  # nothing trained
    capsys.readouterr()
    assert cli([*args, "curriculum_ours"]) == 0
    assert "done before" in capsys.readouterr().err
    add(tmp_path / "cf" / "1-stage2_2d", "chain_fast-s0", into=tmp_path / "zoo", overwrite=True, log=lambda m: None)
    assert cli([*args, "curriculum_ours"]) == 0  # the entry changed: redone (now a single stage: no chain)
    redone = json.loads((out / "items" / "curriculum_ours.json").read_text())
    assert redone["rows"][0]["ours"] == "not run"
    assert redone["policies"] == [], "a row names only the entries its figures came from"


def test_a_run_records_the_commit_it_is_told_over_the_checkouts(monkeypatch):
    """A GPU machine's copy of the tree may carry another commit's .git: $MICROBOT_COMMIT, where set, is the commit
    a card records; unset, the checkout's own HEAD (this test runs in one)."""
    from microbot.runs import provenance

    monkeypatch.delenv(provenance.COMMIT_ENV, raising=False)
    head = provenance.commit()
    assert head["sha"] and len(head["sha"]) == 40 and isinstance(head["dirty"], bool)
    monkeypatch.setenv(provenance.COMMIT_ENV, "c8ccc50")
    assert provenance.commit() == {"sha": "c8ccc50", "dirty": None}
