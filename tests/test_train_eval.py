"""A tiny PPO run on CPU end to end: run directory contents, atomic checkpoints, resume, evaluation output."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.training.chain import train_chain
from microbot.apps.training.train import train
from microbot.errors import CheckpointError, RunDirError
from microbot.recipes import load_recipe
from microbot.runs import load_checkpoint

TINY = ["env.field_model=paper_centre", "env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=2", "ppo.total_frames=64", "eval.n=6", "eval.heatmap=false", "eval.steps=5",
        "log.checkpoint_every=1", "log.mcap_every=1"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    cfg = load_recipe("quickstart", TINY)
    return train(cfg, run=tmp_path_factory.mktemp("run"), progress=False)


def test_run_directory(run_dir):
    for rel in ("config.yaml", "summary.json", "checkpoints/final.pt", "checkpoints/latest.pt"):
        assert (run_dir / rel).is_file(), rel
    assert not list(run_dir.glob("checkpoints/*.tmp"))
    assert list((run_dir / "tb").iterdir()), "TensorBoard scalars"
    assert list((run_dir / "rollouts").glob("*.mcap")), "sampled rollouts as MCAP"
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["frames"] == 64 and len(s["history"]) == 2 and s["frames_per_s"] > 0
    assert 0 < s["mcap_log_s"] < s["wall_s"]  # time in the logger, measured (mcap_every=1: both batches)
    assert load_recipe(run_dir / "config.yaml").env.num_worlds == 8  # the resolved config is a valid recipe


def training_messages(path) -> list[tuple[int, dict]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=["/training"])]


def test_the_training_s_scalars_are_in_its_mcap_one_message_a_batch(run_dir):
    import jsonschema

    from microbot.logging.schemas import TRAINING_BATCH_SCHEMA

    s = json.loads((run_dir / "summary.json").read_text())
    got = training_messages(run_dir / "rollouts" / "train.mcap")
    assert [m["frames"] for _, m in got] == [h["frames"] for h in s["history"]] == [32, 64]
    assert [m["batch"] for _, m in got] == [1, 2]
    for (_, m), h in zip(got, s["history"], strict=True):
        jsonschema.Draft202012Validator(TRAINING_BATCH_SCHEMA).validate(m)
        assert m["loss_objective"] == h["loss_objective"] and m["loss_critic"] == h["loss_critic"]
        assert m["lr"] == h["lr"] and m["frames_per_s"] > 0
    # each batch at the end of its 4 steps of 50 ms on the log's sim clock, as its rollout's rows
    assert got[1][0] - got[0][0] == 4 * 50_000_000 and got[1][1]["time_s"] == pytest.approx(0.4)


def test_batches_not_logged_move_the_log_s_clock_and_still_send_their_scalars(tmp_path):
    from microbot.apps.training.records import record_batch
    from microbot.logging.contract_env import ContractEnv
    from microbot.recording import RolloutLogger

    cfg = load_recipe("quickstart", [*TINY, "log.mcap_every=2"])
    env, state = ContractEnv(num_worlds=4, max_steps=50, seed=0), {"history": [], "batches": 0, "frames": 0,
                                                                    "wall_s": 0.0, "log_s": 0.0}
    with RolloutLogger(tmp_path / "train.mcap", mode="train", training=True) as lg:
        for b in range(1, 5):
            state.update(batches=b, frames=16 * b, wall_s=0.5 * b)
            row = {"frames": 16 * b, "final_distance_um": float("nan"), "episode_return": -1.0, "lr": 1e-3}
            record_batch(cfg, state, row, env.rollout(4, break_when_any_done=False), None, lg, lambda name: None)
    got = training_messages(lg.paths[0])
    assert [m["time_s"] for _, m in got] == pytest.approx([0.2, 0.4, 0.6, 0.8])  # a line, batch by batch
    assert [m["frames_per_s"] for _, m in got] == pytest.approx([32.0] * 4)
    assert all("final_distance_um" not in m for _, m in got)  # no episode ended: left out, not NaN
    from microbot.logging.check import check_file

    rows = check_file(lg.paths[0]).decoded["/env0/plot"]
    # batches 1 and 3 (a reset, then 4 steps each) at the time they ran; nothing of batch 2 between them
    assert sorted({round(m["time_s"], 2) for _, m in rows}) == [0.0, 0.05, 0.1, 0.15, 0.2, 0.4, 0.45, 0.5, 0.55, 0.6]
    assert state["log_s"] > 0


def test_training_changes_the_policy(run_dir):
    ck = load_checkpoint(run_dir)
    torch.manual_seed(0)
    from microbot.control.ppo import PPOConfig, make_actor

    fresh = make_actor(PPOConfig()).state_dict()
    assert any(not torch.equal(ck["actor"][k], fresh[k]) for k in fresh)


def test_resume_continues_frames(run_dir):
    cfg = load_recipe("quickstart", [*TINY, "ppo.total_frames=96"])
    before = json.loads((run_dir / "summary.json").read_text())["wall_s"]
    train(cfg, run=run_dir, resume=True, progress=False)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["frames"] == 96 and len(s["history"]) == 3
    assert s["wall_s"] > before  # the wall time carries over a resume (frames/s stays right)


def test_eval_json(run_dir):
    r = evaluate(run_dir, figures=True, record=True)  # the training's own evaluation: into the run's record
    assert r["n"] == 6 and r["final_distance_um_mean"] > 0 and r["final_distance_um_std"] >= 0
    assert r["untrained_final_distance_um_mean"] > 0
    assert r["within_50um"]["n"] == 6 and r["within_50um"]["fraction"] == r["within_50um"]["count"] / 6
    ttt = r["time_to_target"]
    assert ttt["rise"]["n"] == ttt["reach"]["n"] == ttt["episodes"] == 6 and len(ttt["t_s"]) == ttt["steps"]
    p25, med, p75 = (np.array(ttt[f"curve_{k}_um"]) for k in ("p25", "median", "p75"))  # the figure's band
    assert len(p25) == ttt["steps"] and np.all(p25 <= med) and np.all(med <= p75) and np.all(p25 > 0)
    assert (run_dir / "eval.json").is_file() and (run_dir / "time_to_target.png").is_file()
    assert (run_dir / "distance_over_training.png").is_file()
    from microbot.logging.replay import summarize

    logged = summarize([run_dir / "rollouts" / "eval.mcap"])  # every evaluation world is logged
    assert logged.complete and len({world for world, _ in logged.episodes}) == 6
    assert json.loads((run_dir / "summary.json").read_text())["untrained_final_distance_um_mean"] > 0


def test_a_re_evaluation_writes_beside_the_record_and_leaves_it(run_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("MICROBOT_LOGS", str(tmp_path / "logs"))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    r = evaluate(run_dir, figures=False)
    (out,) = (tmp_path / "logs").glob(f"eval-{run_dir.name}-*")
    assert json.loads((out / "eval.json").read_text())["n"] == r["n"] and (out / "rollouts" / "eval.mcap").is_file()
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    with pytest.raises(RunDirError, match="run's own folder"):
        evaluate(run_dir, out=run_dir)


def test_chain_starts_each_stage_from_the_previous(tmp_path, monkeypatch):
    from microbot.recipes import ChainConfig

    chain = ChainConfig(name="c", chain=["quickstart", "quickstart"], overrides=[*TINY, "ppo.total_frames=32"])
    runs = train_chain(chain, run=tmp_path, progress=False)
    assert len(runs) == 2
    cfg2 = load_recipe(runs[1] / "config.yaml")
    assert cfg2.init_from == str(runs[0] / "checkpoints" / "final.pt")


def test_a_stopped_chain_says_to_resume_the_chain_not_its_stage(tmp_path, monkeypatch):
    """A stage stopped by a signal (or a rig fault) names the chain's own resume, which goes on with the first
    unfinished stage; ``--resume STAGE`` would train that stage alone and end the chain there."""
    import microbot.apps.training.chain as chain_app
    from microbot.apps.rig_session import RigStopped
    from microbot.apps.training.train import Interrupted
    from microbot.recipes import ChainConfig

    def stopped(cfg, run, **kw):
        raise Interrupted("stopped by SIGTERM after 40 frames", 15, hint=f"continue with microbot train --resume {run}")

    monkeypatch.setattr(chain_app, "train", stopped)
    chain = ChainConfig(name="c", chain=["quickstart", "quickstart"], overrides=TINY)
    with pytest.raises(Interrupted) as e:
        train_chain(chain, run=tmp_path / "c", progress=False, origin={"recipe": "c.yaml", "overrides": []})
    assert str(e.value) == f"stopped by SIGTERM after 40 frames; continue with microbot train c.yaml --resume " \
                           f"{tmp_path / 'c'}" and e.value.signum == 15

    class Rig:  # a rig session's flags, as the command line gave them
        spec = type("Spec", (), {"flags": ["--rig", "virtual"]})()

    fault = RigStopped("rig stopped (MR lost) with the coils at 0 A", hint="continue with microbot train --resume X")
    assert str(chain_app._chain_stop(fault, "rig/rig_chain", tmp_path, Rig())) == (
        f"rig stopped (MR lost) with the coils at 0 A; continue with microbot train rig/rig_chain --resume {tmp_path} "
        "--rig virtual")


def test_missing_checkpoint_is_clear(tmp_path, run_dir):
    with pytest.raises(CheckpointError, match="no checkpoints"):
        load_checkpoint(tmp_path)
    assert load_checkpoint(run_dir / "checkpoints")["state"]["frames"] > 0  # a run's checkpoints folder: its run


def test_the_critic_warm_up_reports_its_frames_within_what_was_asked():
    """One warm-up batch may hold more frames than ``critic_warmup_frames`` (every world's rollout): the progress
    line says the warm-up is whole, not "32/20 frames (160%)"."""
    from microbot.apps.training.warmup import warm_critic
    from microbot.control.ppo import make_actor, make_critic, make_loss
    from microbot.task import build_env

    cfg = load_recipe("quickstart", [*TINY, "ppo.critic_warmup_frames=20"])
    env = build_env(cfg, torch.device("cpu"), num_worlds=8, seed=0)
    actor, critic = make_actor(cfg.ppo, "cpu", cfg.env.obs.width), make_critic(cfg.ppo, "cpu", cfg.env.obs.width)
    _, gae = make_loss(actor, critic, cfg.ppo)
    lines: list[str] = []
    done = warm_critic(cfg, env, actor, critic, gae, torch.device("cpu"), report=lines.append)
    assert done["frames"] == 32 and lines[-1].startswith("critic warm-up: 20/20 frames (100%), value error ")


def test_init_log_std_sets_the_starting_policys_exploration(run_dir, tmp_path):
    """``ppo.init_log_std`` with ``init_from``: the first batch is collected at that std, not the start's; without it
    the start's learned std carries over."""
    start = run_dir / "checkpoints" / "final.pt"
    own = load_checkpoint(start)["actor"]
    std0 = float(next(v for k, v in own.items() if k.endswith("log_std")).exp().mean())
    firsts = {}
    for name, extra in (("kept", []), ("set", ["ppo.init_log_std=-2.5"])):
        cfg = load_recipe("quickstart", [*TINY, f"init_from={start}", "log.mcap=false", *extra])
        out = train(cfg, run=tmp_path / name, progress=False)
        firsts[name] = json.loads((out / "summary.json").read_text())["history"][0]["action_std"]
    assert firsts["kept"] == pytest.approx(std0, rel=1e-5)
    assert firsts["set"] == pytest.approx(float(np.exp(-2.5)), rel=1e-5) and abs(std0 - np.exp(-2.5)) > 0.05


# --- an asymmetric actor-critic: the critic also sees the plant's true parameters -------------------------------
CRITIC = [*TINY, "randomize.moment=[0.8,1.2]", "env.obs.critic_terms=[plant]", "log.mcap=false"]


def _first_layer(state: dict) -> torch.Tensor:
    return next(v for v in state.values() if v.ndim == 2)


def test_the_critic_may_see_the_plant_the_actor_does_not(tmp_path):
    """A tiny PPO run with critic_terms=[plant]: its critic reads the policy's 9 inputs and the plant's 11, its actor
    the policy's 9; it resumes (not with other critic terms), and its actor loads and acts as any policy's."""
    from microbot.errors import UserError
    from microbot.runs import load_policy
    from microbot.task import build_env, evaluation_config

    run = train(load_recipe("quickstart", CRITIC), run=tmp_path / "run", progress=False)
    ck = load_checkpoint(run)
    assert _first_layer(ck["critic"]).shape[1] == 9 + 11 and _first_layer(ck["actor"]).shape[1] == 9
    with pytest.raises(UserError, match=r"critic observation .*env\.obs\.critic_terms"):
        train(load_recipe("quickstart", [*TINY, "log.mcap=false", "ppo.total_frames=96"]), run=run, resume=True,
              progress=False)
    train(load_recipe("quickstart", [*CRITIC, "ppo.total_frames=96"]), run=run, resume=True, progress=False)
    assert load_checkpoint(run)["state"]["frames"] == 96
    source = load_policy(run)
    assert source.observation.critic_terms == [] and source.observation.width == 9
    env = build_env(evaluation_config(source.config), "cpu", num_worlds=2)
    assert "critic_observation" not in env.observation_spec.keys()  # noqa: SIM118 - the policy acts alone
    assert env.rollout(2, source.make(env))["action"].shape == (2, 2, 8)


def test_init_from_a_run_whose_critic_saw_no_plant(run_dir, tmp_path):
    """The start's critic is widened by name: its 9 inputs keep their weights, the plant's 11 start at zero (so the
    widened critic's values are the start's); the other way round the critic starts afresh."""
    from microbot.apps.training.train import _critic_maps
    from microbot.control.ppo import make_critic
    from microbot.runs import load_widened

    start = load_checkpoint(run_dir)
    out = train(load_recipe("quickstart", [*CRITIC, f"init_from={run_dir}"]), run=tmp_path / "wide", progress=False)
    assert _first_layer(load_checkpoint(out)["critic"]).shape[1] == 20
    plain, wide = load_recipe("quickstart", TINY).env.obs, load_recipe("quickstart", CRITIC).env.obs
    critic = make_critic(load_recipe("quickstart", CRITIC).ppo, "cpu", wide.critic_width, wide.critic_key)
    load_widened(critic, start["critic"], plain.critic_layout(), wide.critic_layout())
    assert torch.equal(_first_layer(critic.state_dict())[:, :9], _first_layer(start["critic"]))
    assert _first_layer(critic.state_dict())[:, 9:].abs().max() == 0
    assert _critic_maps(plain, wide) and not _critic_maps(wide, plain)
    back = train(load_recipe("quickstart", [*TINY, "log.mcap=false", f"init_from={out}"]), run=tmp_path / "back",
                 progress=False)
    assert _first_layer(load_checkpoint(back)["critic"]).shape[1] == 9


def test_the_starting_policys_shape_is_taken_but_the_recipes_critic_terms_kept(run_dir):
    """``adopt_start_shape`` (rig runs) takes the start's observation where the command line set none, but what the
    critic sees is the recipe's: it is no part of the policy's shape."""
    from microbot.apps.training.start import adopt_start_shape

    cfg = load_recipe("quickstart", [*TINY, f"init_from={run_dir}", "env.obs.critic_terms=[plant]",
                                     "env.obs.history=5"])
    out = adopt_start_shape(cfg)  # as if the recipe, not the command line, set them
    assert out.env.obs.critic_terms == ["plant"] and out.env.obs.history == 3
    assert adopt_start_shape(cfg, {"env.obs.critic_terms"}).env.obs.history == 5  # the command line's obs is kept
