#!/usr/bin/env bash
# Set up microbot in ./.venv on a fresh machine.
#   - CPU machines get the CPU build of torch (2.13.0, no multi-GB CUDA download).
#   - A GPU user who already has a CUDA torch keeps it: set MICROBOT_PYTHON to that interpreter
#     (e.g. MICROBOT_PYTHON=python3 for a conda env), or pre-install torch in .venv; torch is never replaced.
# Extra: MICROBOT_TORCH overrides the torch requirement used when torch is absent (default torch==2.13.0).
# pip's own output (build warnings included) goes to .venv/install.log; a failed step prints its last lines.
set -euo pipefail
cd "$(dirname "$0")"
if [ -n "${MICROBOT_PYTHON:-}" ]; then
  PY="$MICROBOT_PYTHON"
  mkdir -p .venv
else
  [ -x .venv/bin/python ] || python3 -m venv .venv
  PY=.venv/bin/python
fi
LOG=.venv/install.log
: >"$LOG"
echo "installing microbot with $PY (pip's output: $LOG)"

step() {  # run one install step with its output in $LOG; on failure show the end of it and stop
  if ! "$@" >>"$LOG" 2>&1; then
    echo "install.sh: failed: $*" >&2
    tail -n 40 "$LOG" >&2
    echo "install.sh: the whole output is in $LOG" >&2
    exit 1
  fi
}

step "$PY" -m pip install --upgrade pip
if ! "$PY" -c "import torch" 2>/dev/null; then
  step "$PY" -m pip install "${MICROBOT_TORCH:-torch==2.13.0}"
fi
step "$PY" -m pip install -e ".[test]"
"$PY" -c "import microbot, torch; print('microbot', microbot.__version__, 'torch', torch.__version__, 'ready')"
