"""The plant-matrix item (issue 40): the curriculum's policy and the delay-randomised one on virtual rigs that differ
from the training sim in delays, MR and gains (``microbot.virtual_rig.plant.MATRIX``), each beside the same starts
and targets in the sim, no compensation. Goal: ``robust`` within 1.2x of its sim error on every plant."""
from __future__ import annotations

from microbot.apps import plots
from microbot.apps.reproduce.base import Context, Row, fill_hint, mean_std, seeds
from microbot.apps.rig.compare import plant_row
from microbot.virtual_rig.plant import MATRIX, loop_delay_periods

KINDS = {"ours": "chain_fast", "robust": "robust"}  # kind: what the report calls it


def rig_plants(ctx: Context):
    """Per kind and plant: the rig's true final error and the sim's on the same targets, mean ± std over seeds."""
    n, cmd, rows, bars = ctx.scale.plant_targets, ctx.command("rig_plants"), [], ([], [], [])
    for kind, name in KINDS.items():
        folders = {s: f for s in ctx.scale.seeds if (f := ctx.run(kind, s)) is not None}
        if not folders:
            rows.append(Row(f"{name} on the plant matrix", "(no such analysis in the paper)", "not run", "", cmd,
                            f"needs the runs: {fill_hint(kind)}"))
            continue
        labels = ", ".join(ctx.label(kind, s) for s in folders)
        for plant in MATRIX:
            got = [plant_row(str(f), plant, n=n, log=ctx.log) for f in folders.values()]
            rig, sim = [g["true_um"]["mean"] for g in got], [g["sim_um"]["mean"] for g in got]
            ratio = [r / s for r, s in zip(rig, sim)]
            rows.append(Row(f"{name} on the virtual rig's `{plant}` plant (loop delay "
                            f"{loop_delay_periods(MATRIX[plant]):.2f} control periods), no compensation",
                            "(no such analysis in the paper)", f"rig {mean_std(rig)} µm vs sim {mean_std(sim)} µm on "
                            f"the same targets ({mean_std(ratio, '{:.2f}')}x)", f"{seeds(len(got))} x {n} targets, "
                            f"{labels}", cmd, "true: the virtual rig's own MR position at the last deadline"))
            bars[0].append(f"{name}, {plant}"), bars[1].append(sum(rig) / len(rig)), bars[2].append(sum(sim) / len(sim))
    if not bars[0]:
        return rows, []
    path = ctx.figures / "rig_plants.png"
    plots.bars(path, *bars[:2], "rig: true final error (µm)", f"the plant matrix, {n} 4-mm targets a policy and "
               "plant", reference=bars[2], reference_label="SimEAS, the same targets")
    return rows, [path.name]
