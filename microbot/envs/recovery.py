"""Recovery before every episode on the rig: a model-based homing controller brings the MR into the start region;
only if that fails (or there is none) is the operator asked, once. A mixin of ``RealEAS`` (it uses the env's loop:
``_locate``, ``_wait_tick``, ``_command``, ``_currents_off``, its clock and config)."""
from __future__ import annotations

import numpy as np
import torch

from microbot.envs.rig_config import RecoveryFailed


class Recovery:
    """``recover()`` and what it needs (see the module docstring); currents are 0 A whenever it returns."""

    def in_start_region(self, pos: np.ndarray) -> bool:
        """Whether ``pos`` (m) is in the start region: ``cfg.start_half`` around the episode's start (the reset's
        ``start_pos`` if it was given one, else ``cfg.start_centre``)."""
        c, h = np.asarray(self._home), np.asarray(self.cfg.start_half)
        return bool(np.all(np.abs(np.asarray(pos) - c) <= h))

    def recover(self) -> float:
        """Bring the MR into the start region (homing with the PID); ask the operator only if that fails.

        Returns the time it took (s). Raises RecoveryFailed (currents 0 A) when it cannot."""
        t0 = self.clock.monotonic()
        self._homing = True
        try:
            why = self._try_recover()
            if why and self.operator is not None:
                self._event(f"operator asked: {why}")
                self.operator(why)
                why = self._try_recover()
        finally:
            self._homing = False
        if why:
            self._event(f"recovery failed: {why}")
            raise RecoveryFailed(why)
        return self.clock.monotonic() - t0

    def _try_recover(self) -> str:
        """'' on success, else why it failed. Currents are 0 A whenever this returns."""
        cfg = self.cfg
        self._next_tick = self._last_wake = None
        fix = self._wait_visible()
        if not fix.ok:
            return f"MR not seen for {cfg.lost_wait_s} s ({fix.reason})"
        if self.in_start_region(fix.position):
            return ""
        if self.homing is None:
            return f"MR at {np.round(fix.position * 1e3, 2).tolist()} mm, outside the start region, and no homing " \
                   "controller"
        self._event(f"recovery: homing from {np.round(fix.position * 1e3, 2).tolist()} mm")
        if hasattr(self.homing, "reset"):
            self.homing.reset()
        home = torch.tensor([self._home], dtype=torch.float32)
        inside, end = 0, self.clock.monotonic() + cfg.recovery_timeout_s
        try:
            while self.clock.monotonic() < end:
                pos = torch.as_tensor(fix.position, dtype=torch.float32).reshape(1, 3)
                with torch.no_grad():
                    action = self.homing(pos, home)
                amps = torch.nan_to_num(action, nan=0.0).clamp(-1, 1).reshape(-1).double().numpy() * cfg.i_max
                self._currents = torch.as_tensor(self._command(amps), dtype=torch.float32).reshape(1, -1)
                self._wait_tick()
                fix = self._locate()
                if not fix.ok:
                    self._currents_off()
                    return f"MR lost while homing ({fix.reason})"
                inside = inside + 1 if self.in_start_region(fix.position) else 0
                if inside >= cfg.recovery_hold:
                    self._event(f"recovered at {np.round(fix.position * 1e3, 2).tolist()} mm")
                    return ""
            return f"homing did not reach the start region in {cfg.recovery_timeout_s} s " \
                   f"(at {np.round(fix.position * 1e3, 2).tolist()} mm)"
        finally:
            self._currents_off()

    def _wait_visible(self):
        end = self.clock.monotonic() + self.cfg.lost_wait_s
        fix = self._locate()
        while not fix.ok and self.clock.monotonic() < end:
            self._wait_tick()
            fix = self._locate()
        return fix
