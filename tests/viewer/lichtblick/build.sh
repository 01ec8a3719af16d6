#!/usr/bin/env bash
# bash tests/viewer/lichtblick/build.sh SRC [WORK]: builds Lichtblick's web app from its source tree SRC (v1.28.1,
# the version pinned in package.json here) into tests/viewer/lichtblick/dist/. npm has no built Lichtblick (see
# README.md): this copies SRC to WORK (default /tmp/lichtblick-build), trims it (prepare.cjs), installs with yarn
# 4.17.0 (from npm, @yarnpkg/cli-dist) and runs its `web:build:prod` at low priority. ~2 GB in WORK; on 2 cores
# about 3 minutes of install (a warm yarn cache: 40 s) and 3 minutes of build.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
SRC="$(cd "$1" && pwd)"; WORK="${2:-/tmp/lichtblick-build}"
want="$(node -p "require('$HERE/package.json').lichtblick.version")"
have="$(node -p "require('$SRC/package.json').version")"
[ "$have" = "$want" ] || echo "warning: $SRC is Lichtblick $have; this harness was made with $want" >&2
mkdir -p "$WORK"
# the source over WORK (its node_modules and yarn cache stay, so a rebuild installs quickly)
[ "$SRC" = "$(cd "$WORK" && pwd)" ] || tar -C "$SRC" --exclude=./node_modules --exclude=./.git --exclude=./.yarn/cache -cf - . | tar -C "$WORK" -xf -
node "$HERE/prepare.cjs" "$WORK"
YARN="$WORK/.yarn-cli/package/bin/yarn.js"
if [ ! -f "$YARN" ]; then
  mkdir -p "$WORK/.yarn-cli" && (cd "$WORK/.yarn-cli" && npm pack --silent "@yarnpkg/cli-dist@$(node -p "require('$HERE/package.json').lichtblick.yarn")" | xargs tar xzf)
fi
cd "$WORK"
export YARN_IGNORE_PATH=1 YARN_ENABLE_IMMUTABLE_INSTALLS=0 YARN_ENABLE_TELEMETRY=0 HUSKY=0 \
  ELECTRON_SKIP_BINARY_DOWNLOAD=1 PUPPETEER_SKIP_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1
nice -n 19 node "$YARN" install --mode=skip-build
# @lichtblick/tsconfig 1.0.0 (the registry's) predates TypeScript 6, which wants this said
base=node_modules/@lichtblick/tsconfig/base.json
grep -q ignoreDeprecations "$base" || sed -i 's/"moduleResolution": "node",/"moduleResolution": "node",\n    "ignoreDeprecations": "6.0",/' "$base"
TS_NODE_TRANSPILE_ONLY=true NODE_OPTIONS=--max-old-space-size=6144 nice -n 19 node "$YARN" web:build:prod 2>&1 | grep -v "webpack.Progress"
rm -rf "$HERE/dist" && cp -r web/.webpack "$HERE/dist"
echo "built: $HERE/dist ($(du -sh "$HERE/dist" | cut -f1))"
