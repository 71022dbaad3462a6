// Measures the wasm package in headless Chromium: wasm size (raw, gzip -9), wasm load
// (fetch + compile + instantiate), and for Cheetah sizes with the standard configuration
// (random weights) model load, adaptation (one value + one policy step on 256 transitions)
// and time per action; with BACKEND=webgpu, adaptation on WebGPU too. Prints JSON; with a file
// argument also writes it there.
// Run: scripts/web-bench.sh (builds the release package first).
import { readFileSync, writeFileSync } from 'node:fs';
import { gzipSync } from 'node:zlib';
import { checkPackage, runPage } from './browser.mjs';

const wasm = readFileSync(checkPackage());
const runs = Number(process.env.RUNS ?? 30);
// BACKEND=webgpu also times adaptation on WebGPU (Chromium's software adapter here).
const webgpu = process.env.BACKEND === 'webgpu';
const r = await runPage(`auto=1&bench=1&runs=${runs}${webgpu ? '&backend=webgpu' : ''}`, { webgpu });
if (r.errors.length) {
  console.error(r.log);
  process.exit(1);
}
const out = {
  browser: `headless chromium ${r.browserVersion}`,
  wasmBytes: wasm.length,
  wasmGzipBytes: gzipSync(wasm, { level: 9 }).length,
  wasmInitMs: r.wasmInitMs,
  cheetah: r.bench,
};
const json = JSON.stringify(out, null, 2);
console.log(json);
if (process.argv[2]) writeFileSync(process.argv[2], json + '\n');
