"""``RealEAS``: the real rig (or the virtual one) as a TorchRL ``EnvBase`` with exactly SimEAS's spec.

``RealEAS(port=..., cameras=[top_uri, side_uri])`` drives the coils through ``CoilDriver`` on ``port`` and
tracks the MR in two camera views. One ``step`` is one fixed-rate control period (default 50 ms):

1. the action (NaN -> 0, clamped to [-1, 1]) x ``i_max`` goes to the driver (which clamps again);
2. the loop sleeps until the period's deadline (measuring how late it woke: jitter);
3. the latest frame of each camera is tracked and fused into a position (measuring the latency from the
   deadline to the observation, and each frame's age);
4. ``mr_axis`` and ``field`` come from the field model at the tracked position and the commanded currents
   (the MR aligns with B within milliseconds).

Safety: leaving the ROI or losing the MR halts the episode at once (currents 0 A, ``terminated``; later
actions are ignored) and the next ``reset`` first runs the automatic recovery: a model-based homing controller
(``homing``, e.g. the paper's PID: ``microbot.control.PIDController``) brings the MR back into the start region;
only if that fails, or there is none, is the operator asked (``operator(reason)`` callback, else
``RecoveryFailed``). A lost camera or coil driver is a
safe stop: currents 0 A (or the firmware's STOP) and ``RigSafeStop`` is raised. A lost MR is reported
(``last_fix``), never guessed: its last measured position is repeated while the episode is halted.
"""
from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import EnvBase

from microbot import spec as S
from microbot.envs.clock import RealClock, VirtualClock
from microbot.envs.loop_stats import LoopStats, TrackStats
from microbot.envs.recovery import Recovery
from microbot.envs.rig_config import RealEASConfig, RecoveryFailed, RigInterrupted, RigSafeStop
from microbot.envs.seen_frames import SeenFrames
from microbot.hw.driver import CoilDriver, CoilDriverError
from microbot.magnetics import FieldModel, load_field_model
from microbot.vision.calibration import RigCalibration, calibrate_view
from microbot.vision.sources import CameraError, FrameSource, open_camera
from microbot.vision.tracking import TrackerConfig, locate

# homing(mr_pos (1, 3) m, target (1, 3) m) -> action (1, 8) in [-1, 1] x i_max; a ``reset()`` method, if it has one,
# is called before each homing run (e.g. ``microbot.control.PIDController``)
Homing = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
VIEWS = ("top", "side")


class RealEAS(Recovery, EnvBase):
    """The rig as an env; ``batch_size = [1]``. See the module docstring.

    port: the coil driver's serial port (or a ``CoilDriver``, e.g. pre-configured). cameras: [top, side] URIs
    for ``microbot.vision.sources.open_camera`` (or FrameSource objects). calibration: a ``RigCalibration``, a
    path to one (``microbot rig calibrate``), or "auto" to fit it from the ROI's corner marks now.
    homing: the controller that brings a stray MR back (see ``Homing``); without one, recovery asks the operator.
    clock: the loop's clock (``microbot.envs.clock``): real time (default), or a virtual rig's lock-step clock,
    whose truth (``truth``) the env then also records against its track (``track``: tracker error).
    operator: ``f(reason)`` called when recovery fails (e.g. asks a human to place the MR), then recovery is
    tried once more. pixels: also put the frames under ``pixels_top``/``pixels_side`` (uint8, the
    RolloutLogger's default camera keys); this adds them to the observation spec.
    record: for a run's log (``microbot.envs.seen_frames``): number every observation (``frame_seq``, int64) and,
    on a virtual clock, report the MR's true position at the observation (``mr_pos_true``, m), both keys joining
    the observation spec; ``seen`` (a ``SeenFrames``) keeps the frames the tracker used while its ``every`` is set
    (``seen.recording(k)``), for ``RolloutLogger(tracked_frames=env.seen)``.
    """

    batch_locked = True

    def __init__(self, port, cameras: Sequence, calibration="auto", *, config: RealEASConfig | None = None,
                 field_model: FieldModel | None = None, roi: S.ROI | None = None, tracker=None,
                 homing: Homing | None = None, operator: Callable[[str], None] | None = None,
                 seed: int | None = None, pixels: bool = False, device: str | torch.device = "cpu",
                 clock: RealClock | VirtualClock | None = None, record: bool = False):
        super().__init__(device=torch.device(device), batch_size=torch.Size([1]))
        if len(cameras) != 2:
            raise ValueError(f"RealEAS needs two cameras [top, side], got {len(cameras)}")
        self.cfg = config or RealEASConfig()
        self.roi = roi or S.ROI()
        self.field_model = field_model or load_field_model(self.cfg.field_model)
        self.tracker = tracker or TrackerConfig()
        self.homing = homing
        self.operator = operator
        self.pixels = pixels
        self.seen = SeenFrames() if record else None
        self._seq = 0  # observations emitted (numbered with ``record``)
        self.stats = LoopStats()
        self.clock = clock or RealClock()
        self.track = TrackStats()  # tracked vs true positions (virtual clock only)
        # the rig's own time, in control periods of the loop: all of them, and those spent homing
        self.periods = 0
        self.homing_periods = 0
        self._homing = False
        self.keep_open = False  # close() only switches the coils off (see close)
        self._stop_request = ""  # set by request_stop (e.g. from a signal handler): the loop stops at once
        self.events: list[tuple[float, str]] = []  # (time.time(), what happened): halts, recoveries, stops
        self._cams = []
        self.driver = None
        self._currents = torch.zeros(1, S.NUM_COILS)
        self._halted = ""  # why the episode is halted ("" = running)
        self._home = tuple(self.cfg.start_centre)  # m, where recovery brings the MR (this episode's start)
        try:
            self._cams = [c if isinstance(c, FrameSource) else open_camera(c) for c in cameras]
            self.calibration = self._load_calibration(calibration)
            self.driver = port if isinstance(port, CoilDriver) else CoilDriver(port, max_current=self.cfg.i_max,
                                                                               hold_s=self.cfg.hold_s)
            self.driver.open()
        except BaseException:
            self.close_rig()
            raise
        self._rng = torch.Generator()
        self._target = torch.zeros(1, 3)
        self._pos = torch.zeros(1, 3)
        self._axis = torch.tensor([[0.0, 0.0, 1.0]])  # until a field has been applied: the spec's default
        self._next_tick = None
        self._last_wake = None  # the period is measured between consecutive ticks of one schedule
        self.last_fix = None
        self.last_frames: dict[str, np.ndarray] = {}
        self._captures: dict[str, float] = {}  # view -> capture time (the clock's stamp time, s) of last_frames
        self._make_specs()
        self.set_seed(seed if seed is not None else int(torch.seed() % (2**31)))

    # --- construction ---------------------------------------------------------------------------------------
    def _load_calibration(self, calibration):
        if isinstance(calibration, RigCalibration):
            return calibration
        if isinstance(calibration, (str, Path)) and str(calibration) != "auto":
            return RigCalibration.load(calibration)
        if str(calibration) == "auto":
            frames = self._grab()
            views = {v: calibrate_view(frames[v], v, self.roi.size, self.roi.centre) for v in ("top", "side")}
            h, w = frames["top"].shape
            return RigCalibration(views, (w, h))
        raise ValueError(f"calibration must be a RigCalibration, a file path or 'auto', got {calibration!r}")

    @property
    def floor_z(self) -> float:
        """m: the container floor, the ROI's bottom face (as in the workspace scene)."""
        return float(self.roi.low()[2])

    @property
    def target_region(self) -> S.ROI:
        """Where the MR's centre can be, so where targets are drawn: the ROI above the floor plus the MR's radius
        (``cfg.mr_radius``)."""
        return self.roi.above(self.floor_z + self.cfg.mr_radius)

    @property
    def actuation_model(self) -> FieldModel:
        """The field model a model-based controller should allocate with."""
        return self.field_model

    def plant_state(self) -> torch.Tensor:
        """(1, 3 + 8) the critic's ``plant`` term (see ``SimEAS.plant_state``): the rig's plant is what it is, not
        randomised, so its nominal values, zeros (the sim's and the rig's envs keep one spec)."""
        return torch.zeros(1, S.PLANT_SIZE, device=self.device)

    def _make_specs(self) -> None:
        S.set_specs(self)
        bs = self.batch_size
        if self.pixels:
            w, h = self.calibration.image_size
            for key in ("pixels_top", "pixels_side"):
                self.observation_spec[key] = Unbounded(shape=(*bs, h, w), dtype=torch.uint8, device=self.device)
        if self.seen is not None:
            self.observation_spec["frame_seq"] = Unbounded(shape=(*bs, 1), dtype=torch.int64, device=self.device)
            if self.clock.virtual:
                self.observation_spec["mr_pos_true"] = Unbounded(shape=(*bs, 3), dtype=torch.float32,
                                                                 device=self.device)

    # --- rig I/O --------------------------------------------------------------------------------------------
    def _grab(self) -> dict[str, np.ndarray]:
        """Latest frame of both cameras; a lost camera is a safe stop."""
        frames = self._read_virtual() if self.clock.virtual else self._read_real()
        self._captures = {v: f.t_capture for v, f in frames.items()}
        self._frame_t = min(self._captures.values())
        self._frame_age = self.clock.stamp_now() - self._frame_t
        if self.clock.virtual and self._frame_age > self.cfg.max_frame_age_s:
            self._safe_stop(f"camera lost: the latest frame is {self._frame_age * 1e3:.0f} ms old "
                            f"(> {self.cfg.max_frame_age_s * 1e3:.0f} ms)")
        return {v: f.image for v, f in frames.items()}

    def _read(self, view: str, cam, max_age: float | None):
        try:
            return cam.read(max_age)
        except CameraError as e:
            self._safe_stop(f"{view} camera lost: {e}")

    def _read_real(self) -> dict:
        """Both views' latest frames; unsynchronised cameras: wait briefly for the lagging view's next frame, else
        fusion sees two times."""
        end = time.monotonic() + self.cfg.max_view_skew_s
        while True:
            frames = {v: self._read(v, cam, self.cfg.max_frame_age_s) for v, cam in zip(VIEWS, self._cams)}
            t = [frames[v].t_capture for v in VIEWS]
            if abs(t[0] - t[1]) <= self.cfg.max_view_skew_s or time.monotonic() > end:
                return frames
            time.sleep(0.002)

    def _read_virtual(self) -> dict:
        """Both views' frames as of the virtual clock: wait (real time) until each camera's stream has delivered the
        frame the rig says it published; one that never comes is a lost camera."""
        end = time.monotonic() + self.cfg.frame_wait_s
        while True:
            frames = {v: self._read(v, cam, None) for v, cam in zip(VIEWS, self._cams)}
            late = [v for v in VIEWS if (self.clock.expected_frame(v) or -math.inf) > frames[v].t_capture + 1e-9]
            if not late:
                return frames
            if time.monotonic() > end:
                self._safe_stop(f"{late[0]} camera lost: the frame of t = {self.clock.expected_frame(late[0]):.3f} s "
                                f"did not arrive within {self.cfg.frame_wait_s} s")
            time.sleep(0.0005)

    def _locate(self):
        frames = self._grab()
        self.last_frames = frames
        self.last_fix = locate(frames, self.calibration, self.tracker)
        return self.last_fix

    def _command(self, amps: np.ndarray) -> np.ndarray:
        """Send currents (A); a driver failure is a safe stop. Returns the clamped currents actually commanded."""
        try:
            return self.driver.set_currents(amps, timeout=self.cfg.driver_timeout_s)
        except CoilDriverError as e:
            self._safe_stop(f"coil driver: {e}")

    def _currents_off(self) -> None:
        self._currents = torch.zeros(1, S.NUM_COILS)
        self._command(np.zeros(S.NUM_COILS))

    def _safe_stop(self, why: str):
        """Currents off by every means available, then raise RigSafeStop."""
        self._event(f"safe stop: {why}")
        self._currents = torch.zeros(1, S.NUM_COILS)
        if self.driver is None:  # not connected yet: nothing to switch off
            raise RigSafeStop(why)
        try:
            self.driver.set_currents(np.zeros(S.NUM_COILS), timeout=0.2)
        except Exception:
            with contextlib.suppress(Exception):
                self.driver.stop()
        self._halted = why
        raise RigSafeStop(why)

    def _event(self, what: str) -> None:
        self.events.append((time.time(), what))

    def request_stop(self, why: str) -> None:
        """Ask the loop to stop at its next period (safe from a signal handler): currents 0 A, then
        ``RigInterrupted`` from the step or homing in progress."""
        self._stop_request = why

    def pause(self) -> None:
        """Coils off between episodes (e.g. while a learner updates): currents 0 A and the fixed-rate schedule
        restarts at the next step, so the pause is not counted as a late period."""
        self._currents_off()
        self._next_tick = self._last_wake = None

    def _check_stop(self) -> None:
        if self._stop_request:
            why = self._stop_request
            self._event(f"stop requested: {why}")
            self._currents = torch.zeros(1, S.NUM_COILS)
            with contextlib.suppress(Exception):
                self.driver.set_currents(np.zeros(S.NUM_COILS), timeout=0.2)
            raise RigInterrupted(why)

    def _wait_tick(self) -> float:
        """Sleep until the next deadline of the fixed-rate loop; returns the deadline (the clock's monotonic s)."""
        self._check_stop()
        period = self.cfg.control_period
        now = self.clock.monotonic()
        if self._next_tick is None:
            self._next_tick = now + period
        deadline = self._next_tick
        if now < deadline:
            self.clock.sleep(deadline - now)
        self._check_stop()
        woke = self.clock.monotonic()
        self.periods += 1
        self.homing_periods += self._homing
        self.stats.late.append(woke - deadline)
        if self._last_wake is not None:
            self.stats.period.append(woke - self._last_wake)
        self._last_wake = woke
        self._next_tick = deadline + period
        if woke - deadline > period:  # missed a whole period: restart the schedule instead of bursting
            self.stats.overruns += 1
            self._next_tick = woke + period
        return deadline

    # --- the truth (a virtual rig only) -----------------------------------------------------------------------
    @property
    def truth_position(self) -> np.ndarray | None:
        """(3,) m: the MR's true position now, where a virtual rig reports it (None on a real rig)."""
        return np.asarray(self.clock.truth.position) if self.clock.virtual else None

    def _record_track(self, fix) -> None:
        """Virtual clock: the track minus the true position at the frames' capture time (per axis), and the true
        speed then (rest vs moving)."""
        if not (self.clock.virtual and fix.ok):
            return
        frame = self.clock.truth.frames.get("top")
        if frame is not None and abs(frame[0] - self._frame_t) < 1e-9:
            self.track.add(np.asarray(fix.position) - np.asarray(frame[1]), frame[2])

    # --- TorchRL hooks --------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else 0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get("target_pos", None)
        if target is not None:
            self._target = target.to("cpu", torch.float32).reshape(1, 3).clone()
        action = torch.nan_to_num(tensordict.get("action").detach().to("cpu", torch.float32), nan=0.0).clamp(-1.0, 1.0)
        amps = np.zeros(S.NUM_COILS) if self._halted else action.reshape(-1).double().numpy() * self.cfg.i_max
        applied = torch.as_tensor(self._command(amps), dtype=torch.float32).reshape(1, -1)
        self._currents = applied
        deadline = self._wait_tick()
        fix = self._locate()
        self.stats.latency.append(self.clock.monotonic() - deadline)
        self.stats.frame_age.append(self._frame_age)
        self._record_track(fix)
        if fix.ok:
            self._pos = torch.as_tensor(fix.position, dtype=torch.float32).reshape(1, 3)
            if not self._halted and not bool(self.roi.contains(self._pos)):
                self._halt(f"out of ROI at {np.round(fix.position * 1e3, 2).tolist()} mm")
        elif not self._halted:
            self._halt(f"MR lost: {fix.reason}")
        out = self._observe(applied)  # what flowed during this period, even if the coils are off now
        out.set("reward", -out.get("distance"))
        return out

    def _halt(self, why: str) -> None:
        self._halted = why
        self._event(f"halt: {why}")
        self._currents_off()

    def _reset(self, tensordict: TensorDictBase | None = None, start_pos: torch.Tensor | None = None,
               **kwargs) -> TensorDictBase:
        """Recover (homing to ``start_pos`` (3,) m if given, else to ``cfg.start_centre``), then a new target."""
        self._currents_off()
        home = self.cfg.start_centre if start_pos is None else torch.as_tensor(start_pos).reshape(-1, 3)[0].tolist()
        self._home = tuple(float(x) for x in home)
        self.recover()
        self._currents_off()
        self._halted = ""
        region = self.target_region
        lo, hi = region.low(), region.high()
        self._target = (lo + torch.rand(1, 3, generator=self._rng) * (hi - lo)).reshape(1, 3)
        self._next_tick = self._last_wake = None
        fix = self._wait_visible()  # seen a moment ago in recover(); an episode never starts without a fix
        if not fix.ok:
            self._event(f"recovery failed: MR lost after recovery ({fix.reason})")
            raise RecoveryFailed(f"MR lost right after recovery ({fix.reason})")
        self._pos = torch.as_tensor(fix.position, dtype=torch.float32).reshape(1, 3)
        return self._observe()

    def _observe(self, currents: torch.Tensor | None = None) -> TensorDictBase:
        pos, target = self._pos.clone(), self._target.clone()
        cur = (self._currents if currents is None else currents).clone()
        fpa = self.field_model.field(pos.to(torch.float32))  # (1, 3, C) T/A
        b = torch.einsum("nic,nc->ni", fpa.to(torch.float32), cur)
        bn = b.norm(dim=-1, keepdim=True)
        if float(bn) > 1e-6:  # >= 1 uT: the MR aligns with B; without a field it keeps its last direction
            self._axis = b / bn
        axis = self._axis.clone()
        halted = torch.tensor([[bool(self._halted)]])
        td = {
            **S.state(pos, pos.clone(), target, self.roi),  # the track is both the truth we have and the observation
            "mr_axis": axis, "currents": cur, "field": b,
            "done": halted, "terminated": halted.clone(), "truncated": torch.zeros(1, 1, dtype=torch.bool),
        }
        if self.pixels:
            for view in ("top", "side"):
                td[f"pixels_{view}"] = torch.from_numpy(np.ascontiguousarray(self.last_frames[view]))[None]
        if self.seen is not None:
            td |= self._record(start=currents is None)
        return TensorDict(td, batch_size=self.batch_size, device=self.device)

    def _record(self, start: bool) -> dict[str, torch.Tensor]:
        """This observation's number (and true MR position, virtual clock), keeping its frames where wanted: each
        view's image with its age (s) now, the observation's time."""
        seq, self._seq = self._seq, self._seq + 1
        if self.seen.wanted(seq, start):
            now = self.clock.stamp_now()
            self.seen.keep(seq, {v: (img, now - self._captures[v]) for v, img in self.last_frames.items()})
        out = {"frame_seq": torch.tensor([[seq]], dtype=torch.int64)}
        if self.clock.virtual:
            out["mr_pos_true"] = torch.as_tensor(self.truth_position, dtype=torch.float32).reshape(1, 3)
        return out

    # --- lifecycle ------------------------------------------------------------------------------------------
    def close_rig(self) -> None:
        """Currents off, close the driver and cameras (idempotent)."""
        if self.driver is not None:
            with contextlib.suppress(Exception):
                self.driver.close()  # commands 0 A first
            self.driver = None
        for c in self._cams:
            with contextlib.suppress(Exception):
                c.close()
        self._cams = []

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Currents off and the rig closed, unless ``keep_open`` (a session that owns the rig, e.g. a training
        run whose collector closes its env at the end: the coils are then only switched off)."""
        if self.keep_open:
            if self.driver is not None:
                with contextlib.suppress(Exception):
                    self._currents_off()
            return
        self.close_rig()
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older torchrl without the keyword
            super().close()
