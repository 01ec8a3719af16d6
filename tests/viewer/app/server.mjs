// node server.mjs PORT DATA_DIR LAYOUT.json: serves the viewer app (Foxglove Studio's studio-base bundle from npm,
// React 17), DATA_DIR under /data/ with HTTP Range support (the viewer's remote-file source reads MCAP by ranges)
// and the layout as /layout.json (the app's only layout, id "microbot"). See README.md here. With APP=DIR it serves
// that built web app instead (Lichtblick's, tests/viewer/lichtblick/: DIR/index.html at /, which reads the layout
// from ?layoutUrl=/layout.json), cross-origin isolated as Lichtblick's own deployment is.
import { createServer } from "node:http";
import { createReadStream, statSync, existsSync } from "node:fs";
import { join, extname } from "node:path";
const [port, dataDir, layoutPath] = process.argv.slice(2);
const HERE = new URL(".", import.meta.url).pathname;
const MODULES = join(HERE, "..", "node_modules");
const SB = join(MODULES, "@foxglove/studio-base/assets/");
const TYPES = { ".js": "text/javascript", ".html": "text/html", ".wasm": "application/wasm", ".json": "application/json",
  ".png": "image/png", ".ttf": "font/ttf", ".mcap": "application/octet-stream", ".css": "text/css", ".svg": "image/svg+xml",
  ".woff2": "font/woff2", ".ico": "image/x-icon" };
const APP = process.env.APP;
function route(url) {
  const p = decodeURIComponent(url.split("?")[0]);
  if (APP && (p === "/" || p === "/index.html")) return join(APP, "index.html");
  if (p === "/" || p === "/index.html") return join(HERE, "index.html");
  if (p === "/react.js") return join(MODULES, "react/umd/react.production.min.js");
  if (p === "/react-dom.js") return join(MODULES, "react-dom/umd/react-dom.production.min.js");
  if (p === "/layout.json") return layoutPath;
  if (p.startsWith("/data/")) return join(dataDir, p.slice(6));
  if (APP) return join(APP, p.slice(1));
  return join(SB, p.replace(/^\/(sb\/)?/, ""));
}
createServer((req, res) => {
  const file = route(req.url);
  if (!existsSync(file)) { res.writeHead(404); res.end(); return; }
  const size = statSync(file).size;
  const head = { "Content-Type": TYPES[extname(file)] ?? "application/octet-stream", "Accept-Ranges": "bytes",
    "Access-Control-Allow-Origin": "*", "Cache-Control": "no-store",
    ...(APP ? { "Cross-Origin-Opener-Policy": "same-origin", "Cross-Origin-Embedder-Policy": "credentialless" } : {}) };
  const m = /bytes=(\d+)-(\d*)/.exec(req.headers.range ?? "");
  if (m) {
    const start = +m[1], end = m[2] ? Math.min(+m[2], size - 1) : size - 1;
    res.writeHead(206, { ...head, "Content-Range": `bytes ${start}-${end}/${size}`, "Content-Length": end - start + 1 });
    if (req.method === "HEAD") { res.end(); return; }
    createReadStream(file, { start, end }).pipe(res);
  } else {
    res.writeHead(200, { ...head, "Content-Length": size });
    if (req.method === "HEAD") { res.end(); return; }
    createReadStream(file).pipe(res);
  }
}).listen(+port, "127.0.0.1");
