// The point-robot goal family of macaw_core::synthetic::PointGoal (its defaults: goals evenly
// spaced on a circle, a speed per unit action and a horizon), to roll a policy out in the page
// and draw it. The numbers come from the core: useCore() takes them from the wasm package's
// taskFamilies() (main.js calls it once the package is initialised).
export const FAMILY = { tasks: undefined, radius: undefined, speed: undefined, horizon: undefined };

// `families`: JSON.parse of the wasm package's taskFamilies().
export function useCore(families) {
  const { tasks, radius, speed, horizon } = families.pointGoal;
  Object.assign(FAMILY, { tasks, radius, speed, horizon });
}

export function goal(task) {
  const a = (2 * Math.PI * task) / FAMILY.tasks;
  return [FAMILY.radius * Math.cos(a), FAMILY.radius * Math.sin(a)];
}

// One deterministic episode from the origin; returns the return and the path.
export function pointGoalRollout(policy, task) {
  const g = goal(task);
  const pos = new Float32Array(2);
  const act = new Float32Array(2);
  const path = [[0, 0]];
  let ret = 0;
  for (let t = 0; t < FAMILY.horizon; t++) {
    policy.actInto(pos, act);
    for (let i = 0; i < 2; i++) pos[i] += FAMILY.speed * Math.max(-1, Math.min(1, act[i]));
    ret -= Math.hypot(pos[0] - g[0], pos[1] - g[1]);
    path.push([pos[0], pos[1]]);
  }
  return { ret, path };
}

export function drawPointGoal(canvas, task, runs) {
  const ctx = canvas.getContext('2d');
  const { width: w, height: h } = canvas;
  const s = w / 2.6;
  const X = (x) => w / 2 + s * x;
  const Y = (y) => h / 2 - s * y;
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = '#ddd';
  ctx.beginPath();
  ctx.arc(X(0), Y(0), s * FAMILY.radius, 0, 2 * Math.PI);
  ctx.stroke();
  for (let t = 0; t < FAMILY.tasks; t++) {
    const [gx, gy] = goal(t);
    ctx.fillStyle = t === task ? '#c62828' : '#bbb';
    ctx.beginPath();
    ctx.arc(X(gx), Y(gy), t === task ? 6 : 2, 0, 2 * Math.PI);
    ctx.fill();
  }
  runs.forEach((r, i) => {
    ctx.strokeStyle = r.color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    r.path.forEach(([x, y], k) => (k ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
    ctx.stroke();
    ctx.fillStyle = r.color;
    ctx.fillText(r.label, 8, 16 + 14 * i);
  });
}
