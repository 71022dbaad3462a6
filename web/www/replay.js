// The Cheetah part's view: the result boxes (unadapted return, adapted return, gain) and the
// replay of a rollout pair in real time, in a loop: both cheetahs in the MuJoCo scene (the
// meta-policy as a ghost on the left, the adapted policy on the right), the velocity and
// return plots and the numbers under them.
import { $, fmt, results } from './page.js';

// The result boxes: unadapted return, adapted return (or what to press), the gain.
export function showGain(c, r) {
  $('ret-meta').textContent = fmt(r.metaRet);
  $('ret-adapted').textContent = r.adapted ? fmt(r.ret) : 'press Adapt';
  const gain = r.adapted ? r.ret - r.metaRet : NaN;
  $('ret-gain').textContent = r.adapted ? (gain >= 0 ? '+' : '') + fmt(gain) : '-';
  $('ret-gain').className = 'big ' + (r.adapted ? (gain >= 0 ? 'good' : 'bad') : '');
  $('gain-note').textContent = `task ${r.task} (${c.sim.family.describe(r.task)}), ${c.env.EPISODE_LEN} steps ` +
    `(${(c.env.EPISODE_LEN * c.sim.dt).toFixed(0)} s) from ` +
    `native's reset state of seed 0` +
    (r.adapted ? `; adapted on ${r.transitions} ${r.data === 'batch' ? 'offline' : 'recorded'} transitions ` +
      `on the ${r.adaptedOn === 'cpu' ? 'CPU' : 'GPU'} in ${fmt(r.adaptMs, 1)} ms` : '') +
    (c.trained ? '' : ' (untrained model)');
  $('tag-right').textContent = r.adapted ? `after adaptation on task ${r.task}'s data` : 'the meta-policy: not adapted yet';
}


function cheetahStats(c, r, t, replay) {
  const { adapted, meta } = replay;
  const sum = (v, n) => v.slice(0, n).reduce((a, b) => a + b, 0);
  const n = t + 1;
  const row = (name, ro) => `${name.padEnd(10)}${sum(ro.rewards, n).toFixed(1).padStart(9)}` +
    `${ro.vx[t].toFixed(2).padStart(9)}${(sum(ro.vx, n) / n).toFixed(2).padStart(10)}` +
    `${(ro.qpos[t][0] - ro.x0).toFixed(1).padStart(10)}\n`;
  $('cheetah-stats').textContent =
    `step ${n}/${adapted.vx.length}, t = ${(n * c.sim.dt).toFixed(2)} s\n` +
    `${''.padEnd(10)}${'return'.padStart(9)}${'v_x'.padStart(9)}${'mean v_x'.padStart(10)}${'dist (m)'.padStart(10)}\n` +
    (adapted === meta ? row('meta', meta) : row('adapted', adapted) + row('unadapted', meta)) +
    (r.goal === null
      ? `task: run ${c.sim.family.describe(r.task)} (reward ${c.env.direction(r.task) > 0 ? '' : '-'}v_x - ${c.env.CTRL_COST} |a|^2)`
      : `${'goal pace'.padEnd(10)}${''.padStart(9)}${r.goal.toFixed(2).padStart(9)}${r.goal.toFixed(2).padStart(10)}` +
        `${(n * c.sim.dt * r.goal).toFixed(1).padStart(10)}`);
}

// Draws step t of a rollout pair: both cheetahs, the plots, the numbers.
function drawFrame(c, r, replay, t, ret) {
  const { adapted, meta } = replay;
  const n = adapted.qpos.length;
  if (c.view) {
    const { sim } = c;
    sim.data.qpos.set(meta.qpos[t]);
    sim.mj.mj_forward(sim.model, sim.data);
    c.view.place(0, sim.data);
    sim.data.qpos.set(adapted.qpos[t]);
    sim.mj.mj_forward(sim.model, sim.data);
    c.view.place(1, sim.data);
    c.view.marker(r.goal === null ? null : adapted.x0 + r.goal * (t + 1) * sim.dt);
    c.view.render();
  }
  const same = adapted === meta;
  c.plots.plot($('cheetah-plot'), {
    series: [
      { y: meta.vx.slice(0, t + 1), color: '#8a8f99', label: same ? 'meta-policy' : 'unadapted' },
      ...(same ? [] : [{ y: adapted.vx.slice(0, t + 1), color: '#1565c0', label: 'adapted' }]),
    ],
    hlines: r.goal === null ? [] : [{ y: r.goal, color: '#c62828' }],
    yLabel: r.goal === null ? `forward velocity (m/s); task: ${c.sim.family.describe(r.task)}` : 'forward velocity (m/s); dashed: goal',
    xMax: n,
  });
  c.plots.plot($('cheetah-return'), {
    series: [
      { y: ret.meta.slice(0, t + 1), color: '#8a8f99', label: `${same ? 'meta-policy' : 'unadapted'} ${ret.meta[t].toFixed(1)}` },
      ...(same ? [] : [{ y: ret.adapted.slice(0, t + 1), color: '#1565c0', label: `adapted ${ret.adapted[t].toFixed(1)}` }]),
    ],
    yLabel: 'return so far',
    xMax: n,
  });
  cheetahStats(c, r, t, replay);
}

const cumulative = (v) => v.reduce((acc, x) => (acc.push((acc.at(-1) ?? 0) + x), acc), []);

// Replays a rollout pair in real time, over and over (with a pause at the end), until the
// next replay starts; the first frame is drawn before it returns.
export function loopReplay(c, r, replay) {
  const id = ++c.replay;
  const ret = { meta: cumulative(replay.meta.rewards), adapted: cumulative(replay.adapted.rewards) };
  const n = replay.adapted.qpos.length;
  const dt = c.sim.dt * 1000;
  let t = 0;
  const tick = () => {
    if (id !== c.replay) return;
    drawFrame(c, r, replay, t, ret);
    results.frames = (results.frames ?? 0) + 1;
    t = (t + 1) % n;
    setTimeout(tick, t === 0 ? 1500 : dt);
  };
  tick();
}

