"""The rig a run trains on (the paper's steps 2-4 on the EAS itself), and what ``microbot.apps.training.train`` does
differently there (``microbot.apps.rig.train`` runs the whole thing: evaluations before and after, training).

``open_rig_session(spec)`` opens the rig of ``--rig``: ``virtual`` starts a virtual rig for the run (its plant and
clock from the spec: by default the realistic mismatch on a virtual clock), ``PORT`` with ``--cameras TOP SIDE``
a real one (always real time), and ``--rig-control HOST:PORT`` attaches to a virtual rig started elsewhere. Every
rig homes with the paper's PID before each episode; ``--operator stdin`` asks a person once when homing fails
(``none``: a safe stop). ``RigSession`` is what ``microbot.apps.training.train`` needs of it:

- the env its curriculum stage wraps (one world, ``RealEAS``, the same transforms as in the sim);
- between batches the coils are off while the learner updates (``pause``): learning never runs inside the 50 ms
  loop, and the rig idles (MR at rest) instead of holding a stale set-point;
- a signal asks the loop to stop at once (currents 0 A, then the run's checkpoint of the last complete batch): from
  opening the rig to closing it SIGINT/SIGTERM are the session's (``signum``), in every phase (homing, the
  evaluations, the critic's warm-up or an off-policy learner's prior and critics' pretraining, training), and each
  phase ends on it with what it keeps;
- the rig's own time, counted in control periods (homing included), per batch and in total.
"""
from __future__ import annotations

import contextlib
import shlex
import signal
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from microbot.curriculum import make_stage
from microbot.envs import RealEAS, RealEASConfig, RecoveryFailed, RigInterrupted, RigSafeStop
from microbot.errors import Resumable, UserError
from microbot.task import open_rig
from microbot.virtual_rig.link import RigControl, VirtualRigProcess

# what ends a rig training run early, always with the coils at 0 A: a lost camera or driver, a failed homing, a signal
RIG_FAULTS = (RigSafeStop, RecoveryFailed)
# the rig's time a run counts (a history row's rig_<name>): control periods, those spent homing, episodes, seconds
RIG_COUNTERS = ("periods", "homing_periods", "episodes", "rig_s")


class RigStopped(Resumable):
    """Training on the rig stopped on a fault (coils at 0 A, the last complete batch's checkpoint kept); exit status 75
    (EX_TEMPFAIL: fix the rig, then ``--resume``)."""

    exit_status = 75


class RigSignalled(UserError):
    """The rig stopped on SIGINT/SIGTERM outside training (an evaluation): coils at 0 A; exit 128 + the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


@dataclass
class RigSpec:
    """Which rig to train on (the command line's ``--rig`` and friends). ``target``: ``virtual`` or a serial port;
    ``cameras``: [top, side] URIs (a real rig); ``calibration``: a file or ``auto``; ``control``: HOST:PORT of a
    virtual rig started elsewhere (with ``target`` its port and ``cameras`` its streams); ``virtual_args``: the flags
    a started virtual rig gets (plant, clock); ``operator``: ``stdin`` or ``none``."""

    target: str
    cameras: list[str] = field(default_factory=list)
    calibration: str = "auto"
    control: str | None = None
    virtual_args: list[str] = field(default_factory=list)
    operator: str = "none"
    flags: list[str] = field(default_factory=list)  # the rig flags as given, for the commands a stop prints

    def __post_init__(self) -> None:
        if self.operator not in ("stdin", "none"):
            raise UserError(f"--operator {self.operator!r}: choose stdin or none")
        if self.target != "virtual" and len(self.cameras) != 2:
            raise UserError(f"--rig {self.target}: a real rig needs --cameras TOP SIDE")


def ask_operator(why: str) -> None:
    """``--operator stdin``: tell the person at the rig what failed and wait for Enter (EOF: give up)."""
    print(f"\nrig: homing failed ({why}). Place the MR in the start region, then press Enter "
          "(Ctrl-D to stop)", file=sys.stderr, flush=True)
    if not sys.stdin.readline():
        raise RecoveryFailed(f"{why}; the operator gave up (end of input)")


class _Signals:
    """SIGINT/SIGTERM while a rig session is open (main thread only): the first signal is kept (``signum``) and,
    once the rig is open, stops its loop at once (``env.request_stop``: coils 0 A at its next period)."""

    def __init__(self) -> None:
        self.signum, self.env = 0, None
        self._previous: dict = {}

    def __call__(self, signum, frame) -> None:
        self.signum = self.signum or signum
        if self.env is not None:
            self.env.request_stop(f"stopped by {signal.Signals(signum).name}")

    def __enter__(self) -> _Signals:
        with contextlib.suppress(ValueError):  # not the main thread: no handlers (a test's helper thread)
            self._previous = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def open_rig_session(spec: RigSpec, field_model: str = "paper", config: dict | None = None,
                      seed: int = 0, log=print, then: str = "") -> Iterator[RigSession]:
    """The rig of ``spec`` opened for training (homing with the paper's PID, the run's field model and start
    region, ``config`` more RealEASConfig fields), closed afterwards (coils 0 A, the virtual rig stopped). From the
    start SIGINT/SIGTERM are the session's: one that comes while the rig opens ends it as soon as it is open
    (``RigSignalled``, its line ending with ``then``: how to go on), one later stops the rig's loop at once
    (``RigSession.signum``)."""
    with _Signals() as signals, _opened(spec, field_model, config, seed) as (env, info, link):
        signals.env = env
        session = RigSession(env, info, link, spec=spec, signals=signals, log=log)
        if signals.signum:
            raise RigSignalled(f"stopped by {signal.Signals(signals.signum).name} while the rig opened; the "
                               f"coils are at 0 A{f'; {then}' if then else ''}", signals.signum)
        yield session


@contextlib.contextmanager
def _opened(spec: RigSpec, field_model: str, config: dict | None, seed: int):
    rig, link = None, None
    try:
        if spec.target == "virtual" and spec.control is None:
            rig = link = VirtualRigProcess(spec.virtual_args)
            port, cameras, label = rig.port, rig.cameras, "virtual"
        else:
            link = RigControl(spec.control) if spec.control is not None else None
            port, cameras, label = spec.target, spec.cameras, ("virtual" if link is not None else "real")
        clock = link.clock() if link is not None else None
        rcfg = RealEASConfig(field_model=field_model, **(config or {}))
        env = open_rig(port, cameras, spec.calibration, config=rcfg, seed=seed, clock=clock, record=True,
                       operator=ask_operator if spec.operator == "stdin" else None)
    except RIG_FAULTS + (OSError, RuntimeError, TimeoutError, ValueError) as e:
        if rig is not None:
            rig.close()
        raise UserError(f"--rig {spec.target}: cannot open the rig ({e})") from None
    except BaseException:
        if rig is not None:
            rig.close()
        raise
    info = {"rig": label, "clock": "virtual" if clock is not None else "real", "port": port,
            "plant": getattr(rig, "plant", None)}
    env.keep_open = True  # the collectors of the run's stages close their env: the rig stays open for the next
    try:
        yield env, info, link
    finally:
        env.keep_open = False
        env.close()
        if rig is not None:
            rig.close()
        elif link is not None:
            link.close()


@contextlib.contextmanager
def guarded(session: RigSession, what: str, then: str = ""):
    """Around rig work outside training (an evaluation): SIGINT/SIGTERM (the session's) stop the loop at once (coils
    0 A, then ``RigSignalled``, also for a signal that came while the work was off the rig, e.g. in the simulation),
    and a fault (lost camera or driver, failed homing) ends as one ``RigStopped`` line. ``then``: how to go on,
    appended to either line."""
    more = f"; {then}" if then else ""
    try:
        yield
    except RIG_FAULTS as e:
        if session.signum:
            raise RigSignalled(f"{what}: {e}; the coils are at 0 A{more}", session.signum) from None
        raise RigStopped(f"{what}: rig stopped ({e}) with the coils at 0 A{more}") from None
    if session.signum:
        session.env.pause()
        raise RigSignalled(f"{what}: stopped by {signal.Signals(session.signum).name}; the coils are at 0 A{more}",
                           session.signum)


class RigSession:
    """An open rig for ``train``: its env, the pause between batches, the stop on a signal, its time."""

    def __init__(self, env: RealEAS, info: dict, link=None, spec: RigSpec | None = None,
                 signals: _Signals | None = None, log=print):
        self.env, self.info, self.link, self.spec, self.log = env, info, link, spec, log
        self._signals = signals
        self.before: dict | None = None  # the starting policy's rig evaluation, kept in the run's state
        self.mark()

    @property
    def signum(self) -> int:
        """The signal (SIGINT/SIGTERM) that stopped the session, 0 if none came."""
        return self._signals.signum if self._signals is not None else 0

    def resume_hint(self, run) -> str:
        """The command that continues ``run`` on this rig, as it can be copied: the rig flags that were given."""
        flags = self.spec.flags if self.spec is not None else []
        return shlex.join(["microbot", "train", "--resume", str(run), *flags])

    def recording(self, every: int):
        """A context in which the rig keeps the frames its tracker used every ``every``-th control period (and at
        every episode start; 0: none) for a log (``RolloutLogger(tracked_frames=...)``); yields the store (None
        for an env opened without ``record``)."""
        seen = self.env.seen
        return seen.recording(every) if seen is not None else contextlib.nullcontext()

    def mark(self) -> None:
        """Count the rig's time from now on (``after_batch`` adds what passed since)."""
        self._seen_periods, self._seen_homing = self.env.periods, self.env.homing_periods

    def stage_env(self, cfg):
        """The rig wrapped in ``cfg``'s curriculum stage and observation (as ``build_env`` does for the sim)."""
        self.env.cfg.start_half = tuple(cfg.rig.start_half)
        self.env.cfg.recovery_timeout_s = cfg.rig.recovery_timeout_s
        return make_stage(self.env, cfg.stage, cfg.env.obs)

    def after_batch(self, counters: dict, batch) -> None:
        """Coils off for the learner; the batch's rig periods (homing included) and episodes added to ``counters``."""
        self.env.pause()
        periods, homing = self.env.periods - self._seen_periods, self.env.homing_periods - self._seen_homing
        self._seen_periods, self._seen_homing = self.env.periods, self.env.homing_periods
        period_s = self.env.cfg.control_period
        counters["periods"] = counters.get("periods", 0) + periods
        counters["homing_periods"] = counters.get("homing_periods", 0) + homing
        counters["episodes"] = counters.get("episodes", 0) + int(batch["next", "done"].sum())
        counters["rig_s"] = round(counters["periods"] * period_s, 2)
        counters["loop"] = self.loop_timing()

    def loop_timing(self) -> dict:
        """The 50 ms loop's timing so far (ms): lateness of the wake-ups and the periods (p50, p99, max), and the
        periods missed whole (overruns). On a virtual clock the schedule is exact by construction."""
        pct = self.env.stats.percentiles((50, 99, 100))
        ms = {k: {q: round(v * 1e3, 2) for q, v in pct[k].items()} for k in ("late", "period")}
        return {**ms, "overruns": self.env.stats.overruns, "clock": self.info["clock"]}

    def request_stop(self, signum: int) -> None:
        if self._signals is not None:
            self._signals.signum = self._signals.signum or signum
        self.env.request_stop(f"stopped by {signal.Signals(signum).name}")

    @staticmethod
    def postfix(counters: dict, recent_um: list[float]) -> dict:
        """What the progress bar shows: rig time (min:s), episodes, the homing share and the running error."""
        s = counters.get("rig_s", 0.0)
        share = counters.get("homing_periods", 0) / max(counters.get("periods", 0), 1)
        err = float(np.mean(recent_um[-5:])) if recent_um else float("nan")
        return {"rig": f"{int(s // 60)}:{int(s % 60):02d}", "ep": counters.get("episodes", 0),
                "homing": f"{share:.0%}", "err_um": f"{err:.0f}"}

    @staticmethod
    def is_interrupt(error: BaseException) -> bool:
        return isinstance(error, RigInterrupted)
