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

/// Feature `webgpu` under Node, which has no WebGPU: the set-up rejects with a message that
/// says so, and a GPU adapter cannot be made before it (errors, not panics).
#[cfg(feature = "webgpu")]
#[wasm_bindgen_test]
async fn webgpu_without_navigator_gpu_is_an_error() {
    use macaw_web::webgpu::{init_webgpu, GpuAdapter};
    let p = common::load();
    let err = GpuAdapter::new(&p).err().expect("no set-up yet");
    assert!(err.message().contains("not set up"), "{}", err.message());
    let err = init_webgpu().await.expect_err("Node has no WebGPU");
    assert!(err.message().contains("no WebGPU"), "{}", err.message());
    // The CPU path still works after the failed set-up.
    let mut p = common::load();
    p.adapt_batch_file(common::BATCH, 0).unwrap();
    assert!(p.adapted());
}
