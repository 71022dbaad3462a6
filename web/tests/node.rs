//! The shared tests in wasm under Node: `wasm-pack test --node web`.
#![cfg(target_family = "wasm")]

mod common;

use wasm_bindgen_test::wasm_bindgen_test;

shared_tests!(wasm_bindgen_test);

#[wasm_bindgen_test]
fn cheetah_default_config() {
    let (load_ms, adapt_ms, act_us) = common::cheetah_default_config();
    wasm_bindgen_test::console_log!(
        "node wasm: load {load_ms:.1} ms, adapt {adapt_ms:.2} ms, act {act_us:.2} us"
    );
}
