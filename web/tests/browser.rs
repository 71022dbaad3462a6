//! The shared tests in wasm in a real browser: `wasm-pack test --headless --chrome web`
//! (Debian's chromium + chromium-driver, `CHROMEDRIVER=/usr/bin/chromedriver`).
#![cfg(target_family = "wasm")]

mod common;

use wasm_bindgen_test::{wasm_bindgen_test, wasm_bindgen_test_configure};

wasm_bindgen_test_configure!(run_in_browser);

shared_tests!(wasm_bindgen_test);

#[wasm_bindgen_test]
fn cheetah_default_config() {
    let (load_ms, adapt_ms, act_us) = common::cheetah_default_config();
    wasm_bindgen_test::console_log!(
        "browser wasm: load {load_ms:.1} ms, adapt {adapt_ms:.2} ms, act {act_us:.2} us"
    );
}

/// WebGPU (feature `webgpu`; `webdriver.json` starts Chromium with `--enable-unsafe-webgpu`,
/// which gives its software adapter): adaptation on the GPU gives the native adapted
/// actions, for one and two inner steps, and bad input is an error.
#[cfg(feature = "webgpu")]
#[wasm_bindgen_test]
async fn webgpu_adaptation_matches_native() {
    use macaw_web::webgpu::{init_webgpu, GpuAdapter};
    let adapter = init_webgpu().await.expect("WebGPU in Chromium");
    assert_eq!(init_webgpu().await.unwrap(), adapter, "set up once");
    let e = common::expected();
    let batch = macaw_web::batch_file::read(common::BATCH, 0, 2, 2).unwrap();
    for (steps, want) in [(1, &e.adapted), (2, &e.adapted_k2)] {
        let mut p = common::load();
        p.set_inner_steps(steps).unwrap();
        let gpu = GpuAdapter::new(&p).unwrap();
        let adapted = gpu.adapt_host(batch.clone()).await.unwrap();
        let ms = p.use_adapted(&adapted).unwrap();
        assert!(ms > 0.0 && p.adapted());
        let got = common::actions(&mut p, &e.obs);
        common::assert_close(&got, want, common::TOL, "actions adapted on the GPU");
        wasm_bindgen_test::console_log!("WebGPU ({adapter}): {steps} step(s) in {ms:.1} ms");
    }
    let p = common::load();
    let gpu = GpuAdapter::new(&p).unwrap();
    let mut bad = batch.clone();
    bad.mc_return[0] = f32::NAN;
    let err = gpu
        .adapt_host(bad)
        .await
        .err()
        .expect("NaN batch is an error");
    assert!(err.message().contains("NaN"), "{}", err.message());
    // The promise API checks like the CPU one: lengths whose sum wraps on wasm32, NaN
    // actions, a discount of 50 are rejections with a message, not traps.
    let (o, a, r, last) = (
        common::noise(10, 1),
        common::noise(10, 2),
        common::noise(5, 3),
        common::noise(4, 4),
    );
    let rejection = |promise: js_sys::Promise| async move {
        let err = wasm_bindgen_futures::JsFuture::from(promise)
            .await
            .expect_err("a bad batch is a rejection");
        String::from(js_sys::Error::from(err).message())
    };
    let msg = rejection(gpu.adapt_episodes(&o, &a, &r, &last, &[u32::MAX, 2], &[0, 1])).await;
    assert!(msg.contains("more than the 1048576 allowed"), "{msg}");
    let mut nan = a.clone();
    nan[3] = f32::NAN;
    let msg = rejection(gpu.adapt_episodes(&o, &nan, &r, &last, &[3, 2], &[0, 1])).await;
    assert!(msg.contains("actions contains NaN"), "{msg}");
    let mut d = batch.terminal_discount.clone();
    d[0] = 50.0;
    let msg = rejection(gpu.adapt(
        &batch.obs,
        &batch.actions,
        &batch.mc_return,
        &batch.terminal_obs,
        &d,
    ))
    .await;
    assert!(msg.contains("terminal_discount must be in [0, 1]"), "{msg}");
    // A policy adapted from another model is refused.
    let other = macaw_web::MacawPolicy::random_init("other", 2, 2, 0, None).unwrap();
    let adapted = GpuAdapter::new(&other)
        .unwrap()
        .adapt_host(batch)
        .await
        .unwrap();
    let mut p = common::load();
    let err = p.use_adapted(&adapted).expect_err("another model's policy");
    assert!(err.message().contains("another model"), "{}", err.message());
}
