"""``microbot train RECIPE [key=value ...]``: train a recipe or a chain, then evaluate the last stage (under
``torchrun``: on every rank, rank 0 writing). Prints the run folder first (``out: DIR``); arguments in
``microbot.commands.options.train``. SIGINT/SIGTERM in that evaluation (or as a rig closes before it) ends it with
one line that says how to get it (``microbot eval RUN``), exit 128 + the signal; the training is kept."""
from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.rig.train import ClosedOnSignal, train_on_rig
from microbot.apps.rig_session import RigSpec
from microbot.apps.training.chain import train_chain
from microbot.apps.training.learners import train
from microbot.commands.options.rig_flags import rig_spec_kwargs
from microbot.errors import UserError
from microbot.live.address import from_cli
from microbot.live.session import LiveSession
from microbot.recipes import ChainConfig, load_recipe
from microbot.runs import distributed


class EvaluationStopped(UserError):
    """The evaluation after training stopped by SIGINT/SIGTERM (``signum``): the training (and a rig's evaluation) is
    kept; the message says how to get the evaluation. Exit 128 + the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class _Signalled(BaseException):
    """A signal in the evaluation, raised where it runs (as SIGINT raises KeyboardInterrupt), so its files close."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun
        return _run(args)


def _announce(folder: Path) -> None:
    print(f"out: {folder}", flush=True)


def _um(value) -> str:
    """A distance in µm as printed (a spread of one episode is null: "-")."""
    return "-" if value is None else f"{value:.0f}"


def _run(args) -> int:
    cfg = load_recipe(args.recipe, args.overrides)
    live = from_cli(args.live) if distributed.is_main() else None
    spec = rig_spec_kwargs(args)
    if live is None or spec is not None:  # the rig's training log is served by its writer process: one each
        return _train_and_evaluate(args, cfg, spec, live)
    with LiveSession(live) as session:  # one server for the training (every stage) and its evaluation
        return _train_and_evaluate(args, cfg, spec, session)


def _train_and_evaluate(args, cfg, spec: dict | None, live) -> int:
    """Train (on the rig with ``spec``), then evaluate the last stage, ``live`` serving both (an address or the
    command's ``LiveSession``)."""
    target = Path(args.resume) if args.resume else (Path(args.run_dir) if args.run_dir else None)
    kwargs = {"run": target, "resume": bool(args.resume), "progress": not args.quiet, "overwrite": args.overwrite,
              "origin": {"recipe": args.recipe, "overrides": list(args.overrides)}, "on_run_dir": _announce,
              "live": live}
    last, evaluate_after = _train(args, cfg, spec, kwargs)
    if not args.no_eval and evaluate_after:
        where = " in the simulation" if spec is not None else ""
        with _stops_evaluation(last, on_rig=spec is not None):  # the training's own evaluation: its record
            if distributed.is_main():
                print(f"evaluating {last}{where} ...", flush=True)
            r = evaluate(last, record=True, live=live)  # (gathered on rank 0)
        if distributed.is_main():
            print(f"eval{where}: final distance {_um(r['final_distance_um_mean'])} ± "
                  f"{_um(r['final_distance_um_std'])} µm (n={r['n']}); untrained "
                  f"{_um(r['untrained_final_distance_um_mean'])} µm")
    return 0


def _train(args, cfg, spec: dict | None, kwargs: dict) -> tuple[Path, bool]:
    """Train as the command says: the last stage's run folder and whether it is evaluated in the simulation after."""
    if spec is not None:  # on the rig: evaluated there before and after (microbot.apps.rig.train)
        try:
            return train_on_rig(cfg, RigSpec(**spec), evaluate=not args.no_eval, **kwargs), True
        except ClosedOnSignal as e:  # all of the rig's work kept; the evaluation in the simulation not started
            if args.no_eval:
                raise
            raise EvaluationStopped(f"{e}; evaluate it in the simulation with microbot eval {e.run}",
                                    e.signum) from None
    if isinstance(cfg, ChainConfig):
        return train_chain(cfg, **kwargs)[-1], True
    return train(cfg, **kwargs), cfg.eval.after_train


@contextmanager
def _stops_evaluation(last: Path, on_rig: bool) -> Iterator[None]:
    """SIGINT/SIGTERM (main thread only) stop the evaluation of ``last`` where it is (``_Signalled``: its files
    close as they would on an error), then one ``EvaluationStopped`` line: the signal, what is kept and the
    ``microbot eval`` that evaluates it. A second signal while it unwinds is not raised again."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = []

    def stop(signum, frame):
        if not raised:
            raised.append(signum)
            raise _Signalled(signum)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    except _Signalled as e:
        kept = "the training and its evaluation on the rig are kept" if on_rig else "the training is kept"
        raise EvaluationStopped(f"stopped by {signal.Signals(e.signum).name} in the evaluation"
                                f"{' in the simulation' if on_rig else ''} after training; {kept}; evaluate it with "
                                f"microbot eval {last}", e.signum) from None
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
