// The demo page: loads the macaw-web wasm package, a model file and a batch file (URLs
// relative to the repository root, by default under models/), adapts, acts and rolls out.
// Query parameters: model=, batch=, task=, steps=, auto=1 (load, adapt, roll out and
// benchmark without clicks), bench=1 (with auto: also the Cheetah-size benchmark),
// mujoco=1 (with auto: also the Cheetah-Vel part), cheetah= (its model URL),
// cheetahTask= (its goal, 0-39), goal= (the point-goal task of the fallback model).
// Results are collected in `window.macaw` for the end-to-end test.
import init, { MacawPolicy } from './pkg/macaw_web.js';
import { pointGoalRollout, drawPointGoal } from './point_goal.js';

const ROOT = new URL('../../', import.meta.url);
// What the exporter writes for the Cheetah demo; until a trained model is there the page
// falls back to the test fixture (point-robot goals, quick-start network).
const DEFAULTS = {
  model: 'models/cheetah-vel.model.safetensors',
  batch: 'models/cheetah-vel.batch.safetensors',
};
const FALLBACK = {
  model: 'web/tests/fixtures/quick.model.safetensors',
  batch: 'web/tests/fixtures/quick.batch.safetensors',
  goalTask: 2, // the fixture's batch comes from point-goal task 2 of 40
};

const params = new URLSearchParams(location.search);
const $ = (id) => document.getElementById(id);
const results = { errors: [] };
window.macaw = results;

function log(line) {
  $('log').textContent += line + '\n';
}
function fail(e) {
  const msg = e instanceof Error ? e.message : String(e);
  results.errors.push(msg);
  const el = document.createElement('div');
  el.className = 'error';
  el.textContent = 'error: ' + msg;
  $('log').appendChild(el);
}
async function fetchBytes(path) {
  const res = await fetch(new URL(path, ROOT));
  if (!res.ok) throw new Error(`${path}: HTTP ${res.status}`);
  return new Uint8Array(await res.arrayBuffer());
}
async function exists(path) {
  try {
    return (await fetch(new URL(path, ROOT), { method: 'HEAD' })).ok;
  } catch {
    return false;
  }
}

let policy = null;
let metaPolicy = null; // the same model, never adapted: the baseline of the rollout
let usingFallback = false;

async function loadModel() {
  let modelUrl = $('model-url').value.trim();
  if (!params.has('model') && modelUrl === DEFAULTS.model && !(await exists(modelUrl))) {
    log(`${DEFAULTS.model} is not there yet; using the test fixture (point-robot goals)`);
    modelUrl = FALLBACK.model;
    $('model-url').value = modelUrl;
    $('batch-url').value = FALLBACK.batch;
  }
  usingFallback = modelUrl === FALLBACK.model;
  const t0 = performance.now();
  const bytes = await fetchBytes(modelUrl);
  const fetchMs = performance.now() - t0;
  policy?.free();
  metaPolicy?.free();
  policy = new MacawPolicy(bytes);
  metaPolicy = new MacawPolicy(bytes);
  const info = JSON.parse(policy.infoJson());
  $('info').textContent =
    `env ${policy.envId}, obs ${policy.obsDim}, act ${policy.actDim}, ` +
    `inner steps ${policy.innerSteps}, adaptation batch ${policy.batchSize}, ` +
    `meta-training steps ${policy.trainSteps}\n` +
    `model file ${(bytes.length / 1024).toFixed(0)} KiB, fetched in ${fetchMs.toFixed(1)} ms, ` +
    `loaded in ${policy.loadMs.toFixed(1)} ms\n` +
    `hidden ${JSON.stringify(info.config.net.hidden)}, layers ${info.config.net.layer_kind}, ` +
    `latent ${info.config.net.latent_dim}`;
  results.model = {
    url: modelUrl, envId: policy.envId, obsDim: policy.obsDim, actDim: policy.actDim,
    bytes: bytes.length, fetchMs, loadMs: policy.loadMs,
  };
  for (const id of ['adapt', 'reset', 'rollout']) $(id).disabled = false;
}

async function adapt() {
  const steps = $('steps').value.trim();
  if (steps !== '') policy.setInnerSteps(Number(steps));
  const bytes = await fetchBytes($('batch-url').value.trim());
  const ms = policy.adaptBatchFile(bytes, Number($('task').value || 0));
  log(`adapted (${policy.innerSteps} value + ${policy.innerSteps} policy step(s)) in ${ms.toFixed(2)} ms`);
  results.adaptMs = ms;
}

function rollout() {
  if (policy.envId === 'point-goal') {
    const task = Number(params.get('goal') ?? FALLBACK.goalTask);
    report(pointGoalRollout(policy, task), pointGoalRollout(metaPolicy, task), task);
    return;
  }
  // Other environments: act on zero observations (the MuJoCo view needs a trained model).
  const obs = new Float32Array(policy.obsDim);
  const act = policy.act(obs);
  log(`action for a zero observation: [${Array.from(act, (v) => v.toFixed(3)).join(', ')}]`);
  results.action = Array.from(act);
}

function report(run, meta, task) {
  drawPointGoal($('view'), task, [
    { path: meta.path, color: '#999', label: `meta-policy ${meta.ret.toFixed(1)}` },
    { path: run.path, color: '#1565c0', label: `current policy ${run.ret.toFixed(1)}` },
  ]);
  log(`point-goal task ${task}: return ${run.ret.toFixed(2)} (current), ${meta.ret.toFixed(2)} (meta-policy)`);
  results.rollout = { task, ret: run.ret, metaRet: meta.ret };
}

// Cheetah sizes (obs 20, act 6), standard configuration, random weights: the adaptation
// (one value + one policy step on 256 transitions) and acting costs of a real model.
async function bench() {
  const runs = Number(params.get('runs') ?? 20);
  const t0 = performance.now();
  const p = MacawPolicy.randomInit('cheetah-vel', 20, 6, 0, undefined);
  const initMs = performance.now() - t0;
  const bytes = p.toBytes();
  const t1 = performance.now();
  const q = new MacawPolicy(bytes);
  const loadMs = performance.now() - t1;
  p.free();
  const rand = (n, scale = 1, shift = 0) => Float32Array.from({ length: n }, () => shift + scale * (Math.random() * 2 - 1));
  const n = 256;
  const batch = [rand(n * 20), rand(n * 6), rand(n, 10), rand(n * 20), rand(n, 0.5, 0.5)];
  const times = [];
  for (let i = 0; i < runs + 2; i++) times.push(q.adapt(...batch));
  const sorted = times.slice(2).sort((a, b) => a - b); // two warm-up runs
  const obs = rand(20);
  q.benchAct(obs, 1000);
  const actUs = [];
  for (let i = 0; i < 5; i++) actUs.push(q.benchAct(obs, 5000));
  actUs.sort((a, b) => a - b);
  q.free();
  const r = {
    modelBytes: bytes.length, initMs, loadMs,
    adaptMedianMs: sorted[sorted.length >> 1], adaptMinMs: sorted[0], adaptMaxMs: sorted[sorted.length - 1],
    actMedianUs: actUs[2], runs,
  };
  results.bench = r;
  log(`benchmark, Cheetah sizes (obs 20, act 6), standard configuration, ${n} transitions:\n` +
    `  model ${(r.modelBytes / 1048576).toFixed(1)} MiB, load ${r.loadMs.toFixed(1)} ms\n` +
    `  adaptation median ${r.adaptMedianMs.toFixed(2)} ms (min ${r.adaptMinMs.toFixed(2)}, max ${r.adaptMaxMs.toFixed(2)}, ${runs} runs)\n` +
    `  act median ${r.actMedianUs.toFixed(2)} us`);
}

// --- Cheetah-Vel in MuJoCo (mujoco-js, three.js), loaded only when asked for ---
const CHEETAH = {
  model: 'models/cheetah-vel.model.safetensors',
  xml: 'models/mjcf/half_cheetah.xml',
  seed: 1,
  noise: 0.3, // exploration noise of the recorded episodes
};
let cheetah = null;

function clog(line) {
  $('cheetah-log').textContent += line + '\n';
}

async function setupCheetah() {
  if (cheetah) return cheetah;
  const t0 = performance.now();
  const [{ default: loadMujoco }, env, render, plots] = await Promise.all([
    import('mujoco-js'),
    import('./cheetah.js'),
    import('./render.js'),
    import('./plot.js'),
  ]);
  const mujoco = await loadMujoco();
  const xml = await (await fetch(new URL(CHEETAH.xml, ROOT))).text();
  const sim = new env.CheetahVel(mujoco, xml);
  const mujocoMs = performance.now() - t0;
  const url = params.get('cheetah') ?? CHEETAH.model;
  let bytes;
  let trained = false;
  if (await exists(url)) {
    bytes = await fetchBytes(url);
    trained = true;
  } else {
    const p = MacawPolicy.randomInit('cheetah-vel', env.OBS_DIM, env.ACT_DIM, 0, undefined);
    bytes = p.toBytes();
    p.free();
  }
  const policy = new MacawPolicy(bytes);
  const metaPolicy = new MacawPolicy(bytes);
  if (policy.obsDim !== env.OBS_DIM || policy.actDim !== env.ACT_DIM) {
    throw new Error(`${url} has sizes ${policy.obsDim}/${policy.actDim}, Cheetah-Vel needs 20/6`);
  }
  const view = render.createView($('cheetah-view'), sim.model, sim.torso);
  clog(`${mujoco.mj_versionString ? 'MuJoCo ' + mujoco.mj_versionString() : 'MuJoCo'} ` +
    `ready in ${mujocoMs.toFixed(0)} ms; model: ${trained ? url : 'random initialisation (untrained)'}` +
    (view ? '' : '; no WebGL here, plots only'));
  cheetah = { env, sim, view, plots, policy, metaPolicy, trained, mujocoMs };
  results.cheetahSetup = { mujocoMs, trained, webgl: Boolean(view) };
  return cheetah;
}

async function runCheetah(realtime) {
  const c = await setupCheetah();
  const task = Number($('cheetah-task').value);
  const goal = c.env.goalVelocity(task);
  c.sim.task = task;
  const steps = Math.max(1, Math.round(c.policy.batchSize / 2));
  const rec = c.env.collect(c.sim, c.metaPolicy, {
    episodes: 2, steps, noise: CHEETAH.noise, random: c.env.rng(CHEETAH.seed),
  });
  const ms = c.policy.adaptEpisodes(rec.obs, rec.actions, rec.rewards, rec.lastObs, rec.lengths, rec.terminated);
  const record = (policy) => {
    const qpos = [];
    const r = c.env.rollout(c.sim, policy, {
      random: c.env.rng(CHEETAH.seed + 1),
      onStep: (sim) => qpos.push(Float64Array.from(sim.data.qpos)),
    });
    return { ...r, qpos };
  };
  const t0 = performance.now();
  const meta = record(c.metaPolicy);
  const adapted = record(c.policy);
  const rolloutMs = (performance.now() - t0) / 2;
  const mean = (v) => v.reduce((a, b) => a + b, 0) / v.length;
  clog(`goal ${goal.toFixed(3)} m/s: adapted on ${2 * steps} recorded steps in ${ms.toFixed(2)} ms; ` +
    `return ${adapted.ret.toFixed(1)} adapted, ${meta.ret.toFixed(1)} meta-policy ` +
    `(mean v_x ${mean(adapted.vx).toFixed(2)} / ${mean(meta.vx).toFixed(2)}); ` +
    `one ${c.env.EPISODE_LEN}-step rollout took ${rolloutMs.toFixed(0)} ms`);
  results.cheetah = {
    task, goal, adaptMs: ms, transitions: 2 * steps, ret: adapted.ret, metaRet: meta.ret,
    meanVx: mean(adapted.vx), metaMeanVx: mean(meta.vx), rolloutMs,
  };
  // Replay the adapted episode in the view, with the velocity plot growing along.
  const n = adapted.qpos.length;
  const frame = (t) => {
    c.sim.data.qpos.set(adapted.qpos[t]);
    c.sim.mj.mj_forward(c.sim.model, c.sim.data);
    c.view?.draw(c.sim.data);
    c.plots.plot($('cheetah-plot'), {
      series: [
        { y: meta.vx.slice(0, t + 1), color: '#999', label: 'v_x meta-policy' },
        { y: adapted.vx.slice(0, t + 1), color: '#1565c0', label: 'v_x adapted' },
      ],
      hlines: [{ y: goal, color: '#c62828' }],
      yLabel: 'forward velocity (m/s) per step; dashed: goal',
      xMax: n,
    });
  };
  if (realtime) {
    const dt = c.sim.dt * 1000;
    for (let t = 0; t < n; t++) {
      frame(t);
      await new Promise((ok) => setTimeout(ok, dt));
    }
  } else {
    frame(n - 1);
  }
}

function guard(f) {
  return async () => {
    try {
      await f();
    } catch (e) {
      fail(e);
    }
  };
}

async function main() {
  $('model-url').value = params.get('model') ?? DEFAULTS.model;
  $('batch-url').value = params.get('batch') ?? DEFAULTS.batch;
  if (params.has('task')) $('task').value = params.get('task');
  if (params.has('steps')) $('steps').value = params.get('steps');
  const t0 = performance.now();
  await init();
  results.wasmInitMs = performance.now() - t0;
  $('info').textContent = `wasm package ready in ${results.wasmInitMs.toFixed(1)} ms; press Load`;
  $('load').onclick = guard(loadModel);
  $('adapt').onclick = guard(adapt);
  $('reset').onclick = guard(() => {
    policy.reset();
    log('back to the meta-policy');
  });
  $('rollout').onclick = guard(rollout);
  $('bench').onclick = guard(bench);
  const showGoal = () => {
    $('cheetah-goal').textContent = `goal ${(0.075 * (Number($('cheetah-task').value) + 1)).toFixed(3)} m/s`;
  };
  if (params.has('cheetahTask')) $('cheetah-task').value = params.get('cheetahTask');
  $('cheetah-task').oninput = showGoal;
  showGoal();
  $('cheetah-run').onclick = guard(() => runCheetah($('cheetah-realtime').checked));
  if (params.get('auto') === '1') {
    await guard(async () => {
      await loadModel();
      await adapt();
      await rollout();
      if (params.get('bench') === '1') await bench();
      if (params.get('mujoco') === '1') await runCheetah(false);
    })();
  }
  results.done = true;
}

main().catch((e) => {
  fail(e);
  results.done = true;
});
