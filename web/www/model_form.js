// The model form (folded "Load your own model", by URL or from files): loads any MACAW model,
// adapts it on a batch file's task and rolls it out: point-robot models on the form's canvas
// against the never-adapted meta-policy (the point-goal demo), other models act once on a zero
// observation. Until a trained Cheetah model is there the form falls back to the test fixture
// (point-robot goals, quick-start network).
import { MacawPolicy } from './pkg/macaw_web.js';
import { pointGoalRollout, drawPointGoal } from './point_goal.js';
import { adaptOn, freePolicy } from './backend.js';
import { FAMILIES, START_FAMILY } from './families.js';
import { $, exists, fetchBytes, log, params, results } from './page.js';

// What the model form loads by default: the family's model and one of its batches.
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
let batchFile = null; // { name, bytes } from the file picker, used instead of the batch URL

// The form's fields from the query (model=, batch=, task=, steps=, goal=).
export function fillForm() {
  $('model-url').value = params.get('model') ?? DEFAULTS.model;
  $('batch-url').value = params.get('batch') ?? DEFAULTS.batch;
  $('batch-url').oninput = () => {
    batchFile = null; // a typed URL replaces a batch file from the picker
  };
  if (params.has('task')) $('task').value = params.get('task');
  if (params.has('steps')) $('steps').value = params.get('steps');
  if (params.has('goal')) $('goal').value = params.get('goal');
}

// The batch file ({ name, bytes }) adapt() uses instead of the batch URL; null: the URL.
export function useBatchFile(file) {
  batchFile = file;
  if (batchFile) $('batch-url').value = `(file) ${batchFile.name}`;
}

// The form's model: from its URL, or `file` ({ name, bytes }) from the file picker.
export async function loadModel(file = null) {
  let modelUrl = file ? file.name : $('model-url').value.trim();
  if (!file && !params.has('model') && modelUrl === DEFAULTS.model && !(await exists(modelUrl))) {
    log(`${DEFAULTS.model} is not there yet; using the test fixture (point-robot goals)`);
    modelUrl = FALLBACK.model;
    $('model-url').value = modelUrl;
    $('batch-url').value = FALLBACK.batch;
  }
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

export async function adapt() {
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

export function resetToMeta() {
  policy.reset();
  log('back to the meta-policy');
}

export function rollout() {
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
