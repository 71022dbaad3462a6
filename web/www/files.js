// Your own files: a model and its batch files from the file picker or dropped on the drop
// zone (folded "Load your own model").
import { MacawPolicy } from './pkg/macaw_web.js';
import { setFamily, setupCheetah, showMeta, useCheetahModel } from './cheetah_demo.js';
import { FAMILIES, batchLength } from './families.js';
import { adapt, loadModel, rollout, useBatchFile } from './model_form.js';
import { $, clog, guard, results } from './page.js';

// A file that loads as a MACAW model is the model; the others are batch files, matched to
// tasks by their names (`task-<k>.safetensors`, as `native meta-train` exports them; a single
// batch of another name goes with the chosen task). A Cheetah-Vel or Cheetah-Dir model (obs 20,
// act 6) replaces the page's cheetah and makes its family the page's (until another family is
// chosen, which loads that family's committed model); any other model goes to the model form
// below (point-robot models roll out on its canvas).
export async function loadFiles(fileList) {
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

// The file picker and the drop zone.
export function setupFiles() {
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
