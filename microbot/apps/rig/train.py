"""Training on the rig end to end (``microbot train RECIPE --rig ...``): the starting policy evaluated on the rig,
the training (``microbot.apps.training.train`` with a ``microbot.apps.rig_session.RigSession``), the trained policy
evaluated there too; ``rig_eval.json`` in the run folder holds both, with the tracker's error and the rig time, and
names each one's MCAP log in the run's rollouts/ (``rig_before.mcap``, ``rig_after.mcap``: every step, both camera
views as the tracker saw them and the tracked MR)."""
from __future__ import annotations

import contextlib
import shlex
import signal
from pathlib import Path

from microbot.apps.rig.evaluate import evaluate_on_rig, same_in_sim
from microbot.apps.rig_session import RigSession, RigSignalled, RigSpec, guarded, open_rig_session
from microbot.apps.training.chain import plan_chain, train_chain
from microbot.apps.training.learners import train
from microbot.apps.training.start import adopt_start_shape, check_rig, plan_start
from microbot.curriculum.delay import DelayCompensation, LoopModel
from microbot.errors import UserError
from microbot.files import atomic
from microbot.files.jsonio import read_json, write_json
from microbot.recipes import ChainConfig, stage_configs
from microbot.recording import RolloutLogger
from microbot.runs import load_policy, prepare_run_dir

RESTING_HEIGHT = 0.2e-3  # m, the MR's centre above the floor when it lies there (its radius)
BEFORE_LOG = "rig_before.mcap"  # the starting policy's rig episodes, in the run's rollouts/ (what sysid fits)
AFTER_LOG = "rig_after.mcap"  # the trained policy's rig episodes, in the (last stage's) run's rollouts/


class ClosedOnSignal(RigSignalled):
    """SIGINT/SIGTERM that came once every phase on the rig had ended (as it closed): the coils are at 0 A and all of
    the rig's work is kept in ``run`` (the last stage's folder); a caller with more to do stops there and says how
    to get it."""

    def __init__(self, message: str, signum: int, run: Path):
        super().__init__(message, signum)
        self.run = run


def train_on_rig(cfg, spec: RigSpec, run=None, resume: bool = False, log=print, evaluate: bool = True, **kwargs):
    """Train ``cfg`` (a rig recipe or a chain with rig stages) on the rig of ``spec``; returns the last stage's run
    folder. A single rig recipe started from a policy is evaluated on the rig first (``rig.eval_before``) and every
    run on it afterwards (``eval.n`` held-out 4-mm episodes each): ``rig_eval.json`` in the run folder holds both,
    with the tracker's error and the rig time (``evaluate=False``: neither), and the episodes of each are logged in
    the run's rollouts/ (``BEFORE_LOG``, ``AFTER_LOG``; each evaluation's ``mcap`` names its file, relative to the
    run folder). ``kwargs`` go to ``train`` / ``train_chain``.

    One pass: plan, then act. A single recipe takes its starting policy's network shape where the command line set
    none (``adopt_start_shape``), and every check of the training (the recipe on a rig, memory, the run folder, the
    policy to start or resume from) passes before the rig is opened; the run folder is made and told
    (``on_run_dir``: ``out: DIR`` first) before any rig time. Stopped by a signal in any phase, it ends with the
    coils at 0 A and says how to go on: ``--resume RUN`` once a checkpoint exists (a stop in the evaluation after
    training: ``--resume`` evaluates the trained policy again, its log replacing the stopped one's), else the same
    command again. Either evaluation's log is closed whole on a stop, with the episodes so far. A signal once the
    rig's work is done (as it closes) is ``ClosedOnSignal``: that work is kept."""
    stages = stage_configs(cfg) if isinstance(cfg, ChainConfig) else [cfg]
    on_rig = [c for c in stages if c.rig.enabled]
    if not on_rig:
        raise UserError(f"recipe {cfg.name!r} has no stage that trains on the rig (rig.enabled): --rig needs a rig "
                        "recipe (recipes/rig/)")
    chain = isinstance(cfg, ChainConfig)
    kwargs = dict(kwargs)
    planned, evaluate_only = None, False
    if chain:  # the chain's folder first, told before any rig time
        planned = plan_chain(cfg, run, resume, kwargs.get("overwrite", False), kwargs.pop("on_run_dir", None))
    else:  # the plan: nothing below touches the rig
        origin = kwargs.get("origin") or {}
        cfg = adopt_start_shape(cfg, explicit_keys(origin.get("overrides") or []))
        evaluate_only = evaluate and resume and _trained_not_evaluated(run)
        if evaluate_only:
            check_rig(cfg, rig=True)
        else:
            planned = plan_start(cfg, run, resume, kwargs.get("overwrite", False))
        run = prepare_run_dir(run, cfg.name, resume=resume, overwrite=kwargs.pop("overwrite", False))
        announce = kwargs.pop("on_run_dir", None)
        if announce is not None:
            announce(run)
    first = on_rig[0]
    config = {"start_half": tuple(first.rig.start_half), "recovery_timeout_s": first.rig.recovery_timeout_s}
    opening = _go_on(kwargs.get("origin"), spec, planned[1] if chain else run, resume, chain)  # a stop meanwhile
    with open_rig_session(spec, field_model=first.env.field_model, config=config, seed=first.seed, log=log,
                          then=opening) as session:
        log(f"rig: {session.info['rig']} ({session.info['clock']} clock) on {session.info['port']}")
        before = None
        if evaluate and not chain and cfg.rig.eval_before and cfg.init_from and not resume:
            path = run / "rollouts" / BEFORE_LOG
            log(f"rig: evaluating the starting policy {cfg.init_from} on {cfg.eval.n} episodes (log: {path}) ...")
            (run / "rollouts").mkdir(parents=True, exist_ok=True)
            again = _start_again(kwargs.get("origin"), spec, run)
            with guarded(session, "evaluating the starting policy", then=f"nothing trained yet: start again with "
                                                                           f"{again}"):
                before = {**rig_evaluation(cfg.init_from, session, cfg, mcap_path=path), "mcap": _in_run(BEFORE_LOG)}
            session.before = before
        if chain:
            last = train_chain(cfg, run=run, resume=resume, rig=session, planned=planned, **kwargs)[-1]
        elif evaluate_only:
            log(f"rig: {run} is trained; its evaluation on the rig was not finished")
            last = run
        else:
            last = train(cfg, run=run, resume=resume, rig=session, planned=planned, **kwargs)
        if evaluate:
            path = Path(last) / "rollouts" / AFTER_LOG
            log(f"rig: evaluating the trained policy on {on_rig[-1].eval.n} episodes (log: {path}) ...")
            then = f"the training is kept; evaluate it on the rig with {session.resume_hint(last)}"
            with guarded(session, f"evaluating {last}", then=then):
                after = {**rig_evaluation(last, session, on_rig[-1], mcap_path=path), "mcap": _in_run(AFTER_LOG)}
            before = write_rig_eval(last, before, after, session)  # also the one kept from the run's start
            log(f"rig eval: {_line(before, after)}")
    if session.signum:  # after the last phase that stops on it, as the rig closed
        kept = "the training and its evaluation on the rig are" if evaluate else "the training is"
        raise ClosedOnSignal(f"stopped by {signal.Signals(session.signum).name} as the rig closed; the coils are at "
                             f"0 A; {kept} kept in {last}", session.signum, Path(last))
    return last


def explicit_keys(overrides) -> set[str]:
    """The dotted keys that ``key=value`` overrides set (the command line's and ``--with`` fragments')."""
    return {o.split("=", 1)[0].strip() for o in overrides if "=" in o}


def _in_run(name: str) -> str:
    """Where a rig evaluation's log ``name`` lies, as ``rig_eval.json`` names it: relative to the run folder."""
    return f"rollouts/{name}"


def _trained_not_evaluated(run) -> bool:
    """Whether ``run`` finished training (``final.pt``) but holds no evaluation on the rig after it."""
    if run is None or not (Path(run) / "checkpoints" / "final.pt").is_file():
        return False
    return not ((read_json(Path(run) / "rig_eval.json") or {}).get("after"))


def _go_on(origin: dict | None, spec: RigSpec, run: Path, resume: bool, chain: bool) -> str:
    """How to go on after a stop before anything is trained here (while the rig opens): the same command into the
    same folder ``run``, or the ``--resume`` that was given (a chain's names its recipe and overrides)."""
    if not resume:
        return f"nothing trained yet: start again with {_start_again(origin, spec, run)}"
    origin = origin or {}
    recipe = [str(origin.get("recipe") or ""), *(origin.get("overrides") or [])] if chain else []
    return f"continue with {shlex.join(['microbot', 'train', *recipe, '--resume', str(run), *spec.flags])}"


def _start_again(origin: dict | None, spec: RigSpec, run: Path) -> str:
    """The command that starts the run of ``origin`` again into the same folder ``run``."""
    origin = origin or {}
    return shlex.join(["microbot", "train", str(origin.get("recipe") or ""), *(origin.get("overrides") or []),
                       *spec.flags, "--run-dir", str(run)])


def rig_evaluation(policy, session: RigSession, cfg, mcap_path=None, compensate: Path | None = None) -> dict:
    """``policy`` (a run, checkpoint or zoo:NAME) on the session's rig: ``cfg.eval.n`` episodes of
    ``cfg.eval.steps`` steps to targets ``cfg.eval.distance`` away, and the same targets in the policy's sim;
    ``mcap_path`` logs the episodes there (every step; the rig's own time base on a virtual clock; see ``_rig_log``:
    the file there is replaced whole, also by an evaluation a signal or a fault stops). ``compensate``
    (a ``microbot sysid`` result, ``sysid.json``): the policy sees the position its command will meet, predicted over
    the fitted loop delay (``microbot.curriculum.delay``)."""
    source = load_policy(str(policy), "cpu")
    env = session.env
    before = [] if compensate is None else [DelayCompensation(LoopModel.from_sysid(read_json(compensate),
                                                                                   env.cfg.control_period),
                                                              env.field_model, env.cfg.i_max,
                                                              lowest_z=env.floor_z + RESTING_HEIGHT)]
    with _rig_log(session, cfg, mcap_path) as mcap:
        out = evaluate_on_rig(source, env, n=cfg.eval.n, steps=cfg.eval.steps, distance=cfg.eval.distance,
                              mcap=mcap, before=before)
    out["sim_same_targets_um"] = same_in_sim(source, out.pop("starts"), out.pop("targets"), cfg.eval.steps)
    out["policy"] = str(policy)
    out["compensated_with"] = None if compensate is None else str(compensate)
    session.env.pause()
    return out


@contextlib.contextmanager
def _rig_log(session: RigSession, cfg, path):
    """A RolloutLogger of the rig's episodes for ``path`` (None: no log): every step, both camera views as the
    tracker saw them every ``cfg.log.rig_camera_every`` control periods, the tracked MR. One file (no segments),
    written at ``atomic.temporary(path)`` by a writer process and renamed over ``path`` once it is closed whole with
    its index, also when a signal or a fault ends the block (the episodes so far): ``path`` holds the file it held
    before (e.g. a stopped evaluation's) until then, never half of one. A failed write leaves it so and removes the
    temporary file; a killed process's (closed by its writer) is replaced by the next evaluation's."""
    if path is None:
        yield None
        return
    path, env = Path(path), session.env
    tmp = atomic.temporary(path)
    with session.recording(cfg.log.rig_camera_every) as seen:
        log = RolloutLogger(tmp, mode="rig", control_period_s=env.cfg.control_period, roi=env.roi,
                            floor_z=env.floor_z, coil_poses=env.field_model.coil_poses(), i_max=env.cfg.i_max,
                            wall_clock=session.info["clock"] == "real", overwrite=True, background=True,
                            process_every=1, tracked_frames=seen, jpeg_quality=cfg.log.rig_jpeg_quality,
                            max_segment_bytes=None)
        try:
            yield log
        finally:
            try:
                log.close()
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            if log.failed is not None:  # a write failed (and raised) in the block: the file is not whole
                tmp.unlink(missing_ok=True)
            else:
                atomic.move_into_place(tmp, path)


def write_rig_eval(run, before: dict | None, after: dict, session: RigSession) -> dict | None:
    """``rig_eval.json``: the policy on the rig before (if measured here, or kept from the run's start) and after
    training, and which rig (virtual or real, clock, plant); returns the evaluation before that it holds."""
    path = Path(run) / "rig_eval.json"
    old = read_json(path)
    before = before or (old or {}).get("before") or _kept_before(Path(run))
    write_json(path, {"rig": session.info, "before": before, "after": after})
    return before


def _kept_before(run) -> dict | None:
    summary = read_json(run / "summary.json") or {}
    return (summary.get("rig") or {}).get("before")


def _line(before: dict | None, after: dict) -> str:
    def one(r: dict) -> str:
        key = "final_true_um" if r.get("final_true_um") else "final_tracked_um"
        d = r[key]
        return f"{d['mean']:.0f} ± {d['std']:.0f} µm ({'true' if key == 'final_true_um' else 'tracked'}, n={d['n']})"

    return (f"before {one(before)} -> after {one(after)}" if before else f"after {one(after)}") + \
        f"; same targets in the sim: {after['sim_same_targets_um']['mean']:.0f} µm"
