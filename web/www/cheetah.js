// Cheetah-Vel on MuJoCo's WebAssembly build (npm mujoco-js), the same task as the native
// environment (native/src/envs/cheetah.rs): gym's HalfCheetah model, frame skip 5 (dt 0.05),
// observation (20) = qpos[1..9], qvel (9), torso position (3); reward
// -|v_x - goal| - 0.05 |a|^2 with goal 0.075 (task + 1); reset noise qpos + U(-0.1, 0.1),
// qvel + 0.1 N(0, 1); episodes of 200 steps, no termination. mujoco-js is MuJoCo 3.3.8, the
// native build 3.17.0: rollouts agree closely, not bit for bit.
export const OBS_DIM = 20;
export const ACT_DIM = 6;
export const FRAME_SKIP = 5;
export const EPISODE_LEN = 200;
export const CTRL_COST = 0.05;
export const NUM_TASKS = 40;
// The held-out tasks of the standard split (native/src/envs/cheetah.rs VEL_TEST); the
// exporter writes one adaptation batch for each.
export const TEST_TASKS = [2, 7, 15, 23, 26];
export const goalVelocity = (task) => 0.075 * (task + 1);

const MJOBJ_BODY = 1;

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

export class CheetahVel {
  // `mujoco` from mujoco-js's loader, `xml` the text of models/mjcf/half_cheetah.xml.
  constructor(mujoco, xml) {
    this.mj = mujoco;
    try {
      mujoco.FS.mkdir('/macaw');
      mujoco.FS.mount(mujoco.MEMFS, { root: '.' }, '/macaw');
    } catch {
      // already mounted by an earlier instance
    }
    mujoco.FS.writeFile('/macaw/half_cheetah.xml', xml);
    this.model = mujoco.MjModel.loadFromXML('/macaw/half_cheetah.xml');
    this.data = new mujoco.MjData(this.model);
    this.torso = mujoco.mj_name2id(this.model, MJOBJ_BODY, 'torso');
    this.dt = this.model.opt.timestep * FRAME_SKIP;
    this.task = 0;
    this.t = 0;
  }

  reset(random) {
    const { mj, model, data } = this;
    mj.mj_resetData(model, data);
    const qpos = data.qpos;
    for (let i = 0; i < model.nq; i++) qpos[i] += -0.1 + 0.2 * random.uniform();
    const qvel = data.qvel;
    for (let i = 0; i < model.nv; i++) qvel[i] += 0.1 * random.normal();
    mj.mj_forward(model, data);
    this.t = 0;
  }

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
      reward: -Math.abs(vx - goalVelocity(this.task)) - CTRL_COST * sq,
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
    env.reset(random);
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

// One deterministic episode; returns { ret, rewards: [...], vx: [...], x0 } (x0: the torso's
// x after the reset); calls onStep(env, t) after each step.
export function rollout(env, policy, { random, steps = EPISODE_LEN, onStep } = {}) {
  env.reset(random);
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
