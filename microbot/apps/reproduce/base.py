"""What every reproduction item shares: its scale (sizes), the report's row, and the context that finds or trains the
policies it needs. ``microbot.apps.reproduce.report`` runs the items of ``microbot.apps.reproduce.items``.

``microbot reproduce``: the paper's figures, item by item, with the RL policy, side by side with the paper.

Each item (``microbot.apps.reproduce.items``) writes ``OUT/items/<item>.json`` (its table rows and figures) and is
skipped when that file exists, so a run taken back mid-way resumes item by item; ``OUT/report.md`` is rebuilt
from all of them: paper item | paper value | ours (mean ± std over seeds, n) | command. Figures go to
``OUT/figures/``, every rollout's MCAP to ``OUT/mcap/``.

Policies: ``OUT/runs/<kind>-s<seed>`` (or ``--runs DIR``): ``ours`` (recipes/chain_fast.yaml), ``paper`` (the
paper-faithful recipes/chain.yaml), ``ablation`` (step 4 alone, chain_fast's settings and frames), ``other_mr``
(chain_fast with a 1.2 mm MR), ``flow``/``flow_velocity`` (flow_1mm_s from ``ours``), ``cpu_chain`` (chain_cpu, the
curriculum at CPU scale) and ``cpu_ablation`` (ablation_cpu, its step 4 alone at equal frames); see
``microbot.apps.reproduce.plan``. A missing run is trained once and reused where training can run at that scale
(``smoke``: tiny sizes on a CPU; ``full``: sized for one H100, trained only on a GPU); otherwise the reproduction
is refused before any item runs, naming the runs it lacks.

From the zoo (``zoo``: ``microbot reproduce --zoo``): each kind reads the zoo's entry ``ZOO_ENTRIES[kind]`` of its
seed (``ours``: ``chain_fast-s<seed>``, else the CPU ``quickstart-s<seed>``), unpacked into ``OUT/zoo-runs``, and
trains nothing; a kind without its entry refuses the reproduction, naming the GPU part that would fill it.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from microbot.apps.reproduce.plan import Scale, final_folder
from microbot.apps.training.chain import train_chain
from microbot.apps.training.learners import train
from microbot.recipes import ChainConfig, load_recipe
from microbot.runs import has_run, zoo

TINY = ["env.num_worlds=8", "ppo.rollout_steps=4", "ppo.minibatch_size=32", "ppo.epochs=1", "ppo.total_frames=64",
        "log.tensorboard=false", "log.mcap=false", "eval.n=4", "eval.heatmap=false", "env.device=cpu"]
# chain_fast's step-4 settings, for step 4 trained on its own with the chain's frames (3 x 26 214 400 + 230 686 720)
ABLATION = ["stage.reward=log_progress", "stage.reward_scale=1.0", "stage.reward_epsilon=2.0e-5", "ppo.lr=1.0e-3",
            "ppo.gamma=0.95", "ppo.log_std_init=-1.0", "ppo.epochs=5", "env.num_worlds=131072",
            "ppo.rollout_steps=20", "ppo.minibatch_size=131072", "eval.n=1000",
            "env.obs.terms=[mr_pos,target_pos,target_error]", "ppo.anneal_lr=true", "env.wall_contacts=false",
            "ppo.total_frames=309329920"]
# Supp. Fig. 11: a longer MR, aspect ratio 3 (the wall-contact shortcut is tested for the default MR only)
OTHER_MR = ["env.mr.length=1.2e-3", "env.mr.diameter=4.0e-4", "env.wall_contacts=true"]
# Fig. 3g: flow_1mm_s's retraining from ours' step 4 at GPU scale (BENCHMARKS.md, "Flow": 20 iterations of 65 536
# worlds x 20 steps, the log-progress reward of chain_fast's step 4; ~40 s on one H100)
FLOW = ["env.num_worlds=65536", "ppo.rollout_steps=20", "ppo.minibatch_size=65536", "ppo.epochs=5",
        "ppo.total_frames=26214400", "stage.reward=log_progress", "stage.reward_scale=1.0",
        "stage.reward_epsilon=2.0e-5", "ppo.lr=1.0e-3", "ppo.gamma=0.95", "eval.n=1000"]
FLOW_TERMS = {"flow": "[mr_pos,target_pos,target_error]", "flow_velocity": "[mr_pos,target_pos,velocity,target_error]"}
# the zoo entries a kind reads (``<name>-s<seed>``), best first
ZOO_ENTRIES = {"ours": ("chain_fast", "quickstart"), "paper": ("chain",), "ablation": ("ablation",),
               "other_mr": ("other_mr",), "flow": ("flow",), "flow_velocity": ("flow_velocity",),
               "cpu_chain": ("chain_cpu",), "cpu_ablation": ("ablation_cpu",), "robust": ("robust",)}
# what fills a kind's entries: the part of benchmarks/gpu_session.sh and its device time on one H100/H200
# (BENCHMARKS.md, sessions 9 and 11: 178-215 s of training for the 309 M-frame recipes, 21-45 s for flow, plus
# start-up and the zoo's evaluation)
GPU_PARTS = {"ours": ("ours", "~5 min"), "paper": ("paper", "~5-6 min"), "ablation": ("ablation", "~5 min"),
             "other_mr": ("other_mr", "~6 min"), "flow": ("flow", "~2 min"),
             "flow_velocity": ("flow_velocity", "~2 min"), "robust": ("robust", "~6 min")}
# what fills the CPU-scale kinds' entries: the recipe and its time on 2 CPU cores (one run a core; BENCHMARKS.md)
CPU_FILLS = {"cpu_chain": ("chain_cpu", "~30 min"), "cpu_ablation": ("ablation_cpu", "~35 min")}


def fill_hint(kind: str) -> str:
    """The command that trains ``kind``'s zoo entry of a seed and adds it to the zoo, with its time."""
    if kind in CPU_FILLS:
        recipe, time = CPU_FILLS[kind]
        return (f"`microbot train {recipe} seed=<seed> --run-dir RUN` then `microbot policies add RUN --name "
                f"{recipe}-s<seed>` ({time} on 2 CPU cores)")
    part, time = GPU_PARTS[kind]
    return f"on one GPU, `bash benchmarks/gpu_session.sh OUT {part}:<seed>` ({time} of device time per seed)"


@dataclass
class Row:
    """One line of the report: the paper's item and value, ours (mean ± std, n), the command that made it."""

    item: str
    paper: str
    ours: str
    n: str = ""
    command: str = ""
    note: str = ""


@dataclass
class Context:
    scale: Scale
    out: Path
    runs: Path
    device: str = "cpu"
    log: Callable[[str], None] = print
    trained: dict = field(default_factory=dict)
    zoo: Path | None = None  # read the policies from this zoo (train nothing)
    flags: str = ""  # how the runs were chosen (--runs, --zoo, --seeds), repeated in every row's command
    used: set = field(default_factory=set)  # the policies the current item read (``zoo:NAME`` or ``<kind>-s<seed>``)

    @property
    def figures(self) -> Path:
        return self.out / "figures"

    @property
    def mcap(self) -> Path:
        return self.out / "mcap"

    def command(self, item: str) -> str:
        return f"microbot reproduce --scale {self.scale.name} --only {item} --out {self.out}{self.flags}"

    def can_train(self) -> bool:
        """Whether this reproduction trains the runs it lacks (never from the zoo; see :func:`trains_here`)."""
        return self.zoo is None and trains_here(self.scale)

    def run(self, kind: str, seed: int) -> Path | None:
        """The trained run ``kind``-s``seed`` (its stage-4 folder for a chain), training it if it can."""
        key = (kind, seed)
        if key not in self.trained:
            self.trained[key] = self._from_zoo(kind, seed) if self.zoo is not None else self._run(kind, seed)
        if self.trained[key] is not None:
            self.used.add(self.label(kind, seed))
        return self.trained[key]

    def left_out(self, kind: str, seed: int, why: str) -> None:
        """``kind``-s``seed`` was read but this item cannot use it (``why``): logged, and not named in its row."""
        self.log(f"{kind}-s{seed}: {why}")
        self.used.discard(self.label(kind, seed))

    def zoo_entry(self, kind: str, seed: int) -> str | None:
        """The zoo entry that stands for ``kind``-s``seed`` (None: none in the zoo)."""
        have = set(zoo.names(self.zoo))
        return next((f"{n}-s{seed}" for n in ZOO_ENTRIES.get(kind, ()) if f"{n}-s{seed}" in have), None)

    def label(self, kind: str, seed: int) -> str:
        """How a report names the policy of ``kind``-s``seed``."""
        entry = self.zoo_entry(kind, seed) if self.zoo is not None else None
        return f"zoo:{entry}" if entry else f"{kind}-s{seed}"

    def fingerprint(self, kind: str, seed: int) -> str:
        """What identifies the policy an item would read (an item is redone when this changes)."""
        if self.zoo is not None:
            entry = self.zoo_entry(kind, seed)
            return f"zoo:{entry}:{zoo.read_card(self.zoo / entry)['stages'][-1]['sha256'][:16]}" if entry else "none"
        done = final_folder(self.runs / f"{kind}-s{seed}")
        if done is None:
            return "none"
        st = (done / "checkpoints" / "final.pt").stat()
        return f"{done}:{st.st_size}:{st.st_mtime_ns}"

    def _from_zoo(self, kind: str, seed: int) -> Path | None:
        entry = self.zoo_entry(kind, seed)
        if entry is None:
            self.log(f"{kind}-s{seed}: not in the zoo ({self.zoo})")
            return None
        folder = self.zoo / entry
        dest = self.out / "zoo-runs" / f"{entry}-{zoo.read_card(folder)['stages'][-1]['sha256'][:12]}"
        done = final_folder(dest)
        return done if done is not None else zoo.materialise(folder, dest)

    def _run(self, kind: str, seed: int) -> Path | None:
        folder = self.runs / f"{kind}-s{seed}"
        done = final_folder(folder)
        if done is not None:
            return done
        if not self.can_train():
            self.log(f"{kind}-s{seed}: not trained here (needs a GPU at scale {self.scale.name})")
            return None
        self.log(f"training {kind}-s{seed} ...")
        t = time.perf_counter()
        recipe, extra = self._recipe(kind, seed)
        extra = [f"seed={seed}", *extra, *(TINY if self.scale.tiny else [])]
        cfg = load_recipe(recipe, extra)
        resume = folder.is_dir() and any(folder.rglob("latest.pt"))
        origin = {"recipe": recipe, "overrides": extra}
        if isinstance(cfg, ChainConfig):
            train_chain(cfg, run=folder, resume=resume, progress=False, origin=origin)
        else:
            train(cfg, run=folder, resume=resume and has_run(folder), progress=False, origin=origin)
        self.log(f"trained {kind}-s{seed} in {time.perf_counter() - t:.0f} s")
        return final_folder(folder)

    def _recipe(self, kind: str, seed: int) -> tuple[str, list[str]]:
        if kind == "ours":
            return "chain_fast", []
        if kind == "paper":
            return "chain", []
        if kind == "ablation":
            return "stage4_fixed_distance", ABLATION
        if kind == "other_mr":
            return "chain_fast", OTHER_MR
        if kind == "robust":
            return "robust", []
        if kind in CPU_FILLS:
            return CPU_FILLS[kind][0], []
        if kind in FLOW_TERMS:
            s4 = self.run("ours", seed)
            return "flow_1mm_s", [*FLOW, f"init_from={s4}", f"env.obs.terms={FLOW_TERMS[kind]}"]
        raise ValueError(f"unknown run kind {kind!r}")


def trains_here(scale: Scale) -> bool:
    """Whether runs missing at ``scale`` are trained on this machine (``smoke``: anywhere; ``full``: on a GPU)."""
    return {"cpu": True, "gpu": torch.cuda.is_available(), "never": False}[scale.trains]


def stage_folders(run: Path) -> list[Path]:
    """A chain's stage folders in order (a single run: itself)."""
    stages = sorted(p for p in run.parent.glob("[0-9]-*") if p.is_dir()) if run.name[:1].isdigit() else []
    return stages or [run]


def mean_std(values: list[float], fmt: str = "{:.1f}") -> str:
    """``mean ± std`` over seeds (one seed: its value alone, no spread to show); values that are not numbers (a rise
    never reached) are left out and counted."""
    if not values:
        return "not run"
    t = torch.tensor([float("nan") if v is None else v for v in values], dtype=torch.float64)
    ok = t[~t.isnan()]
    if ok.numel() == 0:
        return "not reached"
    missing = f" ({int(t.isnan().sum())} of {t.numel()} not reached)" if ok.numel() < t.numel() else ""
    spread = f" ± {fmt.format(float(ok.std()))}" if ok.numel() > 1 else ""
    return f"{fmt.format(float(ok.mean()))}{spread}{missing}"


def seeds(n: int) -> str:
    return f"{n} seed" if n == 1 else f"{n} seeds"
