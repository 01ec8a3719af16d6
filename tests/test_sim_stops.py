"""A signal to a training in the simulation stops it cleanly in every phase, as on the rig (tests/test_rig_stops.py):
the PPO critic's warm-up (``ppo.critic_warmup_frames`` with ``init_from``), the off-policy prior's collection and the
critics' pretraining on it (``algo=td3bc``), the loop, and the evaluation ``microbot train`` runs after training.
Each ends with one line naming the signal (and the phase), exit 130 or 143, no traceback; a phase before the loop
leaves a ``latest.pt`` whose ``--resume``, run here as printed, takes only the rest; a signal once the last batch is
trained, or in the evaluation after it, keeps the training and prints the ``microbot eval`` that evaluates it, run
here as printed too."""
from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import pytest

from microbot.runs import load_checkpoint
from tests.group_signals import check_stop, start, stop_group_at

# rig/sim_retrain (a zoo policy, its fresh critic fitted first) at a test's size; a warm-up too long to end here, so
# a signal at its first progress line (~5 s in) stops it part-way
WARM = ["env.num_worlds=4", "stage.max_steps=5", "ppo.rollout_steps=10", "ppo.minibatch_size=10", "ppo.epochs=1",
        "ppo.total_frames=40", "ppo.critic_warmup_frames=100000", "eval.n=2", "eval.steps=5", "log.tensorboard=false"]
SIM = ["env.field_model=paper_centre", "env.num_worlds=4", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
       "ppo.epochs=1", "ppo.total_frames=32", "eval.n=2", "eval.heatmap=false", "eval.steps=3", "log.tensorboard=false"]
# TD3+BC from a zoo policy: a prior of 64 transitions in 8 batches, 400 pretraining steps (a few ms each)
OFF = ["env.field_model=paper_centre", "env.num_worlds=4", "eval.n=2", "eval.heatmap=false", "eval.steps=3",
       "log.tensorboard=false", "algo=td3bc", "init_from=zoo:quickstart-s0", "offpolicy.steps_per_batch=4",
       "offpolicy.total_frames=48", "offpolicy.batch_size=8", "offpolicy.buffer_size=512",
       "offpolicy.critic_hidden=[16,16]", "offpolicy.prior_frames=64", "offpolicy.prior_worlds=2",
       "offpolicy.critic_pretrain_steps=400"]


def _state(run) -> dict:
    return load_checkpoint(run / "checkpoints" / "latest.pt")["state"]


@pytest.mark.slow
def test_a_signal_in_the_critics_warm_up_keeps_what_it_fitted_and_the_resume_takes_the_rest(tmp_path):
    run = tmp_path / "r"
    # 1. Ctrl-C (SIGINT to the group) in the warm-up, after some of its batches
    p = start(["microbot", "train", "rig/sim_retrain", *WARM, "--run-dir", str(run), "--quiet"])
    out, err, helpers = stop_group_at(p, lambda x: re.match(r"critic warm-up: \d+/100000 frames", x), "warm-up",
                                      signal.SIGINT)
    resume = check_stop(p, out, err, helpers, run, "warm-up", signal.SIGINT, rig=False)
    assert resume == ["microbot", "train", "--resume", str(run)], resume
    assert f"stopped by SIGINT after 0 frames (in the critic's warm-up); continue with microbot train --resume " \
           f"{run}" in err, err
    fitted = int(re.search(r"critic warm-up: (\d+)/", out).group(1))
    warm = _state(run)["critic_warmup"]
    assert warm["stopped"] and fitted <= warm["frames"] < 100000 and _state(run)["frames"] == 0, warm
    assert json.loads((run / "summary.json").read_text())["interrupted"]
    assert not (run / "checkpoints" / "final.pt").exists()

    # 2. resumed as printed: the warm-up goes on with the rest; a scheduler's SIGTERM there stops it again
    p = start(resume)
    rest = f"critic warm-up: fitting a fresh critic to the policy ({100000 - warm['frames']} frames, 4 worlds)"
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("critic warm-up: fitting"), "resumed warm-up")
    assert rest in out, out
    assert check_stop(p, out, err, helpers, run, "resumed warm-up", rig=False) == resume
    again = _state(run)["critic_warmup"]
    assert again["stopped"] and warm["frames"] <= again["frames"] < 100000, again


@pytest.mark.slow
def test_a_signal_in_the_evaluation_after_training_keeps_the_training_and_says_how_to_evaluate(tmp_path,
                                                                                              monkeypatch):
    monkeypatch.setenv("MICROBOT_LOGS", str(tmp_path / "logs"))  # where the printed `microbot eval` writes
    run = tmp_path / "r"
    p = start(["microbot", "train", "quickstart", *SIM, "--run-dir", str(run), "--quiet"])
    out, err, helpers = stop_group_at(p, lambda x: x.startswith(f"evaluating {run} ..."), "evaluation",
                                      signal.SIGINT)
    evaluate = check_stop(p, out, err, helpers, run, "evaluation", signal.SIGINT, rig=False)
    assert evaluate == ["microbot", "eval", str(run)], evaluate
    assert "stopped by SIGINT in the evaluation after training; the training is kept; evaluate it with" in err
    assert (run / "checkpoints" / "final.pt").is_file() and not (run / "eval.json").exists()
    assert not json.loads((run / "summary.json").read_text())["interrupted"]

    p = start(evaluate)  # as printed: into a new folder
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err[-3000:]
    folder = Path(out.splitlines()[0].removeprefix("out: "))
    assert folder.parent == tmp_path / "logs" and json.loads((folder / "eval.json").read_text())["n"] == 2


@pytest.mark.slow
def test_a_signal_in_the_off_policy_prior_or_pretraining_stops_there_and_the_resume_takes_the_rest(tmp_path):
    run = tmp_path / "r"
    # 1. SIGTERM in the prior's collection: no pretraining step taken
    p = start(["microbot", "train", "quickstart", *OFF, "--run-dir", str(run), "--quiet"])
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("prior: 64 transitions"), "prior")
    resume = check_stop(p, out, err, helpers, run, "prior", rig=False)
    assert resume == ["microbot", "train", "--resume", str(run)] and "(in the critics' pretraining)" in err, err
    assert "pretraining the critics" not in out, out
    pre = _state(run)["critic_pretrain"]
    assert pre["steps"] == 0 and pre["stopped"] and _state(run)["frames"] == 0, pre

    # 2. resumed as printed (the prior refilled, all 400 steps to take); Ctrl-C in the pretraining stops it at once
    p = start(resume)
    out, err, helpers = stop_group_at(p, lambda x: x.startswith("prior: pretraining the critics, 400 steps"),
                                      "pretraining", signal.SIGINT)
    assert check_stop(p, out, err, helpers, run, "pretraining", signal.SIGINT, rig=False) == resume
    assert "(in the critics' pretraining)" in err and "prior: critics pretrained" not in out, out
    pre = _state(run)["critic_pretrain"]
    assert pre["stopped"] and pre["steps"] < 400 and _state(run)["frames"] == 0, pre

    # 3. resumed as printed: the rest of the pretraining, then training to the end and the evaluation
    p = start(resume)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err[-3000:]
    assert f"prior: pretraining the critics, {400 - pre['steps']} steps" in out, out
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 48 and s["critic_pretrain"]["steps"] == 400 and "stopped" not in s["critic_pretrain"]
    assert (run / "checkpoints" / "final.pt").is_file() and (run / "eval.json").is_file()


def test_a_signal_as_the_finished_training_closes_its_files_keeps_it_and_says_how_to_evaluate(tmp_path,
                                                                                             monkeypatch):
    """A signal after the last batch (here while the run's files close) is not lost: the training is finished and
    kept (final.pt), and the stop says so, with the evaluation that did not start."""
    import microbot.apps.training.train as app
    from microbot.recipes import load_recipe

    real = app.close_all

    def signalled(closers, quiet):
        os.kill(os.getpid(), signal.SIGTERM)  # training's own handler takes it
        return real(closers, quiet)

    def stray(signum, frame):  # SIGTERM's default would end pytest itself
        raise AssertionError("SIGTERM reached no handler of training")

    monkeypatch.setattr(app, "close_all", signalled)
    previous = signal.signal(signal.SIGTERM, stray)
    run = tmp_path / "r"
    try:
        with pytest.raises(app.Interrupted) as e:
            app.train(load_recipe("quickstart", SIM), run=run, progress=False)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert str(e.value) == f"stopped by SIGTERM as the finished training closed its files; it is kept " \
                           f"(checkpoints/final.pt); evaluate it with microbot eval {run}" and e.value.signum == 15
    assert (run / "checkpoints" / "final.pt").is_file()
    assert not json.loads((run / "summary.json").read_text())["interrupted"]
