"""Training on several ranks (torch.distributed, gloo on CPU): the sharded update equals the one-process update of the
same minibatch, ranks end with the same weights, rank 0 alone writes and a resume continues, the episodes of an
evaluation are split and gathered, a rank that fails or hangs stops the others within a bounded time, and a signal to
one rank stops all of them after the same batch with a checkpoint."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control.ppo import PPOConfig, learn, make_actor, make_critic, make_loss, make_optimizer, make_update
from microbot.errors import ConfigError
from microbot.runs import distributed, load_checkpoint

TINY = ["env.field_model=paper_centre", "env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=16",
        "ppo.epochs=1", "ppo.total_frames=64", "log.tensorboard=false", "log.mcap=false", "log.checkpoint_every=1"]
ROOT = Path(__file__).resolve().parents[1]
TORCHRUN = Path(sys.executable).with_name("torchrun")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_env(rank: int, world: int, port: int, **extra: str) -> dict:
    return {**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
            "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1",
            **extra}


def _join(rank: int, world: int, port: int) -> None:
    os.environ.update({k: v for k, v in _rank_env(rank, world, port).items() if k not in ("PYTHONUNBUFFERED",)})
    torch.set_num_threads(1)
    assert distributed.init() and distributed.world_size() == world and distributed.rank() == rank


# --- the update on fixed data: two shards vs the whole minibatch --------------------------------------------------
WORLDS, STEPS = 8, 5
CFG = PPOConfig(lr=1e-3, minibatch_size=WORLDS * STEPS, epochs=1, hidden=[32, 32])


def _nets_and_batch():
    """The same networks and rollout (8 worlds x 5 steps) in every process; worlds 4-7 (rank 1's) get higher
    rewards, so the two shards' advantage statistics differ."""
    torch.manual_seed(0)
    actor, critic = make_actor(CFG), make_critic(CFG)
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(WORLDS, STEPS, 6, generator=g) * 2 - 1
    td = TensorDict({"observation": obs}, [WORLDS, STEPS])
    torch.manual_seed(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    done = torch.zeros(WORLDS, STEPS, 1, dtype=torch.bool)
    done[:, -1] = True
    reward = torch.rand(WORLDS, STEPS, 1, generator=g) + 3.0 * (torch.arange(WORLDS) >= WORLDS // 2).reshape(-1, 1, 1)
    td["next"] = TensorDict({"observation": torch.rand(WORLDS, STEPS, 6, generator=g) * 2 - 1, "reward": reward,
                             "done": done, "terminated": done.clone()}, [WORLDS, STEPS])
    return actor, critic, td


def _update_once(shard: bool, global_norm: bool) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """One learn() call (one minibatch update): (clipped gradient, weights after the step, metrics); with ``shard``
    this rank's half of the worlds and of the minibatch, gradients averaged over the ranks."""
    actor, critic, batch = _nets_and_batch()
    loss, gae = make_loss(actor, critic, CFG, normalize_advantage=not global_norm)
    cfg = CFG
    if shard:
        start, count = distributed.share(WORLDS)
        batch, cfg = batch[start : start + count], replace(CFG, minibatch_size=CFG.minibatch_size // 2)
    update = make_update(loss, make_optimizer(loss, cfg, "cpu"), cfg, "cpu",
                         average_grads=distributed.average_ if shard else None)
    metrics = learn(batch, gae, update, cfg, all_sum=distributed.sum_ if global_norm else None)
    params = list(loss.parameters())
    return torch.cat([p.grad.flatten() for p in params]), torch.cat([p.detach().flatten() for p in params]), metrics


def _sharded_update_worker(rank: int, port: int, out: str) -> None:
    _join(rank, 2, port)
    result = {"global": _update_once(shard=True, global_norm=True),
              "per_shard": _update_once(shard=True, global_norm=False)}
    torch.save(result, Path(out) / f"rank{rank}.pt")
    distributed.shutdown()


def test_the_sharded_update_equals_the_whole_minibatch_update(tmp_path):
    mp.spawn(_sharded_update_worker, args=(_free_port(), str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1)]
    grad, weights, metrics = _update_once(shard=False, global_norm=False)  # one process, the whole minibatch
    g0, w0, m0 = ranks[0]["global"]
    assert torch.equal(w0, ranks[1]["global"][1]) and torch.equal(g0, ranks[1]["global"][0])  # same on both ranks
    assert torch.allclose(g0, grad, rtol=1e-4, atol=1e-7)  # the averaged, clipped gradient of the two shards
    assert torch.allclose(w0, weights, rtol=0, atol=1e-6)
    assert m0 == pytest.approx(metrics, rel=1e-4, abs=1e-6)  # the ranks' mean losses: the one-process losses
    # standardising each shard's advantages on its own would give another gradient: the test tells them apart
    assert not torch.allclose(ranks[0]["per_shard"][0], grad, rtol=1e-2, atol=1e-5)


# --- training end to end --------------------------------------------------------------------------------------------
def _train_worker(rank: int, port: int, out: str) -> None:
    import microbot.apps.training.train as app
    from microbot.recipes import load_recipe

    _join(rank, 2, port)
    made = []
    for name in ("make_actor", "make_critic"):
        real = getattr(app, name)
        setattr(app, name, lambda *a, real=real, **k: made.append(real(*a, **k)) or made[-1])
    app.train(load_recipe("quickstart", TINY), run=Path(out) / "run", progress=False)
    torch.save([m.state_dict() for m in made], Path(out) / f"weights{rank}.pt")
    distributed.shutdown()


@pytest.fixture(scope="module")
def spawned(tmp_path_factory):
    out = tmp_path_factory.mktemp("spawned")
    mp.spawn(_train_worker, args=(_free_port(), str(out)), nprocs=2, join=True)
    return out


def _torchrun(args: list[str], logs: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "MICROBOT_LOGS": str(logs), "PYTHONUNBUFFERED": "1"}
    return subprocess.run([str(TORCHRUN), "--standalone", "--nproc-per-node", "2", "-m", "microbot", *args],
                          env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    """``torchrun --nproc-per-node 2 -m microbot train quickstart`` (then its evaluation on both ranks)."""
    logs = tmp_path_factory.mktemp("logs")
    p = _torchrun(["train", "quickstart", *TINY, "eval.n=5", "eval.heatmap=false", "eval.steps=5", "log.mcap=true",
                   "log.mcap_every=1", "--quiet"], logs)
    assert p.returncode == 0, p.stderr[-3000:]
    return logs, p


def test_two_ranks_end_with_the_same_weights(spawned):
    w0, w1 = (torch.load(spawned / f"weights{r}.pt") for r in (0, 1))
    assert all(torch.equal(a[k], b[k]) for a, b in zip(w0, w1) for k in a)
    ck = load_checkpoint(spawned / "run")
    assert all(torch.equal(ck["actor"][k], w0[0][k]) for k in ck["actor"])
    s = json.loads((spawned / "run" / "summary.json").read_text())
    assert s["ranks"] == 2 and s["frames"] == 64 and len(s["history"]) == 2  # 2 batches of 2 x 4 worlds x 4 steps


def test_a_rerun_with_the_same_seed_and_ranks_gives_the_same_weights(spawned, launched):
    logs, _ = launched
    (run,) = logs.iterdir()
    w0 = torch.load(spawned / "weights0.pt")
    ck = load_checkpoint(run)
    assert all(torch.equal(ck["actor"][k], w0[0][k]) for k in ck["actor"])  # spawned and torchrun: one result


def test_rank_0_alone_writes_the_run_and_evaluation_gathers_every_episode(launched):
    logs, p = launched
    runs = list(logs.iterdir())
    assert len(runs) == 1, runs  # one run folder, not one per rank
    run = runs[0]
    assert p.stdout.count("out: ") == 1 and p.stdout.count("eval: ") == 1  # rank 0 alone reports
    assert sorted(x.name for x in (run / "checkpoints").iterdir()) == ["final.pt", "latest.pt"]
    s = json.loads((run / "summary.json").read_text())
    assert s["ranks"] == 2 and s["frames"] == 64 and s["num_worlds"] == 8 and s["n"] == 5
    e = json.loads((run / "eval.json").read_text())
    assert e["n"] == 5 and len(e["time_to_target"]["curve_mean_um"]) == 60  # 3 + 2 episodes, gathered
    from microbot.logging.replay import summarize

    logged = summarize([run / "rollouts" / "eval.mcap"])
    assert logged.complete and len({world for world, _ in logged.episodes}) == 5  # every rank's worlds


def test_resume_on_two_ranks_continues_the_frames(launched):
    logs, _ = launched
    (run,) = logs.iterdir()
    p = _torchrun(["train", "quickstart", *TINY, "ppo.total_frames=128", "--resume", str(run), "--no-eval",
                   "--quiet"], logs)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((run / "summary.json").read_text())
    assert s["frames"] == 128 and len(s["history"]) == 4 and [h["frames"] for h in s["history"]] == [32, 64, 96, 128]
    assert load_checkpoint(run)["state"]["frames"] == 128


def test_a_chain_trains_on_two_ranks_unchanged(tmp_path):
    small = ["env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=32", "ppo.epochs=1", "ppo.total_frames=64",
             "log.tensorboard=false", "log.mcap=false", "eval.n=4", "eval.heatmap=false", "env.device=cpu"]
    p = _torchrun(["train", "chain_fast", *small, "--quiet"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    (chain,) = tmp_path.iterdir()
    stages = sorted(chain.iterdir())
    assert [d.name for d in stages] == ["1-stage1_sim", "2-stage2_2d", "3-stage3_3d", "4-stage4_fixed_distance"]
    for before, stage in zip(stages, stages[1:]):
        assert load_checkpoint(stage)["config"]["init_from"] == str(before / "checkpoints" / "final.pt")
    assert all(json.loads((d / "summary.json").read_text())["ranks"] == 2 for d in stages)
    assert json.loads((stages[-1] / "eval.json").read_text())["n"] == 4


def test_reproduce_trains_its_runs_on_every_rank_then_rank_0_runs_the_items(tmp_path):
    p = _torchrun(["reproduce", "--scale", "smoke", "--only", "other_mr", "--out", str(tmp_path / "repro")], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("report: ") == 1
    stage4 = tmp_path / "repro" / "runs" / "other_mr-s0" / "4-stage4_fixed_distance"
    assert json.loads((stage4 / "summary.json").read_text())["ranks"] == 2
    rows = json.loads((tmp_path / "repro" / "items" / "other_mr.json").read_text())["rows"]
    assert rows and rows[0]["ours"] != "not run"


# --- failures and signals ---------------------------------------------------------------------------------------
FAULTY = """
import os, sys, time
import microbot.apps.training.train as app
from microbot.commands import main
real, calls = app.learn, [0]
def learn(*a, **k):
    calls[0] += 1
    if os.environ["RANK"] == "1" and calls[0] == 2:
        if os.environ["FAULT"] == "raise":
            raise RuntimeError("injected failure on rank 1")
        if os.environ["FAULT"] == "hang":
            time.sleep(600)
    return real(*a, **k)
app.learn = learn
sys.exit(main(sys.argv[1:]))
"""


def _start_ranks(args: list[str], tmp_path: Path, **extra: str) -> list[subprocess.Popen]:
    port = _free_port()
    return [subprocess.Popen([sys.executable, "-c", FAULTY, *args], env=_rank_env(r, 2, port, **extra), cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for r in (0, 1)]


@pytest.mark.parametrize("fault", ["raise", "hang"])
def test_a_rank_that_fails_or_hangs_stops_the_other(tmp_path, fault):
    args = ["train", "quickstart", *TINY, "ppo.total_frames=640", "--run-dir", str(tmp_path / "r"), "--no-eval",
            "--quiet"]
    ranks = _start_ranks(args, tmp_path, FAULT=fault, MICROBOT_DIST_TIMEOUT_S="10")
    try:
        deadline, ended = time.monotonic() + 240, {}
        while ranks[0].poll() is None and time.monotonic() < deadline:
            if fault == "raise" and ranks[1].poll() is not None:
                ended.setdefault(1, time.monotonic())
            time.sleep(0.2)
        assert ranks[0].poll() is not None, "rank 0 still waits for rank 1"
        waited = time.monotonic() - ended.get(1, time.monotonic())
        assert waited < 60, f"rank 0 stopped {waited:.0f} s after rank 1"
        err = ranks[0].communicate(timeout=30)[1]
    finally:
        for p in ranks:
            p.kill()
    assert ranks[0].returncode == 2, err[-3000:]
    line = err.strip().splitlines()[-1]
    assert line.startswith("microbot train: rank 0 of 2:") and "another rank stopped or did not answer" in line, err
    assert "Traceback" not in err


def test_a_signal_to_one_rank_stops_every_rank_after_the_same_batch(tmp_path):
    run = tmp_path / "r"
    args = ["train", "quickstart", *TINY, "ppo.total_frames=100000", "--run-dir", str(run), "--no-eval", "--quiet"]
    ranks = _start_ranks(args, tmp_path, FAULT="none")
    try:
        deadline = time.monotonic() + 240
        while not (run / "checkpoints" / "latest.pt").is_file():
            assert all(p.poll() is None for p in ranks) and time.monotonic() < deadline
            time.sleep(0.2)
        ranks[1].send_signal(signal.SIGTERM)  # rank 1 only, as a scheduler might
        errs = [p.communicate(timeout=120)[1] for p in ranks]
    finally:
        for p in ranks:
            p.kill()
    assert [p.returncode for p in ranks] == [128 + signal.SIGTERM] * 2, errs
    assert all("stopped by SIGTERM" in e and "--resume" in e for e in errs)
    s = json.loads((run / "summary.json").read_text())
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert s["interrupted"] and s["frames"] == ck["state"]["frames"] > 0
    assert not (run / "checkpoints" / "final.pt").exists()


# --- checks that need no second process ---------------------------------------------------------------------------
def test_ranks_must_split_the_worlds_and_the_minibatch(monkeypatch):
    from microbot.apps.training.train import _check_ranks
    from microbot.recipes import load_recipe

    monkeypatch.setattr(distributed, "world_size", lambda: 3)
    with pytest.raises(ConfigError, match=r"env.num_worlds \(8\) must be a multiple of the number of ranks \(3\)"):
        _check_ranks(load_recipe("quickstart", TINY))
    with pytest.raises(ConfigError, match=r"ppo.minibatch_size \(16\) must be a multiple"):
        _check_ranks(load_recipe("quickstart", [*TINY, "env.num_worlds=6"]))
    _check_ranks(load_recipe("quickstart", [*TINY, "env.num_worlds=6", "ppo.minibatch_size=12"]))


def test_share_splits_items_evenly_over_the_ranks(monkeypatch):
    monkeypatch.setattr(distributed, "world_size", lambda: 3)
    shares = []
    for r in range(3):
        monkeypatch.setattr(distributed, "rank", lambda r=r: r)
        shares.append(distributed.share(10))
    assert shares == [(0, 4), (4, 3), (7, 3)]


def test_other_commands_refuse_to_run_on_several_ranks(monkeypatch, capsys):
    from microbot.commands import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    assert main(["compare", "pid"]) == 2
    assert "start it without torchrun" in capsys.readouterr().err


def test_a_bad_timeout_is_one_line(monkeypatch):
    monkeypatch.setenv(distributed.TIMEOUT_ENV, "soon")
    with pytest.raises(distributed.UserError, match="MICROBOT_DIST_TIMEOUT_S='soon': not a number"):
        distributed.timeout_s()
