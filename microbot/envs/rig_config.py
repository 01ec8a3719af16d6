"""The rig env's settings (``RealEASConfig``, SI) and the ways it stops (``RigSafeStop``, ``RecoveryFailed``,
``RigInterrupted``)."""
from __future__ import annotations

from dataclasses import dataclass

from microbot import spec as S


class RigSafeStop(RuntimeError):
    """The rig stopped itself (currents 0 A) because a camera or the coil driver failed."""


class RecoveryFailed(RuntimeError):
    """Automatic recovery could not bring the MR back into the start region; an operator is needed."""


class RigInterrupted(RigSafeStop):
    """The host asked the rig to stop (``request_stop``: a signal while training): currents 0 A."""


@dataclass
class RealEASConfig:
    """Task and safety settings (SI).

    start_centre / start_half: the start region (box) recovery brings the MR into. recovery_timeout_s: homing
    time limit. lost_wait_s: how long a lost MR may stay unseen (currents off) before the operator is asked.
    max_frame_age_s: an older frame means the camera is lost (safe stop); driver_timeout_s likewise for the coil
    driver's ACK (the round trip is ~ms; it happens before the loop's sleep, so it does not shift the period).
    recovery_hold: consecutive periods inside the start region that count as recovered.
    """

    field_model: str = "paper"
    i_max: float = S.I_MAX_DEFAULT
    mr_radius: float = 200e-6  # m: the MR's, whose centre stays this far above the floor (targets are drawn above)
    control_period: float = 0.05
    start_centre: tuple[float, float, float] = (0.0, 0.0, -0.002)
    start_half: tuple[float, float, float] = (0.002, 0.002, 0.003)
    recovery_timeout_s: float = 10.0
    recovery_hold: int = 3
    lost_wait_s: float = 1.0
    max_frame_age_s: float = 0.25
    max_view_skew_s: float = 0.02  # s: wait up to this for both views' frames to be this close in time
    # virtual clock only: real s to wait for the frames the rig says it published (a loaded machine's loopback)
    frame_wait_s: float = 5.0
    driver_timeout_s: float = 0.25  # a set-point not ACKed this long is a driver failure (safe stop)
    # the driver stops its heartbeat this long after the last step's set-point: a stalled loop (or user code
    # pausing between rollouts) lets the firmware's 50 ms watchdog ramp every coil to 0 A; the next step resumes
    hold_s: float = 0.5

    def __post_init__(self) -> None:
        if not (self.i_max > 0 and self.control_period > 0 and self.recovery_timeout_s > 0
                and self.max_frame_age_s > 0):
            raise ValueError("i_max (A), control_period, recovery_timeout_s and max_frame_age_s (s) must be positive")
        if not 0 < self.mr_radius < 5e-3:
            raise ValueError(f"mr_radius must be in (0, 5 mm) (m), got {self.mr_radius}")
        if any(h <= 0 for h in self.start_half) or len(self.start_centre) != 3:
            raise ValueError(f"start region needs 3 positive half sizes (m), got {self.start_half}")
