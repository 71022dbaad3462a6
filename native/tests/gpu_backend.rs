//! The GPU backend (feature `wgpu`): burn-wgpu computes what the CPU computes. Meta-steps of a
//! learner on the GPU (burn's implementation) follow those of a CPU learner (the host engine),
//! adaptation on the GPU gives the CPU's adapted parameters, and `meta-train --backend wgpu`
//! follows the CPU run and resumes exactly. In CI this runs on mesa's software Vulkan driver
//! (lavapipe, `scripts/setup-vulkan.sh`):
//! `cargo test -p native --features wgpu --test gpu_backend`. Without the feature only the
//! error of `--backend wgpu` is tested.

mod support;

#[cfg(feature = "wgpu")]
#[path = "../../core/tests/common/mod.rs"]
mod core_common;

use native::mujoco::default_models_dir;
use native::train;
use support::tiny_run::{tiny_config, tmp};

/// The core's GPU backend against its CPU host engine, on random networks and batches.
#[cfg(feature = "wgpu")]
mod core_backend {
    use super::core_common::{assert_same_losses, host_batch, random_batch, rel, small_config};
    use burn::tensor::Tensor;
    use macaw_core::adapt::{adapt, AdaptOptions, InitialStates};
    use macaw_core::batch::TaskBatch;
    use macaw_core::gpu::{self, Gpu};
    use macaw_core::host::HostModel;
    use macaw_core::meta::Engine;
    use macaw_core::model::layout_for;
    use macaw_core::{Cpu, MetaLearner, Params};

    const OBS: usize = 4;
    const ACT: usize = 3;

    fn to_gpu(batch: &TaskBatch<Cpu>, device: &gpu::GpuDevice) -> TaskBatch<Gpu> {
        batch.map(|t| Tensor::<Gpu, 3>::from_data(t.into_data(), device))
    }

    #[test]
    fn an_adapter_is_found() {
        let adapter = gpu::adapter().expect("a GPU adapter (in CI: lavapipe)");
        eprintln!("GPU adapter: {adapter}");
        assert!(!adapter.name.is_empty());
    }

    #[test]
    fn gpu_learner_takes_the_steps_of_the_cpu_learner() {
        let device = gpu::device().unwrap();
        let config = small_config();
        let layout = layout_for(&config, OBS, ACT);
        let params = Params::<Cpu>::init(&layout, 2, &Default::default());
        let start = params.to_host();
        let mut cpu = MetaLearner::new(layout.clone(), config.clone(), params).unwrap();
        let gpu_params = Params::<Gpu>::from_host(&layout, &start, &device);
        let mut gpu = MetaLearner::new(layout.clone(), config, gpu_params)
            .unwrap()
            .with_engine(Engine::Tensor);
        for step in 0..3 {
            let inner = random_batch(20 + step, 3, 16, OBS, ACT);
            let outer = random_batch(40 + step, 3, 16, OBS, ACT);
            let a = cpu.step(&inner, &outer).unwrap();
            let b = gpu
                .step(&to_gpu(&inner, &device), &to_gpu(&outer, &device))
                .unwrap();
            assert_same_losses(&a, &b, 1e-4, &format!("step {step}, CPU vs GPU"));
        }
        let mut moved = 0.0f64;
        for (i, spec) in layout.tensors.iter().enumerate() {
            let (c, g) = (&cpu.host_params()[i], &gpu.host_params()[i]);
            let r = rel(g, c);
            assert!(r < 1e-4, "{} after 3 steps differs by {r:e}", spec.name);
            moved = moved.max(rel(c, &start[i]));
        }
        assert!(moved > 1e-5, "three Adam steps did not move the parameters");
        assert_ne!(
            cpu.host_params(),
            gpu.host_params(),
            "bitwise equal: the GPU learner did not compute on the GPU"
        );
    }

    #[test]
    fn adaptation_on_the_gpu_equals_the_cpu() {
        let device = gpu::device().unwrap();
        let config = small_config();
        let layout = layout_for(&config, OBS, ACT);
        let params = Params::<Cpu>::init(&layout, 5, &Default::default());
        let batch = random_batch(9, 1, 31, OBS, ACT);
        let model = HostModel::new(layout.clone(), config.clone(), params.to_host());
        let cpu = model.adapt(&host_batch(&batch)).unwrap();
        let gpu_params = Params::<Gpu>::from_host(&layout, &params.to_host(), &device);
        let adapted = adapt(
            &layout,
            &config,
            &gpu_params,
            &InitialStates::new(&layout, &gpu_params),
            &to_gpu(&batch, &device),
            AdaptOptions::default(),
        );
        let host = |ts: Vec<Tensor<Gpu, 2>>| -> Vec<Vec<f32>> {
            ts.into_iter()
                .map(|t| t.into_data().to_vec::<f32>().unwrap())
                .collect()
        };
        for (i, (g, c)) in host(adapted.value.thetas())
            .iter()
            .zip(&cpu.value)
            .enumerate()
        {
            let r = rel(g, c);
            assert!(r < 1e-5, "adapted value layer {i} differs by {r:e}");
        }
        for (i, (g, c)) in host(adapted.policy.body.thetas())
            .iter()
            .zip(&cpu.policy)
            .enumerate()
        {
            let r = rel(g, c);
            assert!(r < 1e-5, "adapted policy layer {i} differs by {r:e}");
        }
        assert!(
            rel(&cpu.policy[0], &model.meta_policy()[0]) > 1e-6,
            "adaptation did not move the policy"
        );
    }
}

/// Without the `wgpu` feature, `--backend wgpu` stops with an error that says how to build it.
#[cfg(not(feature = "wgpu"))]
#[test]
fn gpu_backend_needs_the_wgpu_feature() {
    // No data needed: the backend is checked before anything is read.
    let err = train::run_with_backend(
        &tiny_config(tmp("gpu-off-data"), 2),
        &tmp("gpu-off"),
        &default_models_dir(),
        false,
        true,
        train::TrainBackend::Wgpu,
    )
    .unwrap_err();
    assert!(err.to_string().contains("--features wgpu"), "{err}");
}

/// `--backend wgpu` (in CI on mesa's software Vulkan driver): the GPU run follows the CPU run
/// to f32 rounding, and a GPU run killed after its checkpoint resumes to the uninterrupted
/// GPU run's result.
#[cfg(feature = "wgpu")]
#[test]
fn gpu_backend_follows_the_cpu_and_resumes() {
    use native::envs::EnvName;
    use support::tiny_run::make_data;
    use train::TrainBackend::Wgpu;
    let data = tmp("gpu-data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();
    let cfg = tiny_config(data.clone(), 4);
    let cpu = train::run(&cfg, &tmp("gpu-cpu"), &models, false, true).unwrap();
    let gpu = train::run_with_backend(&cfg, &tmp("gpu-full"), &models, false, true, Wgpu).unwrap();
    let (c, g) = (cpu.model.params.to_host(), gpu.model.params.to_host());
    let start = train::initial_model(&cfg).unwrap().params.to_host();
    for (i, spec) in cpu.model.layout.tensors.iter().enumerate() {
        let r = core_common::rel(&g[i], &c[i]);
        assert!(r <= 1e-4, "{}: GPU and CPU differ by {r:e}", spec.name);
    }
    assert_ne!(c, start, "four meta-steps moved the parameters");
    // Bitwise equality would mean the "GPU" run computed on the CPU's host engine.
    assert_ne!(c, g, "the GPU run rounds differently from the CPU run");

    let part = tmp("gpu-part");
    let mut short = cfg.clone();
    short.steps = 2;
    train::run_with_backend(&short, &part, &models, false, true, Wgpu).unwrap();
    std::fs::write(
        part.join("config.json"),
        serde_json::to_string(&cfg).unwrap(),
    )
    .unwrap();
    let resumed = train::run_with_backend(&cfg, &part, &models, true, true, Wgpu).unwrap();
    assert_eq!(
        resumed.model.params.to_host(),
        g,
        "resumed == uninterrupted on the GPU"
    );
}
