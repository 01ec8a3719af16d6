"""Topic names and the named JSON Schemas of microbot's own MCAP channels.

Everything Foxglove already has a well-known schema for (scene, transforms, logs, images) uses it; the per-step
plot data and the episode events are JSON with the explicit schemas below, so Foxglove's Plot and Raw Messages
panels show field names and a reader can validate every message. Units are SI except the fields named ``_mm``
and ``_mT`` (display edges, for readable plot axes).
"""
from __future__ import annotations

from typing import Any

DISPLAY_FRAME = "world"

TOPIC_SCENE_STATIC = "/scene/static"  # workspace, floor, coils, MR and target bodies (frame-locked)
TOPIC_SCENE_OBSTACLES = "/scene/obstacles"
TOPIC_SCENE_PATH = "/scene/path"
TOPIC_TF = "/tf"  # foxglove.FrameTransforms: env<w> -> env<w>/mr, env<w>/target of every logged world, per step
# (a rig's log also env<w> -> env<w>/mr_tracked)
TOPIC_TF_STATIC = "/tf_static"  # foxglove.FrameTransforms: world -> env<w> of every logged world, once per segment
TOPIC_LOG = "/log"  # foxglove.Log: episode starts/ends, warnings
TOPIC_EPISODES = "/episodes"  # microbot.EpisodeEvent
TOPIC_TRAINING = "/training"  # microbot.TrainingBatch: one message per training batch (training logs only)


def env_frame(world: int) -> str:
    """Frame of world ``world``'s workspace (origin = ROI centre)."""
    return f"env{world}"


def mr_frame(world: int) -> str:
    return f"env{world}/mr"


def mr_tracked_frame(world: int) -> str:
    """Frame of the MR where a rig's tracker placed it (rig logs only; ``env<w>/mr`` is then the true MR where the
    rig knows it, a virtual rig, else the tracked one too)."""
    return f"env{world}/mr_tracked"


def target_frame(world: int) -> str:
    return f"env{world}/target"


def plot_topic(world: int) -> str:
    """Per-step plot data (microbot.StepPlot) of world ``world``."""
    return f"/env{world}/plot"


def camera_topic(world: int, name: str) -> str:
    """foxglove.CompressedImage topic of camera ``name`` (e.g. ``top``) in world ``world``."""
    return f"/env{world}/camera/{name}"


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _vec(n: int, description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": description}


# One JSON type per field and no unions: Foxglove-compatible viewers turn these schemas into message definitions
# (Lichtblick/Foxglove ``parseJsonSchema``) and reject a field whose "type" is a list or missing. A value the env
# did not report, or a non-finite one (JSON has no NaN; the logger also logs a warning), is left out of the message,
# so every message validates against its own schema; ``required`` lists only the fields every message has.
STEP_PLOT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "microbot.StepPlot",
    "description": "One world's state after a control step, or at an episode start (then without reward and "
                   "action). A field the env does not report, or whose value is not finite, is left out.",
    "type": "object",
    "properties": {
        "world": {"type": "integer", "minimum": 0, "description": "index of the world in the env batch"},
        "episode": {"type": "integer", "minimum": 0, "description": "episode counter of this world in this log"},
        "step": {"type": "integer", "minimum": 0, "description": "control steps since the episode started"},
        "time_s": {"type": "number", "description": "simulated time in s since the run's start (wall clock: "
                                                     "host time since the logger started)"},
        "distance_m": _num("|mr_pos - target_pos| in m"),
        "distance_mm": _num("the same in mm, for the Plot panel"),
        "reward": _num("reward of the step that led here (not at an episode start)"),
        "currents_A": _vec(8, "coil currents applied during the last control period, A"),
        "action": _vec(8, "normalised action in [-1, 1] that led here (not at an episode start)"),
        "mr_pos_m": _vec(3, "MR position, m"),
        "mr_pos_observed_m": _vec(3, "MR position the camera/tracker reported, m (only where the env reports it)"),
        "target_pos_m": _vec(3, "target position, m"),
        "mr_axis": _vec(3, "unit vector of the MR's magnetisation axis"),
        "field_T": _vec(3, "magnetic field at the MR, T (where the env reports it)"),
        "field_magnitude_mT": _num("|field| in mT (where the env reports it)"),
        "out_of_roi": {"type": "boolean"},
        "done": {"type": "boolean"},
        "terminated": {"type": "boolean"},
        "truncated": {"type": "boolean"},
    },
    "required": ["world", "episode", "step", "time_s", "out_of_roi", "done", "terminated", "truncated"],
    "additionalProperties": False,
}

EPISODE_EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "microbot.EpisodeEvent",
    "description": "An episode of one world started or ended.",
    "type": "object",
    "properties": {
        "world": {"type": "integer", "minimum": 0},
        "episode": {"type": "integer", "minimum": 0},
        "event": {"type": "string", "enum": ["start", "end"]},
        "time_s": {"type": "number", "description": "simulated time in s since the run's start"},
        "distance_m": _num("distance at this event, m (final distance for 'end'; left out where not finite)"),
        "steps": {"type": "integer", "minimum": 0, "description": "episode length ('end' only)"},
        "return": _num("sum of rewards ('end' only; left out where not finite)"),
        "terminated": {"type": "boolean"},
        "truncated": {"type": "boolean"},
        "out_of_roi": {"type": "boolean"},
        "interrupted": {"type": "boolean", "description": "ended by a new rollout/reset without done"},
        "outcome": {"type": "string", "description": "how the app that ran it judged the episode, where it "
                                                     "says (e.g. the follower: waypoints reached)"},
    },
    "required": ["world", "episode", "event", "time_s", "terminated", "truncated", "out_of_roi", "interrupted"],
    "additionalProperties": False,
}


def _count(description: str) -> dict[str, Any]:
    return {"type": "integer", "minimum": 0, "description": description}


# What a learner reports of a batch (``microbot.apps.training``: the history row of summary.json, the TensorBoard
# scalars); a field the learner does not report (PPO's losses for SAC, and back) or that is not finite is left out.
TRAINING_BATCH_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "microbot.TrainingBatch",
    "description": "One training batch, once the learner has learned from it: progress, the episodes that ended "
                   "in it, the losses as the learner reports them. A field the learner does not report, or whose "
                   "value is not finite, is left out.",
    "type": "object",
    "properties": {
        "frames": _count("training frames so far (every rank's; carried over a resume)"),
        "batch": _count("training batches so far (carried over a resume)"),
        "time_s": {"type": "number", "description": "log time in s since this log's start: the training's sim time "
                                                     "per world (host time on the rig's wall clock)"},
        "wall_s": _num("training wall time so far, s (carried over a resume)"),
        "frames_per_s": _num("frames so far over the training's wall time so far"),
        "episodes": _count("episodes that ended in this batch"),
        "episode_return": _num("mean return of the episodes that ended in this batch"),
        "final_distance_um": _num("mean final MR-target distance of those episodes, um"),
        "lr": _num("learning rate of this batch's updates"),
        "collect_s": _num("wall time collecting the batch, s"),
        "learn_s": _num("wall time learning from it, s"),
        "loss_objective": _num("PPO: clipped surrogate (actor) loss, mean over the minibatches"),
        "loss_critic": _num("PPO: critic (value) loss, mean over the minibatches"),
        "action_std": _num("mean standard deviation of the policy's actions"),
        "loss_actor": _num("off-policy: actor loss, mean over the batch's gradient steps"),
        "loss_qvalue": _num("off-policy: Q-value (critic) loss, mean over the batch's gradient steps"),
        "alpha": _num("SAC: entropy coefficient"),
        "entropy": _num("SAC: policy entropy"),
        "grad_steps": _count("off-policy: gradient steps so far"),
    },
    "required": ["frames", "batch", "time_s"],
    "additionalProperties": False,
}


JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    STEP_PLOT_SCHEMA["title"]: STEP_PLOT_SCHEMA,
    EPISODE_EVENT_SCHEMA["title"]: EPISODE_EVENT_SCHEMA,
    TRAINING_BATCH_SCHEMA["title"]: TRAINING_BATCH_SCHEMA,
}
