// End-to-end: the demo page in headless Chromium.
// - The landing view as a new user opens it: the meta-policy runs at once in MuJoCo, the task
//   picker comes first, one click adapts and shows the unadapted and adapted returns and the
//   gain, the other parts stay folded; no console error and no failed request
//   (web/test-results/landing.png, adapted.png).
// - The page against native: the committed Cheetah-Vel model, rolled out from native's reset
//   states (seeds 0, 1, 2) on MuJoCo 3.17.0 in the page, gives the returns of `native eval`
//   (e2e/fixtures/cheetah-vel-eval.json, written by e2e/native-reference.mjs; tolerances
//   below); the page's adapted actions equal the native ones on the same batch
//   (tests/fixtures/cheetah-vel.expected.json, to 1e-4); the adapted mean return beats the
//   unadapted one (web/test-results/cheetah.png). MACAW_CHEETAH_DIR (relative to the
//   repository root) points the return check at another export folder (then only the mean
//   is checked).
// - Your own files: the committed model and its batches through the file picker
//   (setInputFiles) and through drag and drop give native's unadapted returns and adapt; a file that is no model
//   (a batch file, a text file) and a batch that is no batch file are reported, naming the
//   file, and the page keeps the model it had.
// - The model form (URLs): load, adapt, roll out, benchmark; a corrupt model is an error.
// - The recorded-episodes path of the Cheetah-Vel part.
// - Cheetah-Dir beside Cheetah-Vel: the family picker offers both committed models; on
//   Cheetah-Dir the task picker shows forward and backward, one click adapts and shows the
//   gain, back on Cheetah-Vel the page is as before; a Cheetah-Dir model from the file picker
//   switches the family; an unknown family= is an error. The page against native for the
//   committed Cheetah-Dir model (e2e/fixtures/cheetah-dir-eval.json; looser tolerances than
//   Cheetah-Vel's, since its fast rollouts are chaotic: see DIR_* below) and its adapted
//   actions on the same batch (tests/fixtures/cheetah-dir.expected.json, to 1e-4)
//   (web/test-results/cheetah-dir.png, dir-landing.png, dir-adapted.png).
// - WebGPU (Chromium's software adapter): the same Cheetah-Vel run with adaptation on the GPU,
//   its adapted actions against the native ones (to 1e-4), the benchmark's GPU timings; and
//   the fallback to the CPU where the browser gives no adapter.
// Run: `(cd web && node --test e2e/)` after scripts/web-build.sh.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, mkdirSync, readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { ROOT, runPage, withPage } from './browser.mjs';
import { coreFamilies } from './core.mjs';

const OUT = fileURLToPath(new URL('../test-results/', import.meta.url));
const DIR = process.env.MACAW_CHEETAH_DIR ?? 'models/cheetah-vel';
const MODEL = `${DIR}/model.safetensors`;
const REFERENCE = 'web/tests/fixtures/cheetah-vel.expected.json';
const TOL = 1e-4;
const NATIVE = 'web/e2e/fixtures/cheetah-vel-eval.json';
const native = JSON.parse(readFileSync(`${ROOT}/${NATIVE}`, 'utf8'));
// Cheetah-Vel's test split, from the core (what the page must offer and native exports).
const VEL_TEST = (await coreFamilies()).cheetahVel.testTasks;
// Page against native eval (same model, start states and MuJoCo version).
// - Unadapted: the same policy. Its actions agree with native's to about 1e-6 (wasm and native
//   sum floats in another order), so each of the 15 rollouts must match native's: the first
//   PREFIX_STEPS per-step rewards to PREFIX_TOL and the return to UNADAPTED_TOL (measured:
//   at most 1.2e-5 over 200 steps).
// - Adapted: not the same policy. `native eval --batches` adapts on 256 indices drawn with
//   replacement from the 256-transition batch (TaskBuffer::uniform_indices, its seeded RNG),
//   the page on the batch itself (each transition once), so the two adapted policies differ
//   (first-step rewards by up to 1.4) and single rollouts by up to 144 (task 15, where one of
//   them falls over). Only the mean adapted return over the 15 rollouts is compared, to
//   ADAPTED_MEAN_TOL (measured: 4.0). Adaptation on the same batch is checked through the
//   actions instead (cheetah-vel.expected.json, 1e-4).
const PREFIX_STEPS = 30;
const PREFIX_TOL = 1e-4;
const UNADAPTED_TOL = 1e-2;
const ADAPTED_MEAN_TOL = 10;
// The page's displayed returns have one decimal.
const SHOWN_TOL = 0.05 + UNADAPTED_TOL;
// The task the page opens on (www/families.js FAMILIES['cheetah-vel'].landingTask).
const LANDING = 23;

// Cheetah-Dir against native eval (e2e/fixtures/cheetah-dir-eval.json: tasks 0 and 1, seeds 0,
// 1, 2, one rollout each). Not exact, even unadapted, and for another reason than
// Cheetah-Vel's adapted returns: the meta-policy gallops forward at about 3.4 m/s, and its
// rollouts are chaotic (contacts at speed). The page's actions differ from native's by about
// 1e-7 (wasm and native sum floats in another order); the per-step rewards then differ by
// about 1e-8 at step 0, 1e-5 at step 20, 1e-3 at step 30 and 0.1 to 2 after step 50, so
// single 200-step returns differ by up to 72.6 (measured). The page alone shows the same: a
// change of 1e-9 in the start velocity changes a return by 30 (median) and up to 155 (90
// perturbed rollouts per task, in Node with the same wasm and MuJoCo). (Cheetah-Vel's
// meta-policy runs slowly and stays on one trajectory: there the same 1e-9 changes nothing.)
// Hence:
// - unadapted (the same policy): each rollout's first DIR_PREFIX_STEPS per-step rewards
//   within PREFIX_TOL (the sharp check of reward, observation, start state and model;
//   measured at most 2.9e-5) and its return within DIR_RETURN_TOL (measured at most 72.6);
// - adapted (also resampled by native eval, as for Cheetah-Vel above): each return within
//   DIR_RETURN_TOL (measured at most 141.8) and the mean of the 6 within
//   DIR_ADAPTED_MEAN_TOL (measured: page 846.9, native 791.1; 1e-9 start changes move the
//   page's own mean by up to 40); the adaptation itself is checked exactly through the
//   actions on the same batch (DIR_REFERENCE, to TOL);
// - adaptation pays: on the backward task the adapted return beats the unadapted one by
//   DIR_GAIN (measured about 1700 in both), and the mean over both tasks too.
// DIR_RETURN_TOL is about an eighth of the gap between running forward and backward, so a
// wrong direction or a policy that does not adapt still fails.
const DIR_MODEL = 'models/cheetah-dir/model.safetensors';
const DIR_NATIVE = 'web/e2e/fixtures/cheetah-dir-eval.json';
const DIR_REFERENCE = 'web/tests/fixtures/cheetah-dir.expected.json';
const nativeDir = JSON.parse(readFileSync(`${ROOT}/${DIR_NATIVE}`, 'utf8'));
const DIR_PREFIX_STEPS = 20;
const DIR_RETURN_TOL = 200;
const DIR_ADAPTED_MEAN_TOL = 75;
const DIR_GAIN = 1000;
// The task the page opens on for Cheetah-Dir (FAMILIES['cheetah-dir'].landingTask): backward.
const DIR_LANDING = 1;
// Rollouts per task (start seeds 2, 3, ...); the mean over tasks and rollouts is compared.
const ROLLOUTS = Number(process.env.MACAW_CHEETAH_ROLLOUTS ?? 3);

const errorsOf = (r) => `page errors; log:\n${r.log}\nconsole:\n${r.console.join('\n')}\nfailed:\n${r.failed.join('\n')}`;
// No console error, no page error, no failed request, no HTTP error, no request leaving the
// local server.
function assertClean(r) {
  const bad = r.console.filter((m) => /^(error|pageerror):/.test(m));
  assert.deepEqual(bad, [], `console errors:\n${bad.join('\n')}`);
  assert.deepEqual(r.failed, [], `failed requests:\n${r.failed.join('\n')}`);
  assert.deepEqual(r.foreign, [], `requests outside the local server:\n${r.foreign.join('\n')}`);
}
const nativeRun = (task, seed) => native.rollouts.find((x) => x.task === task && x.seed === seed);
// Largest difference of the first n per-step rewards.
const prefixDiff = (a, b, n) => Math.max(...a.slice(0, n).map((v, i) => Math.abs(v - b[i])));

// Reads the page's visible state: the result boxes, the folds, the task picker, whether the
// scene has content (distinct colours in the WebGL canvas) and the replay's step.
async function pageState(page) {
  return page.evaluate(() => {
    const $ = (id) => document.getElementById(id);
    const canvas = $('cheetah-view');
    const copy = document.createElement('canvas');
    copy.width = canvas.width;
    copy.height = canvas.height;
    const g = copy.getContext('2d');
    g.drawImage(canvas, 0, 0);
    const px = g.getImageData(0, 0, copy.width, copy.height).data;
    const colours = new Set();
    for (let i = 0; i < px.length; i += 4 * 97) colours.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
    const controls = [...document.querySelectorAll('select, input, button')];
    const options = (id) => [...$(id).options];
    return {
      meta: $('ret-meta').textContent, adapted: $('ret-adapted').textContent, gain: $('ret-gain').textContent,
      note: $('gain-note').textContent, status: $('status').textContent, model: $('model-name').textContent,
      open: ['more', 'own', 'bench-fold'].filter((id) => $(id).open),
      firstControl: controls[0].id,
      secondControl: controls[1].id,
      family: $('family').value,
      families: options('family').map((o) => o.value),
      headline: $('headline').textContent,
      task: $('cheetah-task').value,
      tasks: options('cheetah-task').map((o) => Number(o.value)),
      taskLabels: options('cheetah-task').map((o) => o.textContent),
      colours: colours.size,
      stats: $('cheetah-stats').textContent,
      frames: window.macaw.frames ?? 0,
      results: JSON.parse(JSON.stringify(window.macaw)),
    };
  });
}

const near = (a, b, tol) => Math.abs(a - b) <= tol;

test('landing: the meta-policy runs at once; one click adapts and shows the gain', async () => {
  mkdirSync(OUT, { recursive: true });
  const r = await withPage('', async (page, info) => {
    await page.waitForFunction(() => window.macaw?.landing && window.macaw.frames > 5, null, { timeout: 300_000 });
    const before = await pageState(page);
    await page.waitForFunction((n) => window.macaw.frames > n + 3, before.frames);
    const later = await pageState(page);
    await page.screenshot({ path: OUT + 'landing.png' });
    await page.click('#cheetah-run');
    await page.waitForFunction(() => window.macaw.adaptClicks === 1, null, { timeout: 300_000 });
    await page.waitForFunction(() => window.macaw.frames > 0);
    const adapted = await pageState(page);
    await page.screenshot({ path: OUT + 'adapted.png' });
    await page.selectOption('#cheetah-task', '2');
    await page.waitForFunction(() => window.macaw.landing.task === 2);
    const other = await pageState(page);
    return { ...info, before, later, adapted, other };
  });
  assertClean(r);
  const { before, later, adapted, other } = r;
  // Opens onto the simulation: picker first, folds closed, the meta-policy already running.
  assert.equal(before.status, '', 'no error shown');
  assert.equal(before.firstControl, 'family', 'the family picker comes first');
  assert.equal(before.secondControl, 'cheetah-task', 'then the test-task picker');
  assert.equal(before.family, 'cheetah-vel', 'the page opens on Cheetah-Vel');
  assert.deepEqual(before.families, ['cheetah-vel', 'cheetah-dir'], 'both committed models are offered');
  assert.deepEqual(before.open, [], 'the other parts are folded');
  assert.deepEqual(before.tasks, VEL_TEST);
  assert.equal(before.task, String(LANDING));
  assert.match(before.model, /models\/cheetah-vel\/model\.safetensors/);
  assert.ok(before.colours > 20, `the scene is drawn (${before.colours} colours)`);
  assert.notEqual(later.stats, before.stats, 'the replay runs');
  assert.equal(before.adapted, 'press Adapt');
  const nl = nativeRun(LANDING, 0);
  assert.ok(near(Number(before.meta), nl.unadapted.ret, SHOWN_TOL),
    `unadapted return ${before.meta}, native ${nl.unadapted.ret}`);
  // One click: adapted, the returns and the gain shown; the adapted one beats the unadapted one.
  const run = adapted.results.cheetah.runs[0];
  assert.equal(run.task, LANDING);
  assert.equal(adapted.adapted, run.ret.toFixed(1));
  assert.equal(adapted.meta, run.metaRet.toFixed(1));
  assert.equal(Number(adapted.gain), Number((run.ret - run.metaRet).toFixed(1)));
  assert.ok(run.ret > run.metaRet + 50, `adapted ${run.ret} vs unadapted ${run.metaRet}`);
  assert.match(adapted.note, /adapted on 256 offline transitions on the CPU/);
  assert.ok(near(run.metaRet, nl.unadapted.ret, UNADAPTED_TOL), `unadapted ${run.metaRet}, native ${nl.unadapted.ret}`);
  // Another task: back to the meta-policy on it.
  assert.equal(other.adapted, 'press Adapt');
  assert.ok(near(Number(other.meta), nativeRun(2, 0).unadapted.ret, SHOWN_TOL), `task 2: ${other.meta}`);
  console.log(`landing: task ${LANDING} unadapted ${before.meta}, after one click adapted ${adapted.adapted} ` +
    `(gain ${adapted.gain}); native eval ${nl.unadapted.ret.toFixed(1)} / ${nl.adapted.ret.toFixed(1)}`);
});

test('page loads a model, adapts, rolls out and benchmarks', async () => {
  mkdirSync(OUT, { recursive: true });
  const r = await runPage('auto=1&bench=1&runs=5', { screenshot: OUT + 'page.png' });
  assert.deepEqual(r.errors, [], errorsOf(r));
  assertClean(r);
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

// The page's rollouts of every (task, seed) against native eval's (`fixture`, default
// Cheetah-Vel's, with its tolerances); returns the table. `tol`: prefixSteps, prefixTol,
// unadaptedTol (each unadapted return), adaptedMeanTol (the mean adapted return) and
// adaptedTol (each adapted return; default: not checked).
function compareWithNative(runs, seeds, fixture = native, tol = {}) {
  const { prefixSteps = PREFIX_STEPS, prefixTol = PREFIX_TOL, unadaptedTol = UNADAPTED_TOL,
    adaptedMeanTol = ADAPTED_MEAN_TOL, adaptedTol = Infinity } = tol;
  const rows = [];
  for (const t of runs) {
    for (const seed of seeds) {
      const n = fixture.rollouts.find((x) => x.task === t.task && x.seed === seed);
      assert.ok(n, `no native rollout for task ${t.task}, seed ${seed}`);
      for (const [kind, ret, rewards, nat] of [
        ['adapted', t.rets[seed], t.rewards[seed], n.adapted],
        ['unadapted', t.metaRets[seed], t.metaRewards[seed], n.unadapted],
      ]) {
        const prefix = prefixDiff(rewards, nat.rewards, prefixSteps);
        rows.push({ task: t.task, seed, kind, ret, native: nat.ret, diff: ret - nat.ret, prefix });
      }
    }
  }
  const table = rows.map((x) => `  task ${String(x.task).padStart(2)} seed ${x.seed} ${x.kind.padEnd(9)}: ` +
    `page ${x.ret.toFixed(3).padStart(9)}, native ${x.native.toFixed(3).padStart(9)}, ` +
    `diff ${x.diff.toExponential(2).padStart(9)}; first ${prefixSteps} rewards within ${x.prefix.toExponential(2)}`).join('\n');
  const largest = (kind, key) => Math.max(...rows.filter((r) => r.kind === kind).map((r) => Math.abs(r[key])));
  console.log(`page vs native eval (${fixture.model}), per rollout:\n${table}\n` +
    `  largest return difference: unadapted ${largest('unadapted', 'diff').toExponential(2)}, ` +
    `adapted ${largest('adapted', 'diff').toFixed(3)}; largest difference of the first ${prefixSteps} unadapted ` +
    `rewards ${largest('unadapted', 'prefix').toExponential(2)}`);
  for (const x of rows.filter((r) => r.kind === 'unadapted')) {
    assert.ok(x.prefix <= prefixTol, `task ${x.task} seed ${x.seed} unadapted: the first ${prefixSteps} ` +
      `rewards differ from native by ${x.prefix}\n${table}`);
    assert.ok(Math.abs(x.diff) <= unadaptedTol, `task ${x.task} seed ${x.seed} unadapted: return ${x.ret} vs ` +
      `native ${x.native}\n${table}`);
  }
  for (const x of rows.filter((r) => r.kind === 'adapted')) {
    assert.ok(Math.abs(x.diff) <= adaptedTol, `task ${x.task} seed ${x.seed} adapted: return ${x.ret} vs ` +
      `native ${x.native}\n${table}`);
  }
  const k = rows.filter((x) => x.kind === 'adapted');
  const d = mean(k.map((x) => x.ret)) - mean(k.map((x) => x.native));
  console.log(`mean adapted return over ${k.length} rollouts: page ${mean(k.map((x) => x.ret)).toFixed(3)}, ` +
    `native eval ${mean(k.map((x) => x.native)).toFixed(3)} (difference ${d.toFixed(3)}, tolerance ${adaptedMeanTol})`);
  assert.ok(Math.abs(d) <= adaptedMeanTol, `mean adapted return differs from native by ${d}\n${table}`);
  return rows;
}
const mean = (v) => v.reduce((a, b) => a + b, 0) / v.length;

test('Cheetah-Vel: the page gives native eval\'s returns; adapted beats unadapted', async () => {
  assert.ok(existsSync(`${ROOT}/${MODEL}`), `${MODEL} is missing: export it with \`native meta-train\``);
  const ref = JSON.parse(readFileSync(`${ROOT}/${REFERENCE}`, 'utf8'));
  assert.equal(ref.model, MODEL, `${REFERENCE} was made for ${ref.model}`);
  mkdirSync(OUT, { recursive: true });
  const query = `auto=1&mujoco=1&cheetah=${MODEL}&cheetahBatches=${DIR}/batches` +
    `&cheetahTask=all&cheetahRollouts=${ROLLOUTS}`;
  const r = await runPage(query, { screenshot: OUT + 'cheetah.png', evaluate: [pageActions, ref] });
  assert.deepEqual(r.errors, [], errorsOf(r));
  assertClean(r);
  assert.equal(r.cheetahSetup.mujocoVersion, '3.17.0', 'the page runs the MuJoCo version of native');

  // The page starts where native's reset starts (web/www/start-states.json).
  const starts = JSON.parse(readFileSync(`${ROOT}/web/www/start-states.json`, 'utf8')).starts;
  for (const seed of native.seeds) {
    const n = native.rollouts.find((x) => x.seed === seed);
    assert.deepEqual([starts[seed].qpos, starts[seed].qvel], [n.qpos0, n.qvel0],
      `start state of seed ${seed} is not native's: rerun \`node web/e2e/native-reference.mjs\``);
  }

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
  if (DIR === 'models/cheetah-vel') assert.deepEqual(s.tasks, VEL_TEST);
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
  // The returns of native eval, rollout by rollout (only for the committed model).
  if (DIR === 'models/cheetah-vel') {
    assert.equal(native.modelBytes, s.modelBytes, `${NATIVE} is stale: rerun \`node web/e2e/native-reference.mjs\``);
    compareWithNative(c.runs, native.seeds.slice(0, ROLLOUTS));
  }
});

test('Cheetah-Dir: the page gives native eval\'s returns (within the chaos of its rollouts); adapted beats unadapted', async () => {
  const ref = JSON.parse(readFileSync(`${ROOT}/${DIR_REFERENCE}`, 'utf8'));
  assert.equal(ref.model, DIR_MODEL, `${DIR_REFERENCE} was made for ${ref.model}`);
  mkdirSync(OUT, { recursive: true });
  const query = 'auto=1&mujoco=1&family=cheetah-dir&cheetahTask=all&cheetahRollouts=3';
  const r = await runPage(query, { screenshot: OUT + 'cheetah-dir.png', evaluate: [pageActions, ref] });
  assert.deepEqual(r.errors, [], errorsOf(r));
  assertClean(r);
  assert.equal(r.family, 'cheetah-dir');
  assert.deepEqual(r.families, ['cheetah-vel', 'cheetah-dir']);
  assert.equal(r.model.envId, 'cheetah-dir', 'the model form loads the family\'s model');
  const s = r.cheetahSetup;
  assert.equal(s.mujocoVersion, '3.17.0', 'the page runs the MuJoCo version of native');
  assert.ok(s.trained && s.webgl, `trained model and WebGL: ${JSON.stringify(s)}`);
  assert.equal(s.url, DIR_MODEL);
  assert.deepEqual(s.tasks, [0, 1]);
  assert.equal(nativeDir.modelBytes, s.modelBytes, `${DIR_NATIVE} is stale: rerun \`node web/e2e/native-reference.mjs\``);
  // The same start states as Cheetah-Vel's (one HalfCheetah, one reset).
  const starts = JSON.parse(readFileSync(`${ROOT}/web/www/start-states.json`, 'utf8')).starts;
  for (const seed of nativeDir.seeds) {
    const n = nativeDir.rollouts.find((x) => x.seed === seed);
    assert.deepEqual([starts[seed].qpos, starts[seed].qvel], [n.qpos0, n.qvel0],
      `start state of seed ${seed} is not native's: rerun \`node web/e2e/native-reference.mjs\``);
  }
  // The page's adaptation equals the native one on the same model and batch.
  const e = r.evaluated;
  assert.equal(e.modelBytes, ref.modelBytes,
    `${DIR_REFERENCE} is stale: rerun \`cargo run --release -p macaw-web --example cheetah_reference models/cheetah-dir 1\``);
  const metaDiff = largestDiff(e.meta, ref.meta);
  const adaptedDiff = largestDiff(e.adapted, ref.adapted);
  const moved = largestDiff(ref.meta, ref.adapted);
  assert.ok(metaDiff <= TOL, `unadapted actions differ from native by ${metaDiff}`);
  assert.ok(adaptedDiff <= TOL, `adapted actions differ from native by ${adaptedDiff}`);
  assert.ok(moved > 100 * TOL, `adaptation moves the reference actions by only ${moved}`);

  const c = r.cheetah;
  assert.equal(c.family, 'cheetah-dir');
  assert.deepEqual(c.runs.map((t) => t.task), [0, 1]);
  for (const t of c.runs) {
    assert.equal(t.data, 'batch');
    assert.equal(t.transitions, 256);
    assert.equal(t.goal, null, 'no goal velocity in Cheetah-Dir');
    assert.equal(t.rets.length, 3);
  }
  const table = c.runs.map((t) => `  task ${t.task} (${t.task === 0 ? 'forward' : 'backward'}): adapted ${t.ret.toFixed(1)}, ` +
    `unadapted ${t.metaRet.toFixed(1)} (mean v_x ${t.meanVx.toFixed(2)} / ${t.metaMeanVx.toFixed(2)}), ` +
    `adaptation ${t.adaptMs.toFixed(1)} ms`).join('\n');
  console.log(`Cheetah-Dir returns in the page, mean of 3 rollouts per task:\n${table}\n` +
    `  mean: adapted ${c.meanRet.toFixed(1)}, unadapted ${c.meanMetaRet.toFixed(1)}\n` +
    `wasm vs native actions: unadapted ${metaDiff.toExponential(2)}, adapted ${adaptedDiff.toExponential(2)} ` +
    `(adaptation moves them by ${moved.toFixed(3)})`);
  compareWithNative(c.runs, nativeDir.seeds, nativeDir, {
    prefixSteps: DIR_PREFIX_STEPS, unadaptedTol: DIR_RETURN_TOL, adaptedTol: DIR_RETURN_TOL,
    adaptedMeanTol: DIR_ADAPTED_MEAN_TOL,
  });
  const backward = c.runs.find((t) => t.task === 1);
  assert.ok(backward.ret > backward.metaRet + DIR_GAIN, `backward: adapted ${backward.ret}, unadapted ${backward.metaRet}`);
  assert.ok(backward.meanVx < 0 && backward.metaMeanVx > 0, 'adapted, the cheetah runs backward; unadapted, forward');
  assert.ok(c.meanRet > c.meanMetaRet + DIR_GAIN / 2, `adapted mean ${c.meanRet}, unadapted ${c.meanMetaRet}`);
});

test('family choice: Cheetah-Dir beside Cheetah-Vel (forward/backward, one click adapts), files, and back', async () => {
  mkdirSync(OUT, { recursive: true });
  const dirBatches = [0, 1].map((k) => `${ROOT}/models/cheetah-dir/batches/task-${k}.safetensors`);
  const r = await withPage('', async (page, info) => {
    await page.waitForFunction(() => window.macaw?.landing && window.macaw.frames > 5, null, { timeout: 300_000 });
    const vel = await pageState(page);
    await page.selectOption('#family', 'cheetah-dir');
    await page.waitForFunction(() => window.macaw.landing.family === 'cheetah-dir', null, { timeout: 300_000 });
    await page.waitForFunction(() => window.macaw.frames > 5);
    const dir = await pageState(page);
    await page.screenshot({ path: OUT + 'dir-landing.png' });
    await page.click('#cheetah-run');
    await page.waitForFunction(() => window.macaw.adaptClicks === 1, null, { timeout: 300_000 });
    const adapted = await pageState(page);
    await page.screenshot({ path: OUT + 'dir-adapted.png' });
    await page.selectOption('#cheetah-task', '0');
    await page.waitForFunction(() => window.macaw.landing.task === 0);
    const forward = await pageState(page);
    await page.selectOption('#family', 'cheetah-vel');
    await page.waitForFunction(() => window.macaw.landing.family === 'cheetah-vel', null, { timeout: 300_000 });
    const back = await pageState(page);
    // The Cheetah-Dir model from the file picker, on the Cheetah-Vel page: the family follows.
    await page.click('#own summary');
    await page.setInputFiles('#files', [`${ROOT}/${DIR_MODEL}`, ...dirBatches]);
    await page.waitForFunction(() => window.macaw.filesLoaded === 1 || window.macaw.errors.length, null, { timeout: 120_000 });
    const files = await pageState(page);
    return { ...info, vel, dir, adapted, forward, back, files };
  });
  assertClean(r);
  const { vel, dir, adapted, forward, back, files } = r;
  assert.deepEqual(vel.results.errors, []);
  assert.equal(vel.family, 'cheetah-vel');
  assert.deepEqual(vel.families, ['cheetah-vel', 'cheetah-dir']);
  // Cheetah-Dir: forward and backward, opening on backward; the meta-policy's return is native's.
  assert.equal(dir.family, 'cheetah-dir');
  assert.deepEqual(dir.tasks, [0, 1]);
  assert.deepEqual(dir.taskLabels, ['0: forward', '1: backward']);
  assert.equal(dir.task, String(DIR_LANDING));
  assert.match(dir.headline, /direction/);
  assert.match(dir.model, /models\/cheetah-dir\/model\.safetensors/);
  assert.equal(dir.adapted, 'press Adapt');
  assert.match(dir.note, /^task 1 \(backward\)/);
  assert.doesNotMatch(dir.stats, /goal pace/);
  assert.ok(dir.colours > 20, `the scene is drawn (${dir.colours} colours)`);
  const nl = nativeDir.rollouts.find((x) => x.task === DIR_LANDING && x.seed === 0);
  const landing = dir.results.landing;
  assert.ok(prefixDiff(landing.rewards, nl.unadapted.rewards, DIR_PREFIX_STEPS) <= PREFIX_TOL,
    'the landing rollout starts as native\'s');
  assert.ok(near(Number(dir.meta), nl.unadapted.ret, DIR_RETURN_TOL), `unadapted return ${dir.meta}, native ${nl.unadapted.ret}`);
  // One click: adapted on the backward batch, the gain shown, the cheetah runs backward.
  const run = adapted.results.cheetah.runs[0];
  assert.equal(adapted.results.cheetah.family, 'cheetah-dir');
  assert.equal(run.task, DIR_LANDING);
  assert.equal(adapted.adapted, run.ret.toFixed(1));
  assert.equal(adapted.meta, run.metaRet.toFixed(1));
  assert.equal(Number(adapted.gain), Number((run.ret - run.metaRet).toFixed(1)));
  assert.ok(run.ret > run.metaRet + DIR_GAIN, `adapted ${run.ret} vs unadapted ${run.metaRet}`);
  assert.ok(run.meanVx < 0, `adapted mean v_x ${run.meanVx}`);
  assert.match(adapted.note, /adapted on 256 offline transitions on the CPU/);
  assert.ok(near(run.ret, nl.adapted.ret, DIR_RETURN_TOL), `adapted ${run.ret}, native ${nl.adapted.ret}`);
  // Forward: back to the meta-policy on it (the unadapted rollout is the same as backward's, mirrored).
  assert.equal(forward.adapted, 'press Adapt');
  assert.match(forward.note, /^task 0 \(forward\)/);
  const nf = nativeDir.rollouts.find((x) => x.task === 0 && x.seed === 0);
  assert.ok(near(Number(forward.meta), nf.unadapted.ret, DIR_RETURN_TOL), `forward: ${forward.meta}, native ${nf.unadapted.ret}`);
  // Back on Cheetah-Vel: as it opened.
  assert.equal(back.family, 'cheetah-vel');
  assert.deepEqual(back.tasks, VEL_TEST);
  assert.equal(back.task, String(LANDING));
  assert.equal(back.headline, vel.headline);
  assert.match(back.model, /models\/cheetah-vel\/model\.safetensors/);
  assert.ok(near(Number(back.meta), nativeRun(LANDING, 0).unadapted.ret, SHOWN_TOL), `Cheetah-Vel again: ${back.meta}`);
  // A Cheetah-Dir model from the file picker switches the family.
  assert.deepEqual(files.results.errors, [], files.status);
  assert.equal(files.results.files.envId, 'cheetah-dir');
  assert.equal(files.family, 'cheetah-dir');
  assert.deepEqual(files.tasks, [0, 1]);
  assert.match(files.model, /^your files/);
  assert.equal(files.task, String(DIR_LANDING));
  assert.ok(near(files.results.landing.metaRet, landing.metaRet, 1e-9), 'the same model as the committed one');
  console.log(`family choice: Cheetah-Dir task ${DIR_LANDING} unadapted ${dir.meta}, after one click adapted ` +
    `${adapted.adapted} (gain ${adapted.gain}); native eval ${nl.unadapted.ret.toFixed(1)} / ${nl.adapted.ret.toFixed(1)}; ` +
    `forward unadapted ${forward.meta} (native ${nf.unadapted.ret.toFixed(1)})`);
});

test('an unknown family= is reported; the page goes on with Cheetah-Vel', async () => {
  const r = await runPage('auto=1&family=cheetah-fly');
  assert.equal(r.errors.length, 1, r.log);
  assert.match(r.errors[0], /^unknown family=cheetah-fly: one of cheetah-vel, cheetah-dir/);
  assert.equal(r.model.url, 'models/cheetah-vel/model.safetensors');
});

// Loads the committed model and batches through the file picker and checks the page then
// behaves as with the URLs: the tasks, the returns of native eval.
test('your own files: file picker and drag and drop', async () => {
  const batches = VEL_TEST.map((k) => `${ROOT}/models/cheetah-vel/batches/task-${k}.safetensors`);
  const r = await withPage('', async (page, info) => {
    await page.waitForFunction(() => window.macaw?.landing, null, { timeout: 300_000 });
    await page.click('#own summary');
    await page.setInputFiles('#files', [`${ROOT}/models/cheetah-vel/model.safetensors`, ...batches]);
    await page.waitForFunction(() => window.macaw.filesLoaded === 1 || window.macaw.errors.length, null, { timeout: 120_000 });
    await page.selectOption('#cheetah-task', '23');
    await page.waitForFunction(() => window.macaw.landing.task === 23);
    const picked = await pageState(page);
    await page.click('#cheetah-run');
    await page.waitForFunction(() => window.macaw.adaptClicks === 1, null, { timeout: 300_000 });
    const adapted = await pageState(page);
    // Drag and drop: the model and one batch of another name (it goes with the chosen task, 7).
    await page.selectOption('#cheetah-task', '7');
    await page.waitForFunction(() => window.macaw.landing.task === 7);
    await page.evaluate(async () => {
      const get = async (path) => new Uint8Array(await (await fetch('/' + path)).arrayBuffer());
      const dt = new DataTransfer();
      dt.items.add(new File([await get('models/cheetah-vel/model.safetensors')], 'my-model.safetensors'));
      dt.items.add(new File([await get('models/cheetah-vel/batches/task-7.safetensors')], 'my-batch.safetensors'));
      document.getElementById('drop').dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
    });
    await page.waitForFunction(() => window.macaw.filesLoaded === 2 || window.macaw.errors.length, null, { timeout: 120_000 });
    await page.click('#cheetah-run');
    await page.waitForFunction(() => window.macaw.adaptClicks === 2, null, { timeout: 300_000 });
    const dropped = await pageState(page);
    // A batch file alone is no model: reported, the page keeps working.
    await page.setInputFiles('#files', [batches[0]]);
    await page.waitForFunction(() => window.macaw.errors.length > 0, null, { timeout: 60_000 });
    const bad = await pageState(page);
    // A text file: no model either.
    await page.setInputFiles('#files', [{ name: 'notes.txt', mimeType: 'text/plain', buffer: Buffer.from('not a model\n') }]);
    await page.waitForFunction(() => window.macaw.errors.length > 1, null, { timeout: 60_000 });
    const text = await pageState(page);
    // The model with a "batch" that is no safetensors file: the error names that file.
    await page.setInputFiles('#files', [
      { name: 'model.safetensors', mimeType: 'application/octet-stream', buffer: readFileSync(`${ROOT}/${MODEL}`) },
      { name: 'task-15.safetensors', mimeType: 'application/octet-stream', buffer: Buffer.from('garbage, not a batch') }]);
    await page.waitForFunction(() => window.macaw.errors.length > 2, null, { timeout: 60_000 });
    const badBatch = await pageState(page);
    return { ...info, picked, adapted, dropped, bad, text, badBatch };
  });
  const { picked, adapted, dropped, bad, text, badBatch } = r;
  assert.deepEqual(picked.results.errors, [], picked.status);
  assert.deepEqual(picked.results.files, {
    model: 'model.safetensors', envId: 'cheetah-vel',
    batches: VEL_TEST.map((k) => `task-${k}.safetensors`),
  });
  assert.deepEqual(picked.tasks, VEL_TEST);
  assert.match(picked.model, /^your files/);
  const run = adapted.results.cheetah.runs[0];
  assert.equal(run.task, 23);
  const n23 = nativeRun(23, 0);
  assert.ok(near(run.metaRet, n23.unadapted.ret, UNADAPTED_TOL),
    `task 23 from files: unadapted ${run.metaRet}, native ${n23.unadapted.ret}`);
  assert.ok(prefixDiff(run.metaRewards[0], n23.unadapted.rewards, PREFIX_STEPS) <= PREFIX_TOL);
  assert.ok(run.ret > run.metaRet + 50, `task 23 from files: adapted ${run.ret}, unadapted ${run.metaRet}`);
  assert.deepEqual(dropped.tasks, [7], 'the unnamed batch goes with the chosen task');
  assert.match(dropped.model, /my-model\.safetensors/);
  const d = dropped.results.cheetah.runs[0];
  assert.equal(d.task, 7);
  assert.ok(near(d.metaRet, nativeRun(7, 0).unadapted.ret, UNADAPTED_TOL), `task 7 dropped: unadapted ${d.metaRet}`);
  assert.ok(d.ret > d.metaRet, `task 7 dropped: adapted ${d.ret}, unadapted ${d.metaRet}`);
  assert.equal(bad.results.errors.length, 1);
  assert.match(bad.results.errors[0], /none of the files is a model: task-2\.safetensors: cannot load model/);
  assert.match(bad.status, /^error: none of the files is a model/);
  assert.deepEqual(bad.tasks, [7], 'the loaded model stays');
  assert.match(text.results.errors[1], /^none of the files is a model: notes\.txt: cannot load model/);
  assert.match(text.status, /^error: none of the files is a model: notes\.txt/);
  assert.match(badBatch.results.errors[2], /^task-15\.safetensors is not a batch file \(no safetensors header\)/);
  assert.match(badBatch.status, /^error: task-15\.safetensors is not a batch file/);
  assert.deepEqual(badBatch.tasks, [7], 'the loaded model and its batch stay');
  assert.match(badBatch.model, /my-model\.safetensors/);
  assertClean(r);
  console.log(`files: task 23 adapted ${run.ret.toFixed(2)}, unadapted ${run.metaRet.toFixed(2)} (native eval ` +
    `${n23.adapted.ret.toFixed(2)} / ${n23.unadapted.ret.toFixed(2)}); dropped: task 7 adapted ${d.ret.toFixed(2)}, ` +
    `unadapted ${d.metaRet.toFixed(2)}`);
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
