"""``bash install.sh`` says little: its two lines, with pip's output (build warnings and all) in .venv/install.log;
a failed step shows the end of that log and fails. Run against a stand-in interpreter (``MICROBOT_PYTHON``) whose
pip prints as much as a real editable install does, so nothing is installed."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAKE = """#!/usr/bin/env bash
# a stand-in python: pip prints 300 lines of warnings (and fails if FAIL_PIP is set); -c prints what install.sh asks
if [ "$1" = "-m" ] && [ "$2" = "pip" ]; then
  for i in $(seq 300); do echo "  BuildBackendWarning: package number $i is absent from the packages" >&2; done
  [ -z "${FAIL_PIP:-}" ] || { echo "ERROR: no matching distribution" >&2; exit 1; }
  exit 0
fi
case "$2" in *ready*) echo "microbot 0.1.0 torch 2.13.0+cpu ready";; esac
exit 0
"""


def _install(tmp_path: Path, **env) -> subprocess.CompletedProcess:
    tree = tmp_path / "tree"
    tree.mkdir(exist_ok=True)
    shutil.copy(ROOT / "install.sh", tree / "install.sh")
    python = tmp_path / "python"
    python.write_text(FAKE)
    python.chmod(0o755)
    return subprocess.run(["bash", str(tree / "install.sh")], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "MICROBOT_PYTHON": str(python), **env})


def test_install_prints_two_lines_and_keeps_pips_output_in_a_log(tmp_path):
    r = _install(tmp_path)
    assert r.returncode == 0, r.stderr
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert len(lines) == 2 and lines[-1].endswith("ready"), lines
    assert ".venv/install.log" in lines[0]
    assert (tmp_path / "tree" / ".venv" / "install.log").read_text().count("BuildBackendWarning") == 600


def test_a_failed_install_step_shows_the_end_of_the_log_and_fails(tmp_path):
    r = _install(tmp_path, FAIL_PIP="1")
    assert r.returncode != 0
    assert "install.sh: failed:" in r.stderr and "ERROR: no matching distribution" in r.stderr
    assert len(r.stderr.splitlines()) < 50
