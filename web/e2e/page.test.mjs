// End-to-end: the demo page in headless Chromium loads the wasm package and a model,
// adapts on a batch file, rolls out, runs the Cheetah-size benchmark, and leaves a
// screenshot in web/test-results/page.png; the Cheetah-Vel part (mujoco-js, three.js)
// records episodes, adapts on them, rolls out and leaves web/test-results/cheetah.png. Run: `npm --prefix web run test:e2e`
// (after `wasm-pack build --target web --release --out-dir www/pkg web`).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { mkdirSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { runPage } from './browser.mjs';

const OUT = fileURLToPath(new URL('../test-results/', import.meta.url));

test('page loads a model, adapts, rolls out and benchmarks', async () => {
  mkdirSync(OUT, { recursive: true });
  const r = await runPage('auto=1&bench=1&runs=5', { screenshot: OUT + 'page.png' });
  assert.deepEqual(r.errors, [], `page errors; log:\n${r.log}\nconsole:\n${r.console.join('\n')}`);
  assert.ok(r.model && r.model.obsDim > 0 && r.model.actDim > 0, 'model info');
  assert.ok(Number.isFinite(r.adaptMs) && r.adaptMs >= 0, 'adaptation time');
  if (r.model.envId === 'point-goal') {
    assert.ok(Number.isFinite(r.rollout.ret) && Number.isFinite(r.rollout.metaRet), 'returns');
  } else {
    assert.equal(r.action.length, r.model.actDim);
  }
  assert.ok(r.bench && r.bench.adaptMedianMs > 0 && r.bench.actMedianUs > 0, 'benchmark ran');
  console.log(JSON.stringify({ model: r.model, adaptMs: r.adaptMs, rollout: r.rollout, bench: r.bench }));
});

test('page reports a corrupt model as an error, without breaking', async () => {
  // A batch file is a safetensors file without MACAW metadata: not a model.
  const r = await runPage('auto=1&model=web/tests/fixtures/quick.batch.safetensors');
  assert.equal(r.errors.length, 1, r.log);
  assert.match(r.errors[0], /cannot load model/);
});

test('Cheetah-Vel in MuJoCo: record, adapt, roll out', async () => {
  mkdirSync(OUT, { recursive: true });
  const r = await runPage('auto=1&mujoco=1&cheetahTask=15', { screenshot: OUT + 'cheetah.png' });
  assert.deepEqual(r.errors, [], `page errors; log:\n${r.log}\nconsole:\n${r.console.join('\n')}`);
  const c = r.cheetah;
  assert.ok(c, 'cheetah results');
  assert.equal(c.task, 15);
  assert.equal(c.transitions, 256);
  assert.ok(Number.isFinite(c.ret) && Number.isFinite(c.metaRet), 'returns');
  assert.ok(Number.isFinite(c.adaptMs) && c.adaptMs > 0, 'adaptation time');
  console.log(JSON.stringify({ setup: r.cheetahSetup, cheetah: c }));
});
