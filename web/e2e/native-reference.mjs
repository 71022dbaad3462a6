// Writes web/e2e/fixtures/cheetah-vel-eval.json (and web/www/start-states.json, the start
// states the page uses): what `native eval` gives for the committed
// Cheetah-Vel model adapted on its exported batches, one rollout per test task and reset
// seed (seeds 0, 1, 2), with MuJoCo 3.17.0. For each rollout it keeps the start state that
// native's reset drew (ChaCha8 in Rust; the page cannot draw the same numbers, so it starts
// from these states, read from www/start-states.json), the returns, the per-step rewards
// and the first action. e2e/page.test.mjs compares the page's rollouts against it.
// Run from the repository root after `cargo build --release -p native`:
//   node web/e2e/native-reference.mjs [path/to/native]   (default target/release/native)
import { execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, statSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { ROOT } from '../serve.mjs';

const NATIVE = process.argv[2] ?? join(ROOT, 'target/release/native');
const MODEL = 'models/cheetah-vel/model.safetensors';
const BATCHES = 'models/cheetah-vel/batches';
const TASKS = [2, 7, 15, 23, 26];
const SEEDS = [0, 1, 2];
const OUT = join(ROOT, 'web/e2e/fixtures/cheetah-vel-eval.json');
const STARTS = join(ROOT, 'web/www/start-states.json');

const rollouts = [];
const summaries = [];
for (const seed of SEEDS) {
  const dir = mkdtempSync(join(tmpdir(), 'macaw-eval-'));
  try {
    const args = ['eval', '--model', MODEL, '--batches', BATCHES, '--tasks', TASKS.join(','),
      '--rollouts', '1', '--seed', String(seed), '--json', '--record', dir];
    const summary = JSON.parse(execFileSync(NATIVE, args, { cwd: ROOT, encoding: 'utf8' }));
    summaries.push({ seed, command: `native ${args.slice(0, -2).join(' ')}`, ...summary });
    for (const task of TASKS) {
      const read = (kind) => JSON.parse(readFileSync(join(dir, `cheetah-vel-task${task}-${kind}.json`), 'utf8'));
      const [ad, un] = [read('adapted'), read('unadapted')];
      if (ad.mujoco_version !== '3.17.0') throw new Error(`native runs MuJoCo ${ad.mujoco_version}`);
      if (ad.seed !== seed || JSON.stringify(ad.qpos[0]) !== JSON.stringify(un.qpos[0])) {
        throw new Error(`task ${task}, seed ${seed}: the two rollouts do not share their start`);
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
const fixture = {
  about: 'native eval of the committed Cheetah-Vel model on its exported batches; written by web/e2e/native-reference.mjs',
  model: MODEL,
  modelBytes: statSync(join(ROOT, MODEL)).size,
  mujoco: '3.17.0',
  tasks: TASKS,
  seeds: SEEDS,
  summaries,
  rollouts,
};
writeFileSync(OUT, JSON.stringify(fixture) + '\n');
// The reset state depends on the seed only (not on the task): one per seed for the page.
const starts = SEEDS.map((seed) => {
  const r = rollouts.find((x) => x.seed === seed);
  return { seed, qpos: r.qpos0, qvel: r.qvel0 };
});
for (const r of rollouts) {
  const s = starts[SEEDS.indexOf(r.seed)];
  if (JSON.stringify([s.qpos, s.qvel]) !== JSON.stringify([r.qpos0, r.qvel0])) throw new Error('start depends on the task');
}
writeFileSync(STARTS, JSON.stringify({
  about: 'native reset states of Cheetah-Vel (Cheetah::reset(seed), ChaCha8); written by web/e2e/native-reference.mjs',
  starts,
}, null, 1) + '\n');
console.log(`wrote ${OUT}: ${rollouts.length} rollouts; ${STARTS}`);
for (const s of summaries) console.log(`seed ${s.seed}: adapted ${s.adapted.toFixed(2)}, unadapted ${s.unadapted.toFixed(2)}`);
