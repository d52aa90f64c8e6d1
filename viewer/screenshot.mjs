// Screenshots of the viewer in Debian's Chromium, driven by playwright-core (no browser download).
//   node screenshot.mjs URL OUT.png [URL OUT.png ...]
// Prints one JSON line per shot ({"out", "info"} or {"out", "error"}); exits 1 on any failure.
import { chromium } from "playwright-core";

const pairs = process.argv.slice(2);
if (pairs.length < 2 || pairs.length % 2) {
  console.error("usage: node screenshot.mjs URL OUT.png [URL OUT.png ...]");
  process.exit(2);
}
const browser = await chromium.launch({
  executablePath: process.env.PRT_CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
  // launch() starts Chromium on a fresh, empty profile of its own (Playwright refuses --user-data-dir)
});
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
      await page.locator("canvas").screenshot({ path: out, omitBackground: true });
      console.log(JSON.stringify({ out, info: await page.evaluate(() => window.prtInfo), logs }));
    }
    await page.close();
  }
} finally {
  await browser.close();
}
process.exit(failed ? 1 : 0);
