// End-to-end: the demo page in headless Chromium.
// - The top part loads the wasm package and a model (the exported Cheetah-Vel model, or the
//   test fixture while there is none), adapts on a batch file, rolls out, runs the
//   Cheetah-size benchmark and leaves web/test-results/page.png.
// - The Cheetah-Vel part (mujoco-js, three.js) adapts the exported model on every test
//   task's exported batch (models/cheetah-vel/batches/task-<k>.safetensors), rolls out the
//   unadapted and the adapted policy in MuJoCo, requires the adapted return to beat the
//   unadapted one on average over the tasks, checks the page's adapted actions against the
//   native ones (tests/fixtures/cheetah-vel.expected.json, to 1e-4) and leaves
//   web/test-results/cheetah.png. MACAW_CHEETAH_DIR (relative to the repository root)
//   points it at another export folder.
// - The recorded-episodes path of the Cheetah-Vel part.
// - WebGPU (Chromium's software adapter): the same Cheetah-Vel run with adaptation on the GPU,
//   its adapted actions against the native ones (to 1e-4), the benchmark's GPU timings; and
//   the fallback to the CPU where the browser gives no adapter.
// Run: `(cd web && node --test e2e/)` after scripts/web-build.sh.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, mkdirSync, readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { ROOT, runPage } from './browser.mjs';

const OUT = fileURLToPath(new URL('../test-results/', import.meta.url));
const DIR = process.env.MACAW_CHEETAH_DIR ?? 'models/cheetah-vel';
const MODEL = `${DIR}/model.safetensors`;
const REFERENCE = 'web/tests/fixtures/cheetah-vel.expected.json';
const TOL = 1e-4;
// Rollouts per task (start seeds 2, 3, ...); the mean over tasks and rollouts is compared.
const ROLLOUTS = Number(process.env.MACAW_CHEETAH_ROLLOUTS ?? 3);

const errorsOf = (r) => `page errors; log:\n${r.log}\nconsole:\n${r.console.join('\n')}`;

test('page loads a model, adapts, rolls out and benchmarks', async () => {
  mkdirSync(OUT, { recursive: true });
  const r = await runPage('auto=1&bench=1&runs=5', { screenshot: OUT + 'page.png' });
  assert.deepEqual(r.errors, [], errorsOf(r));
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

// Runs in the page: the adapted and unadapted actions of the reference observations.
async function pageActions(ref) {
  const { MacawPolicy } = await import(new URL('./pkg/macaw_web.js', location.href).href);
  const get = async (path) => new Uint8Array(await (await fetch('/' + path)).arrayBuffer());
  const [model, batch] = [await get(ref.model), await get(ref.batch)];
  const p = new MacawPolicy(model);
  const act = () => ref.obs.map((o) => Array.from(p.act(Float32Array.from(o))));
  const meta = act();
  p.adaptBatchFile(batch, 0);
  const adapted = act();
  p.free();
  return { modelBytes: model.length, meta, adapted };
}

const largestDiff = (a, b) => Math.max(...a.flatMap((row, i) => row.map((v, j) => Math.abs(v - b[i][j]))));

test('Cheetah-Vel: adapted on the exported test-task batches beats unadapted in MuJoCo', async () => {
  assert.ok(existsSync(`${ROOT}/${MODEL}`), `${MODEL} is missing: export it with \`native meta-train\``);
  const ref = JSON.parse(readFileSync(`${ROOT}/${REFERENCE}`, 'utf8'));
  assert.equal(ref.model, MODEL, `${REFERENCE} was made for ${ref.model}`);
  mkdirSync(OUT, { recursive: true });
  const query = `auto=1&mujoco=1&cheetah=${MODEL}&cheetahBatches=${DIR}/batches` +
    `&cheetahTask=all&cheetahRollouts=${ROLLOUTS}`;
  const r = await runPage(query, { screenshot: OUT + 'cheetah.png', evaluate: [pageActions, ref] });
  assert.deepEqual(r.errors, [], errorsOf(r));

  // The page's adaptation equals the native one on the same model and batch.
  const e = r.evaluated;
  assert.equal(e.modelBytes, ref.modelBytes,
    `${REFERENCE} is stale: rerun \`cargo run --release -p macaw-web --example cheetah_reference\``);
  const metaDiff = largestDiff(e.meta, ref.meta);
  const adaptedDiff = largestDiff(e.adapted, ref.adapted);
  const moved = largestDiff(ref.meta, ref.adapted);
  assert.ok(metaDiff <= TOL, `unadapted actions differ from native by ${metaDiff}`);
  assert.ok(adaptedDiff <= TOL, `adapted actions differ from native by ${adaptedDiff}`);
  assert.ok(moved > 100 * TOL, `adaptation moves the reference actions by only ${moved}`);

  const c = r.cheetah;
  const s = r.cheetahSetup;
  assert.ok(s.trained && s.webgl, `trained model and WebGL: ${JSON.stringify(s)}`);
  if (DIR === 'models/cheetah-vel') assert.deepEqual(s.tasks, [2, 7, 15, 23, 26]);
  assert.deepEqual(c.runs.map((t) => t.task), s.tasks);
  for (const t of c.runs) {
    assert.equal(t.data, 'batch');
    assert.equal(t.transitions, 256);
    assert.ok(Number.isFinite(t.adaptMs) && t.adaptMs > 0, 'adaptation time');
    assert.ok(Number.isFinite(t.ret) && Number.isFinite(t.metaRet), 'returns');
  }
  const table = c.runs.map((t) => `  task ${String(t.task).padStart(2)} (goal ${t.goal.toFixed(3)}): ` +
    `adapted ${t.ret.toFixed(1)}, unadapted ${t.metaRet.toFixed(1)}, adaptation ${t.adaptMs.toFixed(1)} ms`).join('\n');
  console.log(`returns in the page, mean of ${ROLLOUTS} rollout(s) per task:\n${table}\n` +
    `  mean: adapted ${c.meanRet.toFixed(1)}, unadapted ${c.meanMetaRet.toFixed(1)}\n` +
    `wasm vs native actions: unadapted ${metaDiff.toExponential(2)}, adapted ${adaptedDiff.toExponential(2)} ` +
    `(adaptation moves them by ${moved.toFixed(3)})\n` +
    `model ${(s.modelBytes / 1048576).toFixed(1)} MiB: fetch ${s.fetchMs.toFixed(0)} ms, load ${s.loadMs.toFixed(1)} ms`);
  assert.ok(c.meanRet > c.meanMetaRet,
    `adapted mean return ${c.meanRet.toFixed(1)} does not beat unadapted ${c.meanMetaRet.toFixed(1)}:\n${table}`);
});

test('Cheetah-Vel: adapt on episodes recorded in the page', async () => {
  const r = await runPage(`auto=1&mujoco=1&cheetah=${MODEL}&cheetahTask=15&cheetahData=episodes`);
  assert.deepEqual(r.errors, [], errorsOf(r));
  const [t] = r.cheetah.runs;
  assert.equal(t.task, 15);
  assert.equal(t.data, 'episodes');
  assert.equal(t.transitions, 256);
  assert.ok(Number.isFinite(t.ret) && Number.isFinite(t.metaRet), 'returns');
  assert.ok(Number.isFinite(t.adaptMs) && t.adaptMs > 0, 'adaptation time');
});

// Runs in the page: the reference observations' actions after adaptation on the GPU.
async function pageGpuActions(ref) {
  const wasm = await import(new URL('./pkg/macaw_web.js', location.href).href);
  const get = async (path) => new Uint8Array(await (await fetch('/' + path)).arrayBuffer());
  const [model, batch] = [await get(ref.model), await get(ref.batch)];
  const adapter = await wasm.initWebGpu();
  const p = new wasm.MacawPolicy(model);
  const g = new wasm.GpuAdapter(p);
  const a = await g.adaptBatchFile(batch, 0);
  const adaptMs = p.useAdapted(a);
  const adapted = ref.obs.map((o) => Array.from(p.act(Float32Array.from(o))));
  // A batch of the wrong sizes rejects the promise with a message.
  let badBatch = null;
  try {
    await g.adapt(new Float32Array(3), new Float32Array(1), new Float32Array(1), new Float32Array(3), new Float32Array(1));
  } catch (e) {
    badBatch = e.message;
  }
  a.free();
  g.free();
  p.free();
  return { adapter, adaptMs, adapted, badBatch };
}

test('WebGPU: adaptation on the GPU in the page equals native and beats unadapted', async () => {
  const ref = JSON.parse(readFileSync(`${ROOT}/${REFERENCE}`, 'utf8'));
  mkdirSync(OUT, { recursive: true });
  const query = `auto=1&bench=1&runs=5&backend=webgpu&mujoco=1&cheetah=${MODEL}` +
    `&cheetahBatches=${DIR}/batches&cheetahTask=all`;
  const r = await runPage(query, { webgpu: true, screenshot: OUT + 'webgpu.png', evaluate: [pageGpuActions, ref] });
  assert.deepEqual(r.errors, [], errorsOf(r));
  assert.equal(r.webgpu.error, null, errorsOf(r));
  assert.ok(r.webgpu.adapter, 'a WebGPU adapter');
  assert.equal(r.adaptedOn, 'webgpu');
  for (const t of r.cheetah.runs) assert.equal(t.adaptedOn, 'webgpu', `task ${t.task}`);
  const c = r.cheetah;
  assert.ok(c.meanRet > c.meanMetaRet,
    `adapted on the GPU: mean return ${c.meanRet.toFixed(1)} does not beat unadapted ${c.meanMetaRet.toFixed(1)}`);
  const e = r.evaluated;
  const diff = largestDiff(e.adapted, ref.adapted);
  assert.ok(diff <= TOL, `actions adapted on the GPU differ from native by ${diff}`);
  assert.match(e.badBatch ?? '', /sizes|values/, 'a bad batch rejects the promise');
  const g = r.bench.gpu;
  assert.ok(g && g.adaptMedianMs > 0, 'GPU benchmark ran');
  console.log(`WebGPU (${e.adapter}): page adaptation ${e.adaptMs.toFixed(1)} ms; benchmark median ` +
    `${g.adaptMedianMs.toFixed(2)} ms (CPU ${r.bench.adaptMedianMs.toFixed(2)} ms); ` +
    `GPU vs native actions ${diff.toExponential(2)}; mean return adapted ${c.meanRet.toFixed(1)}, ` +
    `unadapted ${c.meanMetaRet.toFixed(1)}`);
});

test('WebGPU falls back to the CPU where the browser gives no adapter', async () => {
  const r = await runPage('auto=1&backend=webgpu');
  assert.deepEqual(r.errors, [], errorsOf(r));
  assert.equal(r.adaptedOn, 'cpu');
  assert.ok(r.webgpu && r.webgpu.error, 'the reason is reported');
  assert.match(r.log, /WebGPU is not available/);
});
