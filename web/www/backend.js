// The wasm package: loading it, and where adaptation runs: the CPU (default) or WebGPU
// (the "adaptation runs on" choice, #backend), falling back to the CPU with the reason where
// WebGPU cannot be used. Acting always runs on the CPU: an adapted policy from the GPU becomes
// the MacawPolicy's own.
// The namespace import: initWebGpu and GpuAdapter exist only in a package built with the
// `webgpu` feature.
import * as wasm from './pkg/macaw_web.js';
import { $, log, params, results } from './page.js';

export let webgpuName = null; // the adapter, once set up
let webgpuError = null; // why WebGPU cannot be used, once known
const gpuAdapters = new Map(); // MacawPolicy -> { gpu: GpuAdapter, steps }

// Initialises the wasm package (its load time in results.wasmInitMs); returns the task
// families of the core (JSON.parse of taskFamilies()).
export async function loadWasm() {
  const t0 = performance.now();
  await wasm.default();
  results.wasmInitMs = performance.now() - t0;
  return JSON.parse(wasm.taskFamilies());
}

function webgpuOffered() {
  return Boolean(navigator.gpu) && typeof wasm.initWebGpu === 'function';
}

// The backend choice: WebGPU is offered where the browser has it and the package was built
// with it; backend= of the query chooses.
export function setupBackendChoice() {
  $('backend').querySelector('option[value=webgpu]').disabled = !webgpuOffered();
  if (params.has('backend')) $('backend').value = params.get('backend');
  $('backend').onchange = () => {
    webgpuError = null; // try again when chosen again
  };
}

// 'webgpu' when it is chosen and works, otherwise 'cpu' (saying why once).
export async function backendInUse() {
  if ($('backend').value !== 'webgpu') return 'cpu';
  if (!webgpuName && !webgpuError) {
    try {
      if (!webgpuOffered()) {
        throw new Error(navigator.gpu ? 'this wasm package was built without the webgpu feature'
          : 'this browser has no WebGPU (navigator.gpu is missing)');
      }
      webgpuName = await wasm.initWebGpu();
      log(`WebGPU adapter: ${webgpuName}`);
    } catch (e) {
      webgpuError = e instanceof Error ? e.message : String(e);
      log(`WebGPU is not available (${webgpuError}); adapting on the CPU`);
    }
  }
  results.webgpu = { adapter: webgpuName, error: webgpuError };
  if (webgpuError) {
    $('backend').value = 'cpu';
    return 'cpu';
  }
  return 'webgpu';
}

// A new GPU copy of a policy's model (the caller frees it).
export const newGpuAdapter = (p) => new wasm.GpuAdapter(p);

// The GPU copy of a policy's model (made again when its inner steps change).
function gpuAdapterOf(p) {
  let entry = gpuAdapters.get(p);
  if (!entry || entry.steps !== p.innerSteps) {
    entry?.gpu.free();
    entry = { gpu: newGpuAdapter(p), steps: p.innerSteps };
    gpuAdapters.set(p, entry);
  }
  return entry.gpu;
}

// Frees a policy and its GPU copy.
export function freePolicy(p) {
  gpuAdapters.get(p)?.gpu.free();
  gpuAdapters.delete(p);
  p?.free();
}

// Adapts `p` with `call(target)`, where target is the policy itself (CPU: returns the
// milliseconds) or its GpuAdapter (WebGPU: a promise of an AdaptedPolicy); returns the
// milliseconds and where it ran.
export async function adaptOn(p, call) {
  const where = await backendInUse();
  if (where === 'cpu') return { ms: call(p), where };
  const adapted = await call(gpuAdapterOf(p));
  try {
    return { ms: p.useAdapted(adapted), where };
  } finally {
    adapted.free();
  }
}
