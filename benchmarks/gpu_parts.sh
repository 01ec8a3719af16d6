#!/usr/bin/env bash
# Cut the packed GPU site of ../shared/gpu/wheels.sh into parts that fit beside this tree in one device call.
# A device call carries at most 64 MiB: the project's tree (tracked and untracked-but-not-ignored files, sent with
# every call: ~31 MB now that the zoo holds 27 entries) plus one part. wheels.sh cuts fixed 42-61 MB parts, which
# no longer fit; this re-cuts the same archive by the tree's size today.
#
#   bash benchmarks/gpu_parts.sh stage      fill .whl/1 .. .whl/N from wheels.sh's store (run `wheels.sh fetch` once
#                                          first); prints N and each call's size
#   bash benchmarks/gpu_parts.sh remote K   the command device call K runs (carry [".whl/K"]); the last one joins
#                                          the parts and unpacks them into /tmp/mb-site, then checks the imports
#
# Then N device calls back to back on one warm machine, as wheels.sh says; later calls there start with
#   export PYTHONPATH=/tmp/mb-site:$PWD
set -euo pipefail
STORE=${MICROBOT_WHEEL_STORE:-$HOME/.cache/microbot-gpu-wheels}
LIMIT=67108864       # 64 MiB a call
MARGIN=2097152       # for what else a call sends (file headers, the command)

tree_bytes() { git ls-files -co --exclude-standard -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1; }

stage() {
  ls "$STORE"/parts/part.* > /dev/null 2>&1 || { echo "no packed site in $STORE: run ../shared/gpu/wheels.sh fetch" >&2; exit 2; }
  local tree budget
  tree=$(tree_bytes)
  budget=$((LIMIT - tree - MARGIN))
  ((budget > 8388608)) || { echo "the tree is $tree bytes: under 8 MiB left for a part" >&2; exit 2; }
  rm -rf .whl && mkdir -p .whl/cut
  # the store's parts in their order (part.0, part.1, ...), cut again at the budget
  cat $(ls "$STORE"/parts/part.* | sort -t. -k2 -n) | split -b "$budget" -d -a 2 - .whl/cut/part.
  local n=0
  for f in .whl/cut/part.*; do n=$((n + 1)); mkdir -p ".whl/$n" && mv "$f" ".whl/$n/"; done
  rmdir .whl/cut && echo "$n" > .whl/COUNT
  echo "tree $tree bytes; $n parts of <= $budget bytes:"
  for k in $(seq 1 "$n"); do echo "  call $k: $((tree + $(du -cb .whl/$k/part.* | tail -1 | cut -f1))) bytes of $LIMIT"; done
}

remote() {
  local k=$1 n
  n=$(cat .whl/COUNT 2>/dev/null) || { echo "run '$0 stage' first" >&2; exit 2; }
  local copy="mkdir -p /tmp/mb-parts && cp .whl/$k/part.* /tmp/mb-parts/"
  if ((k < n)); then
    echo "$copy && ls /tmp/mb-parts"
  else
    echo "$copy && mkdir -p /tmp/mb-site && cat /tmp/mb-parts/part.* | python3 -c 'import lzma,shutil,sys; shutil.copyfileobj(lzma.open(sys.stdin.buffer), sys.stdout.buffer)' | tar xf - -C /tmp/mb-site && export PYTHONPATH=/tmp/mb-site:\$PWD && python3 -c 'import warp, mujoco_warp, torchrl; print(\"ok\", warp.__version__, torchrl.__version__)'"
  fi
}

case ${1:-} in
  stage) stage ;;
  remote) remote "${2:?part}" ;;
  *) sed -n 2,15p "$0"; exit 2 ;;
esac
