"""What a training run writes besides its checkpoints: TensorBoard scalars, the sampled rollouts as MCAP (every step
on the rig), ``summary.json``, and closing them all even when one fails."""
from __future__ import annotations

import time
import warnings
from dataclasses import asdict
from pathlib import Path

import torch

from microbot.apps.training.scalars import Scalars
from microbot.files.jsonio import read_json, write_json
from microbot.live.session import LiveTarget
from microbot.logging import LoggingError
from microbot.recipes import TrainConfig
from microbot.recording import RolloutLogger
from microbot.runs import distributed


def close_all(closers: list, quiet: bool) -> None:
    """Call every closer (the MCAP log, the scalars, the summary), each even if one before it failed; then raise
    the first failure, unless ``quiet`` (another error is on its way)."""
    first = None
    for close in closers:
        try:
            if close is not None:
                close()
        except Exception as e:
            first = first or e
    if first is not None and not quiet:
        raise first


def log_scalars(tb, row: dict, frames: int) -> None:
    if tb is None:
        return
    for k, v in row.items():
        if k != "frames" and v == v:  # skip NaN
            tb.add_scalar(f"train/{k}", v, frames)


def record_batch(cfg: TrainConfig, state: dict, row: dict, batch, tb, mcap, checkpoint) -> None:
    """What every learner keeps of a batch once it has learned from it: its history row and scalars (TensorBoard,
    and one ``/training`` message in the MCAP log and its live view), its rollout every ``log.mcap_every`` batches
    (the first among them; the others move the log's sim clock on; the time the log takes goes into
    ``state["log_s"]``) and ``latest.pt`` every ``log.checkpoint_every`` batches (``checkpoint(name)`` writes it)."""
    state["history"].append(row)
    log_scalars(tb, row, state["frames"])
    if mcap is not None:
        t_log = time.perf_counter()
        logged = state["batches"] % cfg.log.mcap_every == 1 % cfg.log.mcap_every
        if logged:
            mcap.log(batch)
        fps = state["frames"] / state["wall_s"] if state["wall_s"] > 0 else float("nan")
        # a batch is [worlds, steps]: one not logged moves the log's sim clock on by its steps
        mcap.training({**row, "batch": state["batches"], "frames_per_s": fps},
                      skipped=0 if logged else int(batch.batch_size[-1]))
        state["log_s"] += time.perf_counter() - t_log
    if state["batches"] % cfg.log.checkpoint_every == 0:
        checkpoint("latest.pt")


def tensorboard(cfg: TrainConfig, run: Path) -> Scalars | None:
    if not cfg.log.tensorboard:
        return None
    try:
        import torch.utils.tensorboard  # noqa: F401 - optional: tensorboard may be absent
    except ImportError:
        warnings.warn("tensorboard is not installed: no TensorBoard scalars", stacklevel=2)
        return None
    return Scalars(run / "tb", required=cfg.log.required)


def mcap_logger(cfg: TrainConfig, run: Path, env, resume: bool, live: LiveTarget | None = None, rig=None):
    """The training log (with the ``/training`` scalars, one message per batch); a resumed run continues in the
    next free segment and keeps every earlier one; ``live`` serves it live too. On the rig every step is logged
    (mode ``rig``; stamped with the host clock on a real rig, with the rig's own time on a virtual clock) by a writer
    process, handed each step as it is logged (none staged here), which closes the file whole even when the trainer
    is killed; both camera views as the tracker saw them every ``log.rig_camera_every`` control periods."""
    if not cfg.log.mcap:
        return None
    base = env.base_env
    seen = rig.env.seen if rig is not None else None
    if seen is not None:  # kept for this log from now on (the session's next log sets its own rate)
        seen.set_every(cfg.log.rig_camera_every)
    try:
        return RolloutLogger(run / "rollouts" / "train.mcap", mode="rig" if rig is not None else "train",
                             worlds=None if rig is not None else cfg.log.mcap_worlds,
                             wall_clock=rig is not None and rig.info["clock"] == "real",
                             background=rig is not None,  # its own writer process: a killed trainer's log is closed
                             process_every=1 if rig is not None else None,  # ...with every step it was handed
                             control_period_s=cfg.env.control_period, roi=base.roi, floor_z=base.floor_z,
                             coil_poses=base.field_model.coil_poses(), i_max=cfg.env.i_max,
                             required=cfg.log.required, overwrite=not resume, resume=resume, live=live,
                             training=True, **_rig_images(cfg, seen))
    except LoggingError:
        if cfg.log.required or live is not None:
            raise
        warnings.warn(f"MCAP logging disabled: cannot write under {run / 'rollouts'}", stacklevel=2)
        return None


def _rig_images(cfg: TrainConfig, seen) -> dict:
    """The logger's arguments for the frames a rig's tracker used (none off the rig)."""
    return {} if seen is None else {"tracked_frames": seen, "jpeg_quality": cfg.log.rig_jpeg_quality}


def write_summary(cfg: TrainConfig, run: Path, state: dict, device: torch.device, origin: dict,
                   interrupted: bool = False, live: dict | None = None) -> None:
    """summary.json: what the run did, and its provenance (of its first start; a resume adds to ``resumes``)."""
    hist = state["history"]
    valid = [h["final_distance_um"] for h in hist if h["final_distance_um"] == h["final_distance_um"]]
    summary = {
        "name": cfg.name, "run": str(run), "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "frames": state["frames"], "wall_s": state["wall_s"],
        "frames_per_s": state["frames"] / state["wall_s"] if state["wall_s"] > 0 else None,
        "mcap_log_s": state.get("log_s", 0.0),  # training-loop time spent in the RolloutLogger (main thread)
        "train_final_distance_um_first": valid[0] if valid else None,
        "train_final_distance_um_last": valid[-1] if valid else None,
        "interrupted": interrupted, "ranks": distributed.world_size(),
        "stage": asdict(cfg.stage), "num_worlds": cfg.env.num_worlds, "history": hist,
    }
    if live is not None:
        summary["live"] = live  # the live view: clients, messages sent and dropped
    for key in ("rig", "critic_warmup", "critic_pretrain"):  # the rig's time and where it ran; the fresh critics' fit
        if key in state:
            summary[key] = state[key]
    path = run / "summary.json"
    old = read_json(path)  # keep what evaluation added
    old = old if isinstance(old, dict) else {}
    if "provenance" in old:
        if old["provenance"].get("started") != origin["started"]:
            summary["resumes"] = [*old.get("resumes", []), {k: origin[k] for k in ("started", "machine", "commit")}]
    else:
        summary["provenance"] = origin
    write_json(path, {**old, **summary})
