"""Frames/s of an env with and without rollout logging, in the same process (target: <= 5 % overhead).

    python benchmarks/logging_overhead.py                         # microbot.envs.SimEAS if it imports
    python benchmarks/logging_overhead.py --env microbot.logging.contract_env:ContractEnv --worlds 1024
    python benchmarks/logging_overhead.py --env-kwargs '{"config": {"field_model": "paper_centre"}}'
    python benchmarks/logging_overhead.py --env mypkg.envs:make_env --env-kwargs '{"scene": "maze"}'

A frame is one world stepping once (frames/s = worlds x steps / s). Each repeat times the same number of steps
without a logger, then with an in-process ``RolloutLogger`` and with one whose writer is a background process
(``background=True``), default sampling 4 worlds; repeats alternate so drift hits all alike and medians are
reported. The policy is the action spec's random sample, drawn on the env's device.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import json
import statistics
import sys
import tempfile
import time
import typing
from pathlib import Path

import torch

DEFAULT_ENV = "microbot.envs:SimEAS"
FALLBACK_ENV = "microbot.logging.contract_env:ContractEnv"


def load_factory(spec: str):
    module, _, name = spec.partition(":")
    if not name:
        raise SystemExit(f"--env must look like 'package.module:callable', got {spec!r}")
    return getattr(importlib.import_module(module), name)


def default_factory() -> tuple[str, object]:
    try:
        return DEFAULT_ENV, load_factory(DEFAULT_ENV)
    except (ImportError, AttributeError) as e:
        print(f"note: {DEFAULT_ENV} not importable ({e}); using {FALLBACK_ENV}", file=sys.stderr)
        return FALLBACK_ENV, load_factory(FALLBACK_ENV)


def _dataclass_kwargs(factory, kw: dict) -> dict:
    """JSON objects given for dataclass-typed parameters (e.g. SimEAS's ``config``) become those dataclasses."""
    target = factory.__init__ if inspect.isclass(factory) else factory
    try:
        hints = typing.get_type_hints(target)
    except Exception:
        return kw
    out = dict(kw)
    for name, value in kw.items():
        if isinstance(value, dict) and name in hints:
            for tp in typing.get_args(hints[name]) or (hints[name],):
                if dataclasses.is_dataclass(tp):
                    out[name] = tp(**value)
                    break
    return out


def make_env(factory, worlds: int, device: str, kwargs: dict):
    """Call ``factory`` with the world count under whichever name it takes (num_worlds, num_envs, batch_size)."""
    kw = _dataclass_kwargs(factory, kwargs)
    try:
        params = inspect.signature(factory.__init__ if inspect.isclass(factory) else factory).parameters
    except (TypeError, ValueError):
        params = {}
    for name in ("num_worlds", "num_envs", "n_worlds", "worlds"):
        if name in params and name not in kw:
            kw[name] = worlds
            break
    else:
        if "batch_size" in params and "batch_size" not in kw:
            kw["batch_size"] = [worlds]
    if "device" in params and "device" not in kw:
        kw["device"] = device
    return factory(**kw)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_steps(env, td, steps: int, logger=None, chunk: int = 1):
    """``steps`` env steps with random actions (auto-reset). ``chunk == 1``: each stepped ``[W]`` tensordict goes
    to ``logger`` (the worst case); ``chunk = T``: ``[W, T]`` rollouts are logged as a Collector batch would be."""
    spec = env.action_spec
    if chunk > 1:
        for _ in range(steps // chunk):  # no policy: TorchRL samples the action spec
            ro = env.rollout(chunk, tensordict=td, auto_reset=False, break_when_any_done=False)
            td = env.step_mdp(ro[..., -1]) if hasattr(env, "step_mdp") else _step_mdp(ro[..., -1])
            td = env.maybe_reset(td) if hasattr(env, "maybe_reset") else td
            if logger is not None:
                logger.log(ro)
        return td
    for _ in range(steps):
        td.set("action", spec.rand())
        stepped, td = env.step_and_maybe_reset(td)
        if logger is not None:
            logger.log(stepped)
    return td


def _step_mdp(td):
    from torchrl.envs.utils import step_mdp

    return step_mdp(td)


def measure(args) -> dict:
    from microbot.recording import RolloutLogger

    name, factory = (args.env, load_factory(args.env)) if args.env else default_factory()
    env = make_env(factory, args.worlds, args.device, json.loads(args.env_kwargs))
    device = torch.device(env.device) if env.device is not None else torch.device("cpu")
    worlds = int(env.batch_size[0]) if len(env.batch_size) else 1
    td = env.reset()
    td = run_steps(env, td, args.warmup)
    sync(device)
    out_dir = Path(args.out or tempfile.mkdtemp(prefix="microbot-logbench-"))
    variants = {"inline": False, "background": True}
    if args.only:
        variants = {args.only: variants[args.only]}
    plain, logged = [], {v: [] for v in variants}
    loggers = {}
    for v, bg in variants.items():  # writer processes start outside the timed region
        loggers[v] = RolloutLogger(out_dir / f"bench-{v}.mcap", mode=args.mode, worlds=args.log_worlds,
                                   overwrite=True, background=bg)
    order = ["plain", *loggers]
    for r in range(args.repeats):
        for v in order[r % len(order):] + order[:r % len(order)]:  # rotate: no variant always runs first
            logger = loggers.get(v)
            t0 = time.perf_counter()
            td = run_steps(env, td, args.steps, logger, args.chunk)
            if logger is not None:
                logger.flush()  # staged blocks are part of the cost
            sync(device)
            (plain if logger is None else logged[v]).append(worlds * args.steps / (time.perf_counter() - t0))
    for logger in loggers.values():
        logger.close()
    steps_logged = args.steps * args.repeats
    p = statistics.median(plain)
    res = {"env": name, "device": str(device), "worlds": worlds, "chunk": args.chunk,
           "logged_worlds": len(next(iter(loggers.values())).worlds or []), "steps_per_repeat": args.steps,
           "repeats": args.repeats, "frames_per_s_plain": p, "us_per_step_plain": 1e6 * worlds / p,
           "out_dir": str(out_dir)}
    for v, logger in loggers.items():
        q = statistics.median(logged[v])
        res[f"frames_per_s_{v}"] = q
        res[f"us_per_step_{v}"] = 1e6 * worlds / q
        res[f"overhead_pct_{v}"] = 100.0 * (p / q - 1.0)
        res[f"mcap_bytes_per_step_{v}"] = sum(pp.stat().st_size for pp in logger.paths) / steps_logged
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default=None, help=f"env factory 'module:callable' (default {DEFAULT_ENV})")
    ap.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments for the factory")
    ap.add_argument("--worlds", type=int, default=1024)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mode", default="train", choices=["train", "eval", "rig"])
    ap.add_argument("--log-worlds", type=int, default=None, help="worlds logged per step (default: the mode's)")
    ap.add_argument("--out", default=None, help="folder for the MCAP files (default: a temp folder)")
    ap.add_argument("--chunk", type=int, default=1, help="log [W, chunk] rollouts instead of [W] steps")
    ap.add_argument("--only", choices=["inline", "background"], help="time one logger variant only")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = ap.parse_args(argv)
    res = measure(args)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"env {res['env']} on {res['device']}: {res['worlds']} worlds, {res['logged_worlds']} logged, "
              f"{res['steps_per_repeat']} steps x {res['repeats']} repeats, logged in [W, {res['chunk']}] blocks")
        print(f"without logging: {res['frames_per_s_plain']:.0f} frames/s ({res['us_per_step_plain']:.0f} us/step)")
        for v in ("inline", "background"):
            if f"frames_per_s_{v}" in res:
                print(f"logging {v:<10}: {res[f'frames_per_s_{v}']:.0f} frames/s, overhead "
                      f"{res[f'overhead_pct_{v}']:.2f} % ({res[f'us_per_step_{v}'] - res['us_per_step_plain']:.0f} "
                      f"us/step), {res[f'mcap_bytes_per_step_{v}']:.0f} B of MCAP per step")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    raise SystemExit(main())
