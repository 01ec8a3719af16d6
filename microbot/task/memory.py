"""The memory a run needs, estimated from its config before anything is allocated, against what the device has.

The estimate (bytes) is a sum of named parts:

- ``sim``: MuJoCo-Warp's model and data of every world (measured on one and two worlds of the scene,
  ``microbot.sim.footprint``), the solver's scratch arrays of a step (``SIM_SCRATCH`` times the data: freed after
  each step on the CPU, held by the captured CUDA graph on a GPU), and the env's own per-world tensors and step
  tensordicts (``ENV_FRAMES`` frames a world);
- ``field grid``: the baked table, nodes x 12 x coils float32 (``GRID_COPIES`` tables at once: on the host the
  float64 rows being baked and their concatenation; on a GPU the simulator's copy);
- ``rollout buffer``: ``rollout_steps x num_worlds`` frames of every key of the spec (:func:`frame_bytes`),
  ``ROLLOUT_COPIES`` times (the collector's buffer, the batch it hands out, the learner's reads of it);
- ``learner``: GAE's value pass over every frame of the batch, its root and next observations at once (at the
  widest layer of the critic: its input, its linear and its ReLU output), and one minibatch through the actor and
  critic with their saved activations. On the CPU the two come one after the other (the larger counts); on a GPU the
  update's CUDA graph keeps the minibatch's memory, so both count;
- ``replay buffer`` (an off-policy ``algo``): ``offpolicy.buffer_size`` + ``prior_frames`` transitions
  (:func:`transition_bytes`; the prior's, if any, in a second buffer), each storage allocated whole when its first
  batch goes in;
- ``runtime``: what does not grow with the worlds (networks, Adam, loaded kernels, allocator slack):
  ``RUNTIME_BYTES`` for the device type.

The factors come from the peak resident memory of training runs on the CPU (``benchmarks/memory.py``, BENCHMARKS.md,
"Memory check"): there the estimate is 5-24 % above the peak (the least at the largest runs). On a GPU they are not
measured (no GPU was at hand): the scratch, the runtime allowance and the overlap of the learner's parts there are
reasoned, not measured. A run may take ``HEADROOM`` of what is available (the rest is the system's and the
allocator's); above it, :func:`check_training` refuses with one line: the estimate and its parts, what is there and
the largest ``env.num_worlds`` that fits. ``MICROBOT_MEMORY_CHECK=off`` skips the check (for an estimate that is
wrong on some machine).
"""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from microbot import spec as S
from microbot.errors import UserError
from microbot.recipes import TrainConfig
from microbot.runs import distributed
from microbot.sim import footprint

CHECK_ENV = "MICROBOT_MEMORY_CHECK"
HEADROOM = 0.9  # of the available memory a run may take
F32 = 4  # bytes
SIM_SCRATCH = {"cpu": 0.0, "cuda": 1.0}  # the solver's scratch arrays held at once, in units of the worlds' data
ENV_FRAMES = 12  # the env's per-world tensors and its step tensordicts, in frames (measured on the CPU)
GRID_COPIES = {"cpu": 5, "cuda": 1}  # tables of the field grid held at once
ROLLOUT_COPIES = 3  # measured on the CPU
# CPU: 69 MiB fitted, and ~60 MiB for what varies between runs of one size; GPU: an allowance, not measured
RUNTIME_BYTES = {"cpu": 128 * 2**20, "cuda": 768 * 2**20}
# keys the stage's transforms and the collector add to every frame: step_count (int64), episode_reward (float32);
# the policy's loc, scale and action (8 float32 each) and action_log_prob; the collector's traj_ids (int64)
TRANSFORM_BYTES = 8 + F32
POLICY_BYTES = 3 * S.NUM_COILS * F32 + F32
COLLECTOR_BYTES = 8
GAE_BYTES = 4 * F32  # state_value, next state_value, advantage, value_target


class MemoryRefused(UserError):
    """A run would not fit in the device's memory (the message gives the estimate, what is available and the
    largest ``env.num_worlds`` that fits); nothing was allocated or written."""


@dataclass(frozen=True)
class Estimate:
    """Bytes a run of ``num_worlds`` worlds needs, by part (``parts``: name -> bytes)."""

    num_worlds: int
    parts: dict[str, int]

    @property
    def total(self) -> int:
        return sum(self.parts.values())


def spec_bytes(spec) -> int:
    """Bytes of one element of a TorchRL spec (every leaf of a Composite)."""
    leaves = spec.values(True, True) if hasattr(spec, "values") else [spec]
    return sum(int(torch.Size(leaf.shape).numel()) * torch.empty((), dtype=leaf.dtype).element_size()
               for leaf in leaves)


def frame_bytes(obs_width: int) -> int:
    """Bytes of one frame of a training batch: the env's keys and the policy's ``observation`` (``obs_width``
    floats) at the step and in ``next``, the reward, the transforms', the policy's and the collector's keys."""
    one = torch.Size([])
    side = (spec_bytes(S.observation_spec(one, "cpu")) + spec_bytes(S.done_spec(one, "cpu")) + obs_width * F32
            + TRANSFORM_BYTES)
    return 2 * side + spec_bytes(S.reward_spec(one, "cpu")) + POLICY_BYTES + COLLECTOR_BYTES


def transition_bytes(obs_width: int) -> int:
    """Bytes of one transition of an off-policy replay buffer: the observation at the step and in ``next``, the
    action, the reward and the three end flags (n-step returns add the original reward and the step count)."""
    return 2 * obs_width * F32 + S.NUM_COILS * F32 + 2 * F32 + 3 + 8


def _widest_step(layers: list[int]) -> int:
    """Floats a frame holds at once in a forward pass without gradients (the largest over the layers of its input,
    its linear output and its ReLU output), ``layers`` being the widths from the input to the output."""
    return max(a + 2 * b for a, b in zip(layers, layers[1:]))


def estimate(cfg: TrainConfig, device_type: str, num_worlds: int | None = None, steps: int | None = None,
             learner: bool = True, minibatch: int | None = None) -> Estimate:
    """The memory (bytes) a run of ``cfg`` needs on a ``device_type`` (``cpu`` or ``cuda``) device with
    ``num_worlds`` worlds (default ``env.num_worlds``) and ``steps`` frames a world per batch (default
    ``ppo.rollout_steps``, off-policy ``offpolicy.steps_per_batch``); ``learner=False`` for an evaluation (rollouts
    only); ``minibatch`` frames (default ``ppo.minibatch_size``, off-policy ``offpolicy.batch_size``)."""
    env, ppo, off = cfg.env, cfg.ppo, cfg.algo != "ppo"
    worlds = env.num_worlds if num_worlds is None else num_worlds
    steps = (cfg.offpolicy.steps_per_batch if off else ppo.rollout_steps) if steps is None else steps
    # with critic terms a frame also holds ``critic_observation`` (the observation and the critic's own terms)
    frame = frame_bytes(env.obs.width + (env.obs.critic_width if env.obs.critic_terms else 0))
    sim_fixed, sim_world = footprint.world_bytes(env.scene_file)
    grid = footprint.grid_nodes(env.scene_file, env.grid_spacing, env.grid_margin) * 12 * S.NUM_COILS * F32
    frames = worlds * steps
    parts = {
        "sim": sim_fixed + worlds * (round(sim_world * (1 + SIM_SCRATCH[device_type])) + ENV_FRAMES * frame),
        "field grid": grid * GRID_COPIES[device_type],
        "rollout buffer": frames * ROLLOUT_COPIES * (frame + (GAE_BYTES if learner else 0)),
        "runtime": RUNTIME_BYTES[device_type],
    }
    if learner:
        batch = cfg.offpolicy.batch_size if off else ppo.minibatch_size
        parts["learner"] = _learner(cfg, device_type, frames, min(minibatch or batch, frames), frame)
    if learner and off:
        op = cfg.offpolicy
        parts["replay buffer"] = (op.buffer_size + op.prior_frames) * transition_bytes(env.obs.width)
    return Estimate(worlds, parts)


def _learner(cfg: TrainConfig, device_type: str, frames: int, minibatch: int, frame: int) -> int:
    """Bytes of GAE's value pass over ``frames`` frames and of one ``minibatch`` through the networks."""
    width, hidden = cfg.env.obs.critic_width, cfg.ppo.hidden  # the critic's input (the actor's is no wider)
    layers = [width, *hidden, 1]
    gae = 2 * frames * F32 * (_widest_step(layers) + width)  # root and next frames through the critic at once
    saved = 2 * F32 * (sum(layers[:-1]) + sum(hidden))  # actor and critic: each layer's input and ReLU output
    update = minibatch * (saved + frame)
    return gae + update if device_type == "cuda" else max(gae, update)


def available(device: torch.device) -> tuple[int | None, str]:
    """Bytes this process can still allocate on ``device`` (None if unknown) and how to say so ("is free on
    cuda:0"): on a GPU the free memory CUDA reports, on the CPU the smaller of the kernel's MemAvailable and what the
    cgroup's limit leaves (a container's, a batch job's)."""
    if device.type == "cuda":
        free, _ = torch.cuda.mem_get_info(device)
        return int(free), f"is free on {device}"
    found = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    if not found:
        return None, "unknown"
    return min(found), "of RAM is available"


def _meminfo_available(meminfo: Path = Path("/proc/meminfo")) -> int | None:
    """MemAvailable of /proc/meminfo (bytes): what the kernel can give without swapping."""
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_available(proc: Path = Path("/proc/self/cgroup"), root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """The memory limit of this process's cgroup minus its usage (bytes; a container's or a batch job's), None
    without a limit (``proc`` and ``root``: where the kernel shows them; cgroup v2 and v1)."""
    try:
        lines = proc.read_text().splitlines()
    except OSError:
        return None
    left = []
    for line in lines:
        _, controllers, path = line.split(":", 2)
        if controllers == "":  # v2, or the unified part of a hybrid set-up
            base = root / path.lstrip("/")
            left.append(_left(base / "memory.max", base / "memory.current"))
        elif "memory" in controllers.split(","):  # v1
            base = root / "memory" / path.lstrip("/")
            left.append(_left(base / "memory.limit_in_bytes", base / "memory.usage_in_bytes"))
    found = [v for v in left if v is not None]
    return min(found) if found else None


def _left(limit: Path, usage: Path) -> int | None:
    """``limit`` minus ``usage`` (bytes), None if there is no limit (``max``, or v1's huge number) or no such files."""
    try:
        text = limit.read_text().strip()
        if text == "max" or int(text) >= 2**60:
            return None
        return max(int(text) - int(usage.read_text()), 0)
    except (OSError, ValueError):
        return None


def human(n: float) -> str:
    """``n`` bytes as ``1.5 GiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def largest_fit(size: Callable[[int], Estimate], available: int, most: int) -> int:
    """The most worlds (at most ``most``) whose ``size(worlds)`` is within ``available`` bytes; 0 if not one."""
    lo, hi = 0, most
    while lo < hi:  # the estimate grows with the worlds
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if size(mid).total <= available else (lo, mid - 1)
    return lo


def check_training(cfg: TrainConfig, device: torch.device) -> None:
    """A :class:`MemoryRefused` if training ``cfg`` on ``device`` would need more memory than it has; under
    ``torchrun`` every rank checks its share and all refuse together."""
    ranks = distributed.world_size()
    sharing = int(os.environ.get("LOCAL_WORLD_SIZE", "1")) if device.type == "cpu" else 1  # ranks on one RAM
    size = lambda worlds: estimate(cfg, device.type, num_worlds=worlds,
                                   minibatch=max(cfg.ppo.minibatch_size // ranks, 1))
    _check(size, cfg.env.num_worlds // ranks, device, ranks, sharing, f"ppo.rollout_steps={cfg.ppo.rollout_steps}")


def check_evaluation(cfg: TrainConfig, device: torch.device, worlds: int, steps: int, what: str = "eval.n") -> None:
    """A :class:`MemoryRefused` if rollouts of ``worlds`` worlds and ``steps`` steps would not fit on ``device``."""
    size = lambda n: estimate(cfg, device.type, num_worlds=n, steps=steps, learner=False)
    _check(size, worlds, device, 1, 1, f"{steps} steps", what=what)


def _check(size: Callable[[int], Estimate], worlds: int, device: torch.device, ranks: int, sharing: int,
           context: str, what: str = "env.num_worlds") -> None:
    """Refuse (all ranks together) if ``size(worlds)``, the estimate of this rank's ``worlds``, times the ranks that
    share this memory (``sharing``), is more than the device has."""
    if os.environ.get(CHECK_ENV, "").lower() in ("off", "0", "false", "no"):
        return
    est = size(worlds)
    have, source = available(device)
    short = have is not None and est.total * sharing > HEADROOM * have
    if distributed.agree_max(int(short), "agreeing on the memory check") == 0:
        return
    if not short:
        raise MemoryRefused(f"rank {distributed.rank()}: another rank's device has too little memory for this run "
                            "(see its message)")
    parts = ", ".join(f"{name} {human(n)}" for name, n in est.parts.items())
    fits = _round_down(largest_fit(size, int(HEADROOM * have) // sharing, worlds), ranks)
    verdict = (f"{what}={fits} fits (at {context})" if fits >= ranks else f"not even {ranks} world(s) fit")
    count = est.num_worlds * ranks
    raise MemoryRefused(f"{what}={count} needs about {human(est.total * sharing)} of memory on {device} ({parts}"
                        f"{f', times {sharing} ranks' if sharing > 1 else ''}), but {human(have)} {source} "
                        f"(a run may take {HEADROOM:.0%} of it): "
                        f"{verdict}; nothing was allocated or written")


def _round_down(worlds_per_rank: int, ranks: int) -> int:
    """The worlds of all ranks, rounded down to two significant digits and to a multiple of ``ranks``."""
    total = worlds_per_rank * ranks
    if total >= 100:
        step = 10 ** (len(str(total)) - 2)
        total -= total % step
    return total - total % ranks
