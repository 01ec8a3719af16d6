"""Learning on the (virtual) rig with an off-policy learner (issue 40 item 3): ``rig/rig_offpolicy`` (TD3+BC with a
prior of the starting policy's sim transitions) from ``zoo:chain_fast-s<seed>`` on each named plant, lock-step
virtual clock; the run evaluates the starting policy on the rig first and the trained one after (the same targets).

    python benchmarks/rig_learning.py --out bench/rl --seeds 0 1 2 --plants realistic laggy
    python benchmarks/rig_learning.py --out bench/rl --seeds 0 --plants realistic offpolicy.total_frames=6000

One run folder per (plant, seed) in OUT (``offpolicy-<plant>-s<seed>``, resumable: a finished one is kept, a stopped
one goes on with ``--resume``), one JSON line each in OUT/results.jsonl, the table printed (mean ± std across seeds),
and OUT/rig_learning.png: the training episodes' true final error against rig minutes (a running median), the
starting policy's and the trained policy's evaluations on the rig marked.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def run_one(out: Path, plant: str, seed: int, policy: str, overrides: list[str]) -> dict:
    """One plant and seed: ``rig/rig_offpolicy`` on the virtual rig's ``plant``; its row."""
    from microbot.apps.rig.train import train_on_rig
    from microbot.apps.rig_session import RigSpec
    from microbot.files.jsonio import read_json
    from microbot.recipes import load_recipe

    run = out / f"offpolicy-{plant}-s{seed}"
    spec = RigSpec("virtual", virtual_args=["--clock", "virtual", "--plant", plant])
    if not (read_json(run / "rig_eval.json") or {}).get("after"):
        resume = (run / "checkpoints" / "latest.pt").is_file()
        cfg = load_recipe("rig/rig_offpolicy", [f"seed={seed}", f"init_from={policy}", *overrides])
        train_on_rig(cfg, spec, run=run, resume=resume, overwrite=not resume, progress=False)
    r, s = read_json(run / "rig_eval.json"), read_json(run / "summary.json")
    curve = [(h.get("rig_rig_s", 0.0) / 60, h["final_distance_um"]) for h in s["history"]]
    start = load_recipe(run / "config.yaml").offpolicy.actor_start_frames
    actor_min = next((h.get("rig_rig_s", 0.0) / 60 for h in s["history"] if h["frames"] > start), None)
    return {"plant": plant, "seed": seed, "policy": policy, "before_um": r["before"]["final_true_um"],
            "after_um": r["after"]["final_true_um"], "sim_same_targets_um": r["before"]["sim_same_targets_um"],
            "rig_min": round(s["rig"]["rig_s"] / 60, 2), "episodes": s["rig"]["episodes"],
            "wall_s": s["wall_s"], "actor_start_min": actor_min, "curve": curve}


def table(rows: list[dict]) -> str:
    """Markdown: per plant, before and after on the rig (mean ± std across seeds of each seed's mean), the ratio."""
    def ms(v: list[float]) -> str:
        return f"{statistics.mean(v):.1f} ± {statistics.stdev(v):.1f}" if len(v) > 1 else f"{v[0]:.1f}"

    lines = ["| plant | seeds | before, µm | after, µm | before / after | rig time, min |", "|---|---|---|---|---|---|"]
    for plant in dict.fromkeys(r["plant"] for r in rows):
        rs = [r for r in rows if r["plant"] == plant]
        b, a = [r["before_um"]["mean"] for r in rs], [r["after_um"]["mean"] for r in rs]
        ratio = [x / y for x, y in zip(b, a, strict=True)]
        lines.append(f"| {plant} | {', '.join(str(r['seed']) for r in rs)} | {ms(b)} | {ms(a)} | {ms(ratio)} | "
                     f"{statistics.mean(r['rig_min'] for r in rs):.1f} |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    """Each run's training episodes (their tracked final error, running median of 25) against rig minutes; the
    evaluations before and after (true position) marked, the actor's first step and the issue's 15 minutes lined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 5))
    for r in rows:
        t, e = (np.asarray(x) for x in zip(*r["curve"], strict=True))
        med = np.array([np.median(e[max(0, i - 24):i + 1]) for i in range(len(e))])
        line, = ax.plot(t, med, lw=1.2, label=f"{r['plant']} s{r['seed']}: training episodes (tracked, running "
                                               "median of 25)")
        ax.plot([0], [r["before_um"]["mean"]], "o", color=line.get_color())
        ax.plot([t[-1]], [r["after_um"]["mean"]], "s", color=line.get_color())
        if r.get("actor_start_min") is not None:
            ax.axvline(r["actor_start_min"], color=line.get_color(), ls=":", lw=1,
                       label=f"{r['plant']} s{r['seed']}: the actor's first step")
    ax.axvline(15, color="grey", lw=0.8, label="15 min of rig time (the issue's budget)")
    ax.set_yscale("log")
    ax.set_xlabel("rig time, min")
    ax.set_ylabel("final error on the rig, µm")
    ax.set_title("TD3+BC on the virtual rig; evaluations (true position, mean of 50): o before, ■ after",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--plants", nargs="+", default=["realistic", "laggy"])
    p.add_argument("--policy", default="zoo:chain_fast-s{seed}", help="the starting policy ({seed} is replaced)")
    p.add_argument("overrides", nargs="*", help="overrides of rig/rig_offpolicy (e.g. offpolicy.total_frames=6000)")
    a = p.parse_args()
    from microbot.virtual_rig.plant import NAMED

    bad = [x for x in a.plants if x not in NAMED]
    if bad:
        p.error(f"--plants: unknown plant(s) {', '.join(bad)} (named: {', '.join(NAMED)})")
    a.out.mkdir(parents=True, exist_ok=True)
    results = a.out / "results.jsonl"
    done = {(r["plant"], r["seed"]) for r in map(json.loads, results.read_text().splitlines())} if results.is_file() \
        else set()
    for plant in a.plants:
        for seed in a.seeds:
            if (plant, seed) not in done:
                row = run_one(a.out, plant, seed, a.policy.format(seed=seed), a.overrides)
                with open(results, "a") as f:
                    f.write(json.dumps(row) + "\n")
    rows = [r for r in map(json.loads, results.read_text().splitlines()) if r["plant"] in a.plants
            and r["seed"] in a.seeds]
    print(table(rows))
    figure(rows, a.out / "rig_learning.png")


if __name__ == "__main__":
    main()
