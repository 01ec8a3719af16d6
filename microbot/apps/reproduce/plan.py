"""What a reproduction needs, as plain data (no torch here, so the command line checks it before anything heavy): its
scales, its items and the trained runs each item reads, and which of those runs a folder of runs lacks.

Runs are named ``<kind>-s<seed>`` (``ours-s0``) inside ``OUT/runs`` or ``--runs DIR``; ``KINDS`` says what each kind
is trained from. A chain's run is its folder, whose last stage is the policy.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Scale:
    """Sizes of one reproduction (``smoke``: everything in minutes on 2 CPU cores; ``full``: one H100)."""

    name: str
    seeds: tuple[int, ...]
    tiny: bool  # train with TINY sizes
    stage_eval_n: int  # episodes per stage evaluation at the stage's own task (paper: 100 sim, 20 rig)
    stage_eval_steps: int | None  # at most this many steps of a stage's own episode (None: its length)
    final_eval_n: int  # held-out 4-mm targets for the headline figure
    heatmap_steps: int
    compare_n: int  # RL vs PID episodes (paper: 10)
    compare_steps: int
    random_steps: int
    traj_overrides: tuple[str, ...]  # trajectory recipe overrides (waypoints, steps per waypoint)
    nav_overrides: tuple[str, ...]
    dyn_overrides: tuple[str, ...]
    sim2real_targets: int
    sim2real_steps: int
    flow_n: int
    trains: str  # where its missing runs are trained: "cpu" (tiny, anywhere), "gpu" (only on a GPU) or "never"
    rig_overrides: tuple[str, ...] = ()  # the rig training's (and its sim retrain's) recipe overrides
    plant_targets: int = 30  # episodes per policy and plant of the virtual rig's plant matrix (rig_plants)


SCALES = {
    "smoke": Scale("smoke", (0,), True, 4, 10, 8, 3, 2, 4, 4, ("n=5", "max_steps=2"), ("max_steps=1",),
                   ("max_steps=4",), 2, 3, 4, "cpu", ("stage.max_steps=5", "ppo.rollout_steps=10",
                                                      "ppo.minibatch_size=10", "ppo.epochs=1", "ppo.total_frames=20",
                                                      "ppo.critic_warmup_frames=20", "rig.warmup_worlds=2",
                                                      "env.num_worlds=2", "eval.n=6", "eval.steps=5",
                                                      "log.tensorboard=false"), plant_targets=2),
    "full": Scale("full", (0, 1, 2), False, 100, None, 1000, 100, 10, 60, 100, (), ("reach_radius_um=100.0",), (),
                  20, 20, 30, "gpu"),
    # full evaluation sizes with one seed and at most 20 steps a waypoint, for policies trained elsewhere (--runs):
    # what a CPU can evaluate in ~15 minutes
    "cpu": Scale("cpu", (0,), False, 100, None, 1000, 100, 10, 60, 100, ("max_steps=20",),
                 ("reach_radius_um=300.0",), (), 20, 20, 30, "never"),
}
SCALE_HELP = {
    "smoke": "every item at tiny sizes, policies trained here for a few dozen frames (~2 min on 2 CPU cores): checks "
             "that the pipeline runs, says nothing of the results",
    "full": "the paper's sizes and 3 seeds; trains its missing runs on a GPU (one H100), refuses on a CPU",
    "cpu": "full evaluation sizes with one seed, on a CPU, for runs trained elsewhere (--runs or --zoo); trains "
           "nothing",
}
# what each kind of run is: the recipe it is trained from
KINDS = {"ours": "recipes/chain_fast.yaml", "paper": "the paper-faithful recipes/chain.yaml",
         "ablation": "step 4 alone, chain_fast's settings and frames", "other_mr": "chain_fast with a 1.2 mm MR",
         "flow": "flow_1mm_s from ours", "flow_velocity": "flow_1mm_s from ours, with the velocity input",
         "cpu_chain": "recipes/chain_cpu.yaml, the curriculum at CPU scale",
         "cpu_ablation": "recipes/ablation_cpu.yaml, chain_cpu's step 4 alone at equal frames",
         "robust": "recipes/robust.yaml, chain_precise with the loop's delays and the MR's spread randomised"}
# the runs each item trains or reuses: (kind, how many of the scale's seeds; None: all of them), in the report's order
RUNS: dict[str, tuple[tuple[str, int | None], ...]] = {
    "curriculum_ours": (("ours", None),), "curriculum_paper": (("paper", None),),
    "ablation": (("ablation", None), ("ours", None)), "curriculum_cpu": (("cpu_chain", None),),
    "ablation_cpu": (("cpu_ablation", None), ("cpu_chain", None)), "rl_vs_pid": (("ours", None),),
    "trajectories": (("ours", None),), "navigation": (("ours", 1),),
    "flow": (("flow", None), ("flow_velocity", None)), "other_mr": (("other_mr", None),),
    "sim2real": (("ours", 1),), "rig_training": (("ours", None),), "rig_plants": (("ours", None), ("robust", None)),
}


def run_names(items: Sequence[str], seeds: Sequence[int]) -> list[str]:
    """The runs ``<kind>-s<seed>`` the items read, in order, once each."""
    names = [f"{kind}-s{seed}" for item in items for kind, count in RUNS[item] for seed in list(seeds)[:count]]
    return list(dict.fromkeys(names))


def final_folder(folder: Path) -> Path | None:
    """A finished run folder: ``folder`` itself, or a chain's last stage; None if not finished."""
    if (folder / "checkpoints" / "final.pt").is_file():
        return folder
    stages = sorted(p for p in folder.glob("[0-9]-*") if p.is_dir()) if folder.is_dir() else []
    if stages and (stages[-1] / "checkpoints" / "final.pt").is_file():
        return stages[-1]
    return None


def missing_runs(items: Sequence[str], seeds: Sequence[int], runs: Path | None) -> list[str]:
    """The runs the items read that the folder ``runs`` holds no finished folder of (None: no folder yet)."""
    names = run_names(items, seeds)
    return names if runs is None else [n for n in names if final_folder(Path(runs) / n) is None]


def refusal(scale: str, items: Sequence[str], seeds: Sequence[int], runs: Path | None) -> str | None:
    """The one line that refuses a reproduction that cannot train runs, when its items need runs that ``runs``
    lacks; None when it has them all."""
    missing = missing_runs(items, seeds, runs)
    if not missing:
        return None
    can = [i for i in items if not set(run_names([i], seeds)) & set(missing)]
    hint = f"; these items have theirs: --only {' '.join(can)}" if can else ""
    where = f"{runs} lacks" if runs is not None else "are not given (no --runs DIR)"
    return (f"--scale {scale} trains nothing here, and the runs its items read {where}: {', '.join(missing)}; pass "
            f"--runs DIR holding <kind>-s<seed> folders (or --zoo), or train them at --scale full on a GPU{hint}")
