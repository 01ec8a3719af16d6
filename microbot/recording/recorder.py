"""``Recorder``: turns staged blocks of steps into MCAP messages, in time order, through a ``McapWriter``.

It runs in the logging process (``InlineSink``) or in the background writer process (``worker``), and is driven
through the same few methods either way: ``setup``, ``block``, ``set_obstacles``, ``set_path``, ``image``,
``message``, ``training``, ``flush``, ``close``. The caller owns the clock and passes every time in ns (see ``clock``).

Per segment it first writes the static scene (workspace, floor, coils, MR and target bodies on ``/scene/static``,
the ``world -> env<w>`` transforms on ``/tf_static``, obstacles, paths, and a ``microbot.run`` metadata record); per
step one ``/tf`` message moving the MR and target frames of every logged world and one ``/env<w>/plot`` row per
logged world; episode starts and ends on ``/episodes`` and ``/log``; warnings on ``/log``; camera frames as JPEG on
``/env<w>/camera/<name>``; a training log's scalars on ``/training``, one message per batch.

A rig's log (mode ``rig``) also moves ``env<w>/mr_tracked`` (the tracker's ``mr_pos_observed``, drawn as a marker)
beside ``env<w>/mr`` (the true MR where the rig reports it, ``mr_pos_true``: a virtual rig; else the tracked one),
and logs the frames its tracker used (``gather.seen_frames``) at their capture time, never before the segment's
first message (its static scene).

A viewer that seeks keeps the newest message of each topic: so every ``/tf`` message moves every logged world's
frames (a frame whose position is not finite keeps its last known place), and ``/tf_static`` holds every
``world -> env<w>``; the frames of every entity then reach the display frame at any time. With ``cfg.live`` each
message also goes to a ``live.LiveServer`` (the live view), which never blocks.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from foxglove.messages import CompressedImage, FrameTransform, FrameTransforms, Log, LogLevel, Quaternion, Vector3

import microbot
from microbot.live.address import check_free
from microbot.live.server import LiveAddress, LiveServer
from microbot.live.session import LiveSession
from microbot.logging import rows as R
from microbot.logging import scene as S
from microbot.logging.episodes import EpisodeTracker
from microbot.logging.errors import LiveViewError
from microbot.logging.images import encode_jpeg
from microbot.logging.schemas import (
    DISPLAY_FRAME,
    TOPIC_EPISODES,
    TOPIC_LOG,
    TOPIC_SCENE_OBSTACLES,
    TOPIC_SCENE_PATH,
    TOPIC_SCENE_STATIC,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    TOPIC_TRAINING,
    camera_topic,
    env_frame,
    mr_frame,
    mr_tracked_frame,
    plot_topic,
    target_frame,
)
from microbot.logging.writer import McapWriter
from microbot.spec import ROI

try:  # orjson encodes a plot message ~20x faster than the standard library (the hot path's biggest cost)
    from orjson import dumps as _dumps
except ImportError:  # pragma: no cover - exercised only where orjson is missing
    def _dumps(obj) -> bytes:
        return json.dumps(obj, allow_nan=False).encode()

LEVELS = {"info": LogLevel.Info, "warning": LogLevel.Warning}


@dataclass
class RecorderConfig:
    """What the recorder needs (picklable: it is sent to the writer process). Lengths m, currents A, times s/ns."""

    path: Path
    mode: str = "train"
    overwrite: bool = False
    resume: bool = False
    roi: ROI = field(default_factory=ROI)
    floor_z: float = -0.005
    coils: list = field(default_factory=list)  # scene.CoilPose
    world_spacing_m: float = 0.0
    i_max: float = 8.0
    control_period_s: float = 0.05
    wall_clock: bool = False
    start_ns: int = 0
    max_segment_bytes: int | None = 256 * 2**20
    chunk_size: int = 2**20
    flush_interval_s: float | None = 10.0
    image_every: int = 1
    jpeg_quality: int = 85
    metadata: dict = field(default_factory=dict)
    live: LiveAddress | LiveSession | None = None  # serve the messages live on this address too (a server of its
    # own), or on a command's session (shared with the command's other logs; in this process only)
    cameras: tuple = ()  # camera keys whose live topics open with the others (the rig's)
    training: bool = False  # a training log: its live view opens ``/training`` with the others


def _tf(parent: str, child: str, ts, xyz, q=S.IDENTITY) -> FrameTransform:
    return FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                          rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


class Recorder:
    """Messages of the logged worlds, written by one ``McapWriter`` (``paths``: its segment files so far)."""

    def __init__(self, cfg: RecorderConfig) -> None:
        self.cfg = cfg
        self.live: LiveServer | None = None  # started at ``setup``, once every topic is known (see LiveServer)
        self.live_stats: dict | None = None
        self._check_live()  # first: a taken port leaves no file
        try:
            self.writer = McapWriter(cfg.path, overwrite=cfg.overwrite, resume=cfg.resume,
                                     chunk_size=cfg.chunk_size, max_segment_bytes=cfg.max_segment_bytes)
        except Exception:
            self._close_live()
            raise
        self.worlds: list[int] | None = None
        self.num_worlds: int | None = None
        self.tracker: EpisodeTracker | None = None
        self.obstacles: dict[int, list] = {}
        self.paths_by_world: dict[int, np.ndarray] = {}
        self._static_written = False
        self._segment_t0 = 0  # ns: the open segment's first message (its static scene)
        self._last_flush = time.monotonic()
        self._last_tf: dict[str, tuple] = {}  # frame -> (translation, rotation) of its newest finite transform

    @property
    def paths(self) -> list[Path]:
        return self.writer.paths

    def _seconds(self, t_ns: int) -> float:
        return (t_ns - self.cfg.start_ns) * 1e-9

    # ------------------------------------------------------------------ driven by the logger
    def setup(self, num_worlds: int, worlds: list[int]) -> None:
        """The env's world count and the logged world indices (known at the first ``log``)."""
        self.num_worlds, self.worlds = num_worlds, list(worlds)
        self.frames = [(env_frame(w), mr_frame(w), target_frame(w)) for w in self.worlds]
        self.tracked = [mr_tracked_frame(w) for w in self.worlds] if self.cfg.mode == "rig" else None
        self.plots = [self.writer.plot(w) for w in self.worlds]
        self.tracker = EpisodeTracker(len(self.worlds))
        if self.cfg.live is not None and self.live is None:
            cams = [camera_topic(w, c.removeprefix("pixels_")) for w in self.worlds for c in self.cfg.cameras]
            train = [TOPIC_TRAINING] if self.cfg.training else []
            self._open_live([TOPIC_SCENE_STATIC, TOPIC_TF_STATIC, TOPIC_TF, TOPIC_LOG, TOPIC_EPISODES,
                             TOPIC_SCENE_OBSTACLES, TOPIC_SCENE_PATH, *map(plot_topic, self.worlds), *cams, *train])

    def set_obstacles(self, per_world: dict, t_ns: int) -> None:
        """Replace the obstacles of the given worlds (dicts in m, see ``scene.obstacle_primitives``) from ``t_ns``."""
        self.obstacles.update({w: list(obs) for w, obs in per_world.items()})
        if self._static_written and self.obstacles:
            self._emit(TOPIC_SCENE_OBSTACLES, self.writer.obstacles, S.obstacles_update(self.obstacles, t_ns), t_ns,
                       static=True)
        self.writer.check()

    def set_path(self, per_world: dict, t_ns: int) -> None:
        """Replace the planned paths ((K, 3) arrays in m) of the given worlds from ``t_ns``."""
        self.paths_by_world.update(per_world)
        if self._static_written and self.paths_by_world:
            self._emit(TOPIC_SCENE_PATH, self.writer.path, S.path_update(self.paths_by_world, t_ns), t_ns, static=True)
        self.writer.check()

    def image(self, camera: str, world: int, img: np.ndarray, t_ns: int) -> None:
        """One camera frame (uint8, see ``images.check_image``) as JPEG at ``t_ns``."""
        data = encode_jpeg(img, self.cfg.jpeg_quality, f"image from camera {camera!r}")
        msg = CompressedImage(timestamp=S.ns_to_timestamp(t_ns), frame_id=env_frame(world), data=data, format="jpeg")
        self._emit(camera_topic(world, camera.removeprefix("pixels_")), self.writer.image(world, camera), msg, t_ns)
        self.writer.check()

    def message(self, level: str, text: str, world: int | None, t_ns: int) -> None:
        """A ``foxglove.Log`` line (``level`` ``"info"`` or ``"warning"``) named ``env<world>`` or ``microbot``."""
        name = "microbot" if world is None else env_frame(world)
        msg = Log(timestamp=S.ns_to_timestamp(t_ns), level=LEVELS[level], message=text, name=name)
        self._emit(TOPIC_LOG, self.writer.log, msg, t_ns)

    def training(self, scalars: dict, t_ns: int) -> None:
        """One training batch's scalars (``rows.training_row``: the fields ``microbot.TrainingBatch`` names) on
        ``/training`` at ``t_ns``."""
        self._emit(TOPIC_TRAINING, self.writer.training(), _dumps(R.training_row(scalars, self._seconds(t_ns))), t_ns)
        self.writer.check()

    def end_episodes(self, outcomes: dict, t_ns: int) -> None:
        """End the running episodes of the given worlds (world index -> the app's word on how it went, e.g.
        ``"finished: 12 of 12 waypoints reached"``) at ``t_ns``; an episode not running is left alone."""
        if self.tracker is None:
            return
        for j, w in enumerate(self.worlds):
            if w in outcomes and self.tracker.active[j]:
                self._end(j, t_ns, True, False, outcome=str(outcomes[w]))
        self.writer.check()

    def block(self, cols, F, B, I, times_root, times_next, first_frame: int, images: dict,  # noqa: E741
              seen: list = ()) -> None:
        """All messages of a block of T steps x k worlds (arrays (T, k, columns), times (T,) ns); ``seen``: a rig
        tracker's frames, ``(t, j, view, image, ns)`` (``gather.seen_frames``)."""
        finite = bool(np.isfinite(F).all())
        root = R.Side(F, B, cols, "r.", self.cfg.roi, finite)
        nxt = R.NextSide(F, B, I, cols, self.cfg.roi, finite, self.cfg.i_max) if cols.has_next else None
        root_sc = nxt.step_count - 1 if nxt is not None and nxt.step_count is not None else None
        start = self.tracker.starts(root.state(), nxt.state() if nxt else None, root_sc,
                                    nxt.done_raw if nxt else None)
        by_step: dict[int, list] = {}
        for t, *frame in seen:
            by_step.setdefault(int(t), []).append(frame)
        for t in range(F.shape[0]):
            tr, tn = int(times_root[t]), int(times_next[t])
            fresh = self._segment_start(tr)
            self._roots(root, root_sc, t, tr, np.flatnonzero(start[t]).tolist(), fresh)
            for j, view, img, t_ns in by_step.get(t, ()):
                self.image(view, self.worlds[j], img, max(int(t_ns), self._segment_t0))
            if nxt is not None:
                self._steps(nxt, t, tn)
            self._images(images, t, first_frame, tn if nxt is not None else tr, every=nxt is not None)
            self.writer.check()
        self.tracker.finish_block((nxt or root).state()[-1], nxt is not None, start)
        self._maybe_flush()

    def flush(self) -> None:
        self.writer.flush()
        self._last_flush = time.monotonic()

    def close(self, t_ns: int) -> None:
        """Note the episodes still running, then close the segment with its summary and indexes."""
        if self.tracker is not None and self.writer.is_open:
            for j in self.tracker.running():
                w = self.worlds[j]
                self.message("info", f"env{w} episode {self.tracker.episode[j]} still running when the log closed "
                                     f"({self.tracker.steps[j]} steps)", w, t_ns)
            self.writer.check()
        try:
            self.writer.close()
        finally:
            self._close_live()

    def abort(self) -> None:
        self.writer.abort()
        self._close_live()

    def _check_live(self) -> None:
        """``LiveViewError`` unless the live view asked for can start (its port is free) or runs already."""
        live = self.cfg.live
        if isinstance(live, LiveSession):
            live.check()
        elif live is not None:
            try:
                check_free(live)
            except ValueError as e:
                raise LiveViewError(f"cannot start the live view server on {live}: {e}") from None

    def _open_live(self, topics: list[str]) -> None:
        """Start the live server with every topic of the log (a session's: attach to it)."""
        live = self.cfg.live
        self.live = live.attach(topics) if isinstance(live, LiveSession) else LiveServer(live, topics)

    def _close_live(self) -> None:
        """Stop the log's own live server, or leave the session's running; keep the counts in ``live_stats``."""
        if self.live is not None:
            shared = isinstance(self.cfg.live, LiveSession)
            self.live_stats = self.cfg.live.detach() if shared else self.live.close()
            self.live = None

    def _emit(self, topic: str, channel, msg, t_ns: int, static: bool = False) -> None:
        """``msg`` to the MCAP ``channel`` and, with a live view, to its clients (``static``: kept for late ones)."""
        channel.log(msg, log_time=t_ns)
        if self.live is not None:
            self.live.publish(topic, msg, t_ns, static)

    # ------------------------------------------------------------------ per step
    def _segment_start(self, t_ns: int) -> bool:
        """Write the static scene if this segment has none yet (rolling over first if the segment is full)."""
        if self._static_written and self.writer.full:
            self.writer.rollover()
            self._static_written = False
        if self._static_written:
            return False
        self._static(t_ns)
        return True

    def _roots(self, root: R.Side, root_sc, t: int, tr: int, starts: list[int], fresh: bool) -> None:
        """Root-state transforms (of every world, where a segment or an episode starts) and the episode starts."""
        if fresh or starts:
            self._transforms(root, t, tr)
        tk = self.tracker
        for j in starts:
            if tk.active[j]:
                self._end(j, tr, False, False, interrupted=True)
            dist, oor = root.dist[t][j], bool(root.oor[t][j])
            tk.begin(j, dist, oor)
            w, ep = self.worlds[j], tk.episode[j]
            step0 = int(root_sc[t, j]) if root_sc is not None else 0
            self._emit(plot_topic(w), self.plots[j],
                       _dumps(R.start_row(w, ep, self._seconds(tr), root, t, j, step0)), tr)
            self._event(R.episode_event(w, ep, "start", self._seconds(tr), dist, out_of_roi=oor), tr)
            self.message("info", R.start_text(w, ep, dist, root.tgt[t][j]), w, tr)

    def _transforms(self, side: R.Side, t: int, t_ns: int) -> None:
        """One ``/tf`` message placing every logged world's MR and target frames at step ``t`` of ``side``."""
        ts = S.ns_to_timestamp(t_ns)
        tfs = []
        for j, (ef, mf, gf) in enumerate(self.frames):
            mr = side.true[t][j] if side.true is not None else side.pos[t][j]
            placed = [(mf, mr, side.quat[t][j] if side.quat else S.IDENTITY), (gf, side.tgt[t][j], S.IDENTITY)]
            if self.tracked is not None:
                seen = side.observed[t][j] if side.observed is not None else side.pos[t][j]
                placed.append((self.tracked[j], seen, S.IDENTITY))
            for frame, xyz, q in placed:
                if None in xyz:  # not finite: keep its last known place, so the frame stays reachable
                    xyz, q = self._last_tf.get(frame, (None, None))
                    if xyz is None:
                        continue
                else:
                    self._last_tf[frame] = (xyz, q)
                tfs.append(_tf(ef, frame, ts, xyz, q))
        if tfs:  # kept for the live view (static): a viewer that connects between sampled rollouts places every
            # world at once, from the newest transforms, and not only at the next sampled rollout
            self._emit(TOPIC_TF, self.writer.tf, FrameTransforms(transforms=tfs), t_ns, static=True)

    def _steps(self, nxt: R.NextSide, t: int, tn: int) -> None:
        """Next-state transforms, every logged world's plot row, warnings and episode ends of step ``t``."""
        self._transforms(nxt, t, tn)
        tk, time_s = self.tracker, self._seconds(tn)
        for j, w in enumerate(self.worlds):
            tk.step(j, nxt.reward[t][j], nxt.dist[t][j])
            step = nxt.step_count_l[t][j] if nxt.step_count_l is not None else tk.steps[j]
            self._emit(plot_topic(w), self.plots[j], _dumps(R.step_row(w, tk.episode[j], step, time_s, nxt, t, j)), tn)
            if nxt.oor[t][j] != tk.was_out[j] or nxt.alert[t][j]:
                self._warnings(nxt, t, j, tn)
            if nxt.done[t][j]:
                self._end(j, tn, bool(nxt.terminated[t][j]), bool(nxt.truncated[t][j]), out_of_roi=bool(nxt.oor[t][j]))

    def _warnings(self, nxt: R.NextSide, t: int, j: int, tn: int) -> None:
        tk, w = self.tracker, self.worlds[j]
        out = bool(nxt.oor[t][j])
        if out and not tk.was_out[j]:
            self.message("warning", R.left_roi_text(w, tk.episode[j], nxt.pos[t][j]), w, tn)
        tk.was_out[j] = out
        if not tk.warned[j] and (nxt.over[t, j] or nxt.bad[t, j]):
            tk.warned[j] = True
            self.message("warning", R.alert_text(w, tk.episode[j], nxt, t, j, self.cfg.i_max), w, tn)

    def _end(self, j: int, t_ns: int, terminated: bool, truncated: bool, *, out_of_roi: bool = False,
             interrupted: bool = False, outcome: str | None = None) -> None:
        w, ep = self.worlds[j], int(self.tracker.episode[j])
        steps, ret, dist = self.tracker.end(j)
        self._event(R.episode_event(w, ep, "end", self._seconds(t_ns), dist, steps, ret, terminated=terminated,
                                    truncated=truncated, out_of_roi=out_of_roi, interrupted=interrupted,
                                    outcome=outcome), t_ns)
        self.message("info", R.end_text(w, ep, steps, ret, dist, terminated=terminated, truncated=truncated,
                                        interrupted=interrupted, outcome=outcome), w, t_ns)

    def _event(self, event: dict, t_ns: int) -> None:
        self._emit(TOPIC_EPISODES, self.writer.episodes, _dumps(event), t_ns)

    def _images(self, images: dict, t: int, first_frame: int, t_ns: int, every: bool) -> None:
        """Camera frames of step ``t`` (every ``image_every``-th step; a reset's frames always)."""
        if every and (first_frame + t) % self.cfg.image_every != 0:
            return
        for name, imgs in images.items():
            for j, w in enumerate(self.worlds):
                self.image(name, w, imgs[t, j], t_ns)

    # ------------------------------------------------------------------ per segment
    def _static(self, t_ns: int) -> None:
        """The scene, the ``world -> env<w>`` transforms, obstacles, paths and run metadata of a new segment."""
        ts, cfg = S.ns_to_timestamp(t_ns), self.cfg
        per_row = max(1, math.ceil(math.sqrt(len(self.worlds))))
        tfs = [_tf(DISPLAY_FRAME, env_frame(w), ts, (cfg.world_spacing_m * (slot % per_row),
                                                     cfg.world_spacing_m * (slot // per_row), 0.0))
               for slot, w in enumerate(self.worlds)]
        self._emit(TOPIC_TF_STATIC, self.writer.tf_static, FrameTransforms(transforms=tfs), t_ns, static=True)
        self._emit(TOPIC_SCENE_STATIC, self.writer.static,
                   S.static_scene(self.worlds, cfg.roi, cfg.floor_z, cfg.coils, t_ns, tiled=cfg.world_spacing_m > 0,
                                  tracked=self.tracked is not None),
                   t_ns, static=True)
        self._static_written, self._segment_t0 = True, t_ns
        if self.obstacles:
            self._emit(TOPIC_SCENE_OBSTACLES, self.writer.obstacles, S.obstacles_update(self.obstacles, t_ns), t_ns,
                       static=True)
        if self.paths_by_world:
            self._emit(TOPIC_SCENE_PATH, self.writer.path, S.path_update(self.paths_by_world, t_ns), t_ns, static=True)
        self.writer.metadata("microbot.run", self._run_metadata())

    def _run_metadata(self) -> dict[str, str]:
        cfg = self.cfg
        return {
            "microbot_version": microbot.__version__, "mode": cfg.mode, "segment": str(self.writer.index),
            "num_worlds": str(self.num_worlds), "logged_worlds": json.dumps(self.worlds),
            "control_period_s": repr(cfg.control_period_s), "clock": "wall" if cfg.wall_clock else "sim",
            "start_time_ns": str(cfg.start_ns), "display_frame": DISPLAY_FRAME, **cfg.metadata,
        }

    def _maybe_flush(self) -> None:
        if self.cfg.flush_interval_s is not None and time.monotonic() - self._last_flush > self.cfg.flush_interval_s:
            self.flush()
