"""One Foxglove channel per topic, of the type its messages have: the same for the MCAP file and the live view.

``/scene/*`` carry ``foxglove.SceneUpdate``, ``/tf`` and ``/tf_static`` ``foxglove.FrameTransforms``, ``/log``
``foxglove.Log``, ``/env<w>/camera/<name>`` ``foxglove.CompressedImage``; ``/episodes``, ``/env<w>/plot`` and
``/training`` are JSON with microbot's named JSON Schemas (``schemas``).
"""
from __future__ import annotations

import re

import foxglove
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, LogChannel, SceneUpdateChannel

from .schemas import (
    EPISODE_EVENT_SCHEMA,
    STEP_PLOT_SCHEMA,
    TOPIC_EPISODES,
    TOPIC_LOG,
    TOPIC_SCENE_OBSTACLES,
    TOPIC_SCENE_PATH,
    TOPIC_SCENE_STATIC,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    TOPIC_TRAINING,
    TRAINING_BATCH_SCHEMA,
)

_TYPED = {TOPIC_SCENE_STATIC: SceneUpdateChannel, TOPIC_SCENE_OBSTACLES: SceneUpdateChannel,
          TOPIC_SCENE_PATH: SceneUpdateChannel, TOPIC_TF: FrameTransformsChannel,
          TOPIC_TF_STATIC: FrameTransformsChannel, TOPIC_LOG: LogChannel}
_PLOT = re.compile(r"/env\d+/plot")
_CAMERA = re.compile(r"/env\d+/camera/[^/]+")


def open_channel(topic: str, context: foxglove.Context):
    """A new channel for ``topic`` on ``context``; ``ValueError`` for a topic microbot does not write."""
    if topic in _TYPED:
        return _TYPED[topic](topic, context=context)
    if topic == TOPIC_EPISODES:
        return foxglove.Channel(topic, schema=EPISODE_EVENT_SCHEMA, context=context)
    if topic == TOPIC_TRAINING:
        return foxglove.Channel(topic, schema=TRAINING_BATCH_SCHEMA, context=context)
    if _PLOT.fullmatch(topic):
        return foxglove.Channel(topic, schema=STEP_PLOT_SCHEMA, context=context)
    if _CAMERA.fullmatch(topic):
        return CompressedImageChannel(topic, context=context)
    raise ValueError(f"not a microbot topic: {topic!r}")
