"""The virtual rig and camera calibration: ``microbot rig virtual`` and ``microbot rig calibrate``.

The virtual rig is the coil-driver firmware emulator on a pseudo-terminal and two MJPEG cameras on loopback, both
driven by one world of microbot's own simulation (MuJoCo's C engine on the CPU, the physics path of SimEAS) whose
plant differs from the training sim the way a real rig does (``microbot.virtual_rig.plant``: MR moment and drag, coil
gains, lag and geometry, command and camera delays, camera noise; default the documented realistic mismatch).
``microbot rig virtual`` prints one JSON line first::

    {"port": "/dev/pts/N", "cameras": ["http://127.0.0.1:P/top.mjpg", "http://127.0.0.1:P/side.mjpg"],
     "clock": "real", "plant": {...}}

(with ``--live [HOST:]PORT`` also ``"live": "ws://HOST:PORT"``: the true MR pose, the coil currents, |B| and both
camera views served to Foxglove/Lichtblick, ``microbot.live.world``, each at the time of what it shows: a frame at its
capture time, a state at its own, on the host clock, or on a virtual clock the live view's start plus simulated time;
with ``--control HOST:PORT`` also ``"control": "HOST:PORT"``, where the commands below are taken over TCP too)
then steps the simulation with the currents the emulated firmware drives (read every physics step from the
emulator process's shared memory, through the plant's coil lag), renders both cameras at ``fps`` and serves them,
until SIGINT or SIGTERM. ``--clock real`` (the default) runs in real time, as hardware does; ``--clock virtual``
stands still until ``advance`` moves it on (lock-step, for tests and benchmarks: a host's loop then runs as fast as
the machine allows, and a loaded machine gives the same schedule). With ``--commands stdin`` (the default) lines on
stdin drive it (one JSON reply line each) and EOF on stdin stops it; ``--commands none`` reads nothing (a
background job, a service):

``state``                          true pose, plant and driver currents, sim time, overruns
``advance SECONDS``                virtual clock: step the world on, publish the frames a host can have by then;
                                   replies with the truth (time, pose, each view's frame capture time and the true
                                   position then)
``place x y z [ax ay az]``         put the MR there (m), at rest (an operator's hand, a bump)
``camera top|side on|off``         plug / unplug a camera (its stream closes and refuses to reopen)
``mr hide|show``                   hide the MR from both cameras (an occlusion: a hand, a bubble, murky fluid)
``quit``                           stop (also on EOF)

``rig calibrate`` fits each camera's pixel -> metre map from the ROI's corner marks and saves it (JSON or YAML).
The clients that start or attach to a virtual rig are in ``microbot.virtual_rig.link``.
"""
from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from microbot.hw.emulator import EmulatorProcess
from microbot.live.address import LiveAddress
from microbot.live.world import LiveWorld
from microbot.sim import SimConfig, make_batched_sim
from microbot.spec import ROI
from microbot.virtual_rig.plant import CoilLag, PlantConfig, plant_field_model
from microbot.vision.calibration import RigCalibration
from microbot.vision.mjpeg import FrameSlot, MJPEGServer
from microbot.vision.render import RenderConfig, rig_renderers

VIEWS = ("top", "side")
CLOCKS = ("real", "virtual")
HISTORY_S = 0.5  # s of true poses kept for delayed camera frames (camera_delay_s <= 0.2 s plus a frame)


@dataclass
class VirtualRigConfig:
    """Settings (SI). ``start``: the MR's initial pose (position m, axis) - lying on the floor by default.
    ``plant``: how the rig's world differs from the training sim (``microbot.virtual_rig.plant``; default the
    realistic mismatch). ``clock``: ``real`` (the world runs in real time, as hardware does) or ``virtual``
    (lock-step: the world stands still until the host's ``advance`` command moves it on; for tests and
    benchmarks, at whatever speed the machine allows)."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    clock: str = "real"
    # s; the rig reads the firmware's currents every physics step. Real time: 0.02 s (SimConfig's stability
    # limit), since one CPU world, 100 steps/s and two cameras must fit a core; virtual clock: SimEAS's 0.01 s
    physics_dt: float | None = None
    fps: float = 25.0  # camera frame rate, Hz
    image_size: int = 800
    fov: float = 0.025  # m seen over image_size px (the container's full 25 mm: the MR stays visible outside the ROI)
    jpeg_quality: int = 90
    start: tuple[float, ...] = (0.0, 0.0, -0.0048, 1.0, 0.0, 0.0)
    emulator_tau_s: float = 0.002
    seed: int = 0
    live: LiveAddress | None = None  # serve the true state and both camera views live (``microbot rig virtual --live``)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if self.physics_dt is None:
            self.physics_dt = 0.01 if self.clock == "virtual" else 0.02
        if not 0 < self.fps <= 200 or not 0 < self.physics_dt <= 0.02:
            raise ValueError(f"fps must be in (0, 200] Hz and physics_dt in (0, 0.02] s, "
                             f"got {self.fps}, {self.physics_dt}")
        if len(self.start) != 6:
            raise ValueError(f"start must be (x, y, z, ax, ay, az), got {self.start}")


class VirtualRig:
    """In-process rig: ``start()``, ``run(stop_event)`` (blocking), ``close()``. See the module docstring."""

    def __init__(self, config: VirtualRigConfig | None = None):
        self.cfg = config or VirtualRigConfig()
        self.emulator = None
        self.server = None
        self.overruns = 0
        self.steps = 0
        self.frames = 0
        self.mr_visible = True
        self.live: LiveWorld | None = None
        self.commands: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._history: deque = deque(maxlen=max(4, int(HISTORY_S / self.cfg.physics_dt) + 2))
        self._published: dict[str, dict] = {}  # view -> capture time (s), true position (m) and speed (m/s) then
        self._frame_index = -1  # virtual clock: the latest frame index (t = k / fps) published

    @property
    def t(self) -> float:
        """s of simulated time since start."""
        return self.steps * self.cfg.physics_dt

    def start(self) -> VirtualRig:
        c, plant = self.cfg, self.cfg.plant
        torch.set_num_threads(1)  # one small world: threads only add overhead on 2 cores
        field_model = plant_field_model(plant)
        self.emulator = EmulatorProcess(tau_s=c.emulator_tau_s if c.clock == "real" else 1e-4)
        self.sim = make_batched_sim(1, field_model, SimConfig(physics_dt=c.physics_dt, control_period=c.physics_dt))
        self.sim.moment.mul_(plant.moment_scale)
        self.sim.drag_scale.fill_(plant.drag_scale)
        self.sim.gain.copy_(torch.as_tensor(plant.gains(), dtype=torch.float32)[None])
        self.sim.apply_params()
        self.lag = CoilLag(plant, c.physics_dt)
        self.calibration = RigCalibration.ideal(c.image_size, c.fov)
        look = RenderConfig(noise_std=plant.noise_std, blur_sigma_px=plant.blur_sigma_px)
        self.renderers = rig_renderers(self.calibration, look, seed=c.seed)
        self.slots = {v: FrameSlot() for v in VIEWS}
        for _ in range(3):  # load kernels and warm caches now: the first steps are slow, the cameras must not stall
            self.sim.step()
        if c.live is not None:
            self.live = LiveWorld(c.live, ROI(), self.sim.floor_z, field_model.coil_poses())
        self.place(c.start[:3], c.start[3:])  # and the first frames
        self.server = MJPEGServer(self.slots).start()
        return self

    @property
    def info(self) -> dict:
        out = {"port": self.emulator.port, "cameras": [self.server.url(v) for v in VIEWS], "clock": self.cfg.clock,
               "plant": self.cfg.plant.summary()}
        return out | ({"live": self.live.url} if self.live is not None else {})

    def place(self, position, axis=(1.0, 0.0, 0.0)) -> None:
        p = torch.tensor([list(map(float, position))], dtype=torch.float32)
        a = torch.tensor([list(map(float, axis))], dtype=torch.float32)
        if not (torch.isfinite(p).all() and torch.isfinite(a).all()) or float(a.norm()) == 0:
            raise ValueError(f"place: position and axis must be finite (axis non-zero), got {position}, {axis}")
        self.sim.reset(torch.tensor([True]), p, a)
        self._history.clear()
        self._remember()
        if self.cfg.clock == "virtual":  # the cameras see it now (a hand placing it: the exact frame time is moot)
            self._publish_frames(self.t)
        elif self.server is None:  # starting: the cameras need a first frame
            self._publish_frames()

    def state(self) -> dict:
        """The truth: time (s), pose (m), the plant's coil currents (A) and the driver's output now (A)."""
        return {"t": self.t, "position": self.sim.position[0].tolist(), "axis": self.sim.axis[0].tolist(),
                "velocity": self.sim.velocity[0].tolist(), "currents": self.sim.currents[0].tolist(),
                "driver_currents": self.emulator.currents().tolist(), "overruns": self.overruns,
                "steps": self.steps, "frames": self.frames, "cameras": {v: s.enabled for v, s in self.slots.items()},
                "clock": self.cfg.clock}

    # --- the world ------------------------------------------------------------------------------------------
    def _physics_step(self) -> None:
        """One physics step with the driver's currents through the plant's coil lag."""
        amps = self.lag.step(self.emulator.currents())
        self.sim.currents.copy_(torch.as_tensor(amps, dtype=torch.float32)[None])
        self.sim.step()
        self.steps += 1
        self._remember()

    def _remember(self) -> None:
        self._history.append((self.t, self.sim.position[0].double().numpy().copy(),
                              self.sim.axis[0].double().numpy().copy(), float(self.sim.velocity[0].norm())))

    def _pose_at(self, t: float) -> tuple[float, np.ndarray, np.ndarray, float]:
        """The latest remembered pose at or before ``t`` (s): (its time, position m, axis, speed m/s)."""
        for entry in reversed(self._history):
            if entry[0] <= t + 1e-9:
                return entry
        return self._history[0]

    def _publish_frames(self, t_frame: float | None = None) -> None:
        """Render and publish both views of the pose ``camera_delay_s`` ago (real clock; stamped with its
        capture time), or of the pose at ``t_frame`` (virtual clock; stamped ``t_frame``)."""
        import cv2  # optional: only the rig's cameras need OpenCV

        if t_frame is None:
            t_pose, pos, axis, speed = self._pose_at(self.t - self.cfg.plant.camera_delay_s)
            stamp = time.time() - (self.t - t_pose)
        else:
            t_pose, pos, axis, speed = self._pose_at(t_frame)
            stamp = t_frame
        for v in VIEWS:
            if not self.slots[v].enabled:
                continue
            img = self.renderers[v].render(pos if self.mr_visible else np.full(3, 1e3), axis)  # hidden: far away
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
            if ok:
                self.slots[v].publish(jpg.tobytes(), stamp)
                self._published[v] = {"t": stamp, "position": pos.tolist(), "speed": speed}
                if self.live is not None:
                    self.live.image(v, jpg.tobytes(), t_ns=self._live_ns(stamp))
        if self.live is not None:
            now = self.t if self.cfg.clock == "virtual" else time.time()
            self.live.step(self.sim.position[0].double().numpy(), self.sim.axis[0].double().numpy(),
                           self.sim.currents[0].tolist(), self.sim.field[0].double().numpy(), t_ns=self._live_ns(now))
        self.frames += 1

    def _live_ns(self, stamp: float) -> int:
        """The live view's log time (ns) of ``stamp``, a time on the rig's own base as its frames carry it (s): the
        host clock's on a real clock; on a virtual one (simulated time) the live view's start plus it."""
        return round(stamp * 1e9) + (self.live.start_ns if self.cfg.clock == "virtual" else 0)

    def advance(self, seconds: float) -> dict:
        """Virtual clock: move the world on by ``seconds`` (rounded to physics steps), publish the latest frame a
        host can have by then (captured ``camera_delay_s`` earlier, on the camera's 1 / fps grid) and return the
        truth: time, pose, velocity, and per view the published frame's capture time and the true position then."""
        if self.cfg.clock != "virtual":
            raise ValueError("advance: this rig runs in real time (start it with --clock virtual)")
        if not (math.isfinite(seconds) and 0 <= seconds <= 10):
            raise ValueError(f"advance: seconds must be in [0, 10], got {seconds}")
        for _ in range(int(round(seconds / self.cfg.physics_dt))):
            self._physics_step()
        k = math.floor((self.t - self.cfg.plant.camera_delay_s) * self.cfg.fps + 1e-6)
        if k > self._frame_index and k >= 0:
            self._frame_index = k
            self._publish_frames(k / self.cfg.fps)
        return self.truth()

    def truth(self) -> dict:
        """Time (s), true pose and velocity (m, m/s), and per enabled view its latest frame's capture time (s) and
        the true position then (m)."""
        frames = {v: f for v, f in self._published.items() if self.slots[v].enabled}
        return {"t": self.t, "position": self.sim.position[0].tolist(), "axis": self.sim.axis[0].tolist(),
                "velocity": self.sim.velocity[0].tolist(), "frames": frames}

    def _command(self, line: str) -> dict:
        parts = line.split()
        try:
            if not parts:
                return {"ok": False, "error": "empty command"}
            if parts[0] == "state":
                return {"ok": True, **self.state()}
            if parts[0] == "advance" and len(parts) == 2:
                return {"ok": True, **self.advance(float(parts[1]))}
            if parts[0] == "place" and len(parts) in (4, 7):
                vals = [float(x) for x in parts[1:]]
                self.place(vals[:3], vals[3:] if len(vals) == 6 else (1.0, 0.0, 0.0))
                return {"ok": True, **(self.truth() if self.cfg.clock == "virtual" else {})}
            if parts[0] == "mr" and len(parts) == 2 and parts[1] in ("show", "hide"):
                self.mr_visible = parts[1] == "show"
                return {"ok": True}
            if parts[0] == "camera" and len(parts) == 3 and parts[1] in self.slots and parts[2] in ("on", "off"):
                self.slots[parts[1]].set_enabled(parts[2] == "on")
                self._published.pop(parts[1], None)
                return {"ok": True, **(self.truth() if self.cfg.clock == "virtual" else {})}
        except ValueError as e:
            return {"ok": False, "error": str(e)}
        return {"ok": False, "error": f"unknown command {line.strip()!r}"}

    def _answer_commands(self, stop: threading.Event, wait: float = 0.0) -> None:
        """Answer the queued ``(line, reply)`` commands (waiting up to ``wait`` s for the first) through each one's
        ``reply(dict)``; ``None`` (quit, or EOF of stdin) stops the rig."""
        while True:
            try:
                item = self.commands.get(timeout=wait) if wait > 0 else self.commands.get_nowait()
            except queue.Empty:
                return
            wait = 0.0
            if item is None:  # quit / EOF, after the commands before it
                stop.set()
                return
            line, reply = item
            out = self._command(line)
            if reply is not None:
                reply(out)

    def run(self, stop: threading.Event) -> None:
        """Until ``stop`` is set: step in real time (real clock) or only on ``advance`` (virtual clock), answering
        the commands from ``self.commands``."""
        if self.cfg.clock == "virtual":
            while not stop.is_set():
                self._answer_commands(stop, wait=0.1)
            return
        c = self.cfg
        dt, frame_dt = c.physics_dt, 1.0 / c.fps
        t_next = time.monotonic()
        next_frame = t_next + frame_dt
        while not stop.is_set():
            self._answer_commands(stop)
            now = time.monotonic()
            if now < t_next:
                time.sleep(t_next - now)
            self._physics_step()
            t_next += dt
            now = time.monotonic()
            if now >= next_frame:
                self._publish_frames()
                next_frame += frame_dt
                if now - next_frame > frame_dt:
                    next_frame = now + frame_dt
            if now - t_next > 0.1:  # more than 100 ms behind real time: drop the debt (and count it)
                self.overruns += 1
                t_next = now

    def close(self) -> None:
        if self.live is not None:
            self.live_stats, self.live = self.live.close(), None
        if self.server is not None:
            self.server.close()
            self.server = None
        if self.emulator is not None:
            self.emulator.close()
            self.emulator = None
