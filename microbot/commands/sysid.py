"""``microbot sysid RUN_OR_MCAP ...``: fit the sim's moment, drag scale, buoyancy and field gains to logged runs;
writes ``sysid.yaml`` (a recipe's ``randomize:`` fragment) and ``sysid.json`` into a new folder (printed first).
Arguments in ``microbot.commands.options.sysid``."""
from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

from microbot.apps.rig.sysid import fit, load_samples, to_recipe_yaml
from microbot.errors import UserError
from microbot.files.jsonio import strict, write_json
from microbot.logging.replay import NotMcapError
from microbot.magnetics import load_field_model
from microbot.runs import output_dir

OUTPUTS = ("sysid.yaml", "sysid.json")


def run(args) -> int:
    name, _, val = args.anchor.partition("=")
    try:
        samples = load_samples(args.inputs, args.control_period)
        result = fit(samples, load_field_model(args.field_model), anchor=name, anchor_value=float(val) if val else None)
        text = to_recipe_yaml(result, spread=args.spread)
    except (FileNotFoundError, ValueError, KeyError, NotMcapError) as e:
        raise UserError(str(e).strip("'\"")) from None
    out = output_dir("sysid", Path(args.inputs[0]).stem, Path(args.out) if args.out else None, writes=OUTPUTS,
                     overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    (out / "sysid.yaml").write_text(text)
    write_json(out / "sysid.json", asdict(result))
    print(text, end="")
    print(json.dumps(strict({"residual_rms_m_s": result.residual_rms, "residual_rel": result.residual_rel})))
    return 0 if math.isfinite(result.residual_rms) else 1
