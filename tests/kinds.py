"""One MCAP file (or run of segments) of each kind the project writes, by the project's own logger, as the apps
write them (for the viewer-parser and the seek tests)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from microbot.envs.seen_frames import SeenFrames
from microbot.logging.contract_env import ContractEnv, synthetic_rollout
from microbot.recording import RolloutLogger

OBSTACLES = [{"type": "sphere", "center": (0.002, 0.0, 0.0), "radius": 0.001},
             {"type": "box", "center": (-0.004, 0.003, 0.0), "size": (0.002, 0.001, 0.004)},
             {"type": "cylinder", "center": (0.0, -0.005, 0.0), "axis": (1, 0, 0), "radius": 5e-4, "length": 0.006}]
PATH = [[-0.008, -0.008, 0.0], [0.0, 0.0, 0.001], [0.008, 0.006, 0.0]]


def with_observed(td):
    """The rig's tracker reports where it saw the MR: ``mr_pos_observed`` (m) at the root and under ``next``."""
    g = torch.Generator().manual_seed(0)
    for key in ("mr_pos", ("next", "mr_pos")):
        obs_key = "mr_pos_observed" if key == "mr_pos" else ("next", "mr_pos_observed")
        td[obs_key] = td[key] + 2e-5 * torch.randn(td[key].shape, generator=g)
    return td


def tracked_rollout(steps: int = 12) -> tuple:
    """A virtual rig's rollout as ``RealEAS(record=True)`` emits it (``frame_seq``; ``mr_pos_true`` 0.1 mm along x
    from the track) and the frames its tracker kept (every 4th observation and the start, 30 ms old at the
    observation), for ``RolloutLogger(tracked_frames=...)``."""
    td = with_observed(synthetic_rollout(1, steps, seed=2))
    seq = torch.arange(steps + 1).reshape(1, -1, 1)
    td["frame_seq"], td["next", "frame_seq"] = seq[:, :-1], seq[:, 1:]
    shift = torch.tensor([1e-4, 0.0, 0.0])
    td["mr_pos_true"], td["next", "mr_pos_true"] = td["mr_pos_observed"] + shift, td["next", "mr_pos_observed"] + shift
    seen = SeenFrames(4)
    for n in range(steps + 1):
        if seen.wanted(n, start=n == 0):
            seen.keep(n, {v: (np.full((30, 40), 10 * n, np.uint8), 0.03) for v in ("top", "side")})
    return td, seen


def write_project_files(d: Path) -> dict[str, list[Path]]:
    """kind -> its segment files, written under ``d``: train (sampled worlds, writer process, one batch in two
    logged, the training's scalars), segments (size rollover), resumed, eval, follower, navigation (moving
    obstacles), rig (wall clock, cameras, tracker; and a virtual rig's: its sim clock, the frames its tracker used,
    the true MR)."""
    files: dict[str, list[Path]] = {}
    env = ContractEnv(num_worlds=16, max_steps=25, seed=1)
    with RolloutLogger(d / "train.mcap", mode="train", background=True) as lg:
        for b in range(1, 6):
            rollout = env.rollout(40, break_when_any_done=False)
            if b % 2:  # as training logs one batch in log.mcap_every: the others move the clock on
                lg.log(rollout)
            lg.training({"frames": 640 * b, "batch": b, "final_distance_um": 900.0 / b, "episode_return": -3.0 + b,
                         "loss_objective": 0.1 / b, "loss_critic": float("nan"), "lr": 3e-4, "frames_per_s": 5e3},
                        skipped=0 if b % 2 else 40)
        lg.warn("a warning from the training loop")
    files["train"] = lg.paths
    with RolloutLogger(d / "segments.mcap", mode="train", max_segment_bytes=64 * 1024, chunk_size=16 * 1024) as lg:
        lg.log(ContractEnv(num_worlds=8, max_steps=20, seed=2).rollout(300, break_when_any_done=False))
    assert len(lg.paths) >= 3
    files["segments"] = lg.paths
    with RolloutLogger(d / "resumed.mcap", mode="train") as lg:
        lg.log(synthetic_rollout(4, 10, seed=3))
    with RolloutLogger(d / "resumed.mcap", mode="train", resume=True) as lg:
        lg.log(synthetic_rollout(4, 10, seed=4))
    files["resumed"] = [d / "resumed.mcap", *lg.paths]
    td = synthetic_rollout(8, 30, done_at=[(1, 9), (5, 20)], truncate_at=[(3, 25)], seed=5)
    td["next", "distance"][2, 4] = float("nan")  # non-finite: left out of the data, a warning in the log
    td["next", "mr_pos"][6, 7] = float("nan")  # the MR's frame keeps its last known place
    with RolloutLogger(d / "eval.mcap", mode="eval", i_max=8.0) as lg:
        lg.log(td)
    files["eval"] = lg.paths
    with RolloutLogger(d / "follower.mcap", mode="eval", coil_poses=None, planned_path=PATH,
                       metadata={"trajectory": "square"}) as lg:  # a field model without coil poses
        one = synthetic_rollout(1, 40, seed=6)[0]
        for t in range(one.shape[0]):  # step by step, as the follower logs
            lg.log(one[t : t + 1], time_dim=0)
        lg.end_episodes({0: "finished the trajectory (3 of 3 waypoints reached within 50 um)"})
    files["follower"] = lg.paths
    with RolloutLogger(d / "navigation.mcap", mode="eval", obstacles=OBSTACLES, planned_path=PATH,
                       metadata={"scene": "channels"}) as lg:
        nav = synthetic_rollout(2, 30, seed=7)
        lg.log(nav[:, :15])
        lg.set_obstacles(OBSTACLES[:2])  # a dynamic scene moves on
        lg.set_path(PATH[::-1])
        lg.log(nav[:, 15:])
        lg.end_episodes({0: "reached the goal (within 0.5 mm at 1.20 s)",
                         1: "did not reach the goal (final distance 3.100 mm)"})
    files["navigation"] = lg.paths
    cam = ContractEnv(num_worlds=2, pixels=(48, 64), seed=8)
    with RolloutLogger(d / "rig.mcap", mode="rig") as lg:  # wall clock, camera frames, the tracker's position
        td = cam.reset()
        lg.log(td)
        for _ in range(12):
            td.set("action", cam.action_spec.rand())
            stepped, td = cam.step_and_maybe_reset(td)
            lg.log(with_observed(stepped))
        for w in (0, 1):  # the rig's second camera
            lg.log_image("side", np.full((24, 32, 3), 90, np.uint8), world=w)
    td, seen = tracked_rollout()
    with RolloutLogger(d / "rig_virtual.mcap", mode="rig", wall_clock=False, tracked_frames=seen) as virtual:
        virtual.log(td)
    files["rig"] = [*lg.paths, *virtual.paths]
    return files
