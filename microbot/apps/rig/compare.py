"""Closing the sim-to-rig gap two ways, side by side on the virtual rig (its default plant: the realistic mismatch):

1. **fine-tuning on the rig**: ``rig/rig_stage4_fixed_distance`` from a policy, which evaluates it on the rig first
   and last (``rig_eval.json``) and keeps both evaluations' logs (``rollouts/rig_before.mcap``, the first
   episodes, which the paths below fit, and ``rollouts/rig_after.mcap``);
2. **sysid -> sim retrain**: ``microbot sysid`` on that log (the only rig time it costs), ``rig/sim_retrain`` in the
   simulation with the fitted values (``--with sysid.yaml``), then the retrained policy on the rig;
3. **sysid -> delay compensation**: the starting policy itself on the rig, seeing the position its command will
   meet, predicted over the fitted loop delay with the fitted model (``eval --rig --compensate sysid.json``).

``compare_seed(out, seed, policy)`` runs them for one seed into ``out/rig-s<seed>``, ``sysid-s<seed>``,
``sim-s<seed>``, ``simeval-s<seed>`` and ``comp-s<seed>`` (each step skipped when its output exists: resumable) and
returns one row; ``compensate_seed`` runs path 3 alone (its own evaluation before, then sysid and the compensation);
``table(rows)`` is the side-by-side table (mean ± std across seeds). Also ``gap_rows``: one policy on virtual rigs
whose plants differ from the sim in one respect each (where the gap comes from).
"""
from __future__ import annotations

import contextlib
import statistics
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

from microbot.apps.rig.evaluate import evaluate_on_rig, same_in_sim
from microbot.apps.rig.sysid import fit, load_samples, to_recipe_yaml
from microbot.apps.rig.train import BEFORE_LOG, rig_evaluation, train_on_rig
from microbot.apps.rig_session import RigSession, RigSpec, guarded, open_rig_session
from microbot.apps.training.learners import train
from microbot.errors import UserError
from microbot.files.fragments import fragment_overrides
from microbot.files.jsonio import read_json, write_json
from microbot.magnetics import load_field_model
from microbot.preflight import check_compensation
from microbot.recipes import load_recipe
from microbot.runs import load_policy
from microbot.virtual_rig.plant import NAMED, loop_delay_periods

VIRTUAL = RigSpec("virtual", virtual_args=["--clock", "virtual"])  # the realistic mismatch, lock-step
# plants that differ from the training sim in one respect each (microbot rig virtual flags), then all together
GAP_PLANTS = {
    "ideal (the training sim itself)": ["--plant", "ideal"],
    "MR moment 0.85, drag 1.3, coil gains ±5 %": ["--plant", "ideal", "--moment-scale", "0.85", "--drag-scale", "1.3",
                                                  "--coil-gain-std", "0.05"],
    "coil lag 15 ms, dead time 10 ms, camera delay 20 ms": ["--plant", "ideal", "--coil-tau-s", "0.015",
                                                             "--command-delay-s", "0.01", "--camera-delay-s", "0.02"],
    "coil geometry off by 0.5 mm / 0.5°": ["--plant", "ideal", "--coil-shift-mm", "0.5", "--coil-tilt-deg", "0.5"],
    "camera noise 5 grey levels": ["--plant", "ideal", "--noise-std", "5"],
    "the realistic mismatch (all of them)": [],
}


def compare_seed(out: Path, seed: int, policy: str, overrides: list[str] = (), log=print) -> dict:
    """Both paths for ``seed`` from ``policy`` (a zoo entry or run); see the module docstring."""
    rig, fitted, sim, back, comp = (out / f"{k}-s{seed}" for k in ("rig", "sysid", "sim", "simeval", "comp"))
    start = [f"seed={seed}", f"init_from={policy}", *overrides]
    if not (rig / "rig_eval.json").is_file():
        cfg = load_recipe("rig/rig_stage4_fixed_distance", start)
        train_on_rig(cfg, VIRTUAL, run=rig, overwrite=True, progress=False, log=log)
    _fit(fitted, rig / "rollouts" / BEFORE_LOG)
    if (fitted / "failed.json").is_file():
        return _row(seed, policy, read_json(rig / "rig_eval.json"), read_json(rig / "summary.json"),
                    read_json(fitted / "failed.json"), None, None)
    if not (sim / "checkpoints" / "final.pt").is_file():
        cfg = load_recipe("rig/sim_retrain", [*fragment_overrides(fitted / "sysid.yaml"), *start])
        train(cfg, run=sim, overwrite=True, progress=False)
    evaluation = load_recipe("rig/rig_stage4_fixed_distance", start)  # its eval section: n, steps, distance
    refused = _refusal(fitted, log)
    for folder, source, compensate in ((back, sim, None), (comp, policy, fitted / "sysid.json")):
        if not (folder / "rig_eval.json").is_file() and not (compensate is not None and refused):
            _evaluate(VIRTUAL, source, evaluation, folder, compensate)
    row = _row(seed, policy, read_json(rig / "rig_eval.json"), read_json(rig / "summary.json"),
               read_json(fitted / "sysid.json"), read_json(back / "rig_eval.json"),
               None if refused else read_json(comp / "rig_eval.json"))
    return {**row, "compensation_refused": refused}


def compensate_seed(out: Path, seed: int, policy: str, overrides: list[str] = (), plant: str | None = None,
                    log=print) -> dict:
    """Path 3 alone for ``seed`` (no rig training): ``policy`` on the rig (``out/before-s<seed>``, its episodes
    logged), ``microbot sysid`` on that log (``sysid-s<seed>``), the same targets again with the delay compensation
    (``comp-s<seed>``). ``plant``: a named plant of the virtual rig (None: the realistic mismatch). Resumable like
    ``compare_seed``; returns one row of its keys (the training paths None)."""
    before, fitted, comp = (out / f"{k}-s{seed}" for k in ("before", "sysid", "comp"))
    spec = VIRTUAL if plant is None else RigSpec("virtual", virtual_args=[*VIRTUAL.virtual_args, "--plant", plant])
    evaluation = load_recipe("rig/rig_stage4_fixed_distance", [f"seed={seed}", f"init_from={policy}", *overrides])
    refused = None
    for folder, compensate in ((before, None), (comp, fitted / "sysid.json")):
        if folder == comp:
            _fit(fitted, before / "rig_eval.mcap")
            refused = None if (fitted / "failed.json").is_file() else _refusal(fitted, log)
            if (fitted / "failed.json").is_file() or refused:
                break
        if not (folder / "rig_eval.json").is_file():
            _evaluate(spec, policy, evaluation, folder, compensate)
    r, c = read_json(before / "rig_eval.json"), None if refused else read_json(comp / "rig_eval.json")
    fitted_values = read_json(fitted / "sysid.json") or read_json(fitted / "failed.json")
    return {"seed": seed, "policy": policy, "clock": r["rig"]["clock"], "plant": r["rig"].get("plant"),
            "before_um": r["final_true_um"], "sim_same_targets_um": r["sim_same_targets_um"],
            "rig_trained_um": None, "sysid_retrained_um": None,
            "sysid_compensated_um": c["final_true_um"] if c else None, "sysid_error": fitted_values.get("error"),
            "sysid_rig_periods": r["rig_periods"],
            "sysid_fit": {k: fitted_values[k] for k in ("moment", "drag_scale", "field_gain") if k in fitted_values},
            "sysid_delay_periods": fitted_values.get("extra", {}).get("latency_steps"),
            "compensation_refused": refused}


def _refusal(fitted: Path, log=print) -> str | None:
    """Why sysid's fit in ``fitted`` may not compensate the loop's delay (``preflight.check_compensation``'s line:
    too few transitions, a large residual, not physical), told to ``log``; None if it may. Asked before the rig is
    opened for the compensated evaluation, which a refused fit skips."""
    try:
        check_compensation(fitted / "sysid.json", what="compensating with")
    except UserError as e:
        log(f"{e}; the compensated evaluation is skipped")
        return str(e)
    return None


@contextlib.contextmanager
def _on_rig(spec: RigSpec, what: str, **kwargs) -> Iterator[RigSession]:
    """A rig of ``spec`` opened for one evaluation (``kwargs``: ``open_rig_session``'s), ``guarded``: a signal or a
    fault on it ends as one line (coils at 0 A) instead of a traceback."""
    with open_rig_session(spec, **kwargs) as session, guarded(session, what):
        yield session


def _evaluate(spec: RigSpec, policy, evaluation, folder: Path, compensate: Path | None) -> None:
    """``policy`` on a rig of ``spec`` (``rig_evaluation`` with ``evaluation``'s eval section, ``compensate``) into
    ``folder``'s rig_eval.json and rig_eval.mcap."""
    with _on_rig(spec, f"evaluating {policy} on the rig", field_model=evaluation.env.field_model,
                 seed=evaluation.eval.seed) as session:
        result = rig_evaluation(policy, session, evaluation, mcap_path=folder / "rig_eval.mcap", compensate=compensate)
    write_json(folder / "rig_eval.json", {"rig": session.info, **result})


def _fit(fitted: Path, log: Path) -> None:
    """``microbot sysid`` on the rig's ``log`` into ``fitted`` (sysid.json and .yaml, or failed.json saying why)
    unless done before."""
    if (fitted / "sysid.yaml").is_file() or (fitted / "failed.json").is_file():
        return
    fitted.mkdir(parents=True, exist_ok=True)
    try:
        result = fit(load_samples([log]), load_field_model("paper"))
    except ValueError as e:  # too little motion in the log to fit (a tiny run): the row says so
        write_json(fitted / "failed.json", {"error": str(e)})
    else:
        write_json(fitted / "sysid.json", asdict(result))
        (fitted / "sysid.yaml").write_text(to_recipe_yaml(result))


def _row(seed: int, policy: str, r: dict, summary: dict, fitted: dict, b: dict | None, c: dict | None) -> dict:
    """One seed's results; ``b``, ``c`` None when sysid could not fit (``fitted`` then holds its ``error``)."""
    rig = summary["rig"]
    return {
        "seed": seed, "policy": policy, "clock": r["rig"]["clock"], "plant": r["rig"].get("plant"),
        "before_um": r["before"]["final_true_um"], "sim_same_targets_um": r["before"]["sim_same_targets_um"],
        "rig_trained_um": r["after"]["final_true_um"], "sysid_retrained_um": b["final_true_um"] if b else None,
        "sysid_compensated_um": c["final_true_um"] if c else None, "sysid_error": fitted.get("error"),
        "rig_training_periods": rig["periods"], "rig_training_homing_periods": rig["homing_periods"],
        "rig_training_episodes": rig["episodes"], "sysid_rig_periods": r["before"]["rig_periods"],
        "sysid_fit": {k: fitted[k] for k in ("moment", "drag_scale", "field_gain") if k in fitted},
        "sysid_delay_periods": fitted.get("extra", {}).get("latency_steps"),
        "tracker_before": r["before"].get("tracker"),
        "learn_s": round(sum(h["learn_s"] for h in summary["history"]), 1), "rig_training_wall_s": summary["wall_s"],
    }


def table(rows: list[dict]) -> str:
    """The side-by-side table (markdown) of ``compare_seed`` rows."""
    def ms(key: str) -> str:
        v = [r[key]["mean"] for r in rows if r.get(key) is not None]
        if not v and key == "sysid_compensated_um" and any(r.get("compensation_refused") for r in rows):
            return "not compensated (sysid's fit refused)"
        if not v:
            return "not fitted" if key.startswith("sysid") else "not run"
        return f"{statistics.mean(v):.1f} ± {statistics.stdev(v):.1f}" if len(v) > 1 else f"{v[0]:.1f}"

    trained = [r["rig_training_periods"] for r in rows if "rig_training_periods" in r]  # compensate_seed: none
    rig = statistics.mean(trained) if trained else 0
    sysid = statistics.mean(r["sysid_rig_periods"] for r in rows)
    return "\n".join([
        f"| path (seeds {', '.join(str(r['seed']) for r in rows)}; {rows[0]['clock']} clock) | true final error on the "
        f"rig, µm | rig time it took |",
        "|---|---|---|",
        f"| before (the policy as trained in the sim) | {ms('before_um')} (same targets in the sim: "
        f"{ms('sim_same_targets_um')}) | - |",
        f"| fine-tuned on the rig | {ms('rig_trained_um')} | "
        f"{f'{rig:.0f} periods ({rig * 0.05 / 60:.1f} min)' if trained else '-'} |",
        f"| sysid -> sim retrain | {ms('sysid_retrained_um')} | {sysid:.0f} periods ({sysid * 0.05 / 60:.1f} min) |",
        f"| sysid -> delay compensation (no training) | {ms('sysid_compensated_um')} | the same |",
    ])


def plant_row(policy: str, plant: str, n: int = 30, log=print) -> dict:
    """``policy`` on the virtual rig with the named ``plant`` (``virtual_rig.plant.MATRIX``), ``n`` episodes: the true
    and tracked final errors (µm), the same starts and targets in the sim, the plant's loop delay (control periods)."""
    if plant not in NAMED:
        raise ValueError(f"plant {plant!r}: not a named plant (named: {', '.join(NAMED)})")
    source = load_policy(policy, "cpu")
    spec = RigSpec("virtual", virtual_args=["--clock", "virtual", "--plant", plant])
    with _on_rig(spec, f"{policy} on the {plant} plant", field_model=source.field_model) as session:
        r = evaluate_on_rig(source, session.env, n=n)
    sim = same_in_sim(source, r.pop("starts"), r.pop("targets"))
    row = {"policy": policy, "plant": plant, "delay_periods": round(loop_delay_periods(NAMED[plant]), 3), "n": n,
           "true_um": r["final_true_um"], "tracked_um": r["final_tracked_um"], "sim_um": sim}
    log(f"{policy} on {plant}: rig {row['true_um']['mean']:.0f} µm (true) vs sim {sim['mean']:.0f} µm")
    return row


def gap_rows(policy: str, n: int = 20, log=print) -> list[dict]:
    """``policy`` on a virtual rig per ``GAP_PLANTS`` entry (``n`` episodes each, the same seed): the true and tracked
    final errors, the same targets in the sim, the tracker's own error and the frames' age."""
    source = load_policy(policy, "cpu")
    out = []
    for label, flags in GAP_PLANTS.items():
        spec = RigSpec("virtual", virtual_args=["--clock", "virtual", *flags])
        with _on_rig(spec, f"{policy} on a virtual rig whose plant differs in {label}",
                     field_model=source.field_model) as session:
            r = evaluate_on_rig(source, session.env, n=n)
        sim = same_in_sim(source, r.pop("starts"), r.pop("targets"))
        out.append({"plant": label, "true_um": r["final_true_um"], "tracked_um": r["final_tracked_um"], "sim_um": sim,
                    "tracker_rms_um": r["tracker"]["all"].get("rms_3d_um"), "frame_age_ms": r["frame_age_ms"]})
        log(f"{label}: rig {r['final_true_um']['mean']:.0f} µm (true) vs sim {sim['mean']:.0f} µm")
    return out
