"""A rig command is one pass: plan, then act (tests/test_rig_training.py covers the rig's own safety).

- A starting policy of another network shape is taken as it is (its ``ppo.hidden`` and observation), or, where the
  command line set a shape that differs, refused with one line before the rig is opened (no virtual rig started, no
  run folder). The run folder is printed first, before any rig time. Every stage of a chain is checked against the
  policy it starts from (the stage before it trains) before the rig is opened.
- A signal to the trainer's whole process group in every phase — SIGTERM (a scheduler's stop) in the first homing
  of the evaluation before training, the critic's warm-up and the evaluation after training, SIGINT (Ctrl-C in its
  terminal) in training — ends with one line that names the signal (not a fault), exit 143 or 130, every MCAP
  closed with its index (the evaluations' ``rig_before.mcap`` and ``rig_after.mcap`` too; the ``--resume`` that
  evaluates again replaces the stopped one's), the helper processes (virtual rig, MCAP writers: sessions of their
  own) stopped by the trainer, and a printed command that goes on, run here exactly as printed. A tiny run on the
  virtual rig's lock-step clock. A signal while the rig is being opened ends the same way (the command that starts
  again). The off-policy recipe (``rig/rig_offpolicy``, TD3+BC) the same in each of its phases: the evaluation
  before, the critics' pretraining on the prior in the simulation (stopped at once, the rest taken by the resume),
  the rig's training episodes (the replay buffer kept for the resume) and the evaluation after. Once the rig's work
  is done, a signal as the rig closes or in the command's evaluation in the simulation after it ends the same way,
  the training and the rig's evaluation kept, with the ``microbot eval RUN`` that evaluates it.
- A ``--compensate`` file is checked before the rig: not a sysid result, or a fit from too little, is one line; the
  sim-vs-rig comparison (``microbot.apps.rig.compare``) checks its own sysid fit the same way and skips the
  compensated evaluation of one that rests on too little, saying why.
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import time
from pathlib import Path

import pytest
import torch

from microbot.commands import main as cli_main
from microbot.logging.replay import summarize
from microbot.runs import checkpoint_config, load_checkpoint
from tests.group_signals import check_stop, start, stop_group_at

TINY = ["stage.max_steps=5", "ppo.rollout_steps=10", "ppo.minibatch_size=10", "ppo.epochs=1", "ppo.total_frames=40",
        "rig.warmup_worlds=2", "eval.n=2", "eval.steps=5", "log.tensorboard=false", "seed=0"]
RECIPE = "rig/rig_stage4_fixed_distance"


class _Reached(Exception):
    pass


def test_another_shape_is_taken_or_refused_before_the_rig(tmp_path, monkeypatch, capsys):
    import microbot.apps.rig.train as rig_train

    def no_rig(*a, **k):
        raise _Reached

    monkeypatch.setattr(rig_train, "open_rig_session", no_rig)
    monkeypatch.setattr("microbot.apps.rig_session.VirtualRigProcess", no_rig)
    run = tmp_path / "r"
    t = time.monotonic()
    code = cli_main(["train", RECIPE, "init_from=zoo:quickstart-s1", "ppo.hidden=[32,32]", "--rig", "virtual",
                     "--run-dir", str(run)])
    err = capsys.readouterr().err
    assert code == 2 and not run.exists(), err
    line = err.strip().splitlines()[-1]
    assert "ppo.hidden=[32, 32]" in line and "[64, 64]" in line and "drop ppo.hidden" in line, err
    assert time.monotonic() - t < 60

    planned = {}
    plan = rig_train.plan_start
    monkeypatch.setattr(rig_train, "plan_start", lambda cfg, *a: planned.setdefault("cfg", cfg) and plan(cfg, *a))
    with pytest.raises(_Reached):  # the 64 x 64 policy is taken as it is: every check passes, then the rig
        cli_main(["train", RECIPE, "init_from=zoo:quickstart-s1", "--rig", "virtual", "--run-dir", str(run)])
    out = capsys.readouterr().out
    assert planned["cfg"].ppo.hidden == [64, 64] and out.splitlines()[0] == f"out: {run}"  # the folder first
    assert run.is_dir() and not (run / "config.yaml").exists()

    chain, recipe = tmp_path / "chain", tmp_path / "tiny_rig_chain.yaml"  # a chain's folder is told before the rig
    recipe.write_text("name: tiny_rig_chain\nchain: [stage1_sim, rig/rig_stage4_fixed_distance]\nstage_overrides:\n"
                      "  stage1_sim: [env.num_worlds=4, ppo.rollout_steps=5, ppo.minibatch_size=20]\n")
    with pytest.raises(_Reached):
        cli_main(["train", str(recipe), "--rig", "virtual", "--run-dir", str(chain)])
    assert capsys.readouterr().out.splitlines()[0] == f"out: {chain}" and chain.is_dir()


def test_every_stage_of_a_rig_chain_is_checked_against_what_it_starts_from_before_the_rig(tmp_path, monkeypatch,
                                                                                         capsys):
    """A later stage whose network or observation does not fit the policy the stage before it trains is one line
    naming the stage, what differs and the fix, before the rig is opened or the chain's folder made."""
    import microbot.apps.rig.train as rig_train

    def no_rig(*a, **k):
        raise _Reached

    monkeypatch.setattr(rig_train, "open_rig_session", no_rig)
    monkeypatch.setattr("microbot.apps.rig_session.VirtualRigProcess", no_rig)
    sim = "stage1_sim: [env.num_worlds=4, ppo.rollout_steps=5, ppo.minibatch_size=20]"
    cases = {"ppo.hidden=[32,32]": ("hidden [128, 256, 256, 128]", "ppo.hidden=[32, 32]"),
             "env.obs.terms=[mr_pos,target_pos]": ("target_error 3", "observation [mr_pos 3, target_pos 3]")}
    for k, (change, says) in enumerate(cases.items()):
        recipe, chain = tmp_path / f"chain{k}.yaml", tmp_path / f"c{k}"
        recipe.write_text(f"name: chain{k}\nchain: [stage1_sim, rig/rig_stage3_3d, rig/rig_stage4_fixed_distance]\n"
                          "overrides: ['env.obs.terms=[mr_pos,target_pos,target_error]']\n"
                          f"stage_overrides:\n  {sim}\n  rig/rig_stage4_fixed_distance: ['{change}']\n")
        code = cli_main(["train", str(recipe), "--rig", "virtual", "--run-dir", str(chain)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and not chain.exists(), err
        assert "stage 3 (rig/rig_stage4_fixed_distance) starts from the policy of stage 2 (rig/rig_stage3_3d)" \
            in err[0] and all(x in err[0] for x in says) and "same ppo.hidden and env.obs" in err[0], err
    recipe = tmp_path / "from_zoo.yaml"  # the first stage against its init_from
    recipe.write_text("name: from_zoo\nchain: [rig/rig_stage3_3d, rig/rig_stage4_fixed_distance]\n"
                      "overrides: [init_from=zoo:quickstart-s1]\n")
    assert cli_main(["train", str(recipe), "--rig", "virtual", "--run-dir", str(tmp_path / "z")]) == 2
    err = capsys.readouterr().err.strip()
    assert "stage 1 (rig/rig_stage3_3d): init_from=zoo:quickstart-s1: its actor (hidden [64, 64]" in err, err


def test_a_compensation_file_is_checked_before_the_rig(tmp_path, monkeypatch, capsys):
    """--compensate: a file that is not a sysid result, or a fit that rests on too little (transitions, residual),
    is one line naming the number that decides it, exit 2, before the rig is opened or a folder made."""
    import microbot.commands.eval as eval_command

    def no_rig(*a, **k):
        raise _Reached

    monkeypatch.setattr(eval_command, "open_rig_session", no_rig)
    monkeypatch.setattr("microbot.apps.rig_session.VirtualRigProcess", no_rig)
    fit = {"alpha": 1e-9, "beta": -1e-6, "field_gain": [1.0] * 8, "samples": 1000, "residual_rel": 0.33,
           "extra": {"latency_steps": 1.1}}
    cases = {"not json {": "not JSON", json.dumps({"moment": 1.0}): "no alpha, beta, field_gain, samples",
             json.dumps({**fit, "samples": 37, "residual_rel": 0.35}): "rests on 37 transitions, fewer than the 200",
             json.dumps({**fit, "residual_rel": 0.8}): "residual is 80% of the RMS speed, above the 50%",
             json.dumps({**fit, "extra": {"latency_steps": float("nan")}}): "not physical"}
    for k, (text, says) in enumerate(cases.items()):
        path, out = tmp_path / f"fit{k}.json", tmp_path / f"out{k}"
        path.write_text(text)
        code = cli_main(["eval", "zoo:chain_fast-s0", "--rig", "virtual", "--compensate", str(path), "--out",
                         str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and says in err[0] and not out.exists(), (says, err)
    path = tmp_path / "good.json"
    path.write_text(json.dumps(fit))
    with pytest.raises(_Reached):  # a fit that rests on enough: the rig is next
        cli_main(["eval", "zoo:chain_fast-s0", "--rig", "virtual", "--compensate", str(path), "--out",
                  str(tmp_path / "ok")])


class _SignalledRig:
    """A virtual rig that, while it starts, gets the signal a scheduler sends (a stand-in: no rig process)."""

    port, cameras, plant = "/dev/null", [], "realistic"
    started: list = []

    def __init__(self, args):
        self.closed = False
        self.started.append(self)
        os.kill(os.getpid(), signal.SIGTERM)  # the session's handler keeps it

    def clock(self):
        return None

    def close(self) -> None:
        self.closed = True


def test_a_signal_while_the_rig_opens_says_how_to_start_again(tmp_path, monkeypatch, capsys):
    """SIGTERM while the rig is being opened (the virtual rig starting): one line naming it, the coils at 0 A and
    the command that starts the run again into its folder (rig flags included), exit 143, the rig closed."""
    import microbot.apps.rig_session as rig_session

    env = type("Env", (), {"periods": 0, "homing_periods": 0, "keep_open": False, "close": lambda self: None,
                           "request_stop": lambda self, why: None})()
    monkeypatch.setattr(rig_session, "VirtualRigProcess", _SignalledRig)
    monkeypatch.setattr(rig_session, "open_rig", lambda *a, **k: env)
    run = tmp_path / "r"
    code = cli_main(["train", RECIPE, *TINY, "init_from=zoo:quickstart-s1", "--rig", "virtual", "--rig-clock",
                     "virtual", "--run-dir", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 143 and len(err) == 1, err
    assert "stopped by SIGTERM while the rig opened; the coils are at 0 A; nothing trained yet: start again with " \
           "microbot train rig/rig_stage4_fixed_distance" in err[0], err
    again = shlex.split(err[0].rsplit(" with ", 1)[1])
    assert again[-4:] == ["--rig", "virtual", "--run-dir", str(run)] and "init_from=zoo:quickstart-s1" in again
    assert [r.closed for r in _SignalledRig.started] == [True]


def test_a_sigterm_to_a_reproduction_in_a_rig_item_is_one_line_that_says_how_to_go_on(tmp_path, monkeypatch,
                                                                                       capsys):
    """``microbot reproduce`` stopped by SIGTERM in a rig item, on the rig (an evaluation's episode) and off it
    (loading the policy): one line naming the signal (and the coils at 0 A after the rig), how to go on (the same
    reproduction in its folder: finished items are kept), exit 143; the item is not recorded as done."""
    import microbot.apps.rig.compare as compare

    def stray(signum, frame):  # SIGTERM's default would end pytest itself
        raise AssertionError("SIGTERM reached no handler of the reproduction")

    previous = signal.signal(signal.SIGTERM, stray)
    try:
        for where, name in (("on the rig", "evaluate_on_rig"), ("off the rig", "load_policy")):
            real = getattr(compare, name)

            def signalled(*a, real=real, **k):
                os.kill(os.getpid(), signal.SIGTERM)
                return real(*a, **k)

            monkeypatch.setattr(compare, name, signalled)
            out = tmp_path / name
            code = cli_main(["reproduce", "--scale", "smoke", "--zoo", "--only", "rig_plants", "--out", str(out)])
            err = capsys.readouterr().err
            monkeypatch.setattr(compare, name, real)
            line = err.strip().splitlines()[-1]
            assert code == 143 and "Traceback" not in err, (where, err[-3000:])
            assert line.startswith("microbot reproduce: rig_plants: stopped by SIGTERM"), (where, line)
            assert ("the coils are at 0 A" in line) == (where == "on the rig"), (where, line)
            assert line.endswith(f"continue with microbot reproduce --scale smoke --only rig_plants --out {out} --zoo")
            assert not (out / "items" / "rig_plants.json").exists()
    finally:
        signal.signal(signal.SIGTERM, previous)


def _write(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else json.dumps(data))


def test_the_rig_comparison_checks_its_sysid_fit_before_the_rig(tmp_path, monkeypatch):
    """compare_seed and compensate_seed (``microbot reproduce --only rig_training``, benchmarks/plant_matrix.py): a
    fit from 37 transitions is refused with --compensate's own line, no rig opened for the compensated evaluation;
    the row and the table say so."""
    import microbot.apps.rig.compare as compare

    def no_rig(*a, **k):
        raise _Reached

    monkeypatch.setattr(compare, "open_rig_session", no_rig)
    um = {"n": 2, "mean": 90.0, "std": 1.0}
    evaluation = {"rig": {"clock": "virtual", "plant": "realistic"}, "final_true_um": um, "sim_same_targets_um": um,
                  "rig_periods": 80}
    fit = {"alpha": 1e-9, "beta": -1e-6, "field_gain": [1.0] * 8, "samples": 37, "residual_rel": 0.35,
           "extra": {"latency_steps": 1.1}}
    for out in (tmp_path / "alone", tmp_path / "all"):  # what measuring left: the rig's first episodes, sysid's fit
        _write(out / "sysid-s0" / "sysid.json", fit)
        _write(out / "sysid-s0" / "sysid.yaml", "randomize: {}\n")
    _write(tmp_path / "alone" / "before-s0" / "rig_eval.json", evaluation)
    _write(tmp_path / "all" / "rig-s0" / "rig_eval.json", {**evaluation, "before": evaluation, "after": evaluation})
    _write(tmp_path / "all" / "rig-s0" / "summary.json", {"rig": {"periods": 100, "homing_periods": 30, "episodes": 5},
                                                          "history": [{"learn_s": 1.0}], "wall_s": 9.0})
    _write(tmp_path / "all" / "sim-s0" / "checkpoints" / "final.pt", "")
    _write(tmp_path / "all" / "simeval-s0" / "rig_eval.json", evaluation)
    told = []
    rows = [compare.compensate_seed(tmp_path / "alone", 0, "zoo:chain_fast-s0", ["eval.n=2"], log=told.append),
            compare.compare_seed(tmp_path / "all", 0, "zoo:chain_fast-s0", ["eval.n=2"], log=told.append)]
    for row in rows:
        assert row["sysid_compensated_um"] is None, row
        assert "rests on 37 transitions, fewer than the 200" in row["compensation_refused"], row
    assert len(told) == 2 and all("compensated evaluation is skipped" in t for t in told), told
    assert not (tmp_path / "alone" / "comp-s0").exists() and not (tmp_path / "all" / "comp-s0").exists()
    assert "not compensated (sysid's fit refused)" in compare.table(rows[1:])


@pytest.mark.slow
def test_a_group_sigterm_in_every_phase_stops_cleanly_and_goes_on_as_printed(tmp_path):
    run = tmp_path / "r"
    # from a new user's policy: quickstart's 64 x 64 networks, not the rig recipe's (its shape is taken)
    first = ["microbot", "train", RECIPE, *TINY, "init_from=zoo:quickstart-s1", "ppo.critic_warmup_frames=1000",
             "--rig", "virtual", "--run-dir", str(run), "--quiet"]
    # 1. the evaluation of the starting policy, in its first homing
    p = start(first)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("rig: evaluating the starting policy"), "homing")
    assert len(helpers) >= 1  # the virtual rig
    again = check_stop(p, out, err, helpers, run, "before-evaluation")
    assert "--run-dir" in again and not (run / "checkpoints").exists()
    assert summarize([run / "rollouts" / "rig_before.mcap"]).complete

    # 2. the critic's warm-up (in the simulation), started again as printed
    p = start(again)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("critic warm-up: fitting"), "warm-up")
    resume = check_stop(p, out, err, helpers, run, "warm-up")
    assert resume[:4] == ["microbot", "train", "--resume", str(run)] and "warm-up" in err
    warm = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    assert warm["frames"] == 0 and warm["critic_warmup"]["stopped"] and warm["critic_warmup"]["frames"] < 1000

    # 3. training (its warm-up finished first), resumed as printed; Ctrl-C in its terminal (SIGINT to the group)
    p = start(resume)
    out, err, helpers = stop_group_at(p, lambda x: "critic warm-up: 1000/1000" in x, "training", signal.SIGINT)
    check_stop(p, out, err, helpers, run, "training", signal.SIGINT)
    state = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    assert state["critic_warmup"] == {"frames": 1000, "value_mse": state["critic_warmup"]["value_mse"]}
    assert not (run / "checkpoints" / "final.pt").exists()

    # 4. the evaluation after training; 5. --resume of the trained run: the evaluation alone
    frames, r, out = _after_evaluation_stopped_then_run(run, resume)
    assert r["before"]["policy"] == "zoo:quickstart-s1"
    assert r["after"]["mcap"] == "rollouts/rig_after.mcap" and f"log: {run / 'rollouts' / 'rig_after.mcap'}" in out
    assert len(summarize([run / "rollouts" / "rig_after.mcap"]).ended()) == 2  # replaced whole by this evaluation
    assert not list((run / "rollouts").glob("*.tmp"))
    assert list(checkpoint_config(load_checkpoint(run / "checkpoints" / "final.pt")).ppo.hidden) == [64, 64]
    assert (run / "distance_over_training.png").is_file()
    assert json.loads((run / "summary.json").read_text())["frames"] == frames == 40


def _after_evaluation_stopped_then_run(run: Path, resume: list[str], not_said: tuple[str, ...] = ()):
    """A trained rig run's evaluation after training stopped by a signal to the group (the run's final.pt kept, no
    rig_eval.json yet, rig_after.mcap closed whole; none of ``not_said`` printed), then ``resume`` again: the
    evaluation alone, before and after in rig_eval.json. Returns (the frames trained, rig_eval.json, stdout)."""
    p = start(resume)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("rig: evaluating the trained policy"), "after")
    assert check_stop(p, out, err, helpers, run, "after-evaluation") == resume
    assert not any(x in out + err for x in not_said), (out + err)[-3000:]
    assert (run / "checkpoints" / "final.pt").is_file() and not (run / "rig_eval.json").exists()
    assert summarize([run / "rollouts" / "rig_after.mcap"]).complete  # closed whole, as the one before
    frames = json.loads((run / "summary.json").read_text())["frames"]
    p = start(resume)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err[-3000:]
    assert "is trained" in out and "rig eval: before" in out, out
    r = json.loads((run / "rig_eval.json").read_text())
    assert r["before"]["n"] == 2 and r["after"]["n"] == 2
    return frames, r, out


# rig/rig_offpolicy (TD3+BC) at a test's size: one 5-step episode per batch, a prior of 40 transitions, pretraining
# long enough to be stopped in (each step is ~10 ms), a checkpoint every batch (what training's stop is timed by)
OFF_TINY = ["stage.max_steps=5", "offpolicy.steps_per_batch=5", "offpolicy.total_frames=30",
            "offpolicy.prior_frames=40", "offpolicy.prior_worlds=2", "offpolicy.critic_pretrain_steps=400",
            "offpolicy.batch_size=16", "offpolicy.critic_hidden=[32,32]", "offpolicy.actor_start_frames=10",
            "log.checkpoint_every=1", "eval.n=2", "eval.steps=5", "log.tensorboard=false", "seed=0"]


def _frames_reach(run: Path, frames: int, timeout: float = 240.0) -> bool:
    """Wait until the run's latest.pt (written every batch) holds at least ``frames`` frames."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        path = run / "checkpoints" / "latest.pt"  # replaced whole (a rename): never read half-written
        if path.is_file() and load_checkpoint(path)["state"]["frames"] >= frames:
            return True
        time.sleep(0.2)
    raise AssertionError(f"{run}: latest.pt did not reach {frames} frames in {timeout:.0f} s")


@pytest.mark.slow
def test_an_off_policy_rig_run_stops_cleanly_in_every_phase_and_goes_on_as_printed(tmp_path):
    """``rig/rig_offpolicy`` stopped by a signal to its whole group in each phase (the starting policy's evaluation
    on the rig, the critics' pretraining on the prior in the simulation, the rig's training episodes, the evaluation
    after training) ends as the PPO run does, and each printed command goes on from where it stopped; the last one
    finishes: the pretraining whole, every frame trained once, the evaluations before and after in rig_eval.json."""
    run = tmp_path / "r"
    first = ["microbot", "train", "rig/rig_offpolicy", *OFF_TINY, "--rig", "virtual", "--run-dir", str(run),
             "--quiet"]
    # 1. the evaluation of the starting policy (zoo:chain_fast-s0, the recipe's) on the rig: nothing trained yet
    p = start(first)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("rig: evaluating the starting policy"), "homing")
    assert len(helpers) >= 1  # the virtual rig
    again = check_stop(p, out, err, helpers, run, "before-evaluation")
    assert "--run-dir" in again and "offpolicy.critic_hidden=[32,32]" in again and not (run / "checkpoints").exists()
    assert summarize([run / "rollouts" / "rig_before.mcap"]).complete

    # 2. the critics' pretraining on the prior (in the simulation), started again as printed: it stops at once
    p = start(again)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("prior: pretraining the critics"), "pretraining")
    resume = check_stop(p, out, err, helpers, run, "pretraining")
    assert resume[:4] == ["microbot", "train", "--resume", str(run)] and "(in the critics' pretraining)" in err, err
    assert "prior: critics pretrained" not in out, out
    state = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    pre = state["critic_pretrain"]
    assert state["frames"] == 0 and pre["stopped"] and pre["steps"] < 400, pre
    assert state["rig"]["before"]["n"] == 2  # the evaluation before, kept for rig_eval.json

    # 3. the rig's training episodes (the pretraining finished first), resumed as printed; Ctrl-C in its terminal
    p = start(resume)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("prior: critics pretrained, 400 steps")
                                       and _frames_reach(run, 10), "training", signal.SIGINT)
    check_stop(p, out, err, helpers, run, "training", signal.SIGINT)
    assert f"pretraining the critics, {400 - pre['steps']} steps" in out, out  # the rest, not all again
    state = load_checkpoint(run / "checkpoints" / "latest.pt")["state"]
    assert state["critic_pretrain"]["steps"] == 400 and "stopped" not in state["critic_pretrain"]
    assert 10 <= state["frames"] < 30 and state["rig"]["episodes"] == state["frames"] // 5, state["rig"]
    replay = torch.load(run / "checkpoints" / "replay.pt", map_location="cpu", weights_only=True)
    assert replay["frames"] == state["frames"]  # the rig's transitions, kept for the resume
    assert not (run / "checkpoints" / "final.pt").exists()

    # 4. the evaluation after training (the replay buffer taken back: no refill from the policy, no pretraining
    # again); 5. --resume of the trained run: the evaluation alone
    _, r, _ = _after_evaluation_stopped_then_run(run, resume, not_said=("refills from the policy",
                                                                          "pretraining the critics"))
    assert r["before"]["policy"] == "zoo:chain_fast-s0"
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 30 and [h["frames"] for h in s["history"]] == [5, 10, 15, 20, 25, 30]
    assert s["rig"]["episodes"] == 6 and s["critic_pretrain"]["steps"] == 400
    assert checkpoint_config(load_checkpoint(run / "checkpoints" / "final.pt")).algo == "td3bc"


@pytest.mark.slow
def test_a_signal_after_the_rig_evaluation_keeps_it_and_says_how_to_evaluate_in_the_simulation(tmp_path):
    """After the rig's evaluation the command evaluates in the simulation: a signal to the group as the rig closes
    (just after ``rig eval:``) or in that evaluation ends with one line naming it, the training and the rig's
    evaluation kept (rig_eval.json), and the ``microbot eval RUN`` that evaluates it; exit 143 or 130."""
    tiny = [*TINY, "init_from=zoo:quickstart-s1", "rig.eval_before=false", "ppo.critic_warmup_frames=20"]
    for sig, ready, says in ((signal.SIGTERM, lambda run, x: x.startswith("rig eval: after"), "as the rig closed; "
                              "the coils are at 0 A; the training and its evaluation on the rig are kept in {run}; "
                              "evaluate it in the simulation with microbot eval {run}"),
                             (signal.SIGINT, lambda run, x: x.startswith(f"evaluating {run} in the simulation"),
                              "in the evaluation in the simulation after training; the training and its evaluation "
                              "on the rig are kept; evaluate it with microbot eval {run}")):
        run = tmp_path / signal.Signals(sig).name
        p = start(["microbot", "train", RECIPE, *tiny, "--rig", "virtual", "--rig-clock", "virtual", "--run-dir",
                   str(run), "--quiet"])
        out, err, helpers = stop_group_at(p, lambda x, run=run, ready=ready: ready(run, x), str(run), sig)
        closing = sig == signal.SIGTERM  # the rig still open: its line says the coils are at 0 A
        assert check_stop(p, out, err, helpers, run, str(run), sig, rig=closing, flags=False) == \
            ["microbot", "eval", str(run)]
        assert f"stopped by {signal.Signals(sig).name} {says.format(run=run)}" in err, err
        assert json.loads((run / "rig_eval.json").read_text())["after"]["n"] == 2
        assert (run / "checkpoints" / "final.pt").is_file() and not (run / "eval.json").exists()
