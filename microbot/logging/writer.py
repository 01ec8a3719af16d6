"""The MCAP writer of a run: segment files, size rollover, resuming, and what a failed write does.

Segment 0 of a run is its ``path``; segment n > 0 is ``<stem>-seg<nnn>.mcap`` beside it. Each segment is a complete
MCAP file (header, chunks, summary with chunk and message indexes) once it is closed.

Why a hand-written file object (``SegmentFile``) instead of giving ``foxglove.open_mcap`` a path: the SDK's writer
reports a failed write (full disk, vanished mount) only to its own log and keeps accepting ``channel.log`` calls,
so a caller cannot see it. Given a Python file object it calls ``write``/``seek``/``flush`` on it, which lets us keep
the error and raise it as ``LoggingError`` where the training loop can see it, and count the bytes for the segment
size cap. The file is unbuffered; the SDK keeps a small write buffer of its own, which ``McapWriter.flush``
empties. So a killed process leaves every chunk written before its last flush readable.

A failed write: the first ``OSError`` is kept; every later call of ``check``/``flush``/``close`` raises
``LoggingError`` naming the file and the cause; ``abort`` closes what it can without raising.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from .channels import open_channel
from .errors import LoggingError, io_message
from .schemas import (
    TOPIC_EPISODES,
    TOPIC_LOG,
    TOPIC_SCENE_OBSTACLES,
    TOPIC_SCENE_PATH,
    TOPIC_SCENE_STATIC,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    TOPIC_TRAINING,
    camera_topic,
    plot_topic,
)

MAX_SEGMENTS = 1000  # seg001 .. seg999: the three-digit names sort in order


def segment_path(base: Path, index: int) -> Path:
    """Segment 0 is ``base`` itself; segment n > 0 is ``<stem>-seg<nnn>.mcap`` beside it."""
    base = Path(base)
    if index == 0:
        return base
    stem = base.stem if base.suffix == ".mcap" else base.name
    return base.with_name(f"{stem}-seg{index:03d}.mcap")


def existing_segments(base: Path) -> list[Path]:
    """The segment files of the run at ``base`` that exist on disk, in order (segment 0 first if present)."""
    base = Path(base)
    stem = base.stem if base.suffix == ".mcap" else base.name
    pattern = re.compile(re.escape(stem) + r"-seg(\d{3})\.mcap")
    found = sorted(int(m.group(1)) for p in (base.parent.iterdir() if base.parent.is_dir() else [])
                   if (m := pattern.fullmatch(p.name)) and int(m.group(1)) > 0)
    return ([base] if base.exists() else []) + [segment_path(base, i) for i in found]


def next_free_segment(base: Path) -> int:
    """Index of the segment after the last existing one (0 when the run has no file yet)."""
    segs = existing_segments(base)
    if not segs:
        return 0
    last = segs[-1]
    return 1 if last == Path(base) else int(last.stem.rsplit("-seg", 1)[1]) + 1


class SegmentFile:
    """Unbuffered, seekable binary file for one MCAP segment; records the first ``OSError`` of a write."""

    def __init__(self, path: Path, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.error: OSError | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise LoggingError(f"cannot create the folder of MCAP log file {self.path}: {e.strerror or e}") from e
        try:
            self._f = open(self.path, "wb" if overwrite else "xb", buffering=0)  # noqa: SIM115 - closed in close()
        except FileExistsError as e:
            raise LoggingError(f"MCAP log file {self.path} already exists (pass overwrite=True to replace it, "
                               f"or resume=True to continue the run in a new segment)") from e
        except OSError as e:
            raise LoggingError(f"cannot open MCAP log file {self.path} for writing: {e.strerror or e}") from e
        self._pos = 0
        self._end = 0

    @property
    def bytes_written(self) -> int:
        """Size of the file so far in bytes."""
        return self._end

    def write(self, data: bytes | bytearray) -> int:
        if self.error is not None:
            raise self.error
        try:
            view = memoryview(data)
            while view:  # a raw FileIO may write less than asked
                n = self._f.write(view)
                if n is None or n == 0:
                    raise OSError(28, "write returned 0 bytes (disk full?)")
                view = view[n:]
                self._pos += n
        except OSError as e:
            self.error = e
            raise
        self._end = max(self._end, self._pos)
        return len(data)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        try:
            self._pos = self._f.seek(offset, whence)
        except OSError as e:
            self.error = e
            raise
        return self._pos

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        return None  # unbuffered: data already went to the OS with each write

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class McapWriter:
    """One foxglove ``Context`` with the run's channels, written to segment files.

    ``overwrite`` replaces existing files; ``resume`` never touches them and starts at the next free segment
    (``existing_segments``). ``max_segment_bytes`` (or None) is the size after which ``full`` turns True and the
    caller starts the next segment with ``rollover``; ``chunk_size`` is the uncompressed MCAP chunk size (bytes).
    """

    def __init__(self, base: str | Path, *, overwrite: bool = False, resume: bool = False,
                 chunk_size: int = 2**20, max_segment_bytes: int | None = None) -> None:
        self.base = Path(base)
        self.overwrite = bool(overwrite) and not resume
        self.chunk_size = int(chunk_size)
        self.max_segment_bytes = max_segment_bytes
        self.paths: list[Path] = []
        self.index = -1
        self.ctx = foxglove.Context()
        self.static = open_channel(TOPIC_SCENE_STATIC, self.ctx)
        self.obstacles = open_channel(TOPIC_SCENE_OBSTACLES, self.ctx)
        self.path = open_channel(TOPIC_SCENE_PATH, self.ctx)
        self.tf = open_channel(TOPIC_TF, self.ctx)
        self.tf_static = open_channel(TOPIC_TF_STATIC, self.ctx)
        self.log = open_channel(TOPIC_LOG, self.ctx)
        self.episodes = open_channel(TOPIC_EPISODES, self.ctx)
        self._plots: dict[int, foxglove.Channel] = {}
        self._images: dict[tuple[int, str], object] = {}
        self._training: foxglove.Channel | None = None
        self._file: SegmentFile | None = None
        self._mcap = None
        self._open(next_free_segment(self.base) if resume else 0)

    # ------------------------------------------------------------------ channels
    def plot(self, world: int) -> foxglove.Channel:
        """The ``/env<world>/plot`` channel (created on first use)."""
        ch = self._plots.get(world)
        if ch is None:
            ch = self._plots[world] = open_channel(plot_topic(world), self.ctx)
        return ch

    def training(self) -> foxglove.Channel:
        """The ``/training`` channel (created on first use: only a training log has it)."""
        if self._training is None:
            self._training = open_channel(TOPIC_TRAINING, self.ctx)
        return self._training

    def image(self, world: int, camera: str):
        """The ``/env<world>/camera/<name>`` channel; a ``pixels_`` prefix of the key is dropped from the name."""
        name = camera.removeprefix("pixels_")
        ch = self._images.get((world, name))
        if ch is None:
            ch = self._images[(world, name)] = open_channel(camera_topic(world, name), self.ctx)
        return ch

    # ------------------------------------------------------------------ segments
    @property
    def is_open(self) -> bool:
        return self._mcap is not None

    @property
    def full(self) -> bool:
        """True once the open segment has passed ``max_segment_bytes``."""
        return (self.max_segment_bytes is not None and self._file is not None
                and self._file.bytes_written >= self.max_segment_bytes)

    def rollover(self) -> None:
        """Close the open segment (summary, indexes) and open the next one."""
        if self.index + 1 >= MAX_SEGMENTS:
            raise LoggingError(f"MCAP log {self.base}: more than {MAX_SEGMENTS - 1} segments; raise max_segment_bytes")
        self._close_segment()
        self._open(self.index + 1)

    def _open(self, index: int) -> None:
        path = segment_path(self.base, index)
        self._file = SegmentFile(path, overwrite=self.overwrite)
        opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=self.chunk_size, profile="")
        try:
            self._mcap = foxglove.open_mcap(self._file, context=self.ctx, writer_options=opts)
        except Exception as e:
            cause = self._file.error or e
            self._file.close()
            raise LoggingError(io_message(path, cause, "starting")) from e
        self.index = index
        self.paths.append(path)
        self._call("flush")  # the header reaches the file now: a full disk fails here, not later

    def _close_segment(self) -> None:
        if self._mcap is None:
            return
        self._call("close")
        self._mcap = None
        self._file.close()

    # ------------------------------------------------------------------ writing
    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._call("write_metadata", name, values)

    def flush(self) -> None:
        """Finish the open chunk so it is on disk (raises ``LoggingError`` on a failed write)."""
        if self._mcap is not None:
            self._call("flush")

    def close(self) -> None:
        """Close the open segment with its summary and indexes."""
        self._close_segment()

    def abort(self) -> None:
        """Close after a failure, raising nothing (the cause was already reported)."""
        try:
            if self._mcap is not None:
                self._mcap.close()
        except Exception:
            pass
        self._mcap = None
        if self._file is not None:
            self._file.close()

    def check(self) -> None:
        """Raise ``LoggingError`` if a write to the open segment failed."""
        err = self._file.error if self._file is not None else None
        if err is not None:
            raise LoggingError(io_message(self._file.path, err))

    def _call(self, name: str, *args) -> None:
        try:
            getattr(self._mcap, name)(*args)
        except Exception as e:
            cause = self._file.error if self._file.error is not None else e
            raise LoggingError(io_message(self._file.path, cause)) from e
        self.check()
