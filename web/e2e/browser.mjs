// Opens the demo page in headless Chromium (Debian's /usr/bin/chromium, never a downloaded
// browser) through playwright-core, with the page served by ../serve.mjs.
import { existsSync } from 'node:fs';
import { chromium } from 'playwright-core';
import { ROOT, startServer } from '../serve.mjs';

export const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';

export function checkPackage() {
  const pkg = new URL('../www/pkg/macaw_web_bg.wasm', import.meta.url);
  if (!existsSync(pkg)) {
    throw new Error(
      'web/www/pkg is missing: build it with ' +
        '`wasm-pack build --target web --release --out-dir www/pkg web` (or scripts/web-serve.sh)',
    );
  }
  return pkg;
}

// Runs the page with the given query, waits for it to finish, returns its results. With
// `evaluate: [fn, arg]`, also runs fn(arg) in the page afterwards (results.evaluated). With
// `webgpu`, Chromium offers WebGPU on its software adapter (SwiftShader); without it the page
// sees navigator.gpu but gets no adapter.
export async function runPage(query, { screenshot, evaluate, webgpu = false, timeoutMs = 180_000 } = {}) {
  checkPackage();
  const server = await startServer(0);
  const browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: true,
    // No GPU here: WebGL (three.js) runs on SwiftShader.
    args: [
      '--no-sandbox',
      '--disable-gpu',
      '--disable-background-networking',
      '--use-angle=swiftshader',
      '--enable-unsafe-swiftshader',
      ...(webgpu ? ['--enable-unsafe-webgpu'] : []),
    ],
  });
  try {
    const page = await browser.newPage({ viewport: { width: 1100, height: 900 } });
    const console_ = [];
    page.on('console', (m) => console_.push(`${m.type()}: ${m.text()}`));
    page.on('pageerror', (e) => console_.push(`pageerror: ${e.message}`));
    const url = `http://127.0.0.1:${server.address().port}/web/www/?${query}`;
    const t0 = Date.now();
    await page.goto(url);
    await page.waitForFunction(() => window.macaw && window.macaw.done, null, { timeout: timeoutMs });
    const results = await page.evaluate(() => window.macaw);
    results.pageMs = Date.now() - t0;
    results.browserVersion = browser.version();
    results.console = console_;
    results.log = (await page.textContent('#log')) + (await page.textContent('#cheetah-log'));
    if (evaluate) results.evaluated = await page.evaluate(evaluate[0], evaluate[1]);
    if (screenshot) await page.screenshot({ path: screenshot, fullPage: true });
    return results;
  } finally {
    await browser.close();
    server.close();
  }
}

export { ROOT };
