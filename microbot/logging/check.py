"""Verify a rollout MCAP file the way Foxglove will use it (used by the tests and ``microbot replay --check``).

Checks: CRCs (chunks, data and summary sections), a summary with statistics, chunk indexes and message indexes;
every message decodes (protobuf from the file's own FileDescriptorSet, JSON validated strictly against the
channel's own named JSON Schema, each of whose fields has a single type as viewers need); the timestamp inside each
Foxglove message equals its log time (the 3D panel looks transforms up at the message's own time); every frame a
scene entity or image uses reaches the display frame through FrameTransforms stamped no later than that message;
and the file shows whole where a viewer seeks (``check_seek``): at start + 0.1 s, the middle and the end, the
newest message of each topic alone carries a transform chain from every frame logged so far to the display frame.
"""
from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from .schemas import DISPLAY_FRAME

SEEK_AFTER_START_NS = 100_000_000  # the first seek time checked: 0.1 s after the first message


@dataclass
class CheckReport:
    path: Path
    messages: int = 0
    by_topic: Counter = field(default_factory=Counter)
    chunks: int = 0
    json_validated: int = 0
    protobuf_decoded: int = 0
    frames_checked: int = 0
    seek_times: list[int] = field(default_factory=list)  # log times (ns) at which check_seek passed
    decoded: dict[str, list] = field(default_factory=lambda: defaultdict(list), repr=False)  # topic -> [(t, obj)]
    # topic -> [(t, kind, frames)]: per FrameTransforms message its (child, parent) pairs, per SceneUpdate and
    # image the frames it draws in (what a viewer's seek needs)
    frames_by_topic: dict[str, list] = field(default_factory=lambda: defaultdict(list), repr=False)


    def transforms_at(self) -> dict[int, dict[str, object]]:
        """log time (ns) -> {child frame: FrameTransform} of the decoded ``/tf`` and ``/tf_static`` messages."""
        out: dict[int, dict[str, object]] = {}
        for topic in ("/tf_static", "/tf"):
            for t, msg in self.decoded.get(topic, []):
                for tf in msg.transforms:
                    out.setdefault(t, {})[tf.child_frame_id] = tf
        return out


class CheckError(AssertionError):
    """The file breaks one of the checks; the message says which and where."""


def _ts_ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def check_file(path: str | Path, keep: bool = True) -> CheckReport:
    """Run every check on ``path``; raises ``CheckError``. ``keep`` stores decoded messages in the report."""
    import jsonschema
    from mcap_protobuf.decoder import DecoderFactory

    path = Path(path)
    rep = CheckReport(path)
    factory = DecoderFactory()
    validators: dict[int, jsonschema.protocols.Validator] = {}
    decoders: dict[int, object] = {}
    tf_by_child: dict[str, list[tuple[int, str]]] = defaultdict(list)
    uses: list[tuple[int, str, str]] = []  # (time, frame, what)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise CheckError(f"{path}: no summary/statistics section (writer not closed?)")
        if not summary.chunk_indexes:
            raise CheckError(f"{path}: no chunk indexes in the summary")
        if any(not ci.message_index_offsets for ci in summary.chunk_indexes):
            raise CheckError(f"{path}: a chunk without message indexes")
        rep.chunks = len(summary.chunk_indexes)
        span = (None, None)  # first and last log time (ns)
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            span = (msg.log_time if span[0] is None else span[0], msg.log_time)
            rep.messages += 1
            rep.by_topic[channel.topic] += 1
            if schema is None:
                raise CheckError(f"{path}: channel {channel.topic} has no schema")
            if channel.message_encoding == "json":
                if schema.encoding != "jsonschema" or not schema.name or schema.name.startswith("schema-"):
                    raise CheckError(f"{channel.topic}: JSON channel needs a named JSON Schema, got "
                                     f"{schema.encoding!r} {schema.name!r}")
                v = validators.get(schema.id)
                if v is None:
                    js = json.loads(schema.data)
                    cls = jsonschema.validators.validator_for(js)
                    cls.check_schema(js)
                    _single_typed(js, channel.topic)
                    v = validators[schema.id] = cls(js)
                obj = json.loads(msg.data)
                errors = sorted(v.iter_errors(obj), key=str)
                if errors:
                    raise CheckError(f"{channel.topic} @ {msg.log_time}: {errors[0].message}")
                rep.json_validated += 1
            elif channel.message_encoding == "protobuf":
                dec = decoders.get(channel.id)
                if dec is None:
                    dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                obj = dec(msg.data)
                rep.protobuf_decoded += 1
                _foxglove_checks(schema.name, obj, msg.log_time, channel.topic, tf_by_child, uses)
                _note_frames(rep.frames_by_topic, schema.name, obj, msg.log_time, channel.topic)
            else:
                raise CheckError(f"{channel.topic}: unexpected message encoding {channel.message_encoding!r}")
            if keep:
                rep.decoded[channel.topic].append((msg.log_time, obj))
        counts = summary.statistics.channel_message_counts
        for cid, ch in summary.channels.items():
            if counts.get(cid, 0) != rep.by_topic[ch.topic]:
                raise CheckError(f"{ch.topic}: statistics say {counts.get(cid, 0)} messages, read "
                                 f"{rep.by_topic[ch.topic]}")
    for child in tf_by_child:
        tf_by_child[child].sort()
    for t, frame, what in uses:
        _chain(frame, t, tf_by_child, what)
        rep.frames_checked += 1
    if rep.messages:
        first, last = span
        for t in sorted({min(first + SEEK_AFTER_START_NS, last), (first + last) // 2, last}):
            check_seek(rep.frames_by_topic, t, path.name)
            rep.seek_times.append(t)
    return rep


def _note_frames(index, schema_name: str, obj, log_time: int, topic: str) -> None:
    if schema_name == "foxglove.FrameTransforms":
        index[topic].append((log_time, "tf", tuple((tf.child_frame_id, tf.parent_frame_id) for tf in obj.transforms)))
    elif schema_name == "foxglove.SceneUpdate":
        index[topic].append((log_time, "uses", tuple(e.frame_id for e in obj.entities)))
    elif schema_name == "foxglove.CompressedImage":
        index[topic].append((log_time, "uses", (obj.frame_id,)))


def latest_at(index: dict[str, list], t: int) -> dict[str, tuple]:
    """Topic -> the newest (time, kind, frames) at or before log time ``t`` (what a viewer holds after a seek)."""
    out = {}
    for topic, entries in index.items():
        older = [e for e in entries if e[0] <= t]
        if older:
            out[topic] = older[-1]
    return out


def check_seek(index: dict[str, list], t: int, what: str = "file") -> None:
    """At log time ``t``, the newest message of each transform topic alone must link every frame logged so far
    (every transform's child, every frame a scene entity or image draws in) to the display frame; else
    ``CheckError`` naming the frame, as a viewer's "Missing transform from frame ..." would."""
    held = latest_at(index, t)
    parent = {child: par for _, kind, pairs in held.values() if kind == "tf" for child, par in pairs}
    frames = {f for entries in index.values() for tt, kind, items in entries if tt <= t
              for f in ((c for c, _ in items) if kind == "tf" else items)}
    for frame in sorted(frames):
        seen, f = [], frame
        while f != DISPLAY_FRAME:
            if f in seen or f not in parent:
                topics = ", ".join(sorted(k for k, v in held.items() if v[1] == "tf"))
                raise CheckError(f"{what} seeked to {t} ns: frame {frame!r} does not reach {DISPLAY_FRAME!r} "
                                 f"through the newest message of each transform topic ({topics}); chain stops at "
                                 f"{f!r}")
            seen.append(f)
            f = parent[f]


def _single_typed(schema: dict, topic: str, where: str = "") -> None:
    """Every property has exactly one JSON ``type`` (as Foxglove-compatible viewers need), also inside
    objects and array items; raises ``CheckError`` naming the field."""
    for name, prop in schema.get("properties", {}).items():
        path = f"{where}{name}"
        if not isinstance(prop.get("type"), str):
            raise CheckError(f"{topic}: schema field {path} needs one JSON type, has {prop.get('type')!r}")
        if prop["type"] == "array" and not isinstance(prop.get("items", {}).get("type"), str):
            raise CheckError(f"{topic}: schema field {path} needs one item type, has {prop.get('items')!r}")
        if prop["type"] == "object":
            _single_typed(prop, topic, path + ".")


def _foxglove_checks(schema_name: str, obj, log_time: int, topic: str, tf_by_child, uses) -> None:
    def same_time(ts, what):
        if _ts_ns(ts) != log_time:
            raise CheckError(f"{topic}: {what} stamped {_ts_ns(ts)} ns but logged at {log_time} ns")

    if schema_name == "foxglove.FrameTransforms":
        for tf in obj.transforms:
            same_time(tf.timestamp, f"transform {tf.parent_frame_id}->{tf.child_frame_id}")
            q = tf.rotation
            if abs(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 - 1) > 1e-6:
                raise CheckError(f"{topic}: transform to {tf.child_frame_id} has a non-unit rotation")
            tf_by_child[tf.child_frame_id].append((log_time, tf.parent_frame_id))
    elif schema_name == "foxglove.SceneUpdate":
        for e in obj.entities:
            same_time(e.timestamp, f"entity {e.id}")
            uses.append((log_time, e.frame_id, f"{topic} entity {e.id}"))
    elif schema_name == "foxglove.Log":
        same_time(obj.timestamp, "log message")
    elif schema_name == "foxglove.CompressedImage":
        same_time(obj.timestamp, "image")
        uses.append((log_time, obj.frame_id, f"{topic} image"))


def _chain(frame: str, t: int, tf_by_child, what: str) -> None:
    seen = []
    while frame != DISPLAY_FRAME:
        if frame in seen:
            raise CheckError(f"{what}: transform loop {' -> '.join(seen + [frame])}")
        seen.append(frame)
        parents = [p for (tt, p) in tf_by_child.get(frame, []) if tt <= t]
        if not parents:
            raise CheckError(f"{what}: frame {frame!r} has no transform to a parent at or before {t} ns "
                             f"(chain so far {' -> '.join(seen)}, display frame {DISPLAY_FRAME!r})")
        frame = parents[-1]
