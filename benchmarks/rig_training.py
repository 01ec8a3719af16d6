"""Closing the sim-to-rig gap, two ways, side by side on the virtual rig (default plant: the realistic mismatch):

1. **fine-tuning on the rig**: ``microbot train rig/rig_stage4_fixed_distance --rig virtual`` from a zoo policy (it
   evaluates the policy on the rig first and last: ``rig_eval.json``, and keeps its first episodes' log);
2. **sysid -> sim retrain**: ``microbot sysid`` on those first episodes (the rig time it costs: that log only), then
   ``microbot train rig/sim_retrain --with sysid.yaml`` in the simulation, then ``microbot eval RUN --rig virtual``.

Per seed S it uses ``zoo:chain_fast-sS`` (or ``--policy``) and writes OUT/rig-sS, OUT/sysid-sS, OUT/sim-sS,
OUT/simeval-sS, then one row to OUT/results.jsonl; a step whose output exists is skipped (resumable), and
``--summary`` prints the table over the seeds (mean +- std across seeds of each seed's mean true final error).

    python benchmarks/rig_training.py --out bench/rig --seeds 0 1 2
    python benchmarks/rig_training.py --out bench/rig --summary
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

RIG = ["--rig", "virtual"]  # the default plant (realistic mismatch) on a virtual clock


def sh(args: list[str], log: Path) -> float:
    """Run ``microbot ARGS``, its output to ``log``; returns the wall time (s); exits on failure."""
    t0 = time.monotonic()
    with open(log, "w") as f:
        rc = subprocess.call([sys.executable, "-m", "microbot", *args], stdout=f, stderr=subprocess.STDOUT)
    if rc != 0:
        sys.exit(f"microbot {' '.join(args)} failed ({rc}); see {log}")
    return round(time.monotonic() - t0, 1)


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def one_seed(out: Path, seed: int, policy: str, extra: list[str]) -> dict:
    rig, fit, sim, back = (out / f"{k}-s{seed}" for k in ("rig", "sysid", "sim", "simeval"))
    walls = {}
    if not (rig / "rig_eval.json").is_file():
        walls["rig_train_s"] = sh(["train", "rig/rig_stage4_fixed_distance", f"seed={seed}", f"init_from={policy}",
                                   *extra, *RIG, "--run-dir", str(rig), "--overwrite", "--quiet"],
                                  out / f"rig-s{seed}.log")
    if not (fit / "sysid.yaml").is_file():
        walls["sysid_s"] = sh(["sysid", str(rig / "rollouts" / "rig_before.mcap"), "--out", str(fit), "--overwrite"],
                              out / f"sysid-s{seed}.log")
    if not (sim / "checkpoints" / "final.pt").is_file():
        walls["sim_retrain_s"] = sh(["train", "rig/sim_retrain", f"seed={seed}", f"init_from={policy}", "--with",
                                     str(fit / "sysid.yaml"), "--run-dir", str(sim), "--overwrite", "--quiet",
                                     "--no-eval"], out / f"sim-s{seed}.log")
    if not (back / "rig_eval.json").is_file():
        walls["sim_on_rig_s"] = sh(["eval", str(sim), "eval.n=50", *RIG, "--out", str(back), "--overwrite"],
                                   out / f"simeval-s{seed}.log")
    r, b, fitted = read(rig / "rig_eval.json"), read(back / "rig_eval.json"), read(fit / "sysid.json")
    summary = read(rig / "summary.json")
    return {
        "seed": seed, "policy": policy, "plant": r["rig"].get("plant"), "clock": r["rig"]["clock"],
        "before_um": r["before"]["final_true_um"], "sim_same_targets_um": r["before"]["sim_same_targets_um"],
        "rig_trained_um": r["after"]["final_true_um"], "sysid_retrained_um": b["final_true_um"],
        "rig_training_periods": summary["rig"]["periods"], "rig_training_homing_periods":
            summary["rig"]["homing_periods"], "rig_training_episodes": summary["rig"]["episodes"],
        "sysid_rig_periods": r["before"]["rig_periods"], "sysid_fit": {k: fitted[k] for k in
                                                                      ("moment", "drag_scale", "field_gain")},
        "sysid_latency_steps": fitted["extra"].get("latency_steps"), "tracker_before": r["before"].get("tracker"),
        "learn_s": round(sum(h["learn_s"] for h in summary["history"]), 1),
        "rig_training_wall_s": summary["wall_s"], **walls,
    }


def table(rows: list[dict]) -> str:
    def ms(key: str) -> str:
        v = [r[key]["mean"] for r in rows]
        return f"{statistics.mean(v):.1f} ± {statistics.stdev(v):.1f}" if len(v) > 1 else f"{v[0]:.1f}"

    periods = statistics.mean(r["rig_training_periods"] for r in rows)
    sysid = statistics.mean(r["sysid_rig_periods"] for r in rows)
    return "\n".join([
        f"seeds {[r['seed'] for r in rows]}, {rows[0]['clock']} clock; µm: mean ± std across seeds of each seed's "
        f"mean true final error on {rows[0]['before_um']['n']} held-out 4-mm episodes",
        "| policy | on the rig | same targets in the sim | rig time to adapt |",
        "|---|---|---|---|",
        f"| before (zoo) | {ms('before_um')} | {ms('sim_same_targets_um')} | - |",
        f"| fine-tuned on the rig | {ms('rig_trained_um')} | | {periods:.0f} periods ({periods * 0.05 / 60:.1f} min) |",
        f"| sysid -> sim retrain | {ms('sysid_retrained_um')} | | {sysid:.0f} periods ({sysid * 0.05 / 60:.1f} min) |",
    ])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--policy", default="zoo:chain_fast-s{seed}", help="the zoo policy ({seed} is replaced)")
    p.add_argument("--summary", action="store_true", help="only print the table of OUT/results.jsonl")
    p.add_argument("overrides", nargs="*", help="overrides of the rig recipe (e.g. ppo.total_frames=640)")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    results = a.out / "results.jsonl"
    if not a.summary:
        done = {json.loads(x)["seed"] for x in results.read_text().splitlines()} if results.is_file() else set()
        for seed in a.seeds:
            if seed in done:
                continue
            row = one_seed(a.out, seed, a.policy.format(seed=seed), a.overrides)
            with open(results, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps({k: row[k] for k in ("seed", "before_um", "rig_trained_um", "sysid_retrained_um")}))
    rows = [json.loads(x) for x in results.read_text().splitlines()] if results.is_file() else []
    if rows:
        print(table(rows))


if __name__ == "__main__":
    main()
