"""Several processes, one training: PyTorch's own ``torch.distributed`` under ``torchrun`` (NCCL between GPUs, gloo
on CPU), the way rsl_rl and Isaac Lab run multi-GPU PPO.

``torchrun --nproc-per-node N -m microbot train RECIPE`` starts N processes with ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` set; :func:`session` (entered by the ``microbot`` command) joins
them into one process group, with the backend ``cpu:gloo,cuda:nccl`` on a machine with CUDA (CPU tensors go
through gloo, GPU tensors through NCCL) and ``gloo`` without. A single process (no ``WORLD_SIZE``, or 1) starts no
group, and every helper here is then the identity: ``world_size() == 1``, ``on_main(fn)`` is ``fn()``.

Every collective waits at most ``MICROBOT_DIST_TIMEOUT_S`` seconds (default 300): a rank that died or hangs stops the
others with a :class:`RankFailure` (one line) instead of a job that hangs. Rank 0 (:func:`is_main`) alone writes files.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import timedelta
from typing import Any, TypeVar

import torch
import torch.distributed as dist

from microbot.errors import UserError

TIMEOUT_ENV = "MICROBOT_DIST_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 300.0
T = TypeVar("T")


class RankFailure(UserError):
    """Another rank stopped, failed or did not answer in time; this one stops too."""


def launched() -> bool:
    """Whether this process was started as one of several (``WORLD_SIZE`` > 1, as ``torchrun`` sets it)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def active() -> bool:
    """Whether a process group of several ranks is running."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
    return dist.get_rank() if active() else 0


def world_size() -> int:
    return dist.get_world_size() if active() else 1


def local_rank() -> int:
    """This process's index on its machine (``LOCAL_RANK``): the GPU it uses."""
    return int(os.environ.get("LOCAL_RANK", "0")) if active() else 0


def is_main() -> bool:
    """Rank 0, the one that writes run folders, checkpoints, logs and summaries."""
    return rank() == 0


def timeout_s() -> float:
    raw = os.environ.get(TIMEOUT_ENV, "")
    try:
        value = float(raw) if raw else DEFAULT_TIMEOUT_S
    except ValueError:
        raise UserError(f"{TIMEOUT_ENV}={raw!r}: not a number of seconds") from None
    if not value > 0:
        raise UserError(f"{TIMEOUT_ENV}={raw!r}: must be positive")
    return value


def init() -> bool:
    """Join the process group ``torchrun`` describes (nothing for a single process); True if this call started it."""
    if not launched() or (dist.is_available() and dist.is_initialized()):
        return False
    if not dist.is_available():
        raise UserError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    cuda = torch.cuda.is_available()
    if cuda:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
        # an NCCL collective that times out raises in this thread (a RankFailure line) instead of the watchdog
        # aborting the process; the host then waits for each all-reduce, a few microseconds per update
        os.environ.setdefault("TORCH_NCCL_BLOCKING_WAIT", "1")
    timeout = timeout_s()
    try:
        dist.init_process_group("cpu:gloo,cuda:nccl" if cuda else "gloo", timeout=timedelta(seconds=timeout))
    except (RuntimeError, ValueError) as e:  # DistNetworkError/DistStoreError are RuntimeErrors
        raise RankFailure(f"rank {os.environ.get('RANK', '?')}: could not join the other ranks at "
                          f"{os.environ.get('MASTER_ADDR', '?')}:{os.environ.get('MASTER_PORT', '?')} within "
                          f"{timeout:.0f} s ({_first_line(e)})") from None
    return True


def shutdown() -> None:
    """Leave the process group (if any); afterwards this process runs alone (``world_size() == 1``)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


@contextmanager
def session() -> Iterator[None]:
    """The process group for the body, if ``torchrun`` started this process; left after a clean exit (after a
    failure the process exits without it: another rank may be gone, and a collective teardown could wait for it)."""
    started = init()
    yield
    if started:
        shutdown()


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return (text.splitlines()[0] if text else type(e).__name__)[:300]


def _collective(what: str, fn: Callable[[], T]) -> T:
    """Run one collective; a failure (a rank gone, a timeout) becomes one RankFailure line."""
    try:
        return fn()
    except RuntimeError as e:  # torch.distributed.DistError and the backends' errors are RuntimeErrors
        raise RankFailure(f"rank {rank()} of {world_size()}: {what} failed: another rank stopped or did not answer "
                          f"within {timeout_s():.0f} s ({TIMEOUT_ENV}) ({_first_line(e)})") from None


# --- tensors ------------------------------------------------------------------------------------------------------
def sum_(t: torch.Tensor, what: str = "a sum across ranks") -> torch.Tensor:
    """``t`` summed over the ranks, in place; returns ``t``."""
    if active():
        _collective(what, lambda: dist.all_reduce(t, op=dist.ReduceOp.SUM))
    return t


def average_(t: torch.Tensor) -> torch.Tensor:
    """``t`` averaged over the ranks, in place (the gradient all-reduce of a PPO update); returns ``t``."""
    if active():
        sum_(t, "the gradient all-reduce").div_(world_size())
    return t


def agree_max(value: int, what: str = "agreeing on a flag") -> int:
    """The largest of the ranks' ``value`` on every rank (a stop flag that any rank raised)."""
    if not active():
        return value
    t = torch.tensor([value], dtype=torch.int64)
    _collective(what, lambda: dist.all_reduce(t, op=dist.ReduceOp.MAX))
    return int(t.item())


def broadcast_(tensors: list[torch.Tensor]) -> None:
    """Rank 0's values of ``tensors`` on every rank, in place (the networks' initial weights)."""
    if active():
        with torch.no_grad():  # in place on parameters: not a step autograd should see
            for t in tensors:
                _collective("broadcasting rank 0's weights", lambda t=t: dist.broadcast(t, src=0))


def check_same(tensors: list[torch.Tensor], what: str) -> None:
    """A RankFailure unless every rank holds the same ``tensors`` (a fingerprint of them is compared)."""
    if not active():
        return
    flat = torch.cat([t.detach().reshape(-1).double() for t in tensors])
    weights = torch.linspace(1.0, 2.0, flat.numel(), dtype=torch.float64, device=flat.device)
    f = torch.stack([flat.sum(), (flat * weights).sum()])
    both = torch.cat([f, -f])
    _collective(f"comparing {what}", lambda: dist.all_reduce(both, op=dist.ReduceOp.MAX))
    if not torch.equal(both[:2], -both[2:]):
        raise RankFailure(f"rank {rank()} of {world_size()}: the ranks' {what} differ")


# --- Python objects -----------------------------------------------------------------------------------------------
def on_main(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` on rank 0 only (checks and file system work), its result on every rank.

    A UserError on rank 0 is raised on every rank with the same message; any other exception is raised on rank 0
    and, as a RankFailure naming it, on the others. The result travels pickled (CPU tensors, paths, dicts)."""
    if not active():
        return fn(*args, **kwargs)
    box: list[Any] = [None]
    error: BaseException | None = None
    if is_main():
        try:
            box[0] = ("ok", fn(*args, **kwargs))
        except UserError as e:
            error, box[0] = e, ("error", type(e), str(e))
        except Exception as e:
            error, box[0] = e, ("error", RankFailure, f"rank 0 failed: {type(e).__name__}: {_first_line(e)}")
    _collective("receiving rank 0's result", lambda: dist.broadcast_object_list(box, src=0))
    if error is not None:
        raise error
    if box[0][0] == "error":
        _, cls, message = box[0]
        try:
            raise cls(message)
        except TypeError:  # an error class that takes more than a message
            raise UserError(message) from None
    return box[0][1]


def _cpu(obj: Any) -> Any:
    return obj.cpu() if hasattr(obj, "cpu") else obj


def gather_main(obj: Any) -> list[Any] | None:
    """Every rank's ``obj`` (tensors and tensordicts moved to the CPU), in rank order, on rank 0; None elsewhere."""
    if not active():
        return [obj]
    out = [None] * world_size() if is_main() else None
    _collective("gathering results on rank 0", lambda: dist.gather_object(_cpu(obj), out, dst=0))
    return out


def gather_cat(t: torch.Tensor) -> torch.Tensor:
    """Every rank's ``t`` concatenated along dim 0 in rank order, on every rank (on ``t``'s device)."""
    if not active():
        return t
    out: list[Any] = [None] * world_size()
    _collective("gathering results", lambda: dist.all_gather_object(out, t.cpu()))
    return torch.cat(out).to(t.device)


# --- sharding -----------------------------------------------------------------------------------------------------
def share(n: int) -> tuple[int, int]:
    """This rank's slice ``(start, count)`` of ``n`` items split as evenly as possible (first ranks: one more)."""
    base, extra = divmod(n, world_size())
    r = rank()
    return r * base + min(r, extra), base + (r < extra)


def rank_seed(seed: int, stride: int = 1) -> int:
    """This rank's seed: ``seed + stride * rank`` (rank 0 keeps ``seed``, so one process is rank 0 of one)."""
    return seed + stride * rank()


def rank_device(device: torch.device) -> torch.device:
    """The device of this rank: ``cuda:LOCAL_RANK`` for a CUDA run of several ranks, else ``device``."""
    if not active() or device.type != "cuda":
        return device
    mine, count = local_rank(), torch.cuda.device_count()
    if mine >= count:
        raise UserError(f"LOCAL_RANK {mine}: this machine has {count} CUDA device(s); start at most {count} "
                        "processes per node (torchrun --nproc-per-node)")
    if device.index is not None and device.index != mine:
        raise UserError(f"device {device}: with several ranks each uses its own GPU (cuda:LOCAL_RANK); "
                        "ask for cuda or auto")
    return torch.device("cuda", mine)
