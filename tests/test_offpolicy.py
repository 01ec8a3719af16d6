"""The off-policy learners (``algo: sac | td3 | td3bc | crossq | redq``): a tiny run of each on the CPU trains the
project's one actor, which every loader takes (``load_policy``, ``microbot eval``, the zoo); a run checkpoints, stops
on SIGTERM with its replay buffer and resumes with every frame counted once; n-step transitions are summed and ended
right; a bad ``algo`` is one line naming the key; the prior buffer, the critics' pretraining and TD3+BC's cloning
term do what they say."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.training.learners import train
from microbot.apps.training.offpolicy import REPLAY_FILE, Learner
from microbot.apps.training.train import train as train_ppo
from microbot.commands import main as cli
from microbot.control.offpolicy import make_qvalue
from microbot.control.ppo import make_actor
from microbot.errors import ConfigError
from microbot.recipes import load_recipe
from microbot.runs import load_checkpoint, load_policy
from microbot.task import memory

TINY = ["env.field_model=paper_centre", "env.num_worlds=4", "eval.n=4", "eval.heatmap=false", "eval.steps=3",
        "log.tensorboard=false", "log.checkpoint_every=1", "log.mcap_every=1", "offpolicy.steps_per_batch=4",
        "offpolicy.total_frames=48", "offpolicy.init_random_frames=16", "offpolicy.batch_size=8",
        "offpolicy.buffer_size=512", "offpolicy.critic_hidden=[16,16]", "ppo.hidden=[16,16]"]


def tiny(algo: str, *more: str):
    return load_recipe("quickstart", [*TINY, f"algo={algo}", *more])


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    return train(tiny("sac"), run=tmp_path_factory.mktemp("sac"), progress=False)


def test_a_sac_run_writes_what_a_ppo_run_writes(sac_run):
    for rel in ("config.yaml", "summary.json", "checkpoints/final.pt", "checkpoints/latest.pt", "rollouts/train.mcap"):
        assert (sac_run / rel).is_file(), rel
    s = json.loads((sac_run / "summary.json").read_text())
    assert s["frames"] == 48 and len(s["history"]) == 3 and not s["interrupted"]
    # learning starts once the 16 random frames are in (they count too): one gradient step per frame (utd 1)
    assert [h["grad_steps"] for h in s["history"]] == [16, 32, 48]
    assert all(h["loss_qvalue"] == h["loss_qvalue"] for h in s["history"])
    assert not (sac_run / "checkpoints" / REPLAY_FILE).exists()  # only a stop by a signal writes the buffer


def test_the_sac_actor_is_the_ppo_actor_and_every_loader_takes_it(sac_run, tmp_path):
    ck = load_checkpoint(sac_run)
    cfg = load_recipe(sac_run / "config.yaml")
    fresh = make_actor(cfg.ppo, "cpu", cfg.env.obs.width)
    assert set(ck["actor"]) == set(fresh.state_dict())  # the same module and layout
    assert any(not torch.equal(ck["actor"][k], v) for k, v in fresh.state_dict().items())  # trained
    policy = load_policy(sac_run)
    obs = torch.rand(5, cfg.env.obs.width) * 2 - 1
    fresh.load_state_dict(ck["actor"])
    mean = fresh.module[0](TensorDict({"observation": obs}, [5]))["loc"].tanh()
    assert torch.allclose(policy.make(_PlainEnv())(TensorDict({"observation": obs}, [5]))["action"], mean)
    r = evaluate(sac_run, out=tmp_path / "eval", figures=False)  # what `microbot eval RUN` runs
    assert r["n"] == 4 and r["final_distance_um_mean"] > 0


class _PlainEnv:
    """An env stand-in with no observation built yet (``load_policy``'s ``make`` then trusts the policy's width)."""

    observation_spec: dict = {}


def test_the_zoo_takes_an_off_policy_run(sac_run, tmp_path):
    from microbot.apps.zoo import add

    entry = add(sac_run, "sac-tiny", into=tmp_path, n=2, device="cpu", log=lambda _: None)
    card = json.loads((entry / "card.json").read_text())
    assert card["eval"]["n"] == 2 and card["training"]["frames"] == 48
    assert load_policy(entry).config.algo == "sac"


@pytest.mark.parametrize("algo", ["td3", "td3bc", "crossq", "redq"])
def test_every_learner_trains_the_same_actor(algo, tmp_path):
    run = train(tiny(algo, "log.mcap=false", "offpolicy.policy_delay=2", "offpolicy.num_critics=3"),
                run=tmp_path / algo, progress=False)
    ck = load_checkpoint(run)
    cfg = load_recipe(run / "config.yaml")
    torch.manual_seed(cfg.seed)
    fresh = make_actor(cfg.ppo, "cpu", cfg.env.obs.width).state_dict()
    net = [k for k in fresh if "log_std" not in k]
    assert any(not torch.equal(ck["actor"][k], fresh[k]) for k in net)
    log_std = next(k for k in fresh if "log_std" in k)
    if algo in ("td3", "td3bc"):  # TD3 explores with added noise: the actor's own std is not trained
        assert torch.equal(ck["actor"][log_std], fresh[log_std])
    s = json.loads((run / "summary.json").read_text())
    assert s["history"][-1]["grad_steps"] == 48 and s["frames"] == 48
    load_policy(run)


def test_the_actor_waits_for_its_start_frames_and_learns_at_its_own_rate(tmp_path):
    """``actor_start_frames``: the critics learn the collected data first, the actor stays as it started (here for
    the whole run); ``actor_lr`` sets the actor's Adam group apart from the critics'."""
    run = train(tiny("td3", "log.mcap=false", "offpolicy.actor_start_frames=48"), run=tmp_path / "r", progress=False)
    cfg = load_recipe(run / "config.yaml")
    torch.manual_seed(cfg.seed)
    fresh = make_actor(cfg.ppo, "cpu", cfg.env.obs.width).state_dict()
    ck = load_checkpoint(run)
    assert all(torch.equal(ck["actor"][k], v) for k, v in fresh.items())
    last = json.loads((run / "summary.json").read_text())["history"][-1]
    assert last["grad_steps"] == 48 and math.isfinite(last["loss_qvalue"]) and last["loss_actor"] is None
    rates = {g["name"]: g["lr"] for g in Learner(tiny("td3", "offpolicy.actor_lr=1e-5"), torch.device("cpu"))
             .optim.param_groups}
    assert rates == {"actor": 1e-5, "critic": 1e-3}


def test_sigterm_keeps_the_buffer_and_resume_counts_every_frame_once(tmp_path):
    run = tmp_path / "r"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "microbot", "train", "quickstart", *TINY, "algo=sac",
                          "offpolicy.total_frames=1000000", "--run-dir", str(run), "--quiet", "--no-eval"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not _has_learned(run):
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read() if p.poll() is not None else ""
            time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=300)
    finally:
        p.kill()
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "--resume" in err and "Traceback" not in err
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    frames, grads = ck["state"]["frames"], ck["state"]["grad_steps"]
    saved = torch.load(run / "checkpoints" / REPLAY_FILE, weights_only=True)
    assert saved["frames"] == frames and saved["buffer"]["_storage"]["_len"] == min(frames, 512)
    cfg = tiny("sac", f"offpolicy.total_frames={frames + 32}")
    train(cfg, run=run, resume=True, progress=False)
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == frames + 32 and not s["interrupted"] and (run / "checkpoints" / "final.pt").is_file()
    assert s["history"][-1]["grad_steps"] == grads + 32  # no second round of random frames, no lost step
    assert [h["frames"] for h in s["history"]] == [4 * 4 * (k + 1) for k in range(len(s["history"]))]
    assert not (run / "checkpoints" / REPLAY_FILE).exists()  # read back on resume, then removed


def _has_learned(run) -> bool:
    path = run / "checkpoints" / "latest.pt"
    try:
        return path.is_file() and load_checkpoint(path)["state"]["grad_steps"] > 0
    except Exception:  # being replaced
        return False


def test_resume_with_another_algorithm_is_refused(sac_run, capsys):
    with pytest.raises(ConfigError, match="algo: --resume .* trained with sac"):
        train(tiny("ppo"), run=sac_run, resume=True, progress=False)


def test_n_step_transitions_sum_rewards_and_stop_at_an_roi_exit():
    gamma = 0.5
    learner = Learner(tiny("sac", "offpolicy.n_step=3", f"offpolicy.gamma={gamma}"), torch.device("cpu"))
    T = 6
    terminated = torch.zeros(1, T, 1, dtype=torch.bool)
    terminated[0, 3] = True  # the MR leaves the ROI at step 3
    batch = TensorDict({
        "observation": torch.arange(T, dtype=torch.float32).reshape(1, T, 1).expand(1, T, 9).clone(),
        "action": torch.zeros(1, T, 8),
        ("next", "observation"): torch.arange(1, T + 1, dtype=torch.float32).reshape(1, T, 1).expand(1, T, 9).clone(),
        ("next", "reward"): torch.arange(1, T + 1, dtype=torch.float32).reshape(1, T, 1),
        ("next", "done"): terminated.clone(), ("next", "terminated"): terminated.clone(),
        ("next", "truncated"): torch.zeros(1, T, 1, dtype=torch.bool)}, [1, T])
    n = learner.add(batch)  # the transform keeps the last 3 steps until it sees what follows them
    data = learner.buffer[:n]
    row = {int(s): data[i] for i, s in enumerate(data["observation"][:, 0])}
    assert sorted(row) == [0, 1, 2]
    assert float(row[0]["next", "reward"]) == 1 + gamma * 2 + gamma**2 * 3 and int(row[0]["steps_to_next_obs"]) == 3
    assert not bool(row[0]["next", "terminated"]) and float(row[0]["next", "observation"][0]) == 3
    # the windows from steps 1 and 2 end at the exit (step 3): they are not bootstrapped
    assert float(row[1]["next", "reward"]) == 2 + gamma * 3 + gamma**2 * 4
    assert bool(row[1]["next", "terminated"]) and float(row[1]["next", "observation"][0]) == 4
    assert float(row[2]["next", "reward"]) == 3 + gamma * 4 and int(row[2]["steps_to_next_obs"]) == 2
    assert bool(row[2]["next", "terminated"])


def test_a_bad_algo_is_one_line_naming_the_key(capsys):
    with pytest.raises(ConfigError, match=r"algo must be one of ppo, sac, td3, td3bc, crossq, redq, got 'dqn'"):
        load_recipe("quickstart", ["algo=dqn"])
    assert cli(["train", "quickstart", "algo=dqn", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "algo must be one of" in err and "\n" not in err and "Traceback" not in err
    with pytest.raises(ConfigError, match="offpolicy.utd must be > 0"):
        load_recipe("quickstart", ["offpolicy.utd=0"])


def test_ppo_s_own_loop_refuses_an_off_policy_recipe(tmp_path):
    with pytest.raises(ConfigError, match="algo: sac trains through microbot.apps.training.learners.train"):
        train_ppo(tiny("sac"), run=tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()


def test_random_currents_are_refused_on_the_rig_before_anything_is_written(tmp_path):
    """An off-policy learner trains on the rig from its starting policy: ``init_random_frames`` would drive the
    coils with uniform random currents first (checked before the rig's session is touched: any object stands for
    it here)."""
    cfg = load_recipe("rig/rig_offpolicy", ["offpolicy.init_random_frames=100"])
    with pytest.raises(ConfigError, match="offpolicy.init_random_frames .100. would drive the rig"):
        train(cfg, run=tmp_path / "r", progress=False, rig=object())
    assert not (tmp_path / "r").exists()
    with pytest.raises(ConfigError, match="offpolicy.steps_per_batch .30. must be a multiple of stage.max_steps"):
        train(load_recipe("rig/rig_offpolicy", ["offpolicy.steps_per_batch=30"]), run=tmp_path / "r", rig=object())


def _transitions(n: int, reward: float) -> TensorDict:
    """``n`` one-step transitions of one world whose reward is ``reward`` (a mark of where they came from)."""
    return TensorDict({"observation": torch.zeros(1, n, 9), "action": torch.zeros(1, n, 8),
                       ("next", "observation"): torch.zeros(1, n, 9), ("next", "reward"): torch.full((1, n, 1), reward),
                       ("next", "done"): torch.zeros(1, n, 1, dtype=torch.bool),
                       ("next", "terminated"): torch.zeros(1, n, 1, dtype=torch.bool),
                       ("next", "truncated"): torch.zeros(1, n, 1, dtype=torch.bool)}, [1, n])


PRIOR = ["init_from=zoo:quickstart-s0", "offpolicy.prior_frames=64", "offpolicy.batch_size=40"]


def test_a_minibatch_takes_its_prior_fraction_from_the_prior_buffer():
    """RLPD's symmetric sampling: ``prior_fraction`` of every minibatch from the starting policy's simulated
    transitions, the rest from the collected ones; all from the prior while nothing is collected yet."""
    learner = Learner(tiny("td3bc", *PRIOR, "offpolicy.prior_fraction=0.25"), torch.device("cpu"))
    assert learner.add(_transitions(64, 1.0), prior=True) == 64
    assert bool((learner.sample()["next", "reward"] == 1).all())  # nothing collected yet
    learner.add(_transitions(64, 0.0))
    for _ in range(3):
        sample = learner.sample()
        assert sample.numel() == 40 and int((sample["next", "reward"] == 1).sum()) == 10
    assert len(learner.buffer) == 64 and len(learner.prior) == 64  # each kept apart


def test_the_critics_pretrain_on_the_prior_with_the_actor_held(tmp_path):
    """``critic_pretrain_steps`` move the critics (their loss falls on a fixed reward) and leave the actor as it
    started; the critics are layer-normed with ``critic_layer_norm``."""
    cfg = tiny("td3bc", *PRIOR, "offpolicy.critic_layer_norm=true", "offpolicy.critic_pretrain_steps=1",
               "offpolicy.gamma=0.5")
    norms = [m for m in make_qvalue(cfg.offpolicy, "td3bc", "cpu", 9).modules() if isinstance(m, torch.nn.LayerNorm)]
    assert len(norms) == len(cfg.offpolicy.critic_hidden)
    learner = Learner(cfg, torch.device("cpu"))
    learner.add(_transitions(64, 1.0), prior=True)
    actor = {k: v.clone() for k, v in learner.actor.state_dict().items()}
    first = learner.pretrain_critic(1)
    last = learner.pretrain_critic(300)
    assert last < first / 10
    assert all(torch.equal(v, learner.actor.state_dict()[k]) for k, v in actor.items())
    with pytest.raises(ValueError, match="critic_pretrain_steps needs prior_frames"):
        tiny("td3bc", "offpolicy.critic_pretrain_steps=5")
    with pytest.raises(ValueError, match="offpolicy.prior_frames are the starting policy's transitions"):
        tiny("td3bc", "offpolicy.prior_frames=64")


def test_td3bc_with_a_strong_cloning_term_stays_near_the_data_s_actions():
    """TD3+BC's actor loss holds the actor to the buffer's actions, by ``bc_alpha`` against the critic: with a small
    alpha the actions it learns are the data's (here all -0.5), with a large one the critic moves them away."""
    def action_after(alpha: float) -> torch.Tensor:
        torch.manual_seed(0)
        learner = Learner(tiny("td3bc", *PRIOR, f"offpolicy.bc_alpha={alpha}", "offpolicy.policy_delay=1"),
                          torch.device("cpu"))
        data = _transitions(64, 0.0)
        data["observation"] = torch.randn(1, 64, 9)
        data["action"] = torch.full((1, 64, 8), -0.5)
        learner.add(data, prior=True)
        learner.learn(300, 0)
        with torch.no_grad():
            return learner.trained(TensorDict({"observation": data["observation"][0]}, [64]))["loc"].tanh()

    held, free = (float((action_after(alpha) + 0.5).abs().mean()) for alpha in (1e-3, 1e3))
    assert held < 0.06 and free > 3 * held


def test_an_anchored_actor_stays_at_its_starting_weights():
    """``actor_anchor`` (L2-SP): the actor's loss adds the squared distance of its weights from where they started,
    so a critic that would move it far (a large ``bc_alpha``) moves it little; a resume keeps the run's own start."""
    def drift(anchor: float) -> tuple[float, Learner]:
        torch.manual_seed(0)
        learner = Learner(tiny("td3bc", *PRIOR, "offpolicy.bc_alpha=1000", "offpolicy.policy_delay=1",
                               f"offpolicy.actor_anchor={anchor}"), torch.device("cpu"))
        learner.set_anchor()
        start = [w.detach().clone() for w, _ in learner.anchor]
        data = _transitions(64, 0.0)
        data["observation"] = torch.randn(1, 64, 9)
        learner.add(data, prior=True)
        learner.learn(200, 0)
        moved = sum(float((w - w0).norm()) for (w, _), w0 in zip(learner.anchor, start, strict=True))
        return moved, learner

    free, _ = drift(0.0)
    held, learner = drift(1e4)
    assert held < free / 5
    saved = learner.state_dict()["anchor"]
    assert all(torch.equal(a, b) for a, (_, b) in zip(saved, learner.anchor, strict=True))


def test_the_memory_estimate_counts_the_replay_buffer():
    small, big = (memory.estimate(tiny("sac", f"offpolicy.buffer_size={n}"), "cpu") for n in (1000, 1_001_000))
    assert big.parts["replay buffer"] - small.parts["replay buffer"] == 1_000_000 * memory.transition_bytes(9)
    assert "replay buffer" not in memory.estimate(tiny("ppo"), "cpu").parts
    prior = memory.estimate(tiny("td3bc", "offpolicy.buffer_size=1000", *PRIOR), "cpu")
    assert prior.parts["replay buffer"] - small.parts["replay buffer"] == 64 * memory.transition_bytes(9)


def test_threads_hold_while_training_and_are_restored(tmp_path, monkeypatch):
    import microbot.apps.training.offpolicy as app

    seen, real = [], app.Learner.learn

    def learn(self, steps, first, critic_only=False):
        seen.append(torch.get_num_threads())
        return real(self, steps, first, critic_only)

    monkeypatch.setattr(app.Learner, "learn", learn)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        train(tiny("sac", "threads=1", "log.mcap=false"), run=tmp_path / "r", progress=False)
        assert seen and set(seen) == {1} and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ConfigError, match="threads must be >= 0"):
        tiny("sac", "threads=-1")


def test_a_state_dependent_std_trains_beside_the_saved_actor(tmp_path):
    run = train(tiny("crossq", "offpolicy.state_std=true", "log.mcap=false"), run=tmp_path / "r", progress=False)
    ck = load_checkpoint(run)
    cfg = load_recipe(run / "config.yaml")
    fresh = make_actor(cfg.ppo, "cpu", cfg.env.obs.width).state_dict()
    assert set(ck["actor"]) == set(fresh)  # the saved actor: PPO's layout, no std network
    assert any("std_net" in k for k in ck["learner"])  # the std network is the learner's
    log_std = next(k for k in fresh if "log_std" in k)
    assert not torch.equal(ck["actor"][log_std], fresh[log_std])  # it holds the learned std's mean
    load_policy(run)
    with pytest.raises(ConfigError, match="offpolicy.state_std is for the entropy learners"):
        tiny("td3", "offpolicy.state_std=true")


def test_a_stop_ends_the_prior_and_the_pretraining_at_once_and_a_resume_takes_the_rest():
    """``stop()`` true (a signal on the rig) ends the prior's collection after its batch and the critics'
    pretraining after its step, marked ``stopped`` with the steps taken; a resume's ``_prior`` takes the rest (all
    of them after a stop in the collection), one of a whole pretraining none; the pretraining tells it starts."""
    from microbot.apps.training.offpolicy import _prior
    from microbot.apps.training.train import Interrupted, raise_if_stopped

    cfg = tiny("td3bc", *PRIOR, "offpolicy.prior_worlds=2", "offpolicy.critic_pretrain_steps=30")
    cpu = torch.device("cpu")
    learner, told, state = Learner(cfg, cpu), [], {}
    taken = []
    real = learner.pretrain_critic
    learner.pretrain_critic = lambda n: taken.append(n) or real(n)
    _prior(cfg, learner, cpu, state, fresh=True, report=told.append, stop=lambda: True)  # in the collection
    assert len(learner.prior) == 2 * cfg.offpolicy.steps_per_batch and not taken  # one batch, no step
    assert state["critic_pretrain"]["steps"] == 0 and state["critic_pretrain"]["stopped"]
    older = {}  # a resume of a run from before pretraining was marked: none taken, nothing marked
    _prior(cfg, Learner(cfg, cpu), cpu, older, fresh=False, stop=lambda: True)
    assert older == {}
    with pytest.raises(Interrupted, match=r"after 0 frames \(in the critics' pretraining\)"):
        raise_if_stopped({**state, "frames": 0}, Path("r"), signal.SIGTERM, None)
    _prior(cfg, learner, cpu, state, fresh=False, report=told.append, stop=lambda: len(taken) >= 10)
    assert len(taken) == 10 and state["critic_pretrain"]["steps"] == 10 and state["critic_pretrain"]["stopped"]
    assert told[-1] == "prior: pretraining the critics, 30 steps (the starting actor held; no rig time)"
    _prior(cfg, learner, cpu, state, fresh=False, report=told.append)
    assert len(taken) == 30 and "stopped" not in state["critic_pretrain"] and state["critic_pretrain"]["steps"] == 30
    assert told[-2].endswith("20 steps (the starting actor held; no rig time)")
    assert told[-1].startswith("prior: critics pretrained, 30 steps, loss ")
    _prior(cfg, learner, cpu, state, fresh=False, report=told.append)  # whole: none again
    assert len(taken) == 30 and math.isfinite(state["critic_pretrain"]["loss_qvalue"])


@pytest.mark.parametrize("recipe", ["quickstart", "rig/rig_offpolicy"])
def test_an_off_policy_learner_refuses_critic_terms(recipe):
    """The privileged critic is PPO's: an off-policy recipe with env.obs.critic_terms is refused at once."""
    extra = ["algo=td3bc"] if recipe == "quickstart" else []
    with pytest.raises(ConfigError, match=r"env\.obs\.critic_terms .*algo td3bc"):
        load_recipe(recipe, [*extra, "env.obs.critic_terms=[plant]"])
