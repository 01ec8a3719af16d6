"""``SeenFrames``: the camera frames a rig's tracker used, kept for the log of the run (``RolloutLogger(frames=...)``).

``RealEAS(record=True)`` numbers every observation it emits (``frame_seq``, in the tensordict) and, while its
``seen.every`` is k > 0 (a log of the run is open), keeps the frames it tracked for every k-th observation and every
episode start, each with its age at the observation (s, per view: the observation's time minus the frame's capture
time). The logger takes an observation's frames when it
logs that state and stamps each view at the state's log time minus its age, so the images sit on the log's own time
base at their capture time. Kept frames wait here (raw, uint8 (H, W): no encoding in the control loop) until taken;
the oldest go first past ``capacity`` (a batch that is not logged).
"""
from __future__ import annotations

import contextlib
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

CAPACITY = 128  # observations' frames kept at most (two 800 x 800 views: ~160 MB)


@dataclass
class Seen:
    """The frames of one observation: view -> (uint8 image (H, W), age s at the observation)."""

    views: dict[str, tuple[np.ndarray, float]]


class SeenFrames:
    """Frames of every ``every``-th observation (and of every episode start), by observation number; ``every`` 0:
    none (set it while a log is open: ``recording``)."""

    def __init__(self, every: int = 0, capacity: int = CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"SeenFrames: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.every = 0
        self._kept: OrderedDict[int, Seen] = OrderedDict()
        self.set_every(every)

    def set_every(self, every: int) -> None:
        """Keep the frames of every ``every``-th observation from now on (0: none, and drop those kept)."""
        if every < 0:
            raise ValueError(f"SeenFrames: every must be >= 0 (0: no frames), got {every}")
        self.every = int(every)
        if not self.every:
            self._kept.clear()

    @contextlib.contextmanager
    def recording(self, every: int) -> Iterator[SeenFrames]:
        """Frames kept every ``every``-th observation inside the block (a log's lifetime), none after it."""
        self.set_every(every)
        try:
            yield self
        finally:
            self.set_every(0)

    def wanted(self, seq: int, start: bool) -> bool:
        """Whether observation ``seq`` keeps its frames: an episode start, or every ``every``-th (none at 0)."""
        return self.every > 0 and (start or seq % self.every == 0)

    def keep(self, seq: int, views: dict[str, tuple[np.ndarray, float]]) -> None:
        """Keep observation ``seq``'s frames (view -> (image, age s)); the oldest go past ``capacity``."""
        self._kept[int(seq)] = Seen({v: (np.asarray(img), float(age)) for v, (img, age) in views.items()})
        while len(self._kept) > self.capacity:
            self._kept.popitem(last=False)

    def take(self, seq: int) -> Seen | None:
        """Observation ``seq``'s frames, removed from here; None where none were kept (or already taken)."""
        return self._kept.pop(int(seq), None)

    def __len__(self) -> int:
        return len(self._kept)
