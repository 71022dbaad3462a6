// Writes the page's native references, one fixture per committed demo model:
// web/e2e/fixtures/cheetah-vel-eval.json and cheetah-dir-eval.json (and web/www/start-states.json,
// the start states the page uses): what `native eval` gives for the committed model of the
// family adapted on its exported batches, one rollout per task and reset seed (seeds 0, 1, 2),
// with MuJoCo 3.17.0 (Cheetah-Vel: its 5 test tasks; Cheetah-Dir: tasks 0 and 1, forward and
// backward). For each rollout it keeps the start state that native's reset drew (ChaCha8 in
// Rust; the page cannot draw the same numbers, so it starts from these states, read from
// www/start-states.json), the returns, the per-step rewards and the first action.
// e2e/page.test.mjs compares the page's rollouts against them.
// Run from the repository root after `cargo build --release -p native` and scripts/web-build.sh
// (the test tasks come from the package):
//   node web/e2e/native-reference.mjs [path/to/native [family ...]]
// (default target/release/native and every family whose model is committed).
import { execFileSync } from 'node:child_process';
import { existsSync, mkdtempSync, readFileSync, rmSync, statSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { ROOT } from '../serve.mjs';
import { coreFamilies } from './core.mjs';

const NATIVE = process.argv[2] ?? join(ROOT, 'target/release/native');
// The test tasks of each family, from the core (web/e2e/core.mjs).
const CORE = await coreFamilies();
const FAMILIES = {
  'cheetah-vel': { name: 'Cheetah-Vel', tasks: CORE.cheetahVel.testTasks },
  'cheetah-dir': { name: 'Cheetah-Dir', tasks: CORE.cheetahDir.testTasks },
};
const SEEDS = [0, 1, 2];
const STARTS = join(ROOT, 'web/www/start-states.json');
const asked = process.argv.slice(3);
for (const f of asked) if (!FAMILIES[f]) throw new Error(`unknown family ${f}: one of ${Object.keys(FAMILIES).join(', ')}`);
const families = asked.length ? asked : Object.keys(FAMILIES).filter((f) => existsSync(join(ROOT, `models/${f}/model.safetensors`)));

// The reset state depends on the seed only (not on the task, nor on the family: both are the
// same HalfCheetah model with the same reset): one per seed for the page.
let starts = null;
function checkStarts(family, rollouts) {
  const mine = SEEDS.map((seed) => {
    const r = rollouts.find((x) => x.seed === seed);
    return { seed, qpos: r.qpos0, qvel: r.qvel0 };
  });
  for (const r of rollouts) {
    const s = mine[SEEDS.indexOf(r.seed)];
    if (JSON.stringify([s.qpos, s.qvel]) !== JSON.stringify([r.qpos0, r.qvel0])) throw new Error(`${family}: start depends on the task`);
  }
  if (starts && JSON.stringify(starts) !== JSON.stringify(mine)) throw new Error(`${family}: start states differ from the other family's`);
  starts = mine;
}

for (const family of families) {
  const { name, tasks } = FAMILIES[family];
  const model = `models/${family}/model.safetensors`;
  const batches = `models/${family}/batches`;
  const out = join(ROOT, `web/e2e/fixtures/${family}-eval.json`);
  const rollouts = [];
  const summaries = [];
  for (const seed of SEEDS) {
    const dir = mkdtempSync(join(tmpdir(), 'macaw-eval-'));
    try {
      const args = ['eval', '--model', model, '--batches', batches, '--tasks', tasks.join(','),
        '--rollouts', '1', '--seed', String(seed), '--json', '--out', dir];
      const summary = JSON.parse(execFileSync(NATIVE, args, { cwd: ROOT, encoding: 'utf8' }));
      summaries.push({ seed, command: `native ${args.slice(0, -2).join(' ')}`, ...summary });
      for (const task of tasks) {
        const read = (kind) => JSON.parse(readFileSync(join(dir, `${family}-task${task}-${kind}.json`), 'utf8'));
        const [ad, un] = [read('adapted'), read('unadapted')];
        if (ad.mujoco_version !== '3.17.0') throw new Error(`native runs MuJoCo ${ad.mujoco_version}`);
        if (ad.env !== family) throw new Error(`${model} is a ${ad.env} model`);
        if (ad.seed !== seed || JSON.stringify(ad.qpos[0]) !== JSON.stringify(un.qpos[0])) {
          throw new Error(`${family} task ${task}, seed ${seed}: the two rollouts do not share their start`);
        }
        const part = (r) => ({ ret: r.total_reward, rewards: r.rewards, firstAction: r.actions[0] });
        rollouts.push({
          task, seed, qpos0: ad.qpos[0], qvel0: ad.qvel[0], adapted: part(ad), unadapted: part(un),
        });
      }
    } finally {
      rmSync(dir, { recursive: true, force: true });
    }
  }
  checkStarts(family, rollouts);
  const fixture = {
    about: `native eval of the committed ${name} model on its exported batches; written by web/e2e/native-reference.mjs`,
    model,
    modelBytes: statSync(join(ROOT, model)).size,
    mujoco: '3.17.0',
    tasks,
    seeds: SEEDS,
    summaries,
    rollouts,
  };
  writeFileSync(out, JSON.stringify(fixture) + '\n');
  console.log(`wrote ${out}: ${rollouts.length} rollouts`);
  for (const s of summaries) console.log(`  seed ${s.seed}: adapted ${s.adapted.toFixed(2)}, unadapted ${s.unadapted.toFixed(2)}`);
}
if (starts) {
  writeFileSync(STARTS, JSON.stringify({
    about: 'native reset states of Cheetah-Vel and Cheetah-Dir (Cheetah::reset(seed), ChaCha8); written by web/e2e/native-reference.mjs',
    starts,
  }, null, 1) + '\n');
  console.log(`wrote ${STARTS}`);
}
