// Writes the README's picture of the demo page (docs/page-cheetah-dir.png): Cheetah-Dir on
// its backward task, adapted with one click, a few seconds into the two rollouts (the
// meta-policy left, the adapted policy right). Run from the repository root after
// scripts/web-build.sh (headless Chromium, as the page tests):
//   node web/e2e/screenshot.mjs [out.png]
import { withPage, ROOT } from './browser.mjs';

const out = process.argv[2] ?? `${ROOT}/docs/page-cheetah-dir.png`;
await withPage('family=cheetah-dir', async (page) => {
  await page.setViewportSize({ width: 1100, height: 860 });
  await page.waitForFunction(() => window.macaw?.landing?.family === 'cheetah-dir', null, { timeout: 300_000 });
  await page.click('#cheetah-run');
  await page.waitForFunction(() => window.macaw.adaptClicks === 1, null, { timeout: 300_000 });
  const frames = await page.evaluate(() => window.macaw.frames ?? 0);
  await page.waitForFunction((n) => window.macaw.frames > n + 60, frames, { timeout: 300_000 });
  await page.screenshot({ path: out });
});
console.log(`wrote ${out}`);
