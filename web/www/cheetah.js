// Cheetah-Vel and Cheetah-Dir on MuJoCo's official WebAssembly build (npm @mujoco/mujoco 3.17.0,
// the version the native build links), the same tasks as the native environment
// (native/src/envs/cheetah.rs): gym's HalfCheetah model, frame skip 5 (dt 0.05), observation
// (20) = qpos[1..9], qvel (9), torso position (3); episodes of 200 steps, no termination. The
// two families differ only in the task's reward (HalfCheetah takes it as a parameter, VEL or
// DIR below):
// - Cheetah-Vel: reward -|v_x - goal| - 0.05 |a|^2 with goal 0.075 (task + 1), 40 tasks and
//   the held-out test tasks of the standard split;
// - Cheetah-Dir: reward d v_x - 0.05 |a|^2 with d = +1 (task 0, forward) or -1 (task 1,
//   backward); train = test = both tasks.
// The code below does not define these numbers: useCore() takes them from the core
// (macaw_core::families through the wasm package's taskFamilies()), which the native
// environments are built from. main.js calls it once the package is initialised, before
// anything below runs.
// Start states (the same for both: same model, same reset): native's reset (qpos0 +
// U(-0.1, 0.1), qvel 0.1 N(0, 1), drawn with Rust's ChaCha8) for seeds 0, 1, 2, read from
// start-states.json (written by e2e/native-reference.mjs), so the page's rollouts start
// where `native eval --seed <s>` starts; other seeds draw the same distributions with the
// page's own generator below.
export let OBS_DIM;
export let ACT_DIM;
export let FRAME_SKIP;
export let EPISODE_LEN;
export let CTRL_COST;
export let NUM_TASKS;
// The held-out tasks of the standard split; the exporter writes one adaptation batch for each.
export let TEST_TASKS;
let RESET_QPOS_NOISE;
let RESET_QVEL_STD;
let GOALS; // Cheetah-Vel's goal velocity per task
let DIRECTIONS; // Cheetah-Dir's direction per task: +1 forward (task 0), -1 backward
export const goalVelocity = (task) => GOALS[task];
export const direction = (task) => DIRECTIONS[task];

// The task families: what the page needs of each (the reward of a step from v_x and |a|^2,
// the tasks, how to name a task, and the goal velocity where there is one). numTasks and
// testTasks are filled in by useCore().
export const VEL = {
  id: 'cheetah-vel',
  name: 'Cheetah-Vel',
  numTasks: undefined,
  testTasks: undefined,
  reward: (task, vx, sq) => -Math.abs(vx - goalVelocity(task)) - CTRL_COST * sq,
  goal: goalVelocity,
  describe: (task) => `goal ${goalVelocity(task).toFixed(3)} m/s`,
};
export const DIR = {
  id: 'cheetah-dir',
  name: 'Cheetah-Dir',
  numTasks: undefined,
  testTasks: undefined,
  reward: (task, vx, sq) => direction(task) * vx - CTRL_COST * sq,
  goal: () => null, // no goal velocity: as fast as it can in the task's direction
  describe: (task) => (direction(task) > 0 ? 'forward' : 'backward'),
};
export const FAMILIES = { [VEL.id]: VEL, [DIR.id]: DIR };

// Takes the families' numbers from the core: `families` is JSON.parse of the wasm package's
// taskFamilies().
export function useCore(families) {
  const { cheetah, cheetahVel, cheetahDir } = families;
  OBS_DIM = cheetah.obsDim;
  ACT_DIM = cheetah.actDim;
  FRAME_SKIP = cheetah.frameSkip;
  EPISODE_LEN = cheetah.episodeLen;
  CTRL_COST = cheetah.ctrlCost;
  RESET_QPOS_NOISE = cheetah.resetQposNoise;
  RESET_QVEL_STD = cheetah.resetQvelStd;
  NUM_TASKS = cheetahVel.numTasks;
  TEST_TASKS = cheetahVel.testTasks;
  GOALS = cheetahVel.goalVelocities;
  DIRECTIONS = cheetahDir.directions;
  Object.assign(VEL, { numTasks: cheetahVel.numTasks, testTasks: cheetahVel.testTasks });
  Object.assign(DIR, { numTasks: cheetahDir.numTasks, testTasks: cheetahDir.testTasks });
}

// A small seeded generator (mulberry32) so page runs are repeatable.
export function rng(seed) {
  let s = seed >>> 0;
  const uniform = () => {
    s = (s + 0x6d2b79f5) >>> 0;
    let t = s;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
  const normal = () => Math.sqrt(-2 * Math.log(1 - uniform())) * Math.cos(2 * Math.PI * uniform());
  return { uniform, normal };
}

export class HalfCheetah {
  // `mujoco`: the module of @mujoco/mujoco (`await loadMujoco()`); `xml`: the text of
  // models/mjcf/half_cheetah.xml (it includes no other file, so no virtual file system is
  // needed); `family`: VEL or DIR, whose reward `step` gives for `this.task` (both may be
  // changed between episodes). `free()` releases the MuJoCo objects (they live on the wasm
  // heap).
  constructor(mujoco, xml, family = VEL) {
    this.family = family;
    this.mj = mujoco;
    this.model = mujoco.MjModel.from_xml_string(xml);
    this.data = new mujoco.MjData(this.model);
    this.torso = mujoco.mj_name2id(this.model, mujoco.mjtObj.mjOBJ_BODY.value, 'torso');
    if (this.torso < 0) throw new Error('half_cheetah.xml has no body "torso"');
    this.dt = this.model.opt.timestep * FRAME_SKIP;
    this.task = 0;
    this.t = 0;
  }

  // The state as native's Sim::set_state sets it: reset, qpos and qvel, forward.
  setState(qpos, qvel) {
    const { mj, model, data } = this;
    mj.mj_resetData(model, data);
    data.qpos.set(qpos);
    data.qvel.set(qvel);
    mj.mj_forward(model, data);
    this.t = 0;
  }

  // Start state: `start` is { qpos, qvel } (e.g. native's), or a generator from rng() for
  // a fresh draw of the reset noise.
  start(start) {
    if (start.qpos) this.setState(start.qpos, start.qvel);
    else this.reset(start);
  }

  // Native's reset noise, drawn with the page's generator.
  reset(random) {
    const { model } = this;
    const q0 = model.qpos0;
    const qpos = Array.from({ length: model.nq },
      (_, i) => q0[i] - RESET_QPOS_NOISE + 2 * RESET_QPOS_NOISE * random.uniform());
    const qvel = Array.from({ length: model.nv }, () => RESET_QVEL_STD * random.normal());
    this.setState(qpos, qvel);
  }

  // The views of data.qpos etc. point into the wasm heap and are fetched anew for each use
  // (a view made before the heap grows would be detached).
  observe(out = new Float32Array(OBS_DIM)) {
    const { data } = this;
    const qpos = data.qpos;
    const qvel = data.qvel;
    const xpos = data.xpos;
    for (let i = 0; i < 8; i++) out[i] = qpos[i + 1];
    for (let i = 0; i < 9; i++) out[8 + i] = qvel[i];
    for (let i = 0; i < 3; i++) out[17 + i] = xpos[3 * this.torso + i];
    return out;
  }

  // One environment step; returns { reward, vx, done }.
  step(action) {
    const { mj, model, data } = this;
    const x0 = data.qpos[0];
    // As native: the f32 action goes to ctrl (MuJoCo clamps it to ctrlrange [-1, 1]; the
    // clamp here is the same), the control cost uses the action as given.
    const ctrl = data.ctrl;
    let sq = 0;
    for (let i = 0; i < ACT_DIM; i++) {
      ctrl[i] = Math.max(-1, Math.min(1, action[i]));
      sq += action[i] * action[i];
    }
    for (let k = 0; k < FRAME_SKIP; k++) mj.mj_step(model, data);
    const vx = (data.qpos[0] - x0) / this.dt;
    this.t += 1;
    return {
      reward: this.family.reward(this.task, vx, sq),
      vx,
      done: this.t >= EPISODE_LEN,
    };
  }

  free() {
    this.data.delete();
    this.model.delete();
  }
}

// Runs `episodes` episodes of `steps` steps with the policy's actions plus Gaussian noise of
// standard deviation `noise`, recording what MacawPolicy.adaptEpisodes takes.
export function collect(env, policy, { episodes, steps, noise, random, onStep }) {
  const n = episodes * steps;
  const rec = {
    obs: new Float32Array(n * OBS_DIM),
    actions: new Float32Array(n * ACT_DIM),
    rewards: new Float32Array(n),
    lastObs: new Float32Array(episodes * OBS_DIM),
    lengths: new Uint32Array(episodes).fill(steps),
    terminated: new Uint8Array(episodes), // cut by the time limit, never terminated
  };
  const obs = new Float32Array(OBS_DIM);
  const act = new Float32Array(ACT_DIM);
  let t = 0;
  for (let e = 0; e < episodes; e++) {
    env.start(random);
    for (let k = 0; k < steps; k++, t++) {
      env.observe(obs);
      policy.actInto(obs, act);
      for (let i = 0; i < ACT_DIM; i++) act[i] = Math.max(-1, Math.min(1, act[i] + noise * random.normal()));
      const r = env.step(act);
      rec.obs.set(obs, t * OBS_DIM);
      rec.actions.set(act, t * ACT_DIM);
      rec.rewards[t] = r.reward;
      onStep?.(env);
    }
    rec.lastObs.set(env.observe(obs), e * OBS_DIM);
  }
  return rec;
}

// One deterministic episode from `start` ({ qpos, qvel }, or a generator: see
// HalfCheetah.start); returns { ret, rewards: [...], vx: [...], x0 } (x0: the torso's x after
// the reset); calls onStep(env, t) after each step.
export function rollout(env, policy, { start, steps = EPISODE_LEN, onStep } = {}) {
  env.start(start);
  const x0 = env.data.qpos[0];
  const obs = new Float32Array(OBS_DIM);
  const act = new Float32Array(ACT_DIM);
  const vx = [];
  const rewards = [];
  let ret = 0;
  for (let t = 0; t < steps; t++) {
    policy.actInto(env.observe(obs), act);
    const r = env.step(act);
    ret += r.reward;
    rewards.push(r.reward);
    vx.push(r.vx);
    onStep?.(env, t);
  }
  return { ret, rewards, vx, x0 };
}
