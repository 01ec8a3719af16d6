"""The hot path of rollout logging: pick the logged worlds on the device, copy only them to the host.

A step tensordict (batch ``[W]``), a rollout (``[W, T]`` from ``env.rollout`` or a Collector) or an unbatched
env's rollout (``[T]``, last dim named ``time``) is viewed per key as ``(W, T, F)``; the logged worlds are
taken with a strided slice (a view, no kernel) or an index tensor, and the keys are packed into three small
blocks (float32, bool, int64) by one ``torch.cat`` each. On CUDA the blocks go to pinned host memory with
``non_blocking=True`` and a CUDA event marks when they are ready, so logging never stalls the GPU stream;
the logger turns a block into messages once its event has completed (at the latest on ``flush``/``close``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase

# (name, key, width): float columns. Required ones first; optional ones are used when the tensordict has them.
ROOT_FLOATS = [("mr_pos", "mr_pos", 3), ("target_pos", "target_pos", 3), ("currents", "currents", 8),
               ("distance", "distance", 1)]
ROOT_FLOATS_OPT = [("mr_axis", "mr_axis", 3), ("field", "field", 3),
                   ("mr_pos_observed", "mr_pos_observed", 3),  # m, what the camera/tracker reported
                   ("mr_pos_true", "mr_pos_true", 3)]  # m, the true MR where a rig knows it (a virtual rig)
NEXT_FLOATS = [(n, ("next", k), w) for n, k, w in ROOT_FLOATS] + [("reward", ("next", "reward"), 1)]
NEXT_FLOATS_OPT = [(n, ("next", k), w) for n, k, w in ROOT_FLOATS_OPT] + [("action", "action", 8)]
ROOT_BOOLS_OPT: list = []  # out_of_roi at an episode start is recomputed from mr_pos: one key less per step
NEXT_BOOLS = [("done", ("next", "done"))]
NEXT_BOOLS_OPT = [("terminated", ("next", "terminated")), ("truncated", ("next", "truncated")),
                  ("out_of_roi", ("next", "out_of_roi"))]
INTS_OPT = [("next_step_count", ("next", "step_count"))]


def _has(td: TensorDictBase, key) -> bool:
    return td.get(key, None) is not None


@dataclass
class Columns:
    """Which keys go into which block, and where each lands (name -> slice of the block's last dim)."""

    has_next: bool
    root_floats: list[tuple[str, object, int]]
    next_floats: list[tuple[str, object, int]]
    root_bools: list[tuple[str, object]]
    next_bools: list[tuple[str, object]]
    ints: list[tuple[str, object]]
    f: dict[str, slice] = field(default_factory=dict)  # "r.mr_pos", "n.reward", "action", ...
    reshape: dict = field(default_factory=dict)  # key -> True for tensors without exactly one feature dim
    b: dict[str, int] = field(default_factory=dict)
    i: dict[str, int] = field(default_factory=dict)

    cameras: list = field(default_factory=list)  # camera keys present (root or next)
    signature: tuple = ()

    def __post_init__(self) -> None:
        self.signature = (self.has_next, tuple(n for n, *_ in self.root_floats + self.next_floats),
                          tuple(n for n, _ in self.root_bools + self.next_bools), tuple(n for n, _ in self.ints))


def plan_columns(td: TensorDictBase, cameras: tuple[str, ...] = ()) -> Columns:
    """Decide the columns for ``td``; raises ``ValueError`` naming missing keys of the env contract."""
    has_next = _has(td, "next")
    missing = [k for _, k, _ in ROOT_FLOATS if not _has(td, k)]
    if has_next:
        missing += ["/".join(k) for _, k, _ in NEXT_FLOATS if not _has(td, k)]
        missing += ["/".join(k) for _, k in NEXT_BOOLS if not _has(td, k)]
    if missing:
        raise ValueError(
            f"rollout tensordict lacks the microbot spec keys {missing}; a step needs mr_pos, target_pos, "
            f"currents, distance at the root and under 'next' (plus next/reward and next/done)"
        )
    rf = ROOT_FLOATS + [c for c in ROOT_FLOATS_OPT if _has(td, c[1])]
    nf, nb = [], []
    if has_next:
        nf = NEXT_FLOATS + [c for c in NEXT_FLOATS_OPT if _has(td, c[1])]
        nb = NEXT_BOOLS + [c for c in NEXT_BOOLS_OPT if _has(td, c[1])]
    rb = [c for c in ROOT_BOOLS_OPT if _has(td, c[1])]
    ints = [c for c in INTS_OPT if _has(td, c[1])]
    cams = [c for c in cameras if (has_next and _has(td, ("next", c))) or _has(td, c)]
    cols = Columns(has_next, rf, nf, rb, nb, ints, cameras=cams)
    bd = td.batch_dims
    for key in [k for _, k, _ in rf + nf] + [k for _, k in rb + nb + ints]:
        if td.get(key).dim() != bd + 1:
            cols.reshape[key] = True
    off = 0
    for prefix, group in (("r.", rf), ("n.", nf)):
        for name, _, width in group:
            key = name if name == "action" else prefix + name
            cols.f[key] = slice(off, off + width)
            off += width
    for j, (name, _) in enumerate(rb):
        cols.b["r." + name] = j
    for j, (name, _) in enumerate(nb):
        cols.b["n." + name] = len(rb) + j
    for j, (name, _) in enumerate(ints):
        cols.i[name] = j
    return cols


def batch_layout(td: TensorDictBase, time_dim: int | None = None) -> str:
    """``"W"`` (step of W worlds), ``"WT"`` (rollout), ``"T"`` (unbatched env's rollout) or ``"0"`` (one step).

    ``time_dim`` overrides the guess: for a 1-D tensordict ``0`` means ``[T]``; for a 2-D one it must be 1
    (worlds first, as TorchRL stacks them). Without it a 1-D tensordict is ``[T]`` only if its dim is named
    ``"time"`` (as ``env.rollout`` and Collectors name it), else ``[W]``.
    """
    nd = td.batch_dims
    if nd == 0:
        return "0"
    if nd == 1:
        if time_dim is not None:
            if time_dim not in (0, -1):
                raise ValueError(f"time_dim must be 0 for a 1-D tensordict, got {time_dim}")
            return "T"
        names = _names(td)
        return "T" if names and names[0] == "time" else "W"
    if nd == 2:
        if time_dim is not None and time_dim not in (1, -1):
            raise ValueError(f"a 2-D rollout must be [worlds, time] (time_dim=1), got time_dim={time_dim}")
        names = _names(td)
        if names and names[0] == "time":
            raise ValueError("rollout has time as its first dim; pass it as [worlds, time] (td.transpose(0, 1))")
        return "WT"
    raise ValueError(f"cannot log a tensordict with batch_size {tuple(td.batch_size)}: expected [W], [W, T] or [T]")


def _names(td: TensorDictBase) -> list | None:
    try:
        return list(td.names)
    except Exception:
        return None


def num_worlds(td: TensorDictBase, layout: str) -> int:
    return int(td.batch_size[0]) if layout in ("W", "WT") else 1


def num_steps(td: TensorDictBase, layout: str) -> int:
    if layout in ("W", "0"):
        return 1
    return int(td.batch_size[0 if layout == "T" else 1])


def as_wtf(x: torch.Tensor, layout: str) -> torch.Tensor:
    """View a packed block (worlds, [time,] F) / (time, F) / (F,) as (W, T, F)."""
    if layout == "W":
        return x.unsqueeze(1)
    if layout == "T":
        return x.unsqueeze(0)
    if layout == "0":
        return x.reshape(1, 1, -1)
    return x


@dataclass
class Staged:
    """Gathered blocks on their way to the host; ``arrays()`` gives (T, k, F) numpy arrays."""

    floats: torch.Tensor
    bools: torch.Tensor | None
    ints: torch.Tensor | None
    event: object | None
    cols: Columns
    steps: int
    times_root: np.ndarray  # (T,) int ns
    times_next: np.ndarray  # (T,) int ns
    first_frame: int = 0
    images: dict = field(default_factory=dict)  # key -> (T, k, H, W[, C]) uint8
    seen: list = field(default_factory=list)  # a rig tracker's frames: (t, j, view, image, ns), see ``seen_frames``

    def ready(self) -> bool:
        return self.event is None or self.event.query()

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.event is not None:
            self.event.synchronize()
        k = self.floats.shape[0]

        def tk(x, dtype):
            if x is None:
                return np.zeros((self.steps, k, 0), dtype)
            return np.ascontiguousarray(x.numpy().transpose(1, 0, 2))

        return tk(self.floats, np.float32), tk(self.bools, bool), tk(self.ints, np.int64)


def merge(blocks: list[Staged]) -> tuple[Staged, np.ndarray, np.ndarray, np.ndarray]:
    """Blocks with the same columns -> one block (and its arrays) covering all their steps in order."""
    if len(blocks) == 1:
        return (blocks[0], *blocks[0].arrays())
    parts = [b.arrays() for b in blocks]
    floats, bools, ints = (np.concatenate([p[i] for p in parts], 0) for i in range(3))
    images: dict = {}
    for key in blocks[0].images:
        if all(key in b.images for b in blocks):
            images[key] = np.concatenate([b.images[key] for b in blocks], 0)
    b0, seen, off = blocks[0], [], 0
    for b in blocks:  # rows renumbered from the merged block's first step
        seen += [(t + off, *rest) for t, *rest in b.seen]
        off += b.steps
    st = Staged(b0.floats, b0.bools, b0.ints, None, b0.cols, sum(b.steps for b in blocks),
                np.concatenate([b.times_root for b in blocks]), np.concatenate([b.times_next for b in blocks]),
                b0.first_frame, images, seen)
    return st, floats, bools, ints


def gather(td: TensorDictBase, cols: Columns, layout: str, sel) -> tuple[torch.Tensor, torch.Tensor | None,
                                                                         torch.Tensor | None, object | None]:
    """Pack the selected worlds of ``td`` into (k, T, F) blocks and start their copy to the host.

    ``sel`` indexes the worlds dim (a slice: a view, no kernel; or an index tensor); it is ignored for the
    ``"T"``/``"0"`` layouts, which hold a single world.
    """
    bd = {"W": 1, "WT": 2, "T": 1, "0": 0}[layout]  # td.batch_dims costs microseconds on a hot path
    pick = layout in ("W", "WT") and not (isinstance(sel, slice) and sel == slice(None))
    tensor_sel = isinstance(sel, torch.Tensor)

    nxt = td.get("next") if cols.has_next else None

    reshape = cols.reshape

    def take(key):
        # nested keys are read from the "next" sub-tensordict by name: a third of the cost of td.get(tuple)
        x = nxt.get(key[1]) if key.__class__ is tuple else td.get(key)
        if reshape and key in reshape:  # (W,) -> (W, 1); (W, a, b) -> (W, a*b)
            x = x.unsqueeze(-1) if x.dim() == bd else x.flatten(bd)
        if pick:
            x = x.index_select(0, sel) if tensor_sel else x[sel]
        return x

    floats = torch.cat([take(k) for _, k, _ in cols.root_floats + cols.next_floats], -1)
    if floats.dtype != torch.float32:
        floats = floats.to(torch.float32)
    bl = [take(k) for _, k in cols.root_bools + cols.next_bools]
    bools = torch.cat([b if b.dtype == torch.bool else b != 0 for b in bl], -1) if bl else None
    il = [take(k) for _, k in cols.ints]
    ints = torch.cat([i.to(torch.int64) for i in il], -1) if il else None
    floats, bools, ints = (None if x is None else as_wtf(x, layout) for x in (floats, bools, ints))
    dev = floats.device
    if dev.type == "cuda":
        out = [t.to("cpu", non_blocking=True) if t is not None else None for t in (floats, bools, ints)]
        ev = torch.cuda.Event()
        ev.record(torch.cuda.current_stream(dev))
        return out[0], out[1], out[2], ev
    # torch.cat already copied, so the env may reuse its buffers; .to("cpu") is a no-op on CPU
    return (floats.to("cpu"), None if bools is None else bools.to("cpu"), None if ints is None else ints.to("cpu"),
            None)


def choose_worlds(arg, n: int, device) -> tuple[list[int], slice | torch.Tensor]:
    """The logged world indices of an env with ``n`` worlds, and the selector for the worlds dim.

    ``arg``: ``"all"``, a count (evenly strided from world 0: a slice, no kernel) or explicit indices (an index
    tensor on ``device``); ``ValueError`` for indices that are not distinct and in ``[0, n)``.
    """
    if arg == "all" or (isinstance(arg, int) and arg >= n):
        return list(range(n)), slice(None)
    if isinstance(arg, int):
        stride = n // arg
        return list(range(0, stride * arg, stride)), slice(0, stride * arg, stride)
    idx = [int(i) for i in arg]
    if not idx or any(i < 0 or i >= n for i in idx) or len(set(idx)) != len(idx):
        raise ValueError(f"worlds {list(arg)} must be distinct indices in [0, {n})")
    return idx, torch.as_tensor(idx, device=device)


def gather_images(td: TensorDictBase, cols: Columns, layout: str, sel) -> dict[str, np.ndarray]:
    """Camera frames of the selected worlds as host arrays (T, k, H, W[, C]) uint8, per camera key (the
    ``next`` frame of a step, else the root's)."""
    out = {}
    for key in cols.cameras:
        x = td.get(("next", key), None) if cols.has_next else None
        if x is None:
            x = td.get(key, None)
        if x is None:
            continue
        x = {"W": x.unsqueeze(1), "T": x.unsqueeze(0), "0": x[None, None]}.get(layout, x) if layout != "WT" else x
        x = x[sel] if not isinstance(sel, torch.Tensor) else x.index_select(0, sel)
        out[key] = x.cpu().numpy().swapaxes(0, 1)  # (T, k, ...) frames
    return out


def seen_frames(td: TensorDictBase, layout: str, sel, store, times_root: np.ndarray,
                times_next: np.ndarray) -> list[tuple[int, int, str, np.ndarray, int]]:
    """The frames a rig's tracker used for the states of ``td`` that ``store`` kept (``envs.seen_frames``; found by
    the states' ``frame_seq``), taken from it: ``(t, j, view, image, ns)`` with ``t`` the step, ``j`` the logged
    world's slot and ``ns`` the frame's capture time on the log's time base (the state's log time minus the frame's
    age). An episode start's frames belong to the step's root state, the others to its ``next`` state."""
    out = []
    for key, times in (("frame_seq", times_root), (("next", "frame_seq"), times_next)):
        seq = td.get(key, None)
        if seq is None:
            continue
        seq = as_wtf(seq.reshape(*td.batch_size, -1), layout)
        if layout in ("W", "WT"):
            seq = seq[sel] if not isinstance(sel, torch.Tensor) else seq.index_select(0, sel)
        seq = seq.cpu().numpy()
        for (j, t), s in np.ndenumerate(seq[..., 0]):
            got = store.take(int(s))
            if got is not None:
                out += [(t, j, view, img, int(times[t]) - round(age * 1e9)) for view, (img, age) in got.views.items()]
    return sorted(out, key=lambda f: (f[0], f[4]))
