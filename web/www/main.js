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
import * as cheetahEnv from './cheetah.js';
import { adaptOn, freePolicy, loadWasm, setupBackendChoice } from './backend.js';
import { bench } from './bench.js';
import {
  BAD_FAMILY, FAMILIES, START_FAMILY, URL_FAMILY, batchLength, batchTasksOf, batchUrlOf, modelUrlOf,
} from './families.js';
import { adapt, fillForm, loadModel, resetToMeta, rollout, useBatchFile } from './model_form.js';
import { $, ROOT, clog, exists, fail, fetchBytes, fmt, guard, mean, params, results } from './page.js';

// --- The Cheetah families in MuJoCo (@mujoco/mujoco, three.js) ---
const CHEETAH = {
  xml: 'models/mjcf/half_cheetah.xml',
  seed: 1,
  noise: 0.3, // exploration noise of the episodes recorded in the page
};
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
  const batch = batches[0] ?? null;
  useBatchFile(batch);
  $('own').open = true;
  await loadModel(m);
  if (batch) await adapt();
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
  fillForm();
  if (params.has('cheetahData')) $('cheetah-data').value = params.get('cheetahData');
  setupBackendChoice();
  const families = await loadWasm();
  // The families' numbers (sizes, tasks, test split, rewards) come from the core.
  cheetahEnv.useCore(families);
  pointGoal.useCore(families);
  results.families = families;
  $('info').textContent = `wasm package ready in ${results.wasmInitMs.toFixed(1)} ms; press Load`;
  $('load').onclick = guard(() => {
    useBatchFile(null);
    return loadModel();
  });
  $('adapt').onclick = guard(adapt);
  $('reset').onclick = guard(resetToMeta);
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
