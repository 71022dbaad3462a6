// The Cheetah part of the page (Cheetah-Vel and Cheetah-Dir in MuJoCo: @mujoco/mujoco,
// three.js): MuJoCo and the scene (once), the family choice and its texts, the family's model
// (committed, a random one where it is missing, or your files), its batches, adaptation and
// rollouts from native's start states, and the three views: the landing view (the
// meta-policy), one task adapted with one click, and every task with a batch (cheetahTask=all,
// "All test tasks").
import { MacawPolicy } from './pkg/macaw_web.js';
import * as cheetahEnv from './cheetah.js';
import { adaptOn, freePolicy } from './backend.js';
import {
  FAMILIES, START_FAMILY, URL_FAMILY, batchLength, batchTasksOf, batchUrlOf, modelUrlOf,
} from './families.js';
import { loopReplay, showGain } from './replay.js';
import { $, ROOT, clog, exists, fetchBytes, mean, params, results } from './page.js';

const CHEETAH = {
  xml: 'models/mjcf/half_cheetah.xml',
  seed: 1,
  noise: 0.3, // exploration noise of the episodes recorded in the page
};

let cheetah = null;
let cheetahSetup = null;

// MuJoCo, the scene, the start states and the committed model of the family the page opens on
// (or a random one where the export is missing); once.
export function setupCheetah() {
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
export async function offerFamilies() {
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
export async function useFamily(c, f) {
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
export function setFamily(c, f) {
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
export function useCheetahModel(bytes, { source, trained, tasks, batches = null }) {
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

// The landing view: the meta-policy on the chosen task (both lanes), replayed in a loop.
export async function showMeta() {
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
export async function adaptChosen() {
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

// Runs the chosen task (or every task with a batch) with `rollouts` from the query; shows the
// last one (auto=1 and the "all test tasks" button).
export async function runCheetah({ all = false } = {}) {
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
