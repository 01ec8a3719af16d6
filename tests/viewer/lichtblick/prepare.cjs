// node prepare.cjs DIR: trims a Lichtblick source tree (v1.28.1) to what its web app's build needs, so it installs
// from the npm registry alone and builds on a small machine. Idempotent on a fresh copy of the source (build.sh).
// - drops the desktop app, the benchmark, the ESLint plugin's workspace and the dev tools the build does not use
//   (electron, playwright, storybook, eslint, jest, ...): fewer packages, no binary downloads;
// - pins the five packages whose lockfile versions the registry here lacks to the ones it has (@lichtblick/tsconfig,
//   rosbag2, rosbag2-web 1.0.0: ROS 2 .db3 support; flatbuffers_reflection 0.0.7: FlatBuffers schemas; microbot's
//   files use neither);
// - builds without the type check (ForkTsChecker) and without source maps: the bundle is the same code.
const fs = require("fs");
const path = require("path");
const dir = process.argv[2];
const rd = (f) => fs.readFileSync(path.join(dir, f), "utf8");
const wr = (f, s) => fs.writeFileSync(path.join(dir, f), s);
const drop = (n) => /^(electron|electron-builder|playwright|@playwright\/.*|storybook|@storybook\/.*|eslint.*|@eslint\/.*|jest.*|@types\/jest|babel-jest|@actions\/.*|@octokit\/.*|license-checker|@types\/license-checker|lint-staged|husky|depcheck|@biomejs\/biome|ts-unused-exports|@lichtblick\/eslint-plugin.*|@typescript-eslint\/.*|eslint-config-prettier|@testing-library\/.*|jest-canvas-mock|@lichtblick\/test-builders)$/.test(n);
const pin = { "@lichtblick/tsconfig": "1.0.0", "@lichtblick/rosbag2-web": "1.0.0", "@lichtblick/rosbag2": "1.0.0",
  "flatbuffers_reflection": "0.0.7" };
const skip = new Set(["suite-desktop", "eslint-plugin-suite"]);
const workspaces = ["packages/@types/*", "web",
  ...fs.readdirSync(path.join(dir, "packages")).filter((d) => !d.startsWith("@") && !skip.has(d)).map((d) => `packages/${d}`)];
const manifests = ["package.json", "web/package.json", ...workspaces.filter((w) => !w.includes("*") && w !== "web").map((w) => `${w}/package.json`)];
for (const f of manifests) {
  const p = JSON.parse(rd(f));
  for (const k of ["dependencies", "devDependencies"]) {
    for (const n of Object.keys(p[k] ?? {})) { if (drop(n)) delete p[k][n]; else if (pin[n]) p[k][n] = pin[n]; }
  }
  if (p.workspaces) p.workspaces.packages = workspaces;
  if (p.scripts) delete p.scripts.prepare;
  if (p.resolutions) Object.assign(p.resolutions, pin);
  wr(f, JSON.stringify(p, null, 2) + "\n");
}
const edit = (f, from, to) => { const s = rd(f); if (!s.includes(from)) { if (s.includes(to)) return; throw new Error(`${f}: no ${from}`); } wr(f, s.replace(from, to)); };
const wp = "packages/suite-base/webpack.ts";
const s = rd(wp), i = s.indexOf("      new ForkTsCheckerWebpackPlugin({");
if (i >= 0) { const end = "        },\n      }),\n"; const k = s.indexOf(end, i) + end.length; wr(wp, s.slice(0, i) + s.slice(k)); }
edit("web/webpack.config.ts", 'prodSourceMap: "source-map"', "prodSourceMap: false");
edit("tsconfig.json", '"noEmit": true\n', '"noEmit": true,\n    "rootDir": "."\n');  // TypeScript 6 asks for it (ts-node)
