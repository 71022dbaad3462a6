//! What the fuzz targets of both crates share (`core/tests/fuzz_readers.rs`, and
//! `native/tests/fuzz_readers.rs`, which includes this file by path): the allocation watch
//! (a global allocator for the test binary that includes it), the seeded proptest
//! configuration, byte mutations of a valid file and structural edits of a tensor file.
#![allow(dead_code)] // each test binary uses a part

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use macaw_core::checkpoint;
use macaw_core::tensor_file::TensorFile;
use proptest::prelude::*;
use proptest::test_runner::{FileFailurePersistence, RngAlgorithm, RngSeed};

// ---------------------------------------------------------------------------------------
// Allocation watch: the largest single allocation of the current thread.

/// A reader must not ask for more than this in one allocation for the small inputs here (a
/// few KiB of file): more means it believed a size field of the file.
pub const MAX_ALLOC: usize = 64 << 20;
/// Requests above this are refused (and not counted): a reader that asked with `try_reserve`
/// gets an error to handle, any other aborts the test binary ("memory allocation of N bytes
/// failed") instead of taking the machine's memory.
pub const HARD_CAP: usize = 1 << 31;

pub struct Watch;

thread_local! {
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

pub fn note(size: usize) {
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
pub fn watched<T>(f: impl FnOnce() -> T) -> (T, usize) {
    PEAK.with(|p| p.set(0));
    let out = f();
    (out, PEAK.with(Cell::get))
}

/// Runs a reader under the allocation watch and fails the case when it took too much.
pub fn read<T>(what: &str, f: impl FnOnce() -> T) -> Result<T, TestCaseError> {
    read_within(what, MAX_ALLOC, f)
}

/// [`read`] with another limit.
pub fn read_within<T>(what: &str, limit: usize, f: impl FnOnce() -> T) -> Result<T, TestCaseError> {
    let (out, peak) = watched(f);
    prop_assert!(
        peak <= limit,
        "{what} allocated {peak} bytes at once (limit {limit})"
    );
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Configuration: seeded, reproducible, failures kept.

/// Cases of a target: its default budget, or `MACAW_FUZZ_CASES` for longer runs by hand.
pub fn cases(default: u32) -> u32 {
    std::env::var("MACAW_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The seed of every target: fixed, or `MACAW_FUZZ_SEED` to explore other inputs by hand.
pub fn seed() -> u64 {
    std::env::var("MACAW_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        // "macaw" in ASCII.
        .unwrap_or(0x6d_6163_6177)
}

/// A deterministic proptest configuration whose failures are stored under
/// `tests/fuzz-regressions/<target>.txt` (relative to this crate, where cargo runs tests).
pub fn config(target: &str, default_cases: u32) -> ProptestConfig {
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
pub struct Pos(pub u64);

impl Pos {
    /// The position in `0..len` (0 when `len` is 0).
    pub fn of(self, len: usize) -> usize {
        ((u128::from(self.0) * len as u128) >> 64) as usize
    }
}

pub fn pos() -> impl Strategy<Value = Pos> {
    any::<u64>().prop_map(Pos)
}

/// One edit of a file's bytes.
#[derive(Clone, Debug)]
pub enum Mutation {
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
pub fn huge() -> impl Strategy<Value = u64> {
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
pub fn number() -> impl Strategy<Value = &'static str> {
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

pub fn mutation() -> impl Strategy<Value = Mutation> {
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

pub fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..5)
}

/// Spans `[start, end)` of the maximal runs of ASCII digits.
pub fn digit_runs(bytes: &[u8]) -> Vec<(usize, usize)> {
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

pub fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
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

pub fn mutated(valid: &[u8], ms: &[Mutation]) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    for m in ms {
        apply(&mut bytes, m);
    }
    bytes
}

pub fn arbitrary_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..4096)
}

/// Arbitrary bytes behind a plausible safetensors header length (so that the parser gets
/// past its first check more often than with uniform bytes).
pub fn header_then_bytes() -> impl Strategy<Value = Vec<u8>> {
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
pub enum Edit {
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
pub fn shape() -> impl Strategy<Value = Vec<usize>> {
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

pub fn bad_value() -> impl Strategy<Value = f32> {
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

pub fn edit() -> impl Strategy<Value = Edit> {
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

pub fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..4)
}

pub fn nth_key<V>(map: &std::collections::BTreeMap<String, V>, i: &Pos) -> Option<String> {
    (!map.is_empty()).then(|| map.keys().nth(i.of(map.len())).unwrap().clone())
}

pub fn sorted_meta_key(file: &TensorFile, i: &Pos) -> Option<String> {
    let mut keys: Vec<&String> = file.metadata.keys().collect();
    keys.sort();
    (!keys.is_empty()).then(|| keys[i.of(keys.len())].clone())
}

pub fn apply_edit(file: &mut TensorFile, e: &Edit) {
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

pub fn edited(file: &TensorFile, es: &[Edit], reseal: bool) -> Vec<u8> {
    let mut f = file.clone();
    for e in es {
        apply_edit(&mut f, e);
    }
    if reseal {
        checkpoint::seal(&mut f);
    }
    f.to_bytes()
}
