"""The virtual rig and camera calibration: ``microbot rig virtual`` and ``microbot rig calibrate``.

The virtual rig is the coil-driver firmware emulator on a pseudo-terminal and two MJPEG cameras on loopback, both
driven by one world of microbot's own simulation (``BatchedSim`` on CPU, the physics path of SimEAS).
``microbot rig virtual`` prints one JSON line first::

    {"port": "/dev/pts/N", "cameras": ["http://127.0.0.1:P/top.mjpg", "http://127.0.0.1:P/side.mjpg"]}

(with ``--live [HOST:]PORT`` also ``"live": "ws://HOST:PORT"``: the true MR pose, the coil currents, |B| and both
camera views served to Foxglove/Lichtblick, ``microbot.logging.live_world``)
then steps the simulation in real time with the currents the emulated firmware drives (read every physics
step from the emulator process's shared memory), renders both cameras at ``fps`` and serves them, until SIGINT or
SIGTERM. With ``--commands stdin`` (the default) lines on stdin drive it (one JSON reply line each), for tests and
demos, and EOF on stdin stops it; ``--commands none`` reads nothing (a background job, a service):

``state``                          true pose, currents, sim time, overruns
``place x y z [ax ay az]``         put the MR there (m), at rest (an operator's hand, a bump)
``camera top|side on|off``         plug / unplug a camera (its stream closes and refuses to reopen)
``mr hide|show``                   hide the MR from both cameras (an occlusion: a hand, a bubble, murky fluid)
``quit``                           stop (also on EOF)

``rig calibrate`` fits each camera's pixel -> metre map from the ROI's corner marks and saves it (JSON or YAML).
"""
from __future__ import annotations

import json
import os
import queue
import selectors
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import microbot
from microbot.errors import UserError
from microbot.hw._process import quit_process
from microbot.hw.emulator import EmulatorProcess
from microbot.live_address import LiveAddress, from_cli
from microbot.logging.live_world import LiveWorld
from microbot.magnetics import load_field_model
from microbot.sim import BatchedSim, SimConfig
from microbot.spec import ROI
from microbot.vision.calibration import RigCalibration, calibrate_view
from microbot.vision.mjpeg import FrameSlot, MJPEGServer
from microbot.vision.render import rig_renderers
from microbot.vision.sources import CameraError, open_camera

VIEWS = ("top", "side")


@dataclass
class VirtualRigConfig:
    """Settings (SI). ``start``: the MR's initial pose (position m, axis) - lying on the floor by default."""

    field_model: str = "paper"
    # s; the rig reads the firmware's currents every physics step. 0.02 s (SimConfig's stability limit) rather
    # than SimEAS's 0.01 s: one CPU world costs ~5-10 ms a step, and 100 steps/s plus two cameras do not fit a core
    physics_dt: float = 0.02
    fps: float = 25.0  # camera frame rate, Hz
    image_size: int = 800
    fov: float = 0.025  # m seen over image_size px (the container's full 25 mm: the MR stays visible outside the ROI)
    jpeg_quality: int = 90
    start: tuple[float, ...] = (0.0, 0.0, -0.0048, 1.0, 0.0, 0.0)
    emulator_tau_s: float = 0.002
    seed: int = 0
    live: LiveAddress | None = None  # serve the true state and both camera views live (``microbot rig virtual --live``)

    def __post_init__(self) -> None:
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

    def start(self) -> VirtualRig:
        c = self.cfg
        torch.set_num_threads(1)  # one small world: threads only add overhead on 2 cores
        field_model = load_field_model(c.field_model)
        self.emulator = EmulatorProcess(tau_s=c.emulator_tau_s)
        self.sim = BatchedSim(1, field_model, SimConfig(physics_dt=c.physics_dt, control_period=c.physics_dt))
        self.calibration = RigCalibration.ideal(c.image_size, c.fov)
        self.renderers = rig_renderers(self.calibration, seed=c.seed)
        self.slots = {v: FrameSlot() for v in VIEWS}
        for _ in range(3):  # load kernels and warm caches now: the first steps are slow, the cameras must not stall
            self.sim.step()
        self.place(c.start[:3], c.start[3:])
        if c.live is not None:
            self.live = LiveWorld(c.live, ROI(), self.sim.floor_z, field_model.coil_poses())
        self._publish_frames()
        self.server = MJPEGServer(self.slots).start()
        return self

    @property
    def info(self) -> dict:
        out = {"port": self.emulator.port, "cameras": [self.server.url(v) for v in VIEWS]}
        return out | ({"live": self.live.url} if self.live is not None else {})

    def place(self, position, axis=(1.0, 0.0, 0.0)) -> None:
        p = torch.tensor([list(map(float, position))], dtype=torch.float32)
        a = torch.tensor([list(map(float, axis))], dtype=torch.float32)
        if not (torch.isfinite(p).all() and torch.isfinite(a).all()) or float(a.norm()) == 0:
            raise ValueError(f"place: position and axis must be finite (axis non-zero), got {position}, {axis}")
        self.sim.reset(torch.tensor([True]), p, a)

    def state(self) -> dict:
        return {"t": self.steps * self.cfg.physics_dt, "position": self.sim.position[0].tolist(),
                "axis": self.sim.axis[0].tolist(), "currents": self.sim.currents[0].tolist(),
                "overruns": self.overruns, "steps": self.steps, "frames": self.frames,
                "cameras": {v: s.enabled for v, s in self.slots.items()}}

    def _publish_frames(self) -> None:
        import cv2  # optional: only the rig's cameras need OpenCV

        pos, axis = self.sim.position[0].double().numpy(), self.sim.axis[0].double().numpy()
        t = time.time()
        for v in VIEWS:
            if not self.slots[v].enabled:
                continue
            img = self.renderers[v].render(pos if self.mr_visible else np.full(3, 1e3), axis)  # hidden: far away
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
            if ok:
                self.slots[v].publish(jpg.tobytes(), t)
                if self.live is not None:
                    self.live.image(v, jpg.tobytes())
        if self.live is not None:
            self.live.step(pos, axis, self.sim.currents[0].tolist(), self.sim.field[0].double().numpy())
        self.frames += 1

    def _command(self, line: str) -> dict:
        parts = line.split()
        try:
            if not parts:
                return {"ok": False, "error": "empty command"}
            if parts[0] == "state":
                return {"ok": True, **self.state()}
            if parts[0] == "place" and len(parts) in (4, 7):
                vals = [float(x) for x in parts[1:]]
                self.place(vals[:3], vals[3:] if len(vals) == 6 else (1.0, 0.0, 0.0))
                return {"ok": True}
            if parts[0] == "mr" and len(parts) == 2 and parts[1] in ("show", "hide"):
                self.mr_visible = parts[1] == "show"
                return {"ok": True}
            if parts[0] == "camera" and len(parts) == 3 and parts[1] in self.slots and parts[2] in ("on", "off"):
                self.slots[parts[1]].set_enabled(parts[2] == "on")
                return {"ok": True}
        except ValueError as e:
            return {"ok": False, "error": str(e)}
        return {"ok": False, "error": f"unknown command {line.strip()!r}"}

    def run(self, stop: threading.Event, reply=None) -> None:
        """Step in real time until ``stop`` is set; commands from ``self.commands`` answered through ``reply``."""
        c = self.cfg
        dt, frame_dt = c.physics_dt, 1.0 / c.fps
        t_next = time.monotonic()
        next_frame = t_next + frame_dt
        while not stop.is_set():
            while True:
                try:
                    line = self.commands.get_nowait()
                except queue.Empty:
                    break
                if line is None:  # quit / EOF, after the commands before it
                    stop.set()
                    break
                out = self._command(line)
                if reply is not None:
                    reply(out)
            now = time.monotonic()
            if now < t_next:
                time.sleep(t_next - now)
            self.sim.currents.copy_(torch.as_tensor(self.emulator.currents(), dtype=torch.float32)[None])
            self.sim.step()
            self.steps += 1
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


def serve(config: VirtualRigConfig, out=sys.stdout, commands=sys.stdin) -> int:
    """CLI body: start, print the JSON line, run until SIGINT/SIGTERM, ``quit`` or EOF of ``commands`` (None:
    read no commands), answering commands with JSON lines."""
    saved = os.dup(1)  # libraries that print to fd 1 while starting must not come before the JSON line
    os.dup2(2, 1)
    try:
        rig = VirtualRig(config).start()
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    stop = threading.Event()
    lock = threading.Lock()

    def reply(obj) -> None:
        with lock:
            out.write(json.dumps(obj) + "\n")
            out.flush()

    def reader() -> None:
        try:
            for line in commands:
                if line.split()[:1] == ["quit"]:
                    break
                rig.commands.put(line)
        finally:
            rig.commands.put(None)

    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        reply(rig.info)
        if commands is not None:
            threading.Thread(target=reader, name="rig-commands", daemon=True).start()
        rig.run(stop, reply)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        rig.close()
    return 0


def calibrate(cameras: list[str], out: Path, roi_mm=(20.0, 20.0, 10.0), max_residual_px: float = 1.0) -> dict:
    """Fit both cameras' pixel -> metre maps from the ROI's corner marks and save them to ``out`` (.json/.yaml);
    returns the residuals (px) and scales (um/px). A UserError names a missing folder, a lost camera or a bad fit."""
    out = Path(out)
    if not out.parent.is_dir():
        raise UserError(f"--out {out}: the folder {out.parent} does not exist")
    roi = tuple(x * 1e-3 for x in roi_mm)
    views, size = {}, None
    try:
        for view, uri in zip(("top", "side"), cameras):
            with open_camera(uri) as cam:
                img = cam.read().image
            views[view] = calibrate_view(img, view, roi, max_residual_px=max_residual_px)
            size = (img.shape[1], img.shape[0])
    except (CameraError, ValueError) as e:
        raise UserError(str(e)) from None
    path = RigCalibration(views, size).save(out)
    return {"out": str(path), **{v: {"residual_px": c.residual_px, "um_per_px": c.metres_per_pixel * 1e6}
                                 for v, c in views.items()}}


class VirtualRigProcess:
    """``microbot rig virtual`` as a child process: ``port``, ``cameras``, ``command(line)``, ``state()``.

    For tests and benchmarks: a real process with its own GIL, reached exactly like hardware."""

    def __init__(self, args: list[str] | None = None, start_timeout_s: float = 180.0):
        env = dict(os.environ)
        root = str(Path(microbot.__file__).resolve().parent.parent)  # the folder microbot is imported from
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen([sys.executable, "-m", "microbot", "rig", "virtual", *(args or [])],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, env=env)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._proc.stdout, selectors.EVENT_READ)
        self._lock = threading.Lock()
        try:
            info = self._readline(start_timeout_s)
        except Exception:
            self.close()
            raise
        self.port, self.cameras = info["port"], list(info["cameras"])
        self.live = info.get("live")  # ws://HOST:PORT with --live

    def _readline(self, timeout: float) -> dict:
        if not self._sel.select(timeout):
            raise TimeoutError(f"virtual rig said nothing within {timeout} s")
        line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError(f"virtual rig exited (code {self._proc.poll()})")
        return json.loads(line)

    def command(self, line: str, timeout: float = 10.0) -> dict:
        with self._lock:
            self._proc.stdin.write(line.strip() + "\n")
            self._proc.stdin.flush()
            out = self._readline(timeout)
        if not out.get("ok"):
            raise RuntimeError(f"virtual rig refused {line!r}: {out.get('error')}")
        return out

    def state(self) -> dict:
        return self.command("state")

    def alive(self) -> bool:
        return self._proc.poll() is None

    def close(self) -> int | None:
        return quit_process(self._proc, timeout=10)

    def __enter__(self) -> VirtualRigProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def config_from_args(a) -> VirtualRigConfig:
    """The ``microbot rig virtual`` arguments (mm at the edge) as a VirtualRigConfig (m)."""
    return VirtualRigConfig(field_model=a.field_model, fps=a.fps, physics_dt=a.physics_dt, fov=a.fov_mm * 1e-3,
                            start=(*(x * 1e-3 for x in a.start_mm), 1.0, 0.0, 0.0), seed=a.seed,
                            live=from_cli(getattr(a, "live", None)))
