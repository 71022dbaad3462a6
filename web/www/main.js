// The demo page. It opens onto Cheetah-Vel in MuJoCo (@mujoco/mujoco, three.js): the committed
// model's meta-policy runs at once on the chosen test task; "Adapt" adapts it on that task's
// exported batch and shows the unadapted and adapted returns side by side. The family picker
// offers every Cheetah family whose exported model is committed (models/<family>/: Cheetah-Vel,
// 5 test goal velocities; Cheetah-Dir, forward and backward). Folded below: more runs of the
// family (all tasks, episodes recorded in the page, where adaptation runs), your own model and
// batch files (file picker, drag and drop, or URLs relative to the repository root) and the
// benchmark.
// Query parameters: model=, batch=, task=, steps= (the model form; model and batch default to
// the family's model and one of its batches), auto=1 (no landing view: load, adapt and roll
// out the form's model without clicks), bench=1 (with auto: also the Cheetah-size benchmark,
// on the Cheetah-Vel model), mujoco=1 (with auto: also the Cheetah runs of the family), goal=
// (the point-goal task of a point-robot model). family=cheetah-vel|cheetah-dir (the family the
// page opens on, default cheetah-vel); for that family: cheetah= (model URL, default
// models/<family>/model.safetensors), cheetahBatches= (folder of task-<k>.safetensors, default
// models/<family>/batches), cheetahTask= (a task, or `all`: every task with a batch),
// cheetahData=batch|episodes (what to adapt on), cheetahRollouts= (rollouts per task;
// rollout i starts from native's reset state of seed i, see cheetah.js; default 1),
// backend=cpu|webgpu (where adaptation runs; WebGPU needs a package built with the `webgpu`
// feature and navigator.gpu, and falls back to the CPU where either is missing). Results are
// collected in `window.macaw` for the end-to-end test.
import { MacawPolicy } from './pkg/macaw_web.js';
import * as pointGoal from './point_goal.js';
import { pointGoalRollout, drawPointGoal } from './point_goal.js';
import * as cheetahEnv from './cheetah.js';
import { adaptOn, backendInUse, freePolicy, loadWasm, newGpuAdapter, setupBackendChoice, webgpuName } from './backend.js';
import { $, ROOT, clog, exists, fail, fetchBytes, fmt, guard, log, mean, params, results } from './page.js';

// --- The Cheetah families: the exported models and their per-task batches ---
// What `native meta-train` / `native export` writes for a family: models/<family>/model.safetensors
// and models/<family>/batches/task-<k>.safetensors for every test task (Cheetah-Dir: its two
// tasks, which are also its training tasks).
// Name, task count and test tasks come from cheetah.js (the counts from the core); the page adds
// where the files are and which task it opens on.
const family = (id, page) => ({
  name: cheetahEnv.FAMILIES[id].name,
  // From the core, once main() has initialised the wasm package.
  get tasks() { return cheetahEnv.FAMILIES[id].numTasks; },
  get testTasks() { return cheetahEnv.FAMILIES[id].testTasks; },
  model: `models/${id}/model.safetensors`,
  batches: `models/${id}/batches`,
  ...page,
});
const FAMILIES = {
  'cheetah-vel': family('cheetah-vel', {
    landingTask: 23, // the task the page opens on (where it has a batch)
    formTask: 15, // the model form's batch
  }),
  'cheetah-dir': family('cheetah-dir', {
    landingTask: 1, // backward: the meta-policy runs forward (web/README.md)
    formTask: 1,
  }),
};
const CHEETAH = {
  xml: 'models/mjcf/half_cheetah.xml',
  seed: 1,
  noise: 0.3, // exploration noise of the episodes recorded in the page
};
// The family of the query (family=), to which cheetah=, cheetahBatches= and cheetahTask= apply.
const URL_FAMILY = params.get('family') ?? 'cheetah-vel';
const BAD_FAMILY = FAMILIES[URL_FAMILY] ? null
  : `unknown family=${URL_FAMILY}: one of ${Object.keys(FAMILIES).join(', ')}`;
const START_FAMILY = BAD_FAMILY ? 'cheetah-vel' : URL_FAMILY;
const modelUrlOf = (f) => (f === URL_FAMILY ? params.get('cheetah') ?? FAMILIES[f].model : FAMILIES[f].model);
const batchDirOf = (f) => (f === URL_FAMILY ? params.get('cheetahBatches') ?? FAMILIES[f].batches : FAMILIES[f].batches);
const batchUrlOf = (f, task) => `${batchDirOf(f)}/task-${task}.safetensors`;

// What the model form loads by default: the family's model and one of its batches; until a
// trained model is there the page falls back to the test fixture (point-robot goals,
// quick-start network).
const DEFAULTS = {
  model: FAMILIES[START_FAMILY].model,
  batch: `${FAMILIES[START_FAMILY].batches}/task-${FAMILIES[START_FAMILY].formTask}.safetensors`,
};
const FALLBACK = {
  model: 'web/tests/fixtures/quick.model.safetensors',
  batch: 'web/tests/fixtures/quick.batch.safetensors',
  goalTask: 2, // the fixture's batch comes from point-goal task 2 of 40
};

let policy = null;
let metaPolicy = null; // the same model, never adapted: the baseline of the rollout
let usingFallback = false;

// The form's model: from its URL, or `file` ({ name, bytes }) from the file picker.
let batchFile = null; // { name, bytes } from the file picker, used instead of the batch URL

async function loadModel(file = null) {
  let modelUrl = file ? file.name : $('model-url').value.trim();
  if (!file && !params.has('model') && modelUrl === DEFAULTS.model && !(await exists(modelUrl))) {
    log(`${DEFAULTS.model} is not there yet; using the test fixture (point-robot goals)`);
    modelUrl = FALLBACK.model;
    $('model-url').value = modelUrl;
    $('batch-url').value = FALLBACK.batch;
  }
  usingFallback = modelUrl === FALLBACK.model;
  const t0 = performance.now();
  const bytes = file ? file.bytes : await fetchBytes(modelUrl);
  const fetchMs = performance.now() - t0;
  const fresh = new MacawPolicy(bytes); // throws for a bad model before the old one goes
  if (policy) freePolicy(policy);
  if (metaPolicy) freePolicy(metaPolicy);
  policy = fresh;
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
  const bytes = batchFile ? batchFile.bytes : await fetchBytes($('batch-url').value.trim());
  const task = Number($('task').value || 0);
  const { ms, where } = await adaptOn(policy, (t) => t.adaptBatchFile(bytes, task));
  log(`adapted (${policy.innerSteps} value + ${policy.innerSteps} policy step(s)) on the ` +
    `${where === 'cpu' ? 'CPU' : 'GPU (WebGPU)'} in ${ms.toFixed(2)} ms`);
  results.adaptMs = ms;
  results.adaptedOn = where;
}

function rollout() {
  if (policy.envId === 'point-goal') {
    const task = Number(params.get('goal') || $('goal').value || FALLBACK.goalTask);
    report(pointGoalRollout(policy, task), pointGoalRollout(metaPolicy, task), task);
    return;
  }
  // Other environments: act on zero observations; Cheetah models roll out in the MuJoCo part.
  const g = $('view').getContext('2d');
  g.clearRect(0, 0, $('view').width, $('view').height);
  g.fillStyle = '#555';
  g.font = '14px sans-serif';
  g.fillText(`${policy.envId}: no rollout here`, 16, 30);
  g.fillText('(Cheetah models: use the simulation above)', 16, 52);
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

// The tasks of family `f` that have an exported batch, found by HEAD requests (once per
// family): the test tasks of the standard split, or where none of them has one, all tasks.
const batchTasks = new Map();
function batchTasksOf(f) {
  const probe = async (ks) => (await Promise.all(ks.map(async (k) => ((await exists(batchUrlOf(f, k))) ? k : -1))))
    .filter((k) => k >= 0);
  if (!batchTasks.has(f)) {
    batchTasks.set(f, probe(FAMILIES[f].testTasks).then(async (found) =>
      found.length ? found : probe(Array.from({ length: FAMILIES[f].tasks }, (_, k) => k))));
  }
  return batchTasks.get(f);
}

// Transitions in a single-task batch file (the length of its `mc_return`), from the
// safetensors header; an Error naming `name` where the bytes are no such file (too short, no
// JSON header, no `mc_return` tensor).
function batchLength(bytes, name = 'the batch file') {
  const not = (why) => new Error(`${name} is not a batch file (${why}); a batch file is a task-<k>.safetensors ` +
    'that native meta-train exports next to the model');
  if (bytes.length < 8) throw not(`${bytes.length} bytes`);
  const n = Number(new DataView(bytes.buffer, bytes.byteOffset, 8).getBigUint64(0, true));
  if (n < 2 || 8 + n > bytes.length) throw not('no safetensors header');
  let header;
  try {
    header = JSON.parse(new TextDecoder().decode(bytes.subarray(8, 8 + n)));
  } catch {
    throw not('its safetensors header is not JSON');
  }
  const len = header?.mc_return?.shape?.[0];
  if (!Number.isInteger(len) || len < 1) throw not('no mc_return tensor');
  return len;
}

// Adaptation (one value + one policy step on 256 transitions) and acting at Cheetah sizes with
// the standard configuration: the trained Cheetah-Vel model and a test task's exported batch
// when they are there, otherwise a random model of the same configuration and random data
// (the cost is the same).
async function bench() {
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

// --- The Cheetah families in MuJoCo (@mujoco/mujoco, three.js) ---
let cheetah = null;
let cheetahSetup = null;

// MuJoCo, the scene, the start states and the committed model of the family the page opens on
// (or a random one where the export is missing); once.
function setupCheetah() {
  cheetahSetup ??= (async () => {
    const t0 = performance.now();
    const env = cheetahEnv;
    const [{ default: loadMujoco }, render, plots] = await Promise.all([
      import('@mujoco/mujoco'),
      import('./render.js'),
      import('./plot.js'),
    ]);
    const mujoco = await loadMujoco();
    const xml = await (await fetch(new URL(CHEETAH.xml, ROOT))).text();
    const sim = new env.HalfCheetah(mujoco, xml, env.FAMILIES[START_FAMILY]);
    const starts = (await (await fetch(new URL('start-states.json', import.meta.url))).json()).starts;
    const mujocoMs = performance.now() - t0;
    const view = render.createView($('cheetah-view'), sim.model, sim.torso, [{ ghost: true }, {}]);
    cheetah = {
      env, sim, view, plots, starts, mujocoMs, mujocoVersion: mujoco.mj_versionString(),
      policy: null, metaPolicy: null, trained: false, tasks: [], batchCache: new Map(), replay: 0,
      source: null, family: START_FAMILY, models: new Map(),
    };
    const m = await useFamily(cheetah, START_FAMILY);
    clog(`MuJoCo ${cheetah.mujocoVersion} ready in ${mujocoMs.toFixed(0)} ms` + (view ? '' : '; no WebGL here, plots only'));
    results.cheetahSetup = {
      mujocoMs, mujocoVersion: cheetah.mujocoVersion, trained: m.trained, webgl: Boolean(view), url: m.url,
      modelBytes: m.bytes.length, fetchMs: m.fetchMs, loadMs: cheetah.policy.loadMs,
      trainSteps: cheetah.policy.trainSteps, tasks: m.tasks, family: START_FAMILY,
    };
    return cheetah;
  })();
  return cheetahSetup;
}

// The family choice: every family whose model is there (HEAD requests), and the family of the
// query in any case (without its model it runs a random one, as before).
async function offerFamilies() {
  const there = await Promise.all(Object.keys(FAMILIES).map(async (f) =>
    (f === START_FAMILY || (await exists(modelUrlOf(f))) ? f : null)));
  const offered = there.filter(Boolean);
  $('family').replaceChildren(...offered.map((f) => {
    const o = document.createElement('option');
    o.value = f;
    o.textContent = FAMILIES[f].name;
    return o;
  }));
  $('family').value = START_FAMILY;
  results.families = offered;
}

// Makes family `f` the page's: its model (fetched once; a random one where it is missing), its
// reward in the simulation, its tasks in the picker and its texts. Returns the model's entry.
async function useFamily(c, f) {
  let m = c.models.get(f);
  if (!m) {
    const url = modelUrlOf(f);
    let bytes;
    let trained = false;
    let fetchMs = NaN;
    if (await exists(url)) {
      const t1 = performance.now();
      bytes = await fetchBytes(url);
      fetchMs = performance.now() - t1;
      trained = true;
    } else {
      const p = MacawPolicy.randomInit(f, c.env.OBS_DIM, c.env.ACT_DIM, 0, undefined);
      bytes = p.toBytes();
      p.free();
    }
    const tasks = trained ? await batchTasksOf(f) : [];
    m = { url, bytes, trained, fetchMs, tasks, source: trained ? url : 'random initialisation (untrained)' };
    c.models.set(f, m);
  }
  setFamily(c, f);
  useCheetahModel(m.bytes, { source: m.source, trained: m.trained, tasks: m.tasks });
  clog(`${FAMILIES[f].name} model: ` +
    (m.trained
      ? `${m.url} (${(m.bytes.length / 1048576).toFixed(1)} MiB, fetched in ${m.fetchMs.toFixed(0)} ms, ` +
        `loaded in ${c.policy.loadMs.toFixed(0)} ms, ${c.policy.trainSteps} meta-training steps); ` +
        `exported batches for tasks ${m.tasks.length ? m.tasks.join(', ') : 'none'}`
      : 'random initialisation (untrained)'));
  return m;
}

// The texts of the page that name the family's tasks (index.html has Cheetah-Vel's).
const TEXTS = {
  'cheetah-dir': {
    headline: 'a meta-trained cheetah adapts to a new direction',
    lead: 'A policy meta-trained offline (MACAW) on the two tasks of Cheetah-Dir, running forward ' +
      'and running backward, runs here on MuJoCo 3.17.0 in WebAssembly. The meta-policy alone does ' +
      'not know which way to run (it runs forward). Pick a task and press <b>Adapt</b>: one gradient ' +
      'step for the value function and one for the policy, on 256 offline transitions of that task, ' +
      'in the page. Then the unadapted meta-policy (grey, left) and the adapted policy (colour, right) ' +
      'run from the same start; the reward is the velocity in the task\'s direction.',
    task: 'Task',
  },
};
function setFamily(c, f) {
  c.family = f;
  c.sim.family = c.env.FAMILIES[f];
  if (![...$('family').options].some((o) => o.value === f)) {
    // A model of a family without a committed model, from the file picker.
    const o = document.createElement('option');
    o.value = f;
    o.textContent = FAMILIES[f].name;
    $('family').append(o);
  }
  $('family').value = f;
  TEXTS['cheetah-vel'] ??= { headline: $('headline').textContent, lead: $('lead').innerHTML, task: $('task-label').textContent };
  const t = TEXTS[f];
  $('headline').textContent = t.headline;
  $('lead').innerHTML = t.lead;
  $('task-label').textContent = t.task;
  results.family = f;
}

// Makes `bytes` the Cheetah model of the page (of the page's family). `batches`: Map task ->
// batch file bytes (files from the picker) or null (fetched from the batch folder for `tasks`).
function useCheetahModel(bytes, { source, trained, tasks, batches = null }) {
  const c = cheetah;
  const p = new MacawPolicy(bytes);
  if (p.obsDim !== c.env.OBS_DIM || p.actDim !== c.env.ACT_DIM) {
    const sizes = `${p.obsDim}/${p.actDim}`;
    p.free();
    throw new Error(`${source} has sizes ${sizes}, ${FAMILIES[c.family].name} needs ${c.env.OBS_DIM}/${c.env.ACT_DIM}`);
  }
  if (c.policy) freePolicy(c.policy);
  if (c.metaPolicy) freePolicy(c.metaPolicy);
  c.policy = p;
  c.metaPolicy = new MacawPolicy(bytes);
  c.trained = trained;
  c.tasks = tasks;
  c.source = source;
  c.batchCache = batches ?? new Map();
  c.metaRun = null;
  // The task choice: the tasks with a batch; without any, every task, adapted on episodes
  // recorded in the page.
  const select = $('cheetah-task');
  const fam = c.sim.family;
  select.replaceChildren(
    ...(tasks.length ? tasks : Array.from({ length: fam.numTasks }, (_, k) => k)).map((k) => {
      const o = document.createElement('option');
      o.value = String(k);
      o.textContent = `${k}: ${fam.describe(k)}`;
      return o;
    }),
  );
  // Cheetah-Vel opens on task 23 (goal 1.8 m/s): from native's reset state of seed 0 the
  // adapted policy gains about 265 there (on task 15 from that start it falls over);
  // Cheetah-Dir on task 1 (backward), where the meta-policy runs the wrong way (web/README.md).
  const want = c.family === URL_FAMILY ? params.get('cheetahTask') : null;
  const pick = [want, String(FAMILIES[c.family].landingTask), select.options[0].value]
    .find((v) => [...select.options].some((o) => o.value === v));
  select.value = pick;
  $('cheetah-data').querySelector('option[value=batch]').disabled = tasks.length === 0;
  if (tasks.length === 0) $('cheetah-data').value = 'episodes';
  $('model-name').textContent = source + (trained ? '' : ' - do not expect it to run');
}

async function cheetahBatch(c, task) {
  if (!c.batchCache.has(task)) c.batchCache.set(task, await fetchBytes(batchUrlOf(c.family, task)));
  return c.batchCache.get(task);
}

// Start state of rollout i: native's reset state of seed i where the page has it, else a
// fresh draw with the page's generator.
const startOf = (c, i) => c.starts[i] ?? c.env.rng(CHEETAH.seed + i);

function record(c, policy, i, keep) {
  const qpos = [];
  const r = c.env.rollout(c.sim, policy, {
    start: startOf(c, i),
    onStep: keep ? (sim) => qpos.push(Float64Array.from(sim.data.qpos)) : undefined,
  });
  return { ...r, qpos };
}

// Adapts on one task's data and rolls out both policies `rollouts` times (rollout i from
// start i); keeps the states of the first pair for the replay.
async function runCheetahTask(c, task, data, rollouts) {
  const goal = c.sim.family.goal(task);
  c.sim.task = task;
  let ms;
  let where;
  let transitions;
  c.policy.reset();
  if (data === 'batch') {
    if (!c.tasks.includes(task)) throw new Error(`no batch for task ${task}`);
    const bytes = await cheetahBatch(c, task);
    ({ ms, where } = await adaptOn(c.policy, (t) => t.adaptBatchFile(bytes, 0)));
    transitions = batchLength(bytes);
  } else {
    const steps = Math.max(1, Math.round(c.policy.batchSize / 2));
    const rec = c.env.collect(c.sim, c.metaPolicy, {
      episodes: 2, steps, noise: CHEETAH.noise, random: c.env.rng(CHEETAH.seed),
    });
    ({ ms, where } = await adaptOn(c.policy, (t) =>
      t.adaptEpisodes(rec.obs, rec.actions, rec.rewards, rec.lastObs, rec.lengths, rec.terminated)));
    transitions = 2 * steps;
  }
  const t0 = performance.now();
  const pairs = [];
  for (let i = 0; i < rollouts; i++) {
    pairs.push({ meta: record(c, c.metaPolicy, i, i === 0), adapted: record(c, c.policy, i, i === 0) });
  }
  const rolloutMs = (performance.now() - t0) / (2 * rollouts);
  const out = {
    task, goal, data, transitions, adaptMs: ms, adaptedOn: where,
    ret: mean(pairs.map((p) => p.adapted.ret)), metaRet: mean(pairs.map((p) => p.meta.ret)),
    rets: pairs.map((p) => p.adapted.ret), metaRets: pairs.map((p) => p.meta.ret),
    rewards: pairs.map((p) => p.adapted.rewards), metaRewards: pairs.map((p) => p.meta.rewards),
    meanVx: mean(pairs.flatMap((p) => p.adapted.vx)), metaMeanVx: mean(pairs.flatMap((p) => p.meta.vx)), rolloutMs,
  };
  clog(`${FAMILIES[c.family].name} task ${task}, ${c.sim.family.describe(task)}: adapted on ${transitions} ` +
    `${data === 'batch' ? 'offline' : 'recorded'} transitions on the ${where === 'cpu' ? 'CPU' : 'GPU'} ` +
    `in ${ms.toFixed(2)} ms; return ` +
    `${out.ret.toFixed(1)} adapted, ${out.metaRet.toFixed(1)} unadapted ` +
    `(mean v_x ${out.meanVx.toFixed(2)} / ${out.metaMeanVx.toFixed(2)}` +
    `${rollouts > 1 ? `, ${rollouts} rollouts` : ''}); one rollout ${rolloutMs.toFixed(0)} ms`);
  return { out, replay: pairs[0] };
}

// The result boxes: unadapted return, adapted return (or what to press), the gain.
function showGain(c, r) {
  $('ret-meta').textContent = fmt(r.metaRet);
  $('ret-adapted').textContent = r.adapted ? fmt(r.ret) : 'press Adapt';
  const gain = r.adapted ? r.ret - r.metaRet : NaN;
  $('ret-gain').textContent = r.adapted ? (gain >= 0 ? '+' : '') + fmt(gain) : '-';
  $('ret-gain').className = 'big ' + (r.adapted ? (gain >= 0 ? 'good' : 'bad') : '');
  $('gain-note').textContent = `task ${r.task} (${c.sim.family.describe(r.task)}), ${c.env.EPISODE_LEN} steps ` +
    `(${(c.env.EPISODE_LEN * c.sim.dt).toFixed(0)} s) from ` +
    `native's reset state of seed 0` +
    (r.adapted ? `; adapted on ${r.transitions} ${r.data === 'batch' ? 'offline' : 'recorded'} transitions ` +
      `on the ${r.adaptedOn === 'cpu' ? 'CPU' : 'GPU'} in ${fmt(r.adaptMs, 1)} ms` : '') +
    (c.trained ? '' : ' (untrained model)');
  $('tag-right').textContent = r.adapted ? `after adaptation on task ${r.task}'s data` : 'the meta-policy: not adapted yet';
}

// The landing view: the meta-policy on the chosen task (both lanes), replayed in a loop.
async function showMeta() {
  const c = await setupCheetah();
  const task = Number($('cheetah-task').value);
  c.policy.reset();
  c.sim.task = task;
  const meta = record(c, c.metaPolicy, 0, true);
  const r = { task, goal: c.sim.family.goal(task), adapted: false, ret: meta.ret, metaRet: meta.ret };
  showGain(c, r);
  results.landing = { family: c.family, task, metaRet: meta.ret, rewards: meta.rewards };
  loopReplay(c, r, { meta, adapted: meta });
}

// One click: adapt on the chosen task, roll out both, show the gain, replay in a loop.
async function adaptChosen() {
  const c = await setupCheetah();
  const task = Number($('cheetah-task').value);
  const data = $('cheetah-data').value;
  const { out, replay } = await runCheetahTask(c, task, data, 1);
  showGain(c, { ...out, adapted: true });
  results.cheetah = {
    family: c.family, data, rollouts: 1, trained: c.trained, runs: [out], meanRet: out.ret, meanMetaRet: out.metaRet,
  };
  results.adaptClicks = (results.adaptClicks ?? 0) + 1;
  loopReplay(c, out, replay);
}

function cheetahStats(c, r, t, replay) {
  const { adapted, meta } = replay;
  const sum = (v, n) => v.slice(0, n).reduce((a, b) => a + b, 0);
  const n = t + 1;
  const row = (name, ro) => `${name.padEnd(10)}${sum(ro.rewards, n).toFixed(1).padStart(9)}` +
    `${ro.vx[t].toFixed(2).padStart(9)}${(sum(ro.vx, n) / n).toFixed(2).padStart(10)}` +
    `${(ro.qpos[t][0] - ro.x0).toFixed(1).padStart(10)}\n`;
  $('cheetah-stats').textContent =
    `step ${n}/${adapted.vx.length}, t = ${(n * c.sim.dt).toFixed(2)} s\n` +
    `${''.padEnd(10)}${'return'.padStart(9)}${'v_x'.padStart(9)}${'mean v_x'.padStart(10)}${'dist (m)'.padStart(10)}\n` +
    (adapted === meta ? row('meta', meta) : row('adapted', adapted) + row('unadapted', meta)) +
    (r.goal === null
      ? `task: run ${c.sim.family.describe(r.task)} (reward ${c.env.direction(r.task) > 0 ? '' : '-'}v_x - ${c.env.CTRL_COST} |a|^2)`
      : `${'goal pace'.padEnd(10)}${''.padStart(9)}${r.goal.toFixed(2).padStart(9)}${r.goal.toFixed(2).padStart(10)}` +
        `${(n * c.sim.dt * r.goal).toFixed(1).padStart(10)}`);
}

// Draws step t of a rollout pair: both cheetahs, the plots, the numbers.
function drawFrame(c, r, replay, t, ret) {
  const { adapted, meta } = replay;
  const n = adapted.qpos.length;
  if (c.view) {
    const { sim } = c;
    sim.data.qpos.set(meta.qpos[t]);
    sim.mj.mj_forward(sim.model, sim.data);
    c.view.place(0, sim.data);
    sim.data.qpos.set(adapted.qpos[t]);
    sim.mj.mj_forward(sim.model, sim.data);
    c.view.place(1, sim.data);
    c.view.marker(r.goal === null ? null : adapted.x0 + r.goal * (t + 1) * sim.dt);
    c.view.render();
  }
  const same = adapted === meta;
  c.plots.plot($('cheetah-plot'), {
    series: [
      { y: meta.vx.slice(0, t + 1), color: '#8a8f99', label: same ? 'meta-policy' : 'unadapted' },
      ...(same ? [] : [{ y: adapted.vx.slice(0, t + 1), color: '#1565c0', label: 'adapted' }]),
    ],
    hlines: r.goal === null ? [] : [{ y: r.goal, color: '#c62828' }],
    yLabel: r.goal === null ? `forward velocity (m/s); task: ${c.sim.family.describe(r.task)}` : 'forward velocity (m/s); dashed: goal',
    xMax: n,
  });
  c.plots.plot($('cheetah-return'), {
    series: [
      { y: ret.meta.slice(0, t + 1), color: '#8a8f99', label: `${same ? 'meta-policy' : 'unadapted'} ${ret.meta[t].toFixed(1)}` },
      ...(same ? [] : [{ y: ret.adapted.slice(0, t + 1), color: '#1565c0', label: `adapted ${ret.adapted[t].toFixed(1)}` }]),
    ],
    yLabel: 'return so far',
    xMax: n,
  });
  cheetahStats(c, r, t, replay);
}

const cumulative = (v) => v.reduce((acc, x) => (acc.push((acc.at(-1) ?? 0) + x), acc), []);

// Replays a rollout pair in real time, over and over (with a pause at the end), until the
// next replay starts; the first frame is drawn before it returns.
function loopReplay(c, r, replay) {
  const id = ++c.replay;
  const ret = { meta: cumulative(replay.meta.rewards), adapted: cumulative(replay.adapted.rewards) };
  const n = replay.adapted.qpos.length;
  const dt = c.sim.dt * 1000;
  let t = 0;
  const tick = () => {
    if (id !== c.replay) return;
    drawFrame(c, r, replay, t, ret);
    results.frames = (results.frames ?? 0) + 1;
    t = (t + 1) % n;
    setTimeout(tick, t === 0 ? 1500 : dt);
  };
  tick();
}

// Runs the chosen task (or every task with a batch) with `rollouts` from the query; shows the
// last one (auto=1 and the "all test tasks" button).
async function runCheetah({ all = false } = {}) {
  const c = await setupCheetah();
  const data = $('cheetah-data').value;
  const rollouts = Math.max(1, Number(params.get('cheetahRollouts') ?? 1));
  const tasks = all ? (data === 'batch' ? c.tasks : c.sim.family.testTasks) : [Number($('cheetah-task').value)];
  if (tasks.length === 0) throw new Error('no task to run: no batch was found');
  const runs = [];
  const chosen = Number($('cheetah-task').value);
  let shown;
  for (const task of tasks) {
    const r = await runCheetahTask(c, task, data, rollouts);
    runs.push(r.out);
    if (task === chosen || (task === tasks.at(-1) && !shown)) shown = r;
  }
  const summary = {
    family: c.family, data, rollouts, trained: c.trained, runs,
    meanRet: mean(runs.map((r) => r.ret)), meanMetaRet: mean(runs.map((r) => r.metaRet)),
  };
  if (runs.length > 1) {
    clog(`mean over tasks ${tasks.join(', ')}: return ${summary.meanRet.toFixed(1)} adapted, ` +
      `${summary.meanMetaRet.toFixed(1)} unadapted`);
  }
  results.cheetah = summary;
  $('cheetah-task').value = String(shown.out.task);
  showGain(c, { ...shown.out, adapted: true });
  loopReplay(c, shown.out, shown.replay);
}

// --- Your own files: a model and its batch files (picker or drag and drop) ---
// A file that loads as a MACAW model is the model; the others are batch files, matched to
// tasks by their names (`task-<k>.safetensors`, as `native meta-train` exports them; a single
// batch of another name goes with the chosen task). A Cheetah-Vel or Cheetah-Dir model (obs 20,
// act 6) replaces the page's cheetah and makes its family the page's (until another family is
// chosen, which loads that family's committed model); any other model goes to the model form
// below (point-robot models roll out on its canvas).
async function loadFiles(fileList) {
  const files = await Promise.all([...fileList].map(async (f) => ({ name: f.name, bytes: new Uint8Array(await f.arrayBuffer()) })));
  if (files.length === 0) return;
  const models = [];
  const batches = [];
  const notModels = [];
  for (const f of files) {
    try {
      const p = new MacawPolicy(f.bytes);
      models.push({ ...f, envId: p.envId, obsDim: p.obsDim, actDim: p.actDim });
      p.free();
    } catch (e) {
      notModels.push(`${f.name}: ${e.message}`);
      batches.push(f);
    }
  }
  if (models.length !== 1) {
    throw new Error(models.length === 0
      ? `none of the files is a model: ${notModels.join('; ')}`
      : `more than one model file: ${models.map((m) => m.name).join(', ')}`);
  }
  const [m] = models;
  const byTask = new Map();
  const unnamed = [];
  for (const b of batches) {
    const k = /task-(\d+)\b/.exec(b.name);
    if (k) byTask.set(Number(k[1]), b.bytes);
    else unnamed.push(b);
  }
  const names = files.map((f) => f.name).join(', ');
  results.files = { model: m.name, envId: m.envId, batches: batches.map((b) => b.name) };
  const family = { 'cheetah-vel': 'cheetah-vel', 'cheetah-vel-ood': 'cheetah-vel', 'cheetah-dir': 'cheetah-dir' }[m.envId];
  if (family) {
    const c = await setupCheetah();
    if (unnamed.length > 1) throw new Error(`batch files need names task-<k>.safetensors: ${unnamed.map((b) => b.name).join(', ')}`);
    // A single batch of another name goes with the chosen task (for a model of another family:
    // with the task that family opens on).
    const chosen = family === c.family ? Number($('cheetah-task').value) : FAMILIES[family].landingTask;
    if (unnamed.length === 1) byTask.set(chosen, unnamed[0].bytes);
    const tasks = [...byTask.keys()].sort((a, b) => a - b);
    // A clear error, naming the file, for one that is no batch file.
    for (const b of batches) batchLength(b.bytes, b.name);
    const before = c.family;
    setFamily(c, family);
    try {
      useCheetahModel(m.bytes, { source: `your files (${names})`, trained: true, tasks, batches: byTask });
    } catch (e) {
      setFamily(c, before);
      throw e;
    }
    clog(`loaded ${m.name} (${(m.bytes.length / 1048576).toFixed(1)} MiB) with batches for tasks ${tasks.join(', ') || 'none'}`);
    await showMeta();
    $('cheetah').scrollIntoView?.();
    return;
  }
  batchFile = batches[0] ?? null;
  $('own').open = true;
  if (batchFile) $('batch-url').value = `(file) ${batchFile.name}`;
  await loadModel(m);
  if (batchFile) await adapt();
  rollout();
}

function setupFiles() {
  const input = $('files');
  input.onchange = guard(async () => {
    await loadFiles(input.files);
    results.filesLoaded = (results.filesLoaded ?? 0) + 1;
  });
  const zone = $('drop');
  const on = (ev, f) => zone.addEventListener(ev, (e) => {
    e.preventDefault();
    f(e);
  });
  on('dragover', () => zone.classList.add('over'));
  on('dragleave', () => zone.classList.remove('over'));
  on('drop', guard(async (e) => {
    zone.classList.remove('over');
    await loadFiles(e.dataTransfer.files);
    results.filesLoaded = (results.filesLoaded ?? 0) + 1;
  }));
}

async function main() {
  $('model-url').value = params.get('model') ?? DEFAULTS.model;
  $('batch-url').value = params.get('batch') ?? DEFAULTS.batch;
  $('batch-url').oninput = () => {
    batchFile = null; // a typed URL replaces a batch file from the picker
  };
  if (params.has('task')) $('task').value = params.get('task');
  if (params.has('steps')) $('steps').value = params.get('steps');
  if (params.has('goal')) $('goal').value = params.get('goal');
  if (params.has('cheetahData')) $('cheetah-data').value = params.get('cheetahData');
  setupBackendChoice();
  const families = await loadWasm();
  // The families' numbers (sizes, tasks, test split, rewards) come from the core.
  cheetahEnv.useCore(families);
  pointGoal.useCore(families);
  results.families = families;
  $('info').textContent = `wasm package ready in ${results.wasmInitMs.toFixed(1)} ms; press Load`;
  $('load').onclick = guard(() => {
    batchFile = null;
    return loadModel();
  });
  $('adapt').onclick = guard(adapt);
  $('reset').onclick = guard(() => {
    policy.reset();
    log('back to the meta-policy');
  });
  $('rollout').onclick = guard(rollout);
  $('bench').onclick = guard(async () => {
    $('bench-fold').open = true;
    await bench();
  });
  const buttons = ['cheetah-run', 'cheetah-all', 'cheetah-meta', 'cheetah-task', 'family'];
  const busy = (f) => guard(async () => {
    for (const id of buttons) $(id).disabled = true;
    try {
      await f();
    } finally {
      for (const id of buttons) $(id).disabled = false;
    }
  });
  $('cheetah-run').onclick = busy(adaptChosen);
  $('cheetah-meta').onclick = busy(showMeta);
  $('cheetah-task').onchange = busy(showMeta);
  $('family').onchange = busy(async () => {
    await useFamily(await setupCheetah(), $('family').value);
    await showMeta();
  });
  $('cheetah-all').onclick = busy(() => runCheetah({ all: true }));
  setupFiles();
  if (BAD_FAMILY) fail(BAD_FAMILY);
  await offerFamilies();
  if (params.get('auto') === '1') {
    await guard(async () => {
      await loadModel();
      await adapt();
      await rollout();
      if (params.get('bench') === '1') await bench();
      if (params.get('mujoco') === '1') {
        await setupCheetah();
        await runCheetah({ all: params.get('cheetahTask') === 'all' });
      }
    })();
  } else {
    // The landing view: the meta-policy runs at once on the chosen task.
    await busy(showMeta)();
  }
  results.done = true;
}

main().catch((e) => {
  fail(e);
  results.done = true;
});
