// node shot.mjs URL OUTPREFIX FRACTION...: open the viewer at URL; for each fraction of the timeline seek there
// (press and release on the scrubber) and screenshot OUTPREFIX-<fraction>.png; print the viewer's warnings and
// errors and the time the player shows. A "+N" in place of a fraction seeks nothing: it waits until N s after the
// page opened and screenshots OUTPREFIX-<N>s.png (a live connection). After each screenshot it prints the lines of
// the page's text that tell of a problem (alerts such as "High frequency topics", "Missing transform", errors).
import puppeteer from "puppeteer-core";
const [url, out, ...fractions] = process.argv.slice(2);
const browser = await puppeteer.launch({ executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium", headless: "new",
  args: ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"] });
const page = await browser.newPage();
await page.setViewport({ width: 1920, height: 1080 });
const logs = [];
page.on("console", (m) => { if (["warn", "error"].includes(m.type())) logs.push(`${m.type()}: ${m.text()}`); });
page.on("pageerror", (e) => logs.push(`pageerror: ${e.message}`));
await page.goto(url, { waitUntil: "load", timeout: 120000 });
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const t0 = Date.now();
const problems = () => page.evaluate(() => document.body.innerText.split("\n")
  .filter((l) => /high frequency|missing transform|error|fail|not found|disconnect|unsupported|no data source/i.test(l))
  .map((l) => l.trim().slice(0, 300)));
const seen = new Set();
const report = async (tag) => { for (const l of await problems()) if (!seen.has(l)) { seen.add(l); logs.push(`${tag} page text: ${l}`); } };
for (let i = 0; i < 120 && fractions.some((f) => !f.startsWith("+")); i++) {  // until the scrubber is enabled (the file is open)
  const disabled = await page.evaluate(() => document.querySelector('[class*="Slider-root"]')?.className.includes("Disabled") ?? true);
  if (!disabled) break;
  await sleep(500);
}
await sleep(3000);
for (const f of fractions) {
  if (f.startsWith("+")) {
    await sleep(Math.max(0, t0 + 1000 * +f.slice(1) - Date.now()));
    await page.screenshot({ path: `${out}-${f.slice(1)}s.png` });
    await report(`at ${f.slice(1)} s:`);
    continue;
  }
  const r = await page.evaluate(() => { const b = document.querySelector('[class*="Slider-rail"], [class*="MuiSlider-rail"]') ?? document.querySelector('[class*="Slider-root"]'); const q = b.getBoundingClientRect(); return { x: q.x, y: q.y, w: q.width, h: q.height }; });
  const x = r.x + r.w * +f, y = r.y + r.h / 2;
  await page.mouse.move(x, y);
  await page.mouse.down();
  await sleep(100);
  await page.mouse.up();
  await sleep(8000);
  await page.screenshot({ path: `${out}-${f}.png` });
  const shown = await page.evaluate(() => [...document.querySelectorAll("p, span, div")].map((e) => e.childElementCount === 0 ? e.textContent : "")
    .filter((t) => / (AM|PM) GMT$/.test(t ?? "")).slice(-1)[0]);
  logs.push(`seek ${f}: player at ${shown}`);
  await report(`seek ${f}:`);
}
if (process.env.SETTINGS) {  // open the 3D panel's settings: the frame list and any frame error
  await page.mouse.click(+process.env.SETTINGS.split(",")[0], +process.env.SETTINGS.split(",")[1]);
  await sleep(3000);
  await page.screenshot({ path: `${out}-settings.png` });
  const text = await page.evaluate(() => document.body.innerText);
  logs.push("settings text: " + text.replace(/\s+/g, " ").slice(0, 1500));
}
if (process.env.CLICK) {  // click elements by their text ("Alerts;Problems": a sidebar's tab), screenshot, print the text
  for (const [i, name] of process.env.CLICK.split(";").entries()) {
    const found = await page.evaluate((name) => {
      const els = [...document.querySelectorAll("button, [role=tab], a, span, p, div")].filter((e) => e.offsetParent !== null
        && e.childElementCount <= 2 && (e.innerText ?? "").trim().split("\n")[0].trim() === name);
      const el = els[0]; if (!el) return false; el.click(); return true;
    }, name);
    await sleep(2000);
    await page.screenshot({ path: `${out}-click${i}.png` });
    logs.push(`clicked ${name}: ${found ? "" : "not found; "}page text: ` + (await page.evaluate(() => document.body.innerText)).replace(/\s+/g, " ").slice(0, 2500));
  }
}
console.log([...new Set(logs.filter((l) => !/GPU stall|identical config|Failed to load resource/.test(l)))].join("\n"));
await browser.close();
