"""The reproduction's items: each takes a ``Context`` and returns its report rows and figure files.

Every number is measured here, in simulation (SimEAS, or RealEAS on the virtual rig for ``sim2real``); the
paper's values come from its real rig except Fig. 2 (its simulator), so the two are compared as the rows say.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from microbot.apps import plots
from microbot.apps.evaluation.compare import compare
from microbot.apps.evaluation.evaluate import final_distances, heatmap, rollout
from microbot.apps.navigation.dynamic import run_recipe
from microbot.apps.navigation.follow import run_trajectory
from microbot.apps.navigation.static import navigate_recipe
from microbot.apps.reproduce.base import ZOO_ENTRIES, Context, Row, fill_hint, mean_std, seeds, stage_folders
from microbot.apps.reproduce.plan import RUNS
from microbot.apps.reproduce.plants import rig_plants
from microbot.apps.reproduce.rig import image_map_navigation, tune_stable_pid
from microbot.apps.rig.compare import compare_seed, gap_rows
from microbot.curriculum import StageConfig
from microbot.files import atomic
from microbot.files.jsonio import read_json
from microbot.recipes import load_navigation, load_trajectory
from microbot.runs import actor_from, checkpoint_config, load_checkpoint


def _policy(folder: Path, device: str):
    ck = load_checkpoint(folder)
    cfg = checkpoint_config(ck, str(folder))
    return cfg, actor_from(cfg, ck["actor"], device), ck


def own_task(cfg) -> StageConfig:
    """The stage's own task (its targets and episode length) as an evaluation: dense reward, no early end."""
    s = cfg.stage
    return StageConfig(max_steps=s.max_steps, target=s.target, target_z=s.target_z, target_distance=s.target_distance,
                       target_margin=s.target_margin, reward="dense", terminate_on_exit=False)


def stage_errors(ctx: Context, folder: Path, seed: int) -> list[float]:
    """Mean final error (µm) of each stage of a chain at its own task."""
    out = []
    for stage in stage_folders(folder):
        cfg, actor, _ = _policy(stage, ctx.device)
        steps = min(cfg.stage.max_steps, ctx.scale.stage_eval_steps or cfg.stage.max_steps)
        r = rollout(cfg, actor, own_task(cfg), ctx.scale.stage_eval_n, steps, cfg.eval.seed + seed, ctx.device)
        out.append(float(r["next", "distance"][:, -1, 0].mean() * 1e6))
    return out


def headline(ctx: Context, folder: Path, tag: str) -> dict:
    """Step-4 figure on ``final_eval_n`` held-out 4-mm targets (camera noise on); every world's MCAP."""
    cfg, actor, _ = _policy(folder, ctx.device)
    cfg = replace(cfg, eval=replace(cfg.eval, n=ctx.scale.final_eval_n), log=replace(cfg.log, mcap=True))
    d = final_distances(cfg, actor, ctx.device, mcap=ctx.mcap / f"eval-{tag}.mcap").cpu() * 1e6
    return {"mean": float(d.mean()), "median": float(d.median()), "p95": float(d.quantile(0.95)),
            "max": float(d.max()), "within_50um": float((d < 50).float().mean())}


def curriculum(ctx: Context, kind: str, label: str, item: str | None = None) -> tuple[list[Row], list[str]]:
    """The curriculum rows of ``kind``'s chains (item ``item``, default ``curriculum_<kind>``): each step at its own
    task, the headline, heat maps and the training curve of the first seed."""
    item = item or f"curriculum_{kind}"
    per_seed, heads, figures = [], [], []
    for seed in ctx.scale.seeds:
        folder = ctx.run(kind, seed)
        if folder is None:
            continue
        if len(stage_folders(folder)) < 2:  # a single run given through --runs is no curriculum
            ctx.left_out(kind, seed, f"{folder} is a single run, not a chain; left out of {item}")
            continue
        per_seed.append(stage_errors(ctx, folder, seed))
        heads.append(headline(ctx, folder, f"{kind}-s{seed}"))
        if seed == ctx.scale.seeds[0]:
            figures += _heatmaps(ctx, folder, kind) + [_training_curve(ctx, folder, kind)]
    cmd, n = ctx.command(item), seeds(len(per_seed))
    if not per_seed:
        return [Row(f"Fig. 3b, {label}", "470.6 → 222.4 → 135 → 29.8 µm (rig, n = 20)", "not run", "", cmd,
                    "needs the trained chain: " + _train_hint(ctx, kind, chain=True))], []
    stages = list(zip(*per_seed))
    norm = [s[0] / 20e3 for s in per_seed]  # step 1 normalised over the 20-mm ROI (Fig. 2d)
    rows = [
        Row(f"Fig. 2d, {label}: step-1 normalised final error at its own task", "0.02 (sim, n = 100)",
            mean_std(norm, "{:.3f}"), f"{n}, {ctx.scale.stage_eval_n} episodes", cmd),
        Row(f"Fig. 3b, {label}: final error after steps 1-4 at each step's own task",
            "470.6 → 222.4 → 135 → 29.8 µm (rig, n = 20)", " → ".join(mean_std(list(s)) for s in stages) + " µm",
            f"{n}, {ctx.scale.stage_eval_n} episodes", cmd,
            "ours is simulation with camera noise (10 µm + 25 µm pixels); the paper's steps 2-4 ran on its rig"),
        Row(f"Fig. 3c/headline, {label}: step-4 error on 4-mm targets (mean; median; p95; within 50 µm)",
            "29.8 µm (rig, n = 20), < 30 µm over the workspace",
            f"{mean_std([h['mean'] for h in heads])} µm; {mean_std([h['median'] for h in heads])}; "
            f"{mean_std([h['p95'] for h in heads])}; {mean_std([100 * h['within_50um'] for h in heads], '{:.1f}')} %",
            f"{n}, {ctx.scale.final_eval_n} targets each", cmd),
    ]
    return rows, figures


def _heatmaps(ctx: Context, folder: Path, kind: str) -> list[str]:
    out = []
    stages = stage_folders(folder)
    for k, paper in ((0, 0.2 * 20e3), (len(stages) - 1, 30.0)):  # after step 1 and after the last
        cfg, actor, _ = _policy(stages[k], ctx.device)
        cfg = replace(cfg, eval=replace(cfg.eval, heatmap_steps=ctx.scale.heatmap_steps))
        path = ctx.figures / f"heatmap-{kind}-step{k + 1}.png"
        note = (f"final error after {ctx.scale.heatmap_steps} steps from random starts, one target per cell centre "
                "over the whole ROI (not the headline's 4-mm targets)")
        plots.heatmap(path, heatmap(cfg, actor, ctx.device) * 1e6, f"{kind}, after step {k + 1}",
                      None if ctx.scale.tiny else paper, note)  # a smoke run is no result to set beside the paper
        out.append(path.name)
    return out


def _training_curve(ctx: Context, folder: Path, kind: str) -> str:
    """Fig. 2c/3a: each stage's training-episode final distance over frames, stages one after another."""
    hist = []
    for stage in stage_folders(folder):
        ck = load_checkpoint(stage)
        offset = hist[-1][0] if hist else 0
        hist += [(offset + h["frames"], h["final_distance_um"], stage.name) for h in ck["state"]["history"]]
    path = ctx.figures / f"training-{kind}.png"
    plots.training_curve(path, hist, f"{kind}: training episodes' final distance (stochastic policy, each stage's "
                                     "own task; one point per batch that ended episodes)")
    return path.name


def curriculum_ours(ctx):
    return curriculum(ctx, "ours", "ours (chain_fast)")


def curriculum_paper(ctx):
    return curriculum(ctx, "paper", "paper-faithful (chain)")


def curriculum_cpu(ctx):
    return curriculum(ctx, "cpu_chain", "CPU scale (chain_cpu)", "curriculum_cpu")


def training_wall_s(folder: Path) -> float:
    """The training time (s) of a run, or of every stage of a chain, from its summaries (0 for a missing one)."""
    return sum((read_json(stage / "summary.json") or {}).get("wall_s") or 0.0 for stage in stage_folders(folder))


def _ablation(ctx: Context, item: str, alone_kind: str, chained_kind: str, label: str):
    """Step 4 alone (``alone_kind``) vs step 4 after steps 1-3 (``chained_kind``), the same seeds; the mean error on
    the headline's targets and each side's training time."""
    sides = {"alone": [], "chained": []}
    for seed in ctx.scale.seeds:
        a = ctx.run(alone_kind, seed)
        c = ctx.run(chained_kind, seed) if a is not None else None  # the chained side alone compares nothing
        if a is not None and c is not None:
            for side, folder in (("alone", a), ("chained", c)):
                sides[side].append((headline(ctx, folder, f"{side}-{chained_kind}-s{seed}")["mean"],
                                    training_wall_s(folder) / 60))
    alone, chained = ([m for m, _ in sides[k]] for k in ("alone", "chained"))
    minutes = {k: mean_std([t for _, t in v]) for k, v in sides.items()}
    ours = (f"alone {mean_std(alone)} µm vs chained {mean_std(chained)} µm (training {minutes['alone']} vs "
            f"{minutes['chained']} min)") if alone else "not run"
    return [Row(f"Curriculum ablation, {label}: step 4 alone vs after steps 1-3 (same frames and seeds)",
                "(no ablation in the paper)", ours, seeds(len(alone)), ctx.command(item),
                "" if alone else "needs the ablation runs: " + _train_hint(ctx, alone_kind))], []


def ablation(ctx: Context):
    return _ablation(ctx, "ablation", "ablation", "ours", "GPU scale")


def ablation_cpu(ctx: Context):
    return _ablation(ctx, "ablation_cpu", "cpu_ablation", "cpu_chain", "CPU scale (ablation_cpu vs chain_cpu)")


def rl_vs_pid(ctx: Context):
    gains = tune_stable_pid(ctx)
    stats, figures = {"rl": [], "pid": [], "pid_stable": []}, []
    mins = {k: [] for k in stats}
    for seed in ctx.scale.seeds:
        folder = ctx.run("ours", seed)
        if folder is None:
            continue
        out = ctx.figures / f"compare-s{seed}"
        r = compare(folder, out=out, n=ctx.scale.compare_n, steps=ctx.scale.compare_steps,
                    random_steps=ctx.scale.random_steps, seed=12345 + seed, device=ctx.device,
                    pids={"pid": {"kp": 50.0, "ki": 10.0, "kd": 20.0}, "pid_stable": gains})
        for k in stats:
            stats[k].append(r["rise"][k]["half_time_s_mean"])
            mins[k].append(r["min_distance"][k]["mean_um"])
        if not figures:
            for name in ("compare_rise.png", "compare_min_distance.png"):
                atomic.write_bytes(ctx.figures / f"s{seed}-{name}", (out / name).read_bytes())
                figures.append(f"s{seed}-{name}")
    n, cmd = f"{seeds(len(stats['rl']))} x {ctx.scale.compare_n}", ctx.command("rl_vs_pid")
    tuned = f"Kp {gains['kp']:g}, Ki {gains['ki']:g}, Kd {gains['kd']:g}"
    return [
        Row("Fig. 4a: time to halve a 4-mm distance, RL vs paper PID vs stable PID",
            "RL ~50 % faster (≈0.95 vs 1.4 s rise)",
            f"{mean_std(stats['rl'], '{:.2f}')} vs {mean_std(stats['pid'], '{:.2f}')} vs "
            f"{mean_std(stats['pid_stable'], '{:.2f}')} s", n, cmd,
            f"the paper's Kd 20 rings at 50 ms here (mobility x Kd > 1); the stable PID ({tuned}) is the best of a "
            "grid on the same task (repro_rig.tune_stable_pid); times to half-way: the 10 % rise is not reached "
            "by every PID episode"),
        Row("Fig. 4b: minimum distance to random targets, RL vs paper PID vs stable PID", "81.55 vs 130.2 µm (n = 10)",
            f"{mean_std(mins['rl'])} vs {mean_std(mins['pid'])} vs {mean_std(mins['pid_stable'])} µm", n, cmd),
    ], figures


TRAJECTORIES = (("traj_spiral", "Fig. 3d spiral"), ("traj_scurve", "Fig. 3e S-curve"),
                ("traj_hover", "Fig. 4c hovering (z fixed)"), ("traj_gravity", "Fig. 4d against gravity (y fixed)"))


def trajectories(ctx: Context):
    rows, figures = [], []
    for name, item in TRAJECTORIES:
        errs, maxs, times, reached = [], [], [], []
        for seed in ctx.scale.seeds:
            folder = ctx.run("ours", seed)
            if folder is None:
                continue
            cfg = load_trajectory(name, list(ctx.scale.traj_overrides))
            r = run_trajectory(cfg, str(folder), mcap=ctx.mcap / f"{name}-s{seed}.mcap", device=ctx.device)
            s = r.summary()
            errs.append(s["error_um_mean"]), maxs.append(s["error_um_max"])
            times.append(s["time_per_waypoint_s_mean"]), reached.append(100 * (s["reached"]["fraction"] or 0.0))
            if seed == ctx.scale.seeds[0]:
                path = ctx.figures / f"{name}.png"
                plots.trajectory(path, r.waypoints.numpy(), r.positions[0].numpy(),
                                 f"{item}: {len(r.waypoints)} waypoints, each reached within "
                                 f"{r.reach_radius * 1e6:g} µm or left after {r.max_steps} steps; "
                                 f"{s['reached']['count']} of {s['reached']['n']} reached")
                figures.append(path.name)
        rows.append(Row(f"{item}: tracking error mean / max; time per waypoint; waypoints reached",
                        "qualitative (reached within 50 µm or after 100 steps)",
                        f"{mean_std(errs)} / {mean_std(maxs)} µm; {mean_std(times, '{:.2f}')} s; "
                        f"{mean_std(reached, '{:.0f}')} %", seeds(len(errs)), ctx.command("trajectories")))
    return rows, figures


def navigation(ctx: Context):
    rows, figures = [], []
    folder = ctx.run("ours", ctx.scale.seeds[0])
    policy = str(folder) if folder is not None else "pid"
    label = ctx.label("ours", ctx.scale.seeds[0]) if folder is not None else "pid"
    out = ctx.mcap
    for name, item in (("nav_vessel_phantom", "Fig. 5 vessel phantom"), ("nav_two_cylinders", "Fig. 6b two cylinders"),
                       ("nav_channel_3d", "Fig. 6c 3D channel")):
        cfg = load_navigation(name, list(ctx.scale.nav_overrides))
        r = navigate_recipe(cfg, policy, out, ctx.device)
        path = ctx.figures / f"{name}.png"
        plots.navigation(path, np.asarray(r["path_mm"]), np.asarray(r["positions_mm"]),
                         f"{item}: {label}, {_outcome(r['time_s'][0], r['steps'])}",
                         cfg.scene_spec.with_margin(0.0))
        figures.append(path.name)
        rows.append(_nav_row(item, r["succeeded"]["fraction"], min(r["clearance_mm_min"]),
                             r["entered_occupied_cells"], r["time_s"][0], label, ctx.command("navigation")))
    r = image_map_navigation(ctx, policy)
    figures += r.pop("figures")
    rows.append(_nav_row("Fig. 6d-f 2D map from a top-camera image (80 x 80, dilated), A*", r["success"],
                         r["clearance_mm"], r["entered"], r["time_s"], label, ctx.command("navigation")))
    for name, item in (("nav_dynamic_one", "Fig. 6g one moving obstacle"),
                       ("nav_dynamic", "Fig. 6h,i D* Lite, two moving + one static")):
        cfg = load_navigation(name, list(ctx.scale.dyn_overrides))
        r = run_recipe(cfg, policy, out, device=ctx.device)
        rows.append(_nav_row(item, float(r["success"]), r["clearance_mm_min"], r["entered_occupied_cells"],
                             r["time_s"], label, ctx.command("navigation")))
    return rows, figures


def _outcome(time_s: float | None, steps: int) -> str:
    return f"at the goal after {time_s:.2f} s" if time_s is not None else f"not at the goal after {steps} steps"


def _nav_row(item, success, clearance_mm, entered, time_s, policy, cmd) -> Row:
    t = f"{time_s:.2f} s" if time_s is not None else "not reached"
    return Row(f"{item}: success, min clearance, occupied cells entered, time", "qualitative",
               f"{100 * success:.0f} %, {clearance_mm:.2f} mm, {entered}, {t}", f"1 run ({policy})", cmd)


def flow(ctx: Context):
    """Fig. 3g: the flow policies (trained at 1 mm/s, with and without the velocity input) at 1 and 1.5 mm/s."""
    rows = []
    for kind, label in (("flow", "without"), ("flow_velocity", "with")):
        errs = {1e-3: [], 1.5e-3: []}
        for seed in ctx.scale.seeds:
            folder = ctx.run(kind, seed)
            if folder is None:
                continue
            cfg, actor, _ = _policy(folder, ctx.device)
            for speed, out in errs.items():
                env = replace(cfg.env, flow=replace(cfg.env.flow, mean_velocity=speed))
                at = replace(cfg, env=env, eval=replace(cfg.eval, n=ctx.scale.flow_n))
                out.append(float(final_distances(at, actor, ctx.device).mean() * 1e6))
        for speed, paper in ((1e-3, "~350 µm at 1 mm/s"), (1.5e-3, "~400 µm at 1.5 mm/s")):
            got = errs[speed]
            rows.append(Row(f"Fig. 3g: final error in pulsatile flow at {speed * 1e3:g} mm/s, {label} the velocity "
                            "input (trained at 1 mm/s)", f"{paper} (rig, n = 30)",
                            f"{mean_std(got)} µm" if got else "not run", f"{seeds(len(got))}, {ctx.scale.flow_n} "
                            "targets", ctx.command("flow"),
                            "" if got else "needs the flow runs: " + _train_hint(ctx, kind)))
    return rows, []


def other_mr(ctx: Context):
    heads = [headline(ctx, f, f"other_mr-s{s}")["mean"] for s in ctx.scale.seeds
             if (f := ctx.run("other_mr", s)) is not None]
    return [Row("Supp. Fig. 11: another MR (1.2 mm x 0.4 mm), retrained, step-4 error on 4-mm targets",
                "other sizes retrained (qualitative)", f"{mean_std(heads)} µm" if heads else "not run",
                seeds(len(heads)), ctx.command("other_mr"),
                "" if heads else "needs the run: " + _train_hint(ctx, "other_mr"))], []


def sim2real(ctx: Context):
    """The policy through the whole real stack on virtual rigs: the realistic mismatch, and plants that differ from
    the sim in one respect each (where the gap comes from)."""
    folder = ctx.run("ours", ctx.scale.seeds[0])
    item = "Fig. 2b: final error on the virtual rig (RealEAS: firmware emulator, rendered cameras, OpenCV tracking, " \
           "50 ms loop on a virtual clock; the realistic mismatch) vs SimEAS on the same targets"
    if folder is None:
        return [Row(item, "qualitative match", "not run", "", ctx.command("sim2real"))], []
    label, n, cmd = ctx.label("ours", ctx.scale.seeds[0]), ctx.scale.sim2real_targets, ctx.command("sim2real")
    gap = gap_rows(str(folder), n=n, log=ctx.log)
    real = gap[-1]
    rows = [Row(item, "qualitative match of sim and real trajectories",
                f"rig {real['true_um']['mean']:.0f} µm true ({real['tracked_um']['mean']:.0f} µm as tracked) vs sim "
                f"{real['sim_um']['mean']:.0f} µm; the tracker's own error {real['tracker_rms_um']:.1f} µm RMS; frames "
                f"{real['frame_age_ms']['mean']:.0f} ms old at the deadline", f"{n} targets, {label}", cmd,
                "true: the virtual rig's own MR position at the last deadline; the tracker is not what costs")]
    for g in gap[:-1]:
        rows.append(Row(f"where the sim-to-rig gap comes from: a plant that differs only in {g['plant']}",
                        "(no such analysis in the paper)", f"rig {g['true_um']['mean']:.0f} µm vs sim "
                        f"{g['sim_um']['mean']:.0f} µm", f"{n} targets, {label}", cmd))
    path = ctx.figures / "sim2real.png"
    plots.bars(path, [g["plant"] for g in gap], [g["true_um"]["mean"] for g in gap], "rig: true final error (µm)",
               f"{label} on virtual rigs, {n} 4-mm targets each", reference=[g["sim_um"]["mean"] for g in gap],
               reference_label="SimEAS, the same targets")
    return rows, [path.name]


def rig_training(ctx: Context):
    """The paper's other half: training on the rig. Step 4 fine-tuned on the virtual rig (realistic mismatch) from
    the sim curriculum's policy, beside the sysid -> sim retrain path, per seed (``microbot.apps.rig.compare``)."""
    got = []
    for seed in ctx.scale.seeds:
        folder = ctx.run("ours", seed)
        if folder is not None:
            policy = ctx.label("ours", seed) if ctx.zoo is not None else str(folder)
            got.append(compare_seed(ctx.out / "rig", seed, policy, list(ctx.scale.rig_overrides), log=ctx.log))
    cmd = ctx.command("rig_training")
    if not got:
        return [Row("Retrained on the rig (steps 2–4)", PAPER_RIG, "not run", "", cmd,
                    "needs the sim curriculum's policy: " + _train_hint(ctx, "ours"))], []
    n = f"{seeds(len(got))} x {got[0]['before_um']['n']} targets"
    before = mean_std([r["before_um"]["mean"] for r in got])
    rig_min = np.mean([r["rig_training_periods"] for r in got]) * 0.05 / 60
    sysid_min = np.mean([r["sysid_rig_periods"] for r in got]) * 0.05 / 60
    return [
        Row("Retrained on the rig (steps 2–4): step 4 fine-tuned by PPO on the virtual rig (realistic mismatch) from "
            "the sim curriculum's policy", PAPER_RIG,
            f"{before} → {mean_std([r['rig_trained_um']['mean'] for r in got])} µm (true final error); "
            f"{rig_min:.1f} min of rig time a seed", n, cmd,
            "steps 2-3 on the rig: recipes/rig/rig_chain.yaml, not measured here"),
        Row("sysid -> sim retrain: the rig's first episodes fitted (moment, drag, gains, loop delay), the policy "
            "retrained in the sim with them, then back on the rig", "(not in the paper)",
            _sysid_cell(got, "sysid_retrained_um", before, sysid_min), n, cmd),
        Row("sysid -> delay compensation: the same fit, no training; the policy sees the position its command will "
            "meet, predicted over the fitted loop delay (a Smith predictor)", "(not in the paper)",
            _sysid_cell(got, "sysid_compensated_um", before, sysid_min), n, cmd),
    ], []


def _sysid_cell(got: list[dict], key: str, before: str, minutes: float) -> str:
    fitted = [r[key]["mean"] for r in got if r[key] is not None]
    refused = got[0].get("compensation_refused") if key == "sysid_compensated_um" else None
    if not fitted:
        return f"not compensated: {refused}" if refused and not got[0]["sysid_error"] else \
            f"not fitted: {got[0]['sysid_error']}"
    return f"{before} → {mean_std(fitted)} µm; {minutes:.1f} min of rig time a seed (the fitted log)"


PAPER_RIG = "135 → 29.8 µm (steps 3 → 4, trained on the rig, n = 20; ~4 h per 100 000 steps)"


def _train_hint(ctx: Context, kind: str, chain: bool = False) -> str:
    """Where the runs of ``kind`` that an item lacks come from; ``chain``: only a curriculum's entries count."""
    if ctx.zoo is not None:
        entries = ZOO_ENTRIES[kind][:1] if chain else ZOO_ENTRIES[kind]
        names = " or ".join(f"{n}-s<seed>" for n in entries)
        return f"not in the zoo ({names}): {fill_hint(kind)} trains it and adds the entry"
    item = next(name for name, runs in RUNS.items() if any(k == kind for k, _ in runs))
    return f"train it on a GPU (microbot reproduce --scale full --only {item}) or pass --runs with {kind}-s<seed>"


ITEMS = {
    "curriculum_ours": curriculum_ours, "curriculum_paper": curriculum_paper, "ablation": ablation,
    "curriculum_cpu": curriculum_cpu, "ablation_cpu": ablation_cpu,
    "rl_vs_pid": rl_vs_pid, "trajectories": trajectories, "navigation": navigation, "flow": flow,
    "other_mr": other_mr, "sim2real": sim2real, "rig_training": rig_training, "rig_plants": rig_plants,
}
