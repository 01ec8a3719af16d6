"""``LiveWorld``: one simulated world's true state on a live view, for the virtual rig (``microbot rig virtual``).

The rig's own control loop (RealEAS, logged with ``RolloutLogger(mode="rig", live=...)``) sees what its cameras
and tracker report and the target it was given; the virtual rig behind it knows the truth but no target. This
streams that truth on the same topics, schemas and layout as a run's log: the workspace, coils and MR (no target)
on ``/scene/static``, ``world -> env0`` on ``/tf_static``, the MR's pose on ``/tf``, a ``microbot.StepPlot`` row on
``/env0/plot`` (coil currents, |B|, position; no distance or reward, as there is no target) and both camera views
on ``/env0/camera/<view>``. Times (ns): each message at the time of what it shows, as the rig gives it (``t_ns``:
a camera frame at its capture time, a state at its own; by default the host clock now), so the server's clock
(``LiveServer``'s time messages) runs on the rig's time, a virtual clock's too. Lengths m, currents A, field T.
"""
from __future__ import annotations

import time

import numpy as np
from foxglove.messages import CompressedImage, FrameTransform, FrameTransforms, Quaternion, Vector3

from microbot.logging import scene as S
from microbot.logging.rows import compact, finite_or_none
from microbot.logging.schemas import (
    DISPLAY_FRAME,
    TOPIC_SCENE_STATIC,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    camera_topic,
    env_frame,
    mr_frame,
)
from microbot.logging.schemas import plot_topic as _plot_topic
from microbot.spec import ROI

from .address import LiveAddress
from .server import LiveServer

try:
    from orjson import dumps as _dumps
except ImportError:  # pragma: no cover - orjson is a dependency
    import json

    def _dumps(obj) -> bytes:
        return json.dumps(obj).encode()

WORLD = 0


def _tf(parent: str, child: str, t_ns: int, xyz, q=S.IDENTITY) -> FrameTransform:
    return FrameTransform(timestamp=S.ns_to_timestamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                          rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


class LiveWorld:
    """Serve one world's state live on ``address``; ``step`` every state, ``image`` every camera frame."""

    def __init__(self, address: LiveAddress, roi: ROI, floor_z: float, coils: list | None,
                 views=("top", "side")) -> None:
        """``roi`` and ``floor_z`` (m) as the world has them; ``coils`` as ``FieldModel.coil_poses()`` gives them
        (None: the paper EAS's)."""
        self.roi = roi
        topics = [TOPIC_SCENE_STATIC, TOPIC_TF_STATIC, TOPIC_TF, _plot_topic(WORLD),
                  *(camera_topic(WORLD, v) for v in views)]
        self.server = LiveServer(address, topics)
        self.start_ns = time.time_ns()
        self.steps = 0
        self._step_ns = self.start_ns - 1  # the last state's log time
        t = self.start_ns
        self.server.publish(TOPIC_TF_STATIC, FrameTransforms(transforms=[_tf(DISPLAY_FRAME, env_frame(WORLD), t,
                                                                             (0, 0, 0))]), t, static=True)
        coils = S.check_coil_poses(S.default_coil_poses() if coils is None else coils)
        scene = S.static_scene([WORLD], roi, floor_z, coils, t, target=False)
        self.server.publish(TOPIC_SCENE_STATIC, scene, t, static=True)

    @property
    def url(self) -> str:
        return self.server.url

    def step(self, position, axis, currents, field=None, t_ns: int | None = None) -> None:
        """The state at ``t_ns`` (ns; None: now on the host clock): MR ``position`` (3,) m, magnetisation ``axis``
        (3,), coil ``currents`` (8,) A and the ``field`` at the MR (3,) T or None."""
        t = time.time_ns() if t_ns is None else int(t_ns)
        t = self._step_ns = max(t, self._step_ns + 1)  # never before the static scene, never twice
        pos, ax = np.asarray(position, float), np.asarray(axis, float)
        if np.isfinite(pos).all():
            tf = _tf(env_frame(WORLD), mr_frame(WORLD), t, pos, S.quat_z_to(ax))
            self.server.publish(TOPIC_TF, FrameTransforms(transforms=[tf]), t)
        half, centre = np.asarray(self.roi.size) / 2, np.asarray(self.roi.centre)
        row = {"world": WORLD, "episode": 0, "step": self.steps, "time_s": (t - self.start_ns) * 1e-9,
               "currents_A": finite_or_none([float(c) for c in currents]), "mr_pos_m": finite_or_none(pos.tolist()),
               "mr_axis": finite_or_none(ax.tolist()),
               "out_of_roi": bool((np.abs(pos - centre) > half).any()), "done": False, "terminated": False,
               "truncated": False}
        if field is not None:
            b = np.asarray(field, float)
            row |= {"field_T": finite_or_none(b.tolist()),
                    "field_magnitude_mT": finite_or_none(float(np.linalg.norm(b) * 1e3))}
        self.server.publish(_plot_topic(WORLD), _dumps(compact(row)), t)
        self.steps += 1

    def image(self, view: str, jpeg: bytes, t_ns: int | None = None) -> None:
        """One JPEG frame of camera ``view``, captured at ``t_ns`` (ns; None: now on the host clock)."""
        t = max(time.time_ns() if t_ns is None else int(t_ns), self.start_ns)  # never before the static scene
        self.server.publish(camera_topic(WORLD, view), CompressedImage(
            timestamp=S.ns_to_timestamp(t), frame_id=env_frame(WORLD), data=jpeg, format="jpeg"), t)

    def close(self) -> dict:
        return self.server.close()
