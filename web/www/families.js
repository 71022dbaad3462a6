// The Cheetah families as the page serves them: where each family's exported model and
// per-task batches are, which family the query opens on (family=, with cheetah= and
// cheetahBatches= for that family), which tasks have a batch, and a batch file's length.
// What `native meta-train` / `native export` writes for a family: models/<family>/model.safetensors
// and models/<family>/batches/task-<k>.safetensors for every test task (Cheetah-Dir: its two
// tasks, which are also its training tasks).
// Name, task count and test tasks come from cheetah.js (the counts from the core); the page adds
// where the files are and which task it opens on.
import * as cheetahEnv from './cheetah.js';
import { exists, params } from './page.js';

const family = (id, page) => ({
  name: cheetahEnv.FAMILIES[id].name,
  // From the core, once main() has initialised the wasm package.
  get tasks() { return cheetahEnv.FAMILIES[id].numTasks; },
  get testTasks() { return cheetahEnv.FAMILIES[id].testTasks; },
  model: `models/${id}/model.safetensors`,
  batches: `models/${id}/batches`,
  ...page,
});
export const FAMILIES = {
  'cheetah-vel': family('cheetah-vel', {
    landingTask: 23, // the task the page opens on (where it has a batch)
    formTask: 15, // the model form's batch
  }),
  'cheetah-dir': family('cheetah-dir', {
    landingTask: 1, // backward: the meta-policy runs forward (web/README.md)
    formTask: 1,
  }),
};
// The family of the query (family=), to which cheetah=, cheetahBatches= and cheetahTask= apply.
export const URL_FAMILY = params.get('family') ?? 'cheetah-vel';
export const BAD_FAMILY = FAMILIES[URL_FAMILY] ? null
  : `unknown family=${URL_FAMILY}: one of ${Object.keys(FAMILIES).join(', ')}`;
export const START_FAMILY = BAD_FAMILY ? 'cheetah-vel' : URL_FAMILY;
export const modelUrlOf = (f) => (f === URL_FAMILY ? params.get('cheetah') ?? FAMILIES[f].model : FAMILIES[f].model);
const batchDirOf = (f) => (f === URL_FAMILY ? params.get('cheetahBatches') ?? FAMILIES[f].batches : FAMILIES[f].batches);
export const batchUrlOf = (f, task) => `${batchDirOf(f)}/task-${task}.safetensors`;

// The tasks of family `f` that have an exported batch, found by HEAD requests (once per
// family): the test tasks of the standard split, or where none of them has one, all tasks.
const batchTasks = new Map();
export function batchTasksOf(f) {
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
export function batchLength(bytes, name = 'the batch file') {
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
