// The benchmark (folded "Benchmark and log", and auto=1&bench=1 for scripts/web-bench.sh):
// adaptation (one value + one policy step on 256 transitions) and acting at Cheetah sizes with
// the standard configuration: the trained Cheetah-Vel model and a test task's exported batch
// when they are there, otherwise a random model of the same configuration and random data
// (the cost is the same). runs= of the query: adaptations timed (default 20).
import { MacawPolicy } from './pkg/macaw_web.js';
import * as cheetahEnv from './cheetah.js';
import { backendInUse, newGpuAdapter, webgpuName } from './backend.js';
import { batchTasksOf, batchUrlOf, modelUrlOf } from './families.js';
import { exists, fetchBytes, log, params, results } from './page.js';

export async function bench() {
  const runs = Number(params.get('runs') ?? 20);
  const tasks = await batchTasksOf('cheetah-vel');
  const modelUrl = modelUrlOf('cheetah-vel');
  let q;
  let source;
  let adaptOnce;
  let fetchMs = NaN;
  let initMs = NaN;
  let bytes;
  if (tasks.length && (await exists(modelUrl))) {
    const t0 = performance.now();
    bytes = await fetchBytes(modelUrl);
    fetchMs = performance.now() - t0;
    const task = tasks.includes(15) ? 15 : tasks[0];
    const batch = await fetchBytes(batchUrlOf('cheetah-vel', task));
    q = new MacawPolicy(bytes);
    source = `${modelUrl}, batch of task ${task}`;
    adaptOnce = (t) => t.adaptBatchFile(batch, 0);
  } else {
    const t0 = performance.now();
    const { OBS_DIM: obsDim, ACT_DIM: actDim } = cheetahEnv;
    const p = MacawPolicy.randomInit('cheetah-vel', obsDim, actDim, 0, undefined);
    initMs = performance.now() - t0;
    bytes = p.toBytes();
    p.free();
    q = new MacawPolicy(bytes);
    source = 'random model of the standard configuration, random data';
    const rand = (n, scale = 1, shift = 0) => Float32Array.from({ length: n }, () => shift + scale * (Math.random() * 2 - 1));
    const n = 256;
    const batch = [rand(n * obsDim), rand(n * actDim), rand(n, 10), rand(n * obsDim), rand(n, 0.5, 0.5)];
    adaptOnce = (t) => t.adapt(...batch);
  }
  const loadMs = q.loadMs;
  const times = [];
  for (let i = 0; i < runs + 2; i++) times.push(adaptOnce(q));
  const sorted = times.slice(2).sort((a, b) => a - b); // two warm-up runs
  // With WebGPU chosen (and working): the same adaptations on the GPU, read-back included.
  let gpu = null;
  if ((await backendInUse()) === 'webgpu') {
    const t1 = performance.now();
    const g = newGpuAdapter(q);
    const uploadMs = performance.now() - t1;
    const gt = [];
    for (let i = 0; i < runs + 2; i++) {
      const a = await adaptOnce(g);
      gt.push(a.adaptMs);
      a.free();
    }
    g.free();
    const gs = gt.slice(2).sort((a, b) => a - b);
    gpu = {
      adapter: webgpuName, uploadMs, firstAdaptMs: gt[0],
      adaptMedianMs: gs[gs.length >> 1], adaptMinMs: gs[0], adaptMaxMs: gs[gs.length - 1],
    };
  }
  const obs = new Float32Array(cheetahEnv.OBS_DIM).map((_, i) => Math.sin(i));
  q.benchAct(obs, 1000);
  const actUs = [];
  for (let i = 0; i < 5; i++) actUs.push(q.benchAct(obs, 5000));
  actUs.sort((a, b) => a - b);
  q.free();
  const r = {
    source, modelBytes: bytes.length, fetchMs, initMs, loadMs, firstAdaptMs: times[0],
    adaptMedianMs: sorted[sorted.length >> 1], adaptMinMs: sorted[0], adaptMaxMs: sorted[sorted.length - 1],
    actMedianUs: actUs[2], runs, gpu,
  };
  results.bench = r;
  log(`benchmark, Cheetah sizes (obs ${cheetahEnv.OBS_DIM}, act ${cheetahEnv.ACT_DIM}), standard configuration: ${source}\n` +
    `  model ${(r.modelBytes / 1048576).toFixed(1)} MiB, load ${r.loadMs.toFixed(1)} ms` +
    (Number.isFinite(fetchMs) ? ` (fetched in ${fetchMs.toFixed(1)} ms)` : '') + '\n' +
    `  adaptation median ${r.adaptMedianMs.toFixed(2)} ms (min ${r.adaptMinMs.toFixed(2)}, max ${r.adaptMaxMs.toFixed(2)}, ` +
    `${runs} runs; first ${r.firstAdaptMs.toFixed(2)})\n` +
    `  act median ${r.actMedianUs.toFixed(2)} us` +
    (gpu ? `\n  WebGPU (${gpu.adapter}): adaptation median ${gpu.adaptMedianMs.toFixed(2)} ms ` +
      `(min ${gpu.adaptMinMs.toFixed(2)}, max ${gpu.adaptMaxMs.toFixed(2)}; first ${gpu.firstAdaptMs.toFixed(1)}; ` +
      `model to the GPU ${gpu.uploadMs.toFixed(1)} ms)` : ''));
}
