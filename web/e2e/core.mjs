// The task families' numbers of the core as the page gets them (the wasm package's
// taskFamilies(), macaw_core::families), for the tests and scripts that check the page: they
// read the test split and the sizes from here instead of holding copies of them.
import { existsSync, readFileSync } from 'node:fs';

const PKG = new URL('../www/pkg/', import.meta.url);

// JSON.parse of taskFamilies(), from the built package (scripts/web-build.sh).
export async function coreFamilies() {
  const wasmFile = new URL('macaw_web_bg.wasm', PKG);
  if (!existsSync(wasmFile)) {
    throw new Error('web/www/pkg is missing: build it with scripts/web-build.sh (or scripts/web-serve.sh)');
  }
  const { default: init, taskFamilies } = await import(new URL('macaw_web.js', PKG).href);
  await init({ module_or_path: readFileSync(wasmFile) });
  return JSON.parse(taskFamilies());
}
