"""``RolloutLogger``: every rollout as MCAP (Foxglove SDK writer, well-known schemas), ready for Foxglove.

Usage::

    with RolloutLogger("logs/run1/train.mcap", mode="train", coil_poses=field_model.coil_poses()) as log:
        for batch in collector:          # [W, T] batches
            log.log(batch)
        ...
    td = env.rollout(200, policy)        # [W, T]
    log.log(td)                          # or a [W] step tensordict each step

What goes where: see ``microbot.recording.recorder`` (messages) and ``schemas`` (topics). The logger reads only the
env contract's SI keys (``mr_pos``, ``target_pos``, ``currents``, ``distance``, ``next/reward``, ``next/done``;
optionally ``mr_axis``, ``field``, ``mr_pos_observed``, ``out_of_roi``, ``terminated``, ``truncated``,
``step_count``, ``action`` and camera keys); it never needs ``observation``.

Time (``clock``): log time = the run's wall-clock start + simulated time (step index x ``control_period_s``), or
the host clock with ``wall_clock`` (the rig's default); messages carry the simulated time as ``time_s``; steps that
ran unlogged move it on (``training``: a batch's scalars on ``/training``, the training's own sim time).

Files (``writer``): the first segment is ``path``; past ``max_segment_bytes`` the logger starts
``<stem>-seg001.mcap`` and so on, each complete on its own. An existing ``path`` is refused unless ``overwrite``
(replace it) or ``resume`` (keep every existing segment and continue in the next free one).
Failures: an unwritable path or a failed write (full disk) raises ``LoggingError``; with ``required=False`` it
warns once and the logger (and its live view) turns itself off so the run goes on. A live view that cannot start
(``LiveViewError``) and bad input (``ValueError``) raise in both modes; a dead writer process is a ``WriterDied``.

Cost: ``log()`` only slices the logged worlds on the device and starts one small copy to the host; messages are
built every ``process_every`` steps, by the sink (``sink``): in this process, or with ``background=True``
(recommended for training) in a writer process that also finishes the file if the training process dies.

Live view (``live="[HOST:]PORT"``): the same messages also go to a Foxglove WebSocket server (``live``) where they
are built; a slow or absent viewer never slows ``log()`` (a bounded queue; drops counted in ``live_stats``).
"""
from __future__ import annotations

import atexit
import logging
import time
import warnings
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from microbot.live.address import parse_address
from microbot.live.session import LiveTarget
from microbot.logging import gather as G
from microbot.logging import scene as S
from microbot.logging.clock import Clock
from microbot.logging.errors import LiveViewError, LoggingError
from microbot.logging.images import check_image
from microbot.logging.writer import existing_segments, segment_path  # noqa: F401 - segment_path: public here since the start
from microbot.spec import I_MAX_DEFAULT, ROI

from .arguments import MODES, check_args  # noqa: F401 - MODES: public here since the start
from .recorder import RecorderConfig
from .sink import Sink, open_sink

_log = logging.getLogger("microbot.logging")

DEFAULT_TRAIN_WORLDS = 4
DEFAULT_CAMERAS = ("pixels_top", "pixels_side")


def _values(arg) -> list:
    return [v for v in (arg.values() if isinstance(arg, Mapping) else [arg]) if v is not None]


class RolloutLogger:
    """Write microbot rollouts (TorchRL tensordicts of the env contract) to MCAP segments.

    Parameters (SI units):
        path: first segment's file, e.g. ``logs/run/train.mcap``.
        mode: ``"train"`` logs a sample of ``worlds`` (default 4) per batch, ``"eval"`` and ``"rig"`` all
            worlds; ``"rig"`` also defaults to wall-clock time.
        worlds: number of worlds to sample (evenly strided, always including world 0), an explicit list of
            world indices, or ``"all"``.
        control_period_s: seconds per control step for simulated time (default 0.05 s).
        wall_clock: stamp messages with the host clock instead of simulated time (default: ``mode == "rig"``).
        roi, floor_z: workspace box and container floor height (m; default the ROI's bottom face).
        coil_poses: ``[{"position": (3,), "axis": (3,), "radius": r}]`` in m (``FieldModel.coil_poses()``);
            None (as field models without coil geometry give) draws the paper EAS's coils
            (``scene.default_coil_poses``), ``[]`` none.
        obstacles, planned_path: see ``set_obstacles`` / ``set_path``.
        world_spacing_m: 0 draws every logged world in one workspace; > 0 tiles them on a grid that far apart.
        i_max: current limit (A) above which a warning is logged.
        max_segment_bytes, chunk_size: segment size cap and uncompressed MCAP chunk size (bytes).
        flush_interval_s: write out staged steps and finish the open chunk at least this often (wall time, s).
        required: if False, I/O failures warn and turn logging off instead of raising ``LoggingError``.
        overwrite: replace existing segment files. resume: keep them and continue in the next free segment
            (``<stem>-segNNN.mcap`` after the last one). With neither, an existing ``path`` is a ``LoggingError``.
        start_time_ns: log time of simulated time 0 (ns since the epoch; default: now).
        cameras: tensordict keys of camera frames (uint8 HxW or HxWx3 RGB), logged as JPEG; ``image_every``
            logs every n-th step's frames.
        process_every: steps staged before they become messages (numpy work amortised over the block; default
            64, or 1 with ``live`` so a viewer sees every step as it is logged).
        background: build messages and write in a writer process (``microbot.recording.worker``); ``paths`` is
            final after ``close()``. Starting the process takes a few seconds.
        live: also serve the messages to Foxglove/Lichtblick on ``"[HOST:]PORT"`` (host 127.0.0.1 unless given;
            a ``LiveAddress``; a command's ``LiveSession``, not with ``background``); ``live_stats``: sent, dropped.
        training: a training log: its live view serves ``/training`` from the start (default: ``mode == "train"``).
        tracked_frames: a rig's ``RealEAS.seen`` (``microbot.envs.seen_frames``): the frames its tracker used for
            the logged states it kept, logged as JPEG on ``/env<w>/camera/<view>`` at their capture time (the
            state's log time minus the frame's age); the states need the env's ``frame_seq``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        mode: str = "train",
        worlds: int | Sequence[int] | str | None = None,
        control_period_s: float = 0.05,
        wall_clock: bool | None = None,
        roi: ROI | None = None,
        floor_z: float | None = None,
        coil_poses: Sequence[Mapping] | None = None,
        obstacles=None,
        planned_path=None,
        world_spacing_m: float = 0.0,
        i_max: float = I_MAX_DEFAULT,
        max_segment_bytes: int | None = 256 * 2**20,
        chunk_size: int = 2**20,
        flush_interval_s: float | None = 10.0,
        required: bool = True,
        overwrite: bool = False,
        start_time_ns: int | None = None,
        cameras: Sequence[str] = DEFAULT_CAMERAS,
        image_every: int = 1,
        jpeg_quality: int = 85,
        metadata: Mapping[str, str] | None = None,
        process_every: int | None = None,
        background: bool = False,
        resume: bool = False,
        live: LiveTarget | None = None,
        training: bool | None = None,
        tracked_frames=None,
    ) -> None:
        self._worlds_arg = (DEFAULT_TRAIN_WORLDS if mode == "train" else "all") if worlds is None else worlds
        check_args(mode, control_period_s, max_segment_bytes, process_every, image_every, world_spacing_m,
                    self._worlds_arg)
        for value in _values(obstacles):
            S.obstacle_primitives(value)  # bad obstacles fail here, not mid-run
        for value in _values(planned_path):
            S.check_path(value)
        self.mode, self.base_path, self.required = mode, Path(path), required
        self.overwrite, self.resume = overwrite, resume
        self.roi = roi or ROI()
        live_at = parse_address(live) if isinstance(live, (str, int)) else live
        self.cameras, self._live = tuple(cameras), live_at is not None
        self._seen = tracked_frames
        self.process_every = int(process_every) if process_every is not None else (1 if live_at else 64)
        self.flush_interval_s = flush_interval_s
        wall = (mode == "rig") if wall_clock is None else bool(wall_clock)
        self._clock = Clock(control_period_s, wall, start_time_ns)
        cfg = RecorderConfig(
            path=self.base_path, mode=mode, overwrite=overwrite, resume=resume, roi=self.roi,
            floor_z=float(self.roi.centre[2] - self.roi.size[2] / 2) if floor_z is None else float(floor_z),
            coils=S.check_coil_poses(S.default_coil_poses() if coil_poses is None else coil_poses),
            world_spacing_m=float(world_spacing_m), i_max=float(i_max), control_period_s=float(control_period_s),
            wall_clock=wall, start_ns=self._clock.start_ns, max_segment_bytes=max_segment_bytes,
            chunk_size=int(chunk_size), flush_interval_s=flush_interval_s, image_every=int(image_every),
            jpeg_quality=int(jpeg_quality), metadata={str(k): str(v) for k, v in (metadata or {}).items()},
            live=live_at, cameras=self.cameras if mode == "rig" else (),
            training=(mode == "train") if training is None else bool(training))
        self.failed: LoggingError | None = None
        self.worlds: list[int] | None = None  # logged world indices, known after the first log()
        self._closed = self._disabled = False
        self._frame = 0
        self._staged: list[G.Staged] = []
        self._cols: G.Columns | None = None
        self._plan_sig = self._num_worlds = self._sel = None
        self._obstacles_arg, self._path_arg = obstacles, planned_path
        self._last_drain = time.monotonic()
        self._sink: Sink | None = None
        try:
            self._sink = open_sink(cfg, background)
        except LoggingError as e:
            self._fail(e)  # a live view that cannot start raises, whatever ``required`` says
        atexit.register(_close_at_exit, weakref.ref(self))  # a forgotten close() still ends the file properly

    # ----------------------------------------------------------------------------------------- public API
    def log(self, td: TensorDictBase, time_dim: int | None = None) -> None:
        """Log a step tensordict ``[W]``, a rollout ``[W, T]``, or an unbatched env's rollout ``[T]``.

        A tensordict without ``next`` (as from ``env.reset()``) logs the states it holds as episode starts.
        See ``microbot.logging.gather.batch_layout`` for ``time_dim``.
        """
        if self._disabled:
            return
        if self._closed:
            raise LoggingError(f"RolloutLogger for {self.base_path} is closed")
        layout = G.batch_layout(td, time_dim)
        try:
            self._setup(td, layout)
            if self._disabled:  # setting up the constructor's obstacles or path failed (required=False)
                return
            self._sink.check()
            self._stage(td, layout)
            self._drain(block=False)
            if self.flush_interval_s is not None and time.monotonic() - self._last_drain > self.flush_interval_s:
                self._drain(block=True)
        except LoggingError as e:
            self._fail(e)

    def training(self, scalars: Mapping[str, float], skipped: int = 0) -> None:
        """A training batch's scalars (the fields of ``microbot.TrainingBatch``) on ``/training`` at the log time,
        after ``skipped`` control steps that ran unlogged (its rollout, if not sampled) moved the sim clock on."""
        if skipped and not self._disabled:
            self._frame += int(skipped)
            self._clock.skip(self._frame)
        self._guarded("training", dict(scalars))

    def set_obstacles(self, obstacles, world: int | None = None) -> None:
        """Obstacles in m (dicts, see ``scene.obstacle_primitives``): a list for every logged world (or just
        ``world``), or a mapping world index -> list. Shown from the current time on."""
        for obs in _values(obstacles):
            S.obstacle_primitives(obs)  # validate here, where the caller sees the error
        per = self._per_world(obstacles, "obstacles", world)
        if per:
            self._guarded("set_obstacles", {w: list(obs) for w, obs in per.items()})

    def set_path(self, path, world: int | None = None) -> None:
        """A planned path, (K, 3) in m: one array for every logged world (or just ``world``) or a mapping."""
        for p in _values(path):
            S.check_path(p)
        per = {w: S.check_path(p) for w, p in self._per_world(path, "planned path", world).items()}
        if per:
            self._guarded("set_path", per)

    def log_image(self, camera: str, image, world: int = 0, time_ns: int | None = None) -> None:
        """Log one camera frame (uint8 HxW, HxWx1 or HxWx3 RGB) as JPEG on ``/env<world>/camera/<camera>``.

        Needs a logged step first (the image's frame ``env<world>`` is placed by the scene's transforms)."""
        if self._disabled:
            return
        if self.worlds is None or world not in self.worlds:
            raise ValueError(f"log_image: world {world} is not a logged world ({self.worlds}); log a step first")
        img = check_image(np.asarray(image), f"image from camera {camera!r}")
        self._guarded("image", camera, world, img, t_ns=time_ns)

    def warn(self, message: str, world: int | None = None) -> None:
        """A warning on ``/log`` (and Python's ``logging``) at the current log time."""
        _log.warning(message)
        self._guarded("message", "warning", message, world)

    def info(self, message: str, world: int | None = None) -> None:
        """An info line on ``/log`` at the current log time."""
        self._guarded("message", "info", message, world)

    def end_episodes(self, outcomes: Mapping[int, str]) -> None:
        """End the running episodes of some worlds with the app's own outcome (world index -> text, e.g.
        ``{0: "finished: 12 of 12 waypoints reached"}``), at the current log time, on ``/episodes`` and ``/log``.
        For apps whose episodes end by their own rule rather than the env's ``done`` (the follower, navigation)."""
        self._guarded("end_episodes", {int(w): str(v) for w, v in outcomes.items()})

    def flush(self) -> None:
        """Write out everything staged and finish the current MCAP chunk (waits for the writer process)."""
        if self._disabled or self._sink is None:
            return
        try:
            self._drain(block=True)
            self._sink.flush()
        except LoggingError as e:
            self._fail(e)

    def close(self) -> None:
        """Write out what is staged and close the current segment (summary, indexes). Safe to call twice."""
        if self._closed:
            return
        try:
            if not self._disabled and self._sink is not None:
                self._drain(block=True)
                self._sink.close(self._clock.now())
        except LoggingError as e:
            self._closed = True
            self._fail(e)
        finally:
            self._closed = True

    def __enter__(self) -> RolloutLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def paths(self) -> list[Path]:
        """Segment files this logger wrote, in order (with ``background``: as of the last flush/close)."""
        return self._sink.paths if self._sink is not None else []

    @property
    def live_stats(self) -> dict | None:
        """The live view's counts (``address``, ``clients_max``, ``sent``, ``dropped``, ...; final after
        ``close()``, with ``background`` as of the last flush/close); None without a live view."""
        return self._sink.live_stats if self._sink is not None else None

    @property
    def frames_logged(self) -> int:
        """Control steps logged so far (each covering all logged worlds)."""
        return self._frame

    @property
    def segment_count(self) -> int:
        """Segment files of this run on disk now: earlier runs' (kept by ``resume``) and this logger's."""
        return len(existing_segments(self.base_path))

    # ----------------------------------------------------------------------------------------- failures
    def _fail(self, e: LoggingError) -> None:
        first = not self._disabled
        self.failed = self.failed or e
        self._disabled = True
        self._staged.clear()
        if first and self._sink is not None:
            self._sink.abort()
        if self.required or isinstance(e, LiveViewError):  # a live view asked for by name: an error, always
            raise e
        live = "; the live view, which serves what the log writes, is off too" if self._live else ""
        if first:
            warnings.warn(f"rollout logging turned off: {e}{live}; the run goes on without it (required=False)",
                          RuntimeWarning, stacklevel=3)

    def _guarded(self, name: str, *args, t_ns: int | None = None) -> None:
        """``sink.send(name, *args, time)`` after what is staged (keeping the file in time order), at ``t_ns`` or
        the current log time, turning I/O errors into the ``required`` policy."""
        if self._disabled or self._sink is None:
            return
        try:
            self._drain(block=True)
            self._sink.send(name, *args, self._clock.now() if t_ns is None else int(t_ns))
        except LoggingError as e:
            self._fail(e)

    # ----------------------------------------------------------------------------------------- setup
    def _setup(self, td: TensorDictBase, layout: str) -> None:
        # planning the columns reads every key; redo it only when the key counts change (or a key vanishes)
        nxt = td.get("next", None)
        sig = (layout, len(td.keys()), -1 if nxt is None else len(nxt.keys()))
        if sig != self._plan_sig:
            self._cols, self._plan_sig = G.plan_columns(td, self.cameras), sig
        w = G.num_worlds(td, layout)
        if self._num_worlds is None:
            self._num_worlds = w
            self.worlds, self._sel = G.choose_worlds(self._worlds_arg, w, td.device)
            self._sink.send("setup", w, list(self.worlds))
            if self._obstacles_arg is not None:
                self.set_obstacles(self._obstacles_arg)
            if self._path_arg is not None:
                self.set_path(self._path_arg)
        elif w != self._num_worlds:
            raise ValueError(f"this logger logs {self._num_worlds} worlds, got a tensordict with {w} "
                             f"(batch_size {tuple(td.batch_size)})")
        if isinstance(self._sel, torch.Tensor) and self._sel.device != td.device:
            self._sel = self._sel.to(td.device)

    def _per_world(self, value, what: str, world: int | None) -> dict[int, object]:
        if isinstance(value, Mapping):
            return {int(w): v for w, v in value.items()}
        if world is not None:
            return {int(world): value}
        if self.worlds is None:  # before the first log(): remember and apply to every logged world then
            if what == "obstacles":
                self._obstacles_arg = value
            else:
                self._path_arg = value
            return {}
        return dict.fromkeys(self.worlds, value)

    # ----------------------------------------------------------------------------------------- hot path
    def _stage(self, td: TensorDictBase, layout: str) -> None:
        try:
            floats, bools, ints, ev = G.gather(td, self._cols, layout, self._sel)
        except KeyError:  # a key of the plan is gone: plan again (raises ValueError if a required one is)
            self._cols, self._plan_sig = G.plan_columns(td, self.cameras), None
            floats, bools, ints, ev = G.gather(td, self._cols, layout, self._sel)
        cols = self._cols
        steps = G.num_steps(td, layout)
        root_t, next_t = self._clock.block(self._frame, steps, cols.has_next)
        images = G.gather_images(td, cols, layout, self._sel) if cols.cameras else {}
        seen = G.seen_frames(td, layout, self._sel, self._seen, root_t, next_t) if self._seen is not None else []
        self._staged.append(G.Staged(floats, bools, ints, ev, cols, steps, root_t, next_t, self._frame, images,
                                     seen))
        if cols.has_next:
            self._frame += steps

    def _drain(self, block: bool) -> None:
        """Hand staged blocks to the sink: all of them if ``block``, else once ``process_every`` steps wait and
        the newest block has reached the host (then all older ones have, too: one CUDA stream)."""
        if block:
            self._last_drain = time.monotonic()
        if not self._staged:
            return
        if not block and (sum(s.steps for s in self._staged) < self.process_every or not self._staged[-1].ready()):
            return
        staged, self._staged = self._staged, []
        group: list[G.Staged] = []
        for st in staged:  # consecutive blocks with the same columns go as one (numpy amortised)
            if group and st.cols.signature != group[0].cols.signature:
                self._hand_over(group)
                group = []
            group.append(st)
        self._hand_over(group)

    def _hand_over(self, group: list[G.Staged]) -> None:
        st, F, B, I = G.merge(group)  # noqa: E741
        self._sink.send("block", st.cols, F, B, I, st.times_root, st.times_next, st.first_frame, st.images, st.seen)


def _close_at_exit(ref) -> None:
    lg = ref()
    if lg is not None and not lg._closed:
        try:
            lg.close()
        except Exception as e:
            _log.warning("closing rollout log at exit failed: %s", e)
