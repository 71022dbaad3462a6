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

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use macaw_core::batch::{read_batch_file, HostBatch};
use macaw_core::model_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{checkpoint, conformance, Cpu, MacawModel, MetaLearner};
use proptest::prelude::*;
use proptest::test_runner::{FileFailurePersistence, RngAlgorithm, RngSeed};

// ---------------------------------------------------------------------------------------
// Allocation watch: the largest single allocation of the current thread.

/// A reader must not ask for more than this in one allocation for the small inputs here (a
/// few KiB of file): more means it believed a size field of the file.
const MAX_ALLOC: usize = 64 << 20;
/// Requests above this are refused (and not counted): a reader that asked with `try_reserve`
/// gets an error to handle, any other aborts the test binary ("memory allocation of N bytes
/// failed") instead of taking the machine's memory.
const HARD_CAP: usize = 1 << 31;

struct Watch;

thread_local! {
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    // `try_with`: allocations during thread teardown are not watched.
    let _ = PEAK.try_with(|p| p.set(p.get().max(size)));
}

unsafe impl GlobalAlloc for Watch {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_CAP {
            return std::ptr::null_mut();
        }
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_CAP {
            return std::ptr::null_mut();
        }
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > HARD_CAP {
            return std::ptr::null_mut();
        }
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Watch = Watch;

/// Runs `f` and returns its result with the largest single allocation it was granted on
/// this thread.
fn watched<T>(f: impl FnOnce() -> T) -> (T, usize) {
    PEAK.with(|p| p.set(0));
    let out = f();
    (out, PEAK.with(Cell::get))
}

/// Runs a reader under the allocation watch and fails the case when it took too much.
fn read<T>(what: &str, f: impl FnOnce() -> T) -> Result<T, TestCaseError> {
    let (out, peak) = watched(f);
    prop_assert!(
        peak <= MAX_ALLOC,
        "{what} allocated {peak} bytes at once (limit {MAX_ALLOC})"
    );
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Configuration: seeded, reproducible, failures kept.

/// Cases of a target: its default budget, or `MACAW_FUZZ_CASES` for longer runs by hand.
fn cases(default: u32) -> u32 {
    std::env::var("MACAW_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The seed of every target: fixed, or `MACAW_FUZZ_SEED` to explore other inputs by hand.
fn seed() -> u64 {
    std::env::var("MACAW_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        // "macaw" in ASCII.
        .unwrap_or(0x6d_6163_6177)
}

/// A deterministic proptest configuration whose failures are stored under
/// `tests/fuzz-regressions/<target>.txt` (relative to this crate, where cargo runs tests).
fn config(target: &str, default_cases: u32) -> ProptestConfig {
    let path: &'static str = Box::leak(format!("tests/fuzz-regressions/{target}.txt").into());
    ProptestConfig {
        cases: cases(default_cases),
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(seed()),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(path))),
        // A shrunk input is worth a few seconds; a hanging shrink is not.
        max_shrink_time: 30_000,
        ..ProptestConfig::default()
    }
}

// ---------------------------------------------------------------------------------------
// Byte mutations of a valid file.

/// A position as a fraction of whatever length it is applied to (`Pos(0)`: the start), so
/// that one generated value fits inputs of any length and shrinks towards the start.
#[derive(Clone, Copy, Debug)]
struct Pos(u64);

impl Pos {
    /// The position in `0..len` (0 when `len` is 0).
    fn of(self, len: usize) -> usize {
        ((u128::from(self.0) * len as u128) >> 64) as usize
    }
}

fn pos() -> impl Strategy<Value = Pos> {
    any::<u64>().prop_map(Pos)
}

/// One edit of a file's bytes.
#[derive(Clone, Debug)]
enum Mutation {
    /// Flips one bit.
    FlipBit(Pos, u8),
    /// Overwrites bytes from a position.
    Overwrite(Pos, Vec<u8>),
    /// Cuts the file.
    Truncate(Pos),
    /// Inserts bytes at a position.
    Insert(Pos, Vec<u8>),
    /// Sets a little-endian u32 or u64 word (a length or size field) to a huge value; `None`
    /// writes it at offset 0 (the safetensors header length).
    SetWord(Option<Pos>, bool, u64),
    /// Replaces the k-th run of ASCII digits (a number of a JSON header) by another number.
    Number(Pos, &'static str),
}

/// Values that break size arithmetic.
fn huge() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(u64::MAX),
        Just(u64::from(u32::MAX)),
        Just(1u64 << 31),
        Just(1u64 << 32),
        Just(1u64 << 40),
        Just(1u64 << 62),
        Just(0),
        any::<u64>(),
    ]
}

/// Numbers to put into JSON headers: zero, negative, past u32/u64/f64, fractional.
fn number() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec![
        "0",
        "1",
        "-1",
        "4294967295",
        "4294967296",
        "18446744073709551615",
        "18446744073709551616",
        "99999999999999999999999999",
        "1e400",
        "0.5",
        "NaN",
    ])
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let bytes = prop::collection::vec(any::<u8>(), 1..64);
    prop_oneof![
        (pos(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (pos(), bytes.clone()).prop_map(|(i, v)| Mutation::Overwrite(i, v)),
        pos().prop_map(Mutation::Truncate),
        (pos(), bytes).prop_map(|(i, v)| Mutation::Insert(i, v)),
        (prop::option::of(pos()), any::<bool>(), huge())
            .prop_map(|(i, wide, v)| Mutation::SetWord(i, wide, v)),
        (pos(), number()).prop_map(|(i, n)| Mutation::Number(i, n)),
    ]
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..5)
}

/// Spans `[start, end)` of the maximal runs of ASCII digits.
fn digit_runs(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() {
            let start = i;
            while i < bytes.len() && bytes[i].is_ascii_digit() {
                i += 1;
            }
            runs.push((start, i));
        } else {
            i += 1;
        }
    }
    runs
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    match m {
        Mutation::FlipBit(i, bit) => {
            if !bytes.is_empty() {
                let at = i.of(bytes.len());
                bytes[at] ^= 1 << bit;
            }
        }
        Mutation::Overwrite(i, v) => {
            if !bytes.is_empty() {
                let at = i.of(bytes.len());
                let end = (at + v.len()).min(bytes.len());
                bytes[at..end].copy_from_slice(&v[..end - at]);
            }
        }
        Mutation::Truncate(i) => {
            let len = i.of(bytes.len() + 1);
            bytes.truncate(len);
        }
        Mutation::Insert(i, v) => {
            let at = i.of(bytes.len() + 1);
            bytes.splice(at..at, v.iter().copied());
        }
        Mutation::SetWord(i, wide, v) => {
            let width = if *wide { 8 } else { 4 };
            if bytes.len() >= width {
                let at = i.map_or(0, |i| i.of(bytes.len() - width + 1));
                let word = v.to_le_bytes();
                bytes[at..at + width].copy_from_slice(&word[..width]);
            }
        }
        Mutation::Number(i, n) => {
            let runs = digit_runs(bytes);
            if !runs.is_empty() {
                let (start, end) = runs[i.of(runs.len())];
                bytes.splice(start..end, n.bytes());
            }
        }
    }
}

fn mutated(valid: &[u8], ms: &[Mutation]) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    for m in ms {
        apply(&mut bytes, m);
    }
    bytes
}

fn arbitrary_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..4096)
}

/// Arbitrary bytes behind a plausible safetensors header length (so that the parser gets
/// past its first check more often than with uniform bytes).
fn header_then_bytes() -> impl Strategy<Value = Vec<u8>> {
    (0u64..600, prop::collection::vec(any::<u8>(), 0..1024)).prop_map(|(n, rest)| {
        let mut b = n.to_le_bytes().to_vec();
        b.extend(rest);
        b
    })
}

// ---------------------------------------------------------------------------------------
// Structural edits of a tensor file (then written out valid, and for sealed formats sealed
// again, so that the checks behind the container and the checksum are reached).

/// One edit of a parsed tensor file.
#[derive(Clone, Debug)]
enum Edit {
    /// Removes the k-th tensor.
    Remove(Pos),
    /// Gives the k-th tensor another shape (its data cut to fit).
    Reshape(Pos, Vec<usize>),
    /// Sets one value of the k-th tensor.
    Value(Pos, Pos, f32),
    /// Renames the k-th tensor.
    Rename(Pos, &'static str),
    /// Replaces the k-th number of the k-th metadata entry.
    MetaNumber(Pos, Pos, &'static str),
    /// Removes the k-th metadata entry.
    RemoveMeta(Pos),
    /// Gives every batch field whose name starts with the prefix `T` tasks of `n` rows each
    /// (`[T, n, width]`, or `[T, n]` for rank-2 fields), repeating its values to fit.
    ResizeBatch(&'static str, usize, usize),
}

/// Shapes that break assumptions: empty, zero-sized with huge other dimensions, rank 0 to 4.
fn shape() -> impl Strategy<Value = Vec<usize>> {
    prop_oneof![
        Just(vec![]),
        Just(vec![0]),
        Just(vec![1]),
        Just(vec![0, 3]),
        Just(vec![1 << 40, 0]),
        Just(vec![0, 1 << 40]),
        Just(vec![1 << 40, 0, 3]),
        Just(vec![usize::MAX, 0, 1]),
        Just(vec![2, 0, 3]),
        prop::collection::vec(0usize..5, 0..5),
    ]
}

fn bad_value() -> impl Strategy<Value = f32> {
    prop::sample::select(vec![
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -1.0,
        -0.0,
        f32::MAX,
        f32::MIN_POSITIVE,
        2.0,
        1e-45,
    ])
}

fn edit() -> impl Strategy<Value = Edit> {
    let names = prop::sample::select(vec![
        "",
        "extra",
        "obs",
        "inner.obs",
        "outer.obs",
        "model.value.0.w",
        "adam.m.value.0.w",
        "adam.v.value.0.w",
        "adam.x",
        "rewards",
        "episode",
        "train_step",
    ]);
    prop_oneof![
        pos().prop_map(Edit::Remove),
        (pos(), shape()).prop_map(|(i, s)| Edit::Reshape(i, s)),
        (pos(), pos(), bad_value()).prop_map(|(i, j, v)| Edit::Value(i, j, v)),
        (pos(), names).prop_map(|(i, n)| Edit::Rename(i, n)),
        (pos(), pos(), number()).prop_map(|(i, j, n)| Edit::MetaNumber(i, j, n)),
        pos().prop_map(Edit::RemoveMeta),
        (
            prop::sample::select(vec!["inner.", "outer.", ""]),
            prop::sample::select(vec![0usize, 1, 2, 3, 1 << 40, usize::MAX]),
            prop::sample::select(vec![0usize, 1, 5]),
        )
            .prop_map(|(p, t, n)| Edit::ResizeBatch(p, t, n)),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..4)
}

fn nth_key<V>(map: &std::collections::BTreeMap<String, V>, i: &Pos) -> Option<String> {
    (!map.is_empty()).then(|| map.keys().nth(i.of(map.len())).unwrap().clone())
}

fn sorted_meta_key(file: &TensorFile, i: &Pos) -> Option<String> {
    let mut keys: Vec<&String> = file.metadata.keys().collect();
    keys.sort();
    (!keys.is_empty()).then(|| keys[i.of(keys.len())].clone())
}

fn apply_edit(file: &mut TensorFile, e: &Edit) {
    match e {
        Edit::Remove(i) => {
            if let Some(k) = nth_key(&file.tensors, i) {
                file.tensors.remove(&k);
            }
        }
        Edit::Reshape(i, shape) => {
            if let Some(k) = nth_key(&file.tensors, i) {
                let t = file.tensors.get_mut(&k).unwrap();
                let n: usize = shape.iter().product();
                // Zero-sized or as many values as there are (repeated when there are fewer).
                let data: Vec<f32> = t.data.iter().copied().cycle().take(n).collect();
                if data.len() == n {
                    t.shape = shape.clone();
                    t.data = data;
                }
            }
        }
        Edit::Value(i, j, v) => {
            if let Some(k) = nth_key(&file.tensors, i) {
                let t = file.tensors.get_mut(&k).unwrap();
                if !t.data.is_empty() {
                    let at = j.of(t.data.len());
                    t.data[at] = *v;
                }
            }
        }
        Edit::Rename(i, name) => {
            if let Some(k) = nth_key(&file.tensors, i) {
                let t = file.tensors.remove(&k).unwrap();
                file.tensors.insert((*name).to_string(), t);
            }
        }
        Edit::MetaNumber(i, j, n) => {
            if let Some(k) = sorted_meta_key(file, i) {
                let v = file.metadata[&k].clone().into_bytes();
                let new = mutated(&v, &[Mutation::Number(*j, n)]);
                file.metadata
                    .insert(k, String::from_utf8_lossy(&new).into_owned());
            }
        }
        Edit::RemoveMeta(i) => {
            if let Some(k) = sorted_meta_key(file, i) {
                file.metadata.remove(&k);
            }
        }
        Edit::ResizeBatch(prefix, t, n) => {
            for (name, tensor) in file.tensors.iter_mut() {
                if !name.starts_with(prefix) {
                    continue;
                }
                let width = if tensor.shape.len() == 3 {
                    tensor.shape[2]
                } else {
                    1
                };
                // Sizes whose product overflows or is large are only taken when zero-sized.
                let Some(k) = t.checked_mul(*n).and_then(|k| k.checked_mul(width)) else {
                    continue;
                };
                if k > 1 << 16 {
                    continue;
                }
                let data: Vec<f32> = tensor.data.iter().copied().cycle().take(k).collect();
                if data.len() != k {
                    continue;
                }
                tensor.data = data;
                tensor.shape = if tensor.shape.len() == 3 {
                    vec![*t, *n, width]
                } else {
                    vec![*t, *n]
                };
            }
        }
    }
}

fn edited(file: &TensorFile, es: &[Edit], reseal: bool) -> Vec<u8> {
    let mut f = file.clone();
    for e in es {
        apply_edit(&mut f, e);
    }
    if reseal {
        checkpoint::seal(&mut f);
    }
    f.to_bytes()
}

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
