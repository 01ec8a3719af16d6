"""``microbot rig``'s bodies: serving the virtual rig (``serve``: its JSON line, commands on stdin and over TCP with
``ControlServer``, signals), its settings from the command line, and fitting the cameras' calibration."""
from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import sys
import threading
from pathlib import Path

from microbot.errors import UserError
from microbot.live.address import from_cli
from microbot.virtual_rig.device import VirtualRig, VirtualRigConfig
from microbot.virtual_rig.plant import PLANT_FLAGS, PlantConfig, load_plant
from microbot.vision.calibration import RigCalibration, calibrate_view
from microbot.vision.sources import CameraError, open_camera


def serve(config: VirtualRigConfig, out=sys.stdout, commands=sys.stdin, control: str | None = None) -> int:
    """CLI body: start, print the JSON line, run until SIGINT/SIGTERM, ``quit`` or EOF of ``commands`` (None:
    read no commands), answering commands with JSON lines. ``control`` (``HOST:PORT``, port 0: any free one) also
    takes the same commands over TCP, one client at a time (its address is in the JSON line as ``control``)."""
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
                rig.commands.put((line, reply))
        finally:
            rig.commands.put(None)

    server = ControlServer(rig.commands, control).start() if control is not None else None
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        reply(rig.info | ({"control": server.address} if server is not None else {}))
        if commands is not None:
            threading.Thread(target=reader, name="rig-commands", daemon=True).start()
        rig.run(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if server is not None:
            server.close()
        rig.close()
    return 0


class ControlServer:
    """The rig's commands over TCP (JSON lines, as on stdin), for a host that did not start the rig: a trainer
    attached with ``--rig-control HOST:PORT`` advances a virtual clock through it. One client at a time; a client
    that goes away (a killed trainer) leaves the rig running for the next."""

    def __init__(self, commands: queue.Queue, address: str):
        host, _, port = address.rpartition(":")
        self._sock = socket.create_server((host or "127.0.0.1", int(port)))
        self._sock.settimeout(0.2)
        self._commands = commands
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="rig-control", daemon=True)

    @property
    def address(self) -> str:
        host, port = self._sock.getsockname()[:2]
        return f"{host}:{port}"

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn, conn.makefile("rw", encoding="utf-8", newline="\n") as f:
                self._session(f)

    def _session(self, f) -> None:
        done = threading.Event()
        box: list = []

        def reply(obj) -> None:
            box.append(obj)
            done.set()

        try:
            for line in f:
                done.clear()
                box.clear()
                self._commands.put((line, reply))
                while not done.wait(0.2):
                    if self._stop.is_set():
                        return
                f.write(json.dumps(box[0]) + "\n")
                f.flush()
        except OSError:  # the client went away
            return

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._sock.close()
        self._thread.join(timeout=2)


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


def plant_from_args(a) -> PlantConfig:
    """The plant of ``--plant`` (a name or YAML file; default the realistic mismatch), then its single flags (mm and
    degrees at the edge)."""
    values = {k: getattr(a, k, None) for k in PLANT_FLAGS if k != "coil_shift_m"}  # argparse's names: the keys
    shift_mm = getattr(a, "coil_shift_mm", None)
    try:
        return load_plant(getattr(a, "plant", None), field_model=getattr(a, "field_model", None),
                          coil_shift_m=None if shift_mm is None else shift_mm * 1e-3, **values)
    except (ValueError, TypeError) as e:
        raise UserError(str(e)) from None


def config_from_args(a) -> VirtualRigConfig:
    """The ``microbot rig virtual`` arguments (mm at the edge) as a VirtualRigConfig (m): the plant from ``--plant``
    (a name or YAML file; default the realistic mismatch), then its flags."""
    plant = plant_from_args(a)
    return VirtualRigConfig(plant=plant, clock=getattr(a, "clock", "real"), fps=a.fps, physics_dt=a.physics_dt,
                            fov=a.fov_mm * 1e-3, start=(*(x * 1e-3 for x in a.start_mm), 1.0, 0.0, 0.0),
                            seed=a.seed, live=from_cli(getattr(a, "live", None)))
