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
// This module wires the parts together: page.js (shared utilities), backend.js (the wasm
// package, CPU or WebGPU), families.js (where the Cheetah families' files are),
// cheetah_demo.js with replay.js (the Cheetah part), model_form.js (the model form and the
// point-goal demo), files.js (your own files) and bench.js (the benchmark).
import * as pointGoal from './point_goal.js';
import * as cheetahEnv from './cheetah.js';
import { loadWasm, setupBackendChoice } from './backend.js';
import { bench } from './bench.js';
import { adaptChosen, offerFamilies, runCheetah, setupCheetah, showMeta, useFamily } from './cheetah_demo.js';
import { BAD_FAMILY } from './families.js';
import { setupFiles } from './files.js';
import { adapt, fillForm, loadModel, resetToMeta, rollout, useBatchFile } from './model_form.js';
import { $, fail, guard, params, results } from './page.js';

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
