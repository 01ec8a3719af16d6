#!/usr/bin/env bash
# Many CPU training runs at once on a many-core machine (a GPU host's 16 cores, say), each pinned to one core with
# one MuJoCo thread (and the recipe's torch threads: the CPU recipes set 1), as a 2-core laptop would run one of them. The runs outlive the call that
# starts them (setsid), so a device call can start them and later calls can watch them; `pack` waits for them up to
# a deadline, stops the unfinished ones with SIGTERM (they write checkpoints/latest.pt after their current batch and
# can go on here with `microbot train --resume RUN`) and packs each run's small files (config, summary, eval,
# checkpoints, figures, log; not the rollouts or TensorBoard files) into one xz tarball.
#
#   bash benchmarks/cpu_sweep.sh start DIR FIRST_CORE "NAME RECIPE [key=value ...]" ...
#        one run per quoted spec, in DIR/NAME (log DIR/NAME.log), on cores FIRST_CORE, FIRST_CORE+1, ...
#   bash benchmarks/cpu_sweep.sh status DIR            each run's last progress line, or "done"
#   bash benchmarks/cpu_sweep.sh pack DIR TARBALL [WAIT_S]
#
# Python: $PYTHON (default python3) with microbot importable (e.g. PYTHONPATH=/tmp/mb-site:$PWD on a device).
set -euo pipefail
PY=${PYTHON:-python3}

start() {
  local dir=$1 core=$2; shift 2
  mkdir -p "$dir"
  local spec name recipe rest pin
  for spec in "$@"; do
    read -r name recipe rest <<< "$spec"
    [[ -n ${name:-} && -n ${recipe:-} ]] || { echo "a run spec needs 'NAME RECIPE [key=value ...]', got '$spec'" >&2; exit 2; }
    [[ ! -e $dir/$name ]] || { echo "$dir/$name exists: pick another NAME" >&2; exit 2; }
    pin=(); command -v taskset > /dev/null && pin=(taskset -c "$core")  # unpinned where util-linux lacks taskset
    # shellcheck disable=SC2086 - the overrides are words on purpose
    MICROBOT_MUJOCO_THREADS=1 setsid "${pin[@]}" "$PY" -m microbot train "$recipe" ${rest:-} \
      --run-dir "$dir/$name" > "$dir/$name.log" 2>&1 < /dev/null &
    echo "$!" > "$dir/$name.pid"
    echo "started $name on core $core: $recipe ${rest:-}"
    core=$((core + 1))
  done
}

# alive and not a zombie (a run started by this same shell stays one until the shell exits)
running() { local p; p=$(cat "$1" 2> /dev/null) && [[ -r /proc/$p/stat ]] && [[ $(cut -d' ' -f3 "/proc/$p/stat") != Z ]]; }

last_line() { tail -c 600 "$1" | tr '\r' '\n' | grep -v '^[[:space:]]*$' | tail -1; }

status() {
  local dir=$1 pidf name
  for pidf in "$dir"/*.pid; do
    name=$(basename "$pidf" .pid)
    if running "$pidf"; then
      echo "$name: $(last_line "$dir/$name.log")"
    elif [[ -f $dir/$name/checkpoints/final.pt ]]; then
      echo "$name: done"
    else
      echo "$name: ended without final.pt: $(last_line "$dir/$name.log")"
    fi
  done
}

pack() {
  local dir=$1 tarball=$2 wait_s=${3:-0} pidf t0=$SECONDS
  for pidf in "$dir"/*.pid; do
    while running "$pidf" && ((SECONDS - t0 < wait_s)); do sleep 5; done
  done
  for pidf in "$dir"/*.pid; do running "$pidf" && kill -TERM "$(cat "$pidf")"; done
  for pidf in "$dir"/*.pid; do while running "$pidf"; do sleep 1; done; done
  status "$dir"
  (cd "$dir" && find . \( -name '*.log' -o -path './*/checkpoints/*.pt' -o -path './*/*.json' \
     -o -path './*/*.yaml' -o -path './*/*.png' \) -not -path './*/rollouts/*' | tar cJf - -T -) > "$tarball"
  echo "packed $(du -h "$tarball" | cut -f1) into $tarball"
}

case ${1:-} in
  start) shift; start "$@" ;;
  status) status "${2:?DIR}" ;;
  pack) pack "${2:?DIR}" "${3:?TARBALL}" "${4:-0}" ;;
  *) sed -n 2,14p "$0"; exit 2 ;;
esac
