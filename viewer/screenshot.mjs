// Screenshots of the viewer in Debian's Chromium, driven by playwright-core (no browser download).
//   node screenshot.mjs URL OUT.png [URL OUT.png ...]
// A URL ending in #drag=DX,DY is first dragged with the left button from the light's place on the
// canvas by (DX, DY) pixels. Prints one JSON line per shot ({"out", "info", "light"} or
// {"out", "error"}, "light" the first light in Blender coordinates); exits 1 on any failure, 3 with
// one line on stderr when Chromium cannot start.
import { chromium } from "playwright-core";

const pairs = process.argv.slice(2);
if (pairs.length < 2 || pairs.length % 2) {
  console.error("usage: node screenshot.mjs URL OUT.png [URL OUT.png ...]");
  process.exit(2);
}
const executablePath = process.env.PRT_CHROMIUM || "/usr/bin/chromium";
let browser;
try {
  browser = await chromium.launch({
    executablePath,
    headless: true,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
    // launch() starts Chromium on a fresh, empty profile of its own (Playwright refuses --user-data-dir)
  });
} catch (error) {
  const first = String(error && error.message ? error.message : error).split("\n")[0];
  console.error(`screenshot.mjs: Chromium cannot start (${executablePath}): ${first}`);
  process.exit(3);
}
let failed = false;
try {
  for (let i = 0; i < pairs.length; i += 2) {
    const [url, out] = [pairs[i], pairs[i + 1]];
    const page = await browser.newPage();
    const logs = [];
    page.on("console", (m) => logs.push(m.text()));
    page.on("pageerror", (e) => logs.push(String(e)));
    await page.goto(url);
    await page.waitForFunction(() => window.prtReady || window.prtError, null, { timeout: 120000 });
    const error = await page.evaluate(() => window.prtError || null);
    if (error) {
      console.log(JSON.stringify({ out, error, logs }));
      failed = true;
    } else {
      const drag = /#drag=(-?[\d.]+),(-?[\d.]+)$/.exec(url);
      const before = await page.evaluate(() => window.prtLightPosition());
      if (drag) {
        const box = await page.locator("canvas").boundingBox();
        const [x, y] = await page.evaluate(() => window.prtLightOnCanvas());
        await page.mouse.move(box.x + x, box.y + y);
        await page.mouse.down();
        for (let k = 1; k <= 5; k++) {
          await page.mouse.move(box.x + x + (Number(drag[1]) * k) / 5, box.y + y + (Number(drag[2]) * k) / 5);
        }
        await page.mouse.up();
      }
      await page.locator("canvas").screenshot({ path: out, omitBackground: true });
      const light = await page.evaluate(() => window.prtLightPosition());
      console.log(JSON.stringify({ out, info: await page.evaluate(() => window.prtInfo), before, light, logs }));
    }
    await page.close();
  }
} finally {
  await browser.close();
}
process.exit(failed ? 1 : 0);
