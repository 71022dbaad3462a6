//! Fuzz targets (property tests over arbitrary and mutated bytes) for every reader of outside
//! bytes in macaw-core: the safetensors container (`TensorFile::from_bytes`), model files
//! (`model_file::from_bytes`), meta-training checkpoints (`checkpoint::from_bytes`), batch
//! files (`batch::read_batch_file`, `conformance::read_batch_file`) and the conformance entry
//! point (`conformance::run`).
//!
//! Each reader must return `Ok` or a typed error, never panic, abort or ask for a huge
//! allocation; a valid file that is not mutated must read back equal to what was written.
//! The runs are seeded (ChaCha, a fixed seed), so a failure reproduces; proptest stores the
//! seed of a failing case in `tests/fuzz-regressions/<target>.txt`, which is replayed first
//! on every later run (keep those files in git). Inputs that once failed are also kept as
//! plain tests at the end of this file.
//!
//! By hand, longer: `MACAW_FUZZ_CASES=20000 cargo test -p macaw-core --release --test
//! fuzz_readers`, and `MACAW_FUZZ_SEED=<u64>` for other inputs than the default seed's.

mod common;

use macaw_core::batch::{read_batch_file, HostBatch};
use macaw_core::model_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{checkpoint, conformance, Cpu, MacawModel, MetaLearner};
use proptest::prelude::*;

mod fuzz_support;
use fuzz_support::*;

// ---------------------------------------------------------------------------------------
// Valid inputs, made with the crate's own writers.

const OBS: usize = 3;
const ACT: usize = 2;

fn model() -> MacawModel<Cpu> {
    MacawModel::<Cpu>::init(
        "fuzz-env",
        OBS,
        ACT,
        common::small_config(),
        5,
        &Default::default(),
    )
    .unwrap()
}

fn model_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| model_file::to_bytes(&model()))
}

/// A checkpoint after two meta-steps (non-zero moments, step count 2).
fn checkpoint_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let m = model();
        let mut l =
            MetaLearner::new(m.layout.clone(), m.info.config.clone(), m.params.clone()).unwrap();
        for step in 0..2 {
            let i = common::random_batch(10 + step, 2, 9, OBS, ACT);
            let o = common::random_batch(20 + step, 2, 8, OBS, ACT);
            l.step(&i, &o).unwrap();
        }
        checkpoint::to_bytes(&m.info, &l)
    })
}

/// A conformance batch file of 2 tasks (6 inner, 5 outer transitions each).
fn conformance_batch_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let i = common::random_batch(1, 2, 6, OBS, ACT);
        let o = common::random_batch(2, 2, 5, OBS, ACT);
        conformance::batch_file(&i, &o).to_bytes()
    })
}

/// A one-task batch (the layout of `HostBatch::to_tensor_file`).
fn host_batch() -> HostBatch {
    let n = 4;
    let v = |k: usize, scale: f32| (0..k).map(|x| x as f32 * scale).collect::<Vec<f32>>();
    HostBatch {
        obs_dim: OBS,
        act_dim: ACT,
        len: n,
        obs: v(n * OBS, 0.1),
        actions: v(n * ACT, -0.05),
        mc_return: v(n, 1.5),
        terminal_obs: v(n * OBS, 0.2),
        terminal_discount: v(n, 0.25),
    }
}

/// A tensor file with tensors of several ranks and metadata.
fn container() -> TensorFile {
    let mut f = TensorFile::default();
    f.insert("a", vec![2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-3, 7.0]);
    f.insert("b", vec![4], vec![0.5; 4]);
    f.insert("c.d", vec![1, 1, 2], vec![-1.0, 1.0]);
    f.insert("empty", vec![0, 5], vec![]);
    f.metadata
        .insert("k".into(), "{\"n\": 12, \"v\": [1, 2]}".into());
    f
}

// ---------------------------------------------------------------------------------------
// Checks of what a reader returned.

/// A parsed container is self-consistent: every tensor holds as many values as its shape.
fn check_container(f: &TensorFile) -> Result<(), TestCaseError> {
    for (name, t) in &f.tensors {
        let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        prop_assert_eq!(
            n,
            Some(t.data.len()),
            "tensor {} of shape {:?}",
            name,
            t.shape
        );
    }
    Ok(())
}

/// A loaded model has every tensor of its layout, of the layout's size, all finite.
fn check_model(m: &MacawModel<Cpu>) -> Result<(), TestCaseError> {
    prop_assert!(m.info.obs_dim > 0 && m.info.act_dim > 0);
    let host = m.params.to_host();
    prop_assert_eq!(host.len(), m.layout.tensors.len());
    for (spec, v) in m.layout.tensors.iter().zip(&host) {
        prop_assert_eq!(v.len(), spec.numel(), "tensor {}", &spec.name);
        prop_assert!(v.iter().all(|x| x.is_finite()), "tensor {}", &spec.name);
    }
    Ok(())
}

fn check_batch(b: &HostBatch) -> Result<(), TestCaseError> {
    prop_assert!(b.len > 0);
    prop_assert_eq!(b.obs.len(), b.len * b.obs_dim);
    prop_assert_eq!(b.actions.len(), b.len * b.act_dim);
    prop_assert_eq!(b.mc_return.len(), b.len);
    prop_assert_eq!(b.terminal_obs.len(), b.len * b.obs_dim);
    prop_assert_eq!(b.terminal_discount.len(), b.len);
    prop_assert!(b.terminal_discount.iter().all(|d| (0.0..=1.0).contains(d)));
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Readers, each as one function of bytes with its checks.

fn read_container(bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(f) = read("TensorFile::from_bytes", || TensorFile::from_bytes(bytes))? {
        check_container(&f)?;
    }
    Ok(())
}

fn read_model(bytes: &[u8]) -> Result<(), TestCaseError> {
    let loaded = read("model_file::from_bytes", || {
        model_file::from_bytes::<Cpu>(bytes, &Default::default())
    })?;
    if let Ok(m) = loaded {
        check_model(&m)?;
    }
    Ok(())
}

fn read_checkpoint(bytes: &[u8]) -> Result<(), TestCaseError> {
    let loaded = read("checkpoint::from_bytes", || {
        checkpoint::from_bytes::<Cpu>(bytes, &Default::default())
    })?;
    if let Ok((info, l)) = loaded {
        // What the reader promises: step counts agree, moments finite, second moments >= 0.
        prop_assert_eq!(info.train_steps, l.optimizer.step);
        let adam = &l.optimizer;
        prop_assert_eq!(adam.m.len(), l.layout.tensors.len());
        prop_assert_eq!(adam.v.len(), l.layout.tensors.len());
        for (spec, (m, v)) in l.layout.tensors.iter().zip(adam.m.iter().zip(&adam.v)) {
            prop_assert_eq!(m.len(), spec.numel());
            prop_assert_eq!(v.len(), spec.numel());
            prop_assert!(m.iter().all(|x| x.is_finite()));
            prop_assert!(v.iter().all(|x| x.is_finite() && *x >= 0.0));
        }
    }
    Ok(())
}

/// Both batch readers on a file's bytes, for the small model's sizes and for task 0 and 1.
fn read_batches(bytes: &[u8]) -> Result<(), TestCaseError> {
    let Ok(file) = read("TensorFile::from_bytes", || TensorFile::from_bytes(bytes))? else {
        return Ok(());
    };
    for task in [0, 1, usize::MAX] {
        if let Ok(b) = read("batch::read_batch_file", || {
            read_batch_file(&file, task, OBS, ACT)
        })? {
            check_batch(&b)?;
            prop_assert_eq!((b.obs_dim, b.act_dim), (OBS, ACT));
        }
    }
    let both = read("conformance::read_batch_file", || {
        conformance::read_batch_file::<Cpu>(&file, OBS, ACT, &Default::default())
    })?;
    if let Ok((inner, outer)) = both {
        prop_assert_eq!(inner.tasks(), outer.tasks());
        for b in [&inner, &outer] {
            let [t, n, o] = b.obs.dims();
            prop_assert!(
                t > 0 && n > 0,
                "an empty batch was accepted: [{}, {}, {}]",
                t,
                n,
                o
            );
            prop_assert_eq!(o, OBS);
            prop_assert_eq!(b.actions.dims(), [t, n, ACT]);
            prop_assert_eq!(b.mc_return.dims(), [t, n, 1]);
            prop_assert_eq!(b.terminal_obs.dims(), [t, n, OBS]);
            prop_assert_eq!(b.terminal_discount.dims(), [t, n, 1]);
        }
    }
    Ok(())
}

/// The conformance computation on the valid model and a batch file's bytes.
fn run_conformance(batch: &[u8]) -> Result<(), TestCaseError> {
    let out = read("conformance::run", || {
        conformance::run::<Cpu>(model_bytes(), batch, &Default::default())
    })?;
    if let Ok(out) = out {
        let f = TensorFile::from_bytes(&out);
        prop_assert!(f.is_ok(), "conformance output does not parse");
        prop_assert!(f.unwrap().tensors.contains_key("objective"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The valid inputs read back (the properties below would pass for a reader that refuses
// everything without these).

#[test]
fn valid_inputs_read_back_equal() {
    let c = container();
    assert_eq!(TensorFile::from_bytes(&c.to_bytes()).unwrap(), c);

    let m = model();
    let back = model_file::from_bytes::<Cpu>(model_bytes(), &Default::default()).unwrap();
    assert_eq!(back.info, m.info);
    assert_eq!(back.params.to_host(), m.params.to_host());

    let (info, l) = checkpoint::from_bytes::<Cpu>(checkpoint_bytes(), &Default::default()).unwrap();
    assert_eq!((info.train_steps, l.optimizer.step), (2, 2));

    let b = host_batch();
    assert_eq!(
        read_batch_file(&b.to_tensor_file(), 0, OBS, ACT).unwrap(),
        b
    );
    let file = TensorFile::from_bytes(conformance_batch_bytes()).unwrap();
    let (inner, outer) =
        conformance::read_batch_file::<Cpu>(&file, OBS, ACT, &Default::default()).unwrap();
    assert_eq!((inner.tasks(), outer.tasks()), (2, 2));
    let out = conformance::run::<Cpu>(
        model_bytes(),
        conformance_batch_bytes(),
        &Default::default(),
    )
    .unwrap();
    assert!(TensorFile::from_bytes(&out).unwrap().tensors["objective"].data[0].is_finite());
}

/// The mutation helpers do change what they are given (a mutator that did nothing would let
/// every property above pass on valid files only).
#[test]
fn mutations_change_the_bytes() {
    let valid = container().to_bytes();
    let at = Pos(0);
    let set = mutated(&valid, &[Mutation::SetWord(None, true, u64::MAX)]);
    assert_eq!(&set[..8], &u64::MAX.to_le_bytes());
    assert!(TensorFile::from_bytes(&set).is_err());
    assert_ne!(mutated(&valid, &[Mutation::FlipBit(at, 0)]), valid);
    assert_eq!(mutated(&valid, &[Mutation::Truncate(at)]), Vec::<u8>::new());
    let n = mutated(&valid, &[Mutation::Number(at, "18446744073709551616")]);
    assert!(String::from_utf8_lossy(&n).contains("18446744073709551616"));
    let f = container();
    let reshaped = edited(&f, &[Edit::Reshape(at, vec![1 << 40, 0, 3])], false);
    let back = TensorFile::from_bytes(&reshaped).unwrap();
    assert_eq!(back.tensors["a"].shape, vec![1 << 40, 0, 3]);
}

// ---------------------------------------------------------------------------------------
// Properties.

proptest! {
    #![proptest_config(config("tensor_file", 2048))]

    #[test]
    fn tensor_file_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_container(&bytes)?;
    }

    #[test]
    fn tensor_file_header_then_bytes(bytes in header_then_bytes()) {
        read_container(&bytes)?;
    }

    #[test]
    fn tensor_file_mutated(ms in mutations()) {
        read_container(&mutated(&container().to_bytes(), &ms))?;
    }
}

proptest! {
    #![proptest_config(config("model_file", 1024))]

    #[test]
    fn model_file_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_model(&bytes)?;
    }

    #[test]
    fn model_file_mutated(ms in mutations()) {
        read_model(&mutated(model_bytes(), &ms))?;
    }

    #[test]
    fn model_file_edited(es in edits()) {
        let file = TensorFile::from_bytes(model_bytes()).unwrap();
        read_model(&edited(&file, &es, false))?;
    }
}

proptest! {
    #![proptest_config(config("checkpoint", 1024))]

    #[test]
    fn checkpoint_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_checkpoint(&bytes)?;
    }

    #[test]
    fn checkpoint_mutated(ms in mutations()) {
        read_checkpoint(&mutated(checkpoint_bytes(), &ms))?;
    }

    /// Edited and sealed again: past the checksum, into the model and optimiser checks.
    #[test]
    fn checkpoint_edited_and_resealed(es in edits(), reseal in any::<bool>()) {
        let file = TensorFile::from_bytes(checkpoint_bytes()).unwrap();
        read_checkpoint(&edited(&file, &es, reseal))?;
    }
}

proptest! {
    #![proptest_config(config("batch_file", 1024))]

    #[test]
    fn batch_file_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_batches(&bytes)?;
    }

    #[test]
    fn batch_file_mutated(ms in mutations(), conformance_layout in any::<bool>()) {
        let valid = if conformance_layout {
            conformance_batch_bytes().to_vec()
        } else {
            host_batch().to_tensor_file().to_bytes()
        };
        read_batches(&mutated(&valid, &ms))?;
    }

    #[test]
    fn batch_file_edited(es in edits(), conformance_layout in any::<bool>()) {
        let file = if conformance_layout {
            TensorFile::from_bytes(conformance_batch_bytes()).unwrap()
        } else {
            host_batch().to_tensor_file()
        };
        read_batches(&edited(&file, &es, false))?;
    }
}

proptest! {
    #![proptest_config(config("conformance_run", 512))]

    #[test]
    fn conformance_run_mutated(ms in mutations()) {
        run_conformance(&mutated(conformance_batch_bytes(), &ms))?;
    }

    #[test]
    fn conformance_run_edited(es in edits()) {
        let file = TensorFile::from_bytes(conformance_batch_bytes()).unwrap();
        run_conformance(&edited(&file, &es, false))?;
    }
}

// ---------------------------------------------------------------------------------------
// Inputs that failed once (found by `conformance_run_edited`), kept as plain tests.

/// The conformance batch file with the fields of `prefix` resized to `[t, n, ...]`.
fn resized_batch(prefix: &'static str, t: usize, n: usize) -> Vec<u8> {
    let file = TensorFile::from_bytes(conformance_batch_bytes()).unwrap();
    edited(&file, &[Edit::ResizeBatch(prefix, t, n)], false)
}

/// Inner batches of zero transitions (`inner.*` of shape `[2, 0, ...]`, no data) reached the
/// value loss's mean over zero rows: a panic in burn-flex ("cannot take mean of empty
/// dimension") instead of an error. Zero tasks (`[0, n, ...]` everywhere) ended in a
/// segmentation fault inside the meta-gradient. Both are refused by the batch reader now.
#[test]
fn empty_conformance_batches_are_errors() {
    for (prefix, t, n) in [
        ("inner.", 2, 0),
        ("outer.", 2, 0),
        ("", 0, 5),
        ("", 0, 0),
        ("", 1 << 40, 0),
    ] {
        let bytes = resized_batch(prefix, t, n);
        let err = conformance::run::<Cpu>(model_bytes(), &bytes, &Default::default())
            .err()
            .unwrap_or_else(|| panic!("{prefix}* of [{t}, {n}] was accepted"))
            .to_string();
        assert!(
            err.contains("at least one task and one transition"),
            "{err}"
        );
    }
}
