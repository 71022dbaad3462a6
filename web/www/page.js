// What every part of the demo page shares: the repository root it fetches from, the query,
// the results collected in `window.macaw` for the end-to-end test, the two logs and the
// error line, fetching, and number formatting.
export const ROOT = new URL('../../', import.meta.url);
export const params = new URLSearchParams(location.search);

export const $ = (id) => document.getElementById(id);
export const results = { errors: [] };
window.macaw = results;

// The log of the model form and the benchmark (folded "Benchmark and log").
export function log(line) {
  $('log').textContent += line + '\n';
}
// The log of the Cheetah part ("More runs").
export function clog(line) {
  $('cheetah-log').textContent += line + '\n';
}
// An error: in the status line under the result boxes, in the log and in results.errors.
export function fail(e) {
  const msg = e instanceof Error ? e.message : String(e);
  results.errors.push(msg);
  $('status').textContent = 'error: ' + msg;
  const el = document.createElement('div');
  el.className = 'error';
  el.textContent = 'error: ' + msg;
  $('log').appendChild(el);
}
// `f` (an event handler) with its errors reported by fail() instead of thrown.
export function guard(f) {
  return async (...args) => {
    try {
      await f(...args);
    } catch (e) {
      fail(e);
    }
  };
}

// A file of the repository (path relative to its root) as bytes; an Error for an HTTP error.
export async function fetchBytes(path) {
  const res = await fetch(new URL(path, ROOT));
  if (!res.ok) throw new Error(`${path}: HTTP ${res.status}`);
  return new Uint8Array(await res.arrayBuffer());
}
// Whether a file of the repository is there (a HEAD request).
export async function exists(path) {
  try {
    return (await fetch(new URL(path, ROOT), { method: 'HEAD' })).ok;
  } catch {
    return false;
  }
}

export const fmt = (x, d = 1) => (Number.isFinite(x) ? x.toFixed(d) : '-');
export const mean = (v) => v.reduce((a, b) => a + b, 0) / v.length;
