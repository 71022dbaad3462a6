// Opens the demo page in headless Chromium (Debian's /usr/bin/chromium, never a downloaded
// browser) through playwright-core, with the page served by ../serve.mjs. Every console
// message, page error, failed request and HTTP error response is collected, so that tests can
// require a clean page.
import { existsSync } from 'node:fs';
import { chromium } from 'playwright-core';
import { ROOT, startServer } from '../serve.mjs';

export const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';

export function checkPackage() {
  const pkg = new URL('../www/pkg/macaw_web_bg.wasm', import.meta.url);
  if (!existsSync(pkg)) {
    throw new Error('web/www/pkg is missing: build it with scripts/web-build.sh (or scripts/web-serve.sh)');
  }
  return pkg;
}

// Opens the page with `query` and calls `fn(page, info)`; info.console (every console message
// and page error, as 'type: text'), info.failed (failed requests and responses >= 400, as
// 'METHOD url: why'), info.foreign (every request to anything but the local server: the page
// must work offline) and info.url. Returns what fn returns. With `webgpu`, Chromium offers
// WebGPU on its software adapter (SwiftShader); without it the page sees navigator.gpu but
// gets no adapter.
export async function withPage(query, fn, { webgpu = false } = {}) {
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
    const info = { console: [], failed: [], foreign: [], browserVersion: browser.version() };
    const origin = `http://127.0.0.1:${server.address().port}/`;
    page.on('request', (r) => {
      const url = r.url();
      if (!url.startsWith(origin) && !url.startsWith('data:') && !url.startsWith('blob:')) info.foreign.push(url);
    });
    page.on('console', (m) => info.console.push(`${m.type()}: ${m.text()}`));
    page.on('pageerror', (e) => info.console.push(`pageerror: ${e.message}`));
    // Chromium ends every HEAD request (the page's "is this file there?") with
    // net::ERR_ABORTED after its response has come: such a HEAD with a response is no failure.
    const responded = new WeakSet();
    page.on('requestfailed', (r) => {
      const why = r.failure()?.errorText;
      if (r.method() === 'HEAD' && why === 'net::ERR_ABORTED' && responded.has(r)) return;
      info.failed.push(`${r.method()} ${r.url()}: ${why}`);
    });
    page.on('response', (r) => {
      responded.add(r.request());
      if (r.status() >= 400) info.failed.push(`${r.request().method()} ${r.url()}: HTTP ${r.status()}`);
    });
    info.url = `http://127.0.0.1:${server.address().port}/web/www/${query ? '?' + query : ''}`;
    info.t0 = Date.now();
    await page.goto(info.url);
    return await fn(page, info);
  } finally {
    await browser.close();
    server.close();
  }
}

// Runs the page with the given query, waits for it to finish, returns its results
// (window.macaw) with the console, failed requests and the two logs. With
// `evaluate: [fn, arg]`, also runs fn(arg) in the page afterwards (results.evaluated).
export async function runPage(query, { screenshot, evaluate, webgpu = false, timeoutMs = 300_000 } = {}) {
  return withPage(query, async (page, info) => {
    await page.waitForFunction(() => window.macaw && window.macaw.done, null, { timeout: timeoutMs });
    const results = await page.evaluate(() => window.macaw);
    results.pageMs = Date.now() - info.t0;
    results.browserVersion = info.browserVersion;
    results.console = info.console;
    results.failed = info.failed;
    results.foreign = info.foreign;
    results.log = (await page.textContent('#log')) + (await page.textContent('#cheetah-log'));
    if (evaluate) results.evaluated = await page.evaluate(evaluate[0], evaluate[1]);
    if (screenshot) await page.screenshot({ path: screenshot, fullPage: true });
    return results;
  }, { webgpu });
}

export { ROOT };
