// A minimal line plot on a canvas: series of y values over steps, plus horizontal lines.
export function plot(canvas, { series, hlines = [], yLabel = '', xMax }) {
  const g = canvas.getContext('2d');
  const { width: w, height: h } = canvas;
  const pad = { l: 42, r: 10, t: 10, b: 24 };
  g.clearRect(0, 0, w, h);
  const ys = series.flatMap((s) => s.y).concat(hlines.map((l) => l.y));
  let lo = Math.min(0, ...ys);
  let hi = Math.max(1, ...ys);
  if (hi - lo < 1e-6) hi = lo + 1;
  const n = xMax ?? Math.max(1, ...series.map((s) => s.y.length));
  const X = (i) => pad.l + ((w - pad.l - pad.r) * i) / n;
  const Y = (v) => h - pad.b - ((h - pad.t - pad.b) * (v - lo)) / (hi - lo);
  g.strokeStyle = '#bbb';
  g.strokeRect(pad.l, pad.t, w - pad.l - pad.r, h - pad.t - pad.b);
  g.fillStyle = '#555';
  g.font = '11px sans-serif';
  g.fillText(hi.toFixed(2), 2, pad.t + 8);
  g.fillText(lo.toFixed(2), 2, h - pad.b);
  g.fillText(yLabel, pad.l + 4, h - 6);
  for (const l of hlines) {
    g.strokeStyle = l.color;
    g.setLineDash([5, 4]);
    g.beginPath();
    g.moveTo(X(0), Y(l.y));
    g.lineTo(X(n), Y(l.y));
    g.stroke();
    g.setLineDash([]);
  }
  series.forEach((s, k) => {
    g.strokeStyle = s.color;
    g.lineWidth = 1.5;
    g.beginPath();
    s.y.forEach((v, i) => (i ? g.lineTo(X(i), Y(v)) : g.moveTo(X(i), Y(v))));
    g.stroke();
    g.fillStyle = s.color;
    g.fillText(s.label, w - pad.r - 170, pad.t + 14 + 13 * k);
  });
}
