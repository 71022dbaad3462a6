//! Fuzz targets (property tests over arbitrary and mutated bytes) for every reader of outside
//! bytes in `native`: task data files (`data::format::parse_task_data`, `read_task_data`),
//! sealed checkpoint envelopes (`data::durable::open_sealed`), packed agent states
//! (`rl::agent::unpack` and the four agents' `Agent::load`), PEARL checkpoints
//! of both engines (`pearl::engine::Learner::load`), collector checkpoints (`RunState::load_checkpoint`), rollout JSON
//! (`record::Rollout::load`), Omniglot archives and PNGs (`fewshot::load_omniglot`), the
//! Meta-World worker protocol's frames (`read_response`, `f64s`, `u32s`) and conformance
//! batch files (`tools::check_conformance_batch`, then the core's computation), and
//! in `fuzz_readers/run_files.rs` a run folder's `config.json` and CSV logs.
//!
//! Each reader must return `Ok` or a typed error, never panic, abort or ask for a huge
//! allocation; a valid input that is not mutated must read back equal to what was written.
//! The runs are seeded (ChaCha, a fixed seed), so a failure reproduces; proptest stores the
//! seed of a failing case in `tests/fuzz-regressions/<target>.txt`, which is replayed first
//! on every later run (keep those files in git). Inputs that once failed are also kept as
//! plain tests at the end of this file.
//!
//! By hand, longer: `MACAW_FUZZ_CASES=5000 cargo test -p native --release --test
//! fuzz_readers`, and `MACAW_FUZZ_SEED=<u64>` for other inputs than the default seed's.

use std::io::Write;
use std::path::{Path, PathBuf};

use macaw_core::batch::Trajectory;
use macaw_core::checkpoint;
use macaw_core::fewshot::IMAGE_LEN;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{Cpu, MacawConfig, MacawModel};
use native::data::collect::{Algo, DefaultBackend, Mode, RunConfig, RunState};
use native::data::durable::{open_sealed, seal_bytes};
use native::data::format::{parse_task_data, task_data_bytes};
use native::data::{read_task_data, DataMeta, TaskData};
use native::envs::metaworld::protocol::{self, read_response, Response};
use native::envs::{self, EnvName, MujocoEnv};
use native::fewshot::{load_omniglot, resize_to_28, OMNIGLOT_SIDE};
use native::mujoco::default_models_dir;
use native::pearl::encoder::ContextSpec;
use native::pearl::engine::Learner;
use native::pearl::host::HostPearl;
use native::pearl::learner::{PearlConfig, PearlLearner};
use native::pearl::train::PearlBackend;
use native::record::{Recorder, Rollout};
use native::rl::agent::{pack, unpack, Agent};
use native::rl::host::{CollectorEngine, HostSac, HostTd3};
use native::rl::sac::{Sac, SacConfig};
use native::rl::td3::{Td3, Td3Config};
use native::tools::check_conformance_batch;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

// The allocation watch, the configuration, mutations and edits, shared with core's targets.
#[path = "../../core/tests/fuzz_support/mod.rs"]
mod fuzz_support;
use fuzz_support::*;

// The text files of a run folder: configurations and logs.
#[path = "fuzz_readers/run_files.rs"]
mod run_files;

// ---------------------------------------------------------------------------------------
// Temporary files and sealing.

/// A folder of this test process and thread for one target (the tests run in parallel
/// threads, and two targets that wrote the same file would read each other's input).
fn tmp_dir(target: &str) -> PathBuf {
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_digit).collect();
    let d = std::env::temp_dir().join(format!(
        "macaw-fuzz-{}-{thread}-{target}",
        std::process::id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// How an edited tensor file leaves its checksum: as it was (now wrong), sealed again over
/// the edits, or removed (data files without one are accepted).
#[derive(Clone, Copy, Debug)]
enum Sealing {
    Keep,
    Reseal,
    Strip,
}

fn sealing() -> impl Strategy<Value = Sealing> {
    prop_oneof![
        Just(Sealing::Keep),
        Just(Sealing::Reseal),
        Just(Sealing::Strip)
    ]
}

fn edited_sealed(file: &TensorFile, es: &[Edit], s: Sealing) -> Vec<u8> {
    let mut f = file.clone();
    for e in es {
        apply_edit(&mut f, e);
    }
    match s {
        Sealing::Keep => {}
        Sealing::Reseal => checkpoint::seal(&mut f),
        Sealing::Strip => {
            f.metadata.remove(checkpoint::CHECKSUM_KEY);
        }
    }
    f.to_bytes()
}

/// Packed sections with section `k` mutated (the packing itself stays valid).
fn section_mutated(packed: &[u8], k: Pos, ms: &[Mutation]) -> Vec<u8> {
    let sections = unpack(packed).unwrap();
    let k = k.of(sections.len());
    let new = mutated(sections[k], ms);
    let mut refs: Vec<&[u8]> = sections.clone();
    refs[k] = &new;
    pack(&refs)
}

/// A checkpoint file's bytes with its payload changed by `f`, sealed again.
fn resealed(sealed: &[u8], f: impl FnOnce(&[u8]) -> Vec<u8>) -> Vec<u8> {
    seal_bytes(&f(&sealed[40..]))
}

// ---------------------------------------------------------------------------------------
// Task data files.

const GAMMA: f64 = 0.9;

fn trajectory(env: EnvName, len: usize, first: f32, terminated: bool) -> Trajectory {
    let (o, a) = (env.obs_dim(), env.act_dim());
    Trajectory {
        obs: (0..len).map(|t| vec![first + t as f32; o]).collect(),
        actions: (0..len).map(|t| vec![t as f32 / 10.0; a]).collect(),
        rewards: (0..len).map(|t| first - t as f32).collect(),
        last_obs: vec![-first; o],
        terminated,
    }
}

/// Two trajectories of Cheetah-Vel: 3 steps cut by the time limit, 2 terminated.
fn task_data() -> TaskData {
    let env = EnvName::CheetahVel;
    let mut meta = DataMeta::new(env, 3, GAMMA, "sac", "per-task", 7);
    meta.task_params = Some(native::TaskParams::Velocity { goal_velocity: 0.3 });
    let mut d = TaskData::new(meta);
    d.push(&trajectory(env, 3, 1.0, false), &[0, 1, 2]).unwrap();
    d.push(&trajectory(env, 2, 10.0, true), &[3, 4]).unwrap();
    d
}

fn task_data_file() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| task_data_bytes(&task_data()).unwrap())
}

/// What the data reader promises about a file it accepted.
fn check_data(d: &TaskData) -> Result<(), TestCaseError> {
    let b = &d.buffer;
    let (n, o, a) = (b.rewards.len(), b.obs_dim, b.act_dim);
    prop_assert_eq!((o, a), (d.meta.obs_dim, d.meta.act_dim));
    for (name, len, want) in [
        ("obs", b.obs.len(), n * o),
        ("actions", b.actions.len(), n * a),
        ("next_obs", b.next_obs.len(), n * o),
        ("terminals", b.terminals.len(), n),
        ("mc_return", b.mc_return.len(), n),
        ("terminal_obs", b.terminal_obs.len(), n * o),
        ("terminal_discount", b.terminal_discount.len(), n),
        ("train_step", d.train_step.len(), n),
        ("episode", d.episode.len(), n),
    ] {
        prop_assert_eq!(len, want, "{}", name);
    }
    let all = [
        &b.obs,
        &b.actions,
        &b.rewards,
        &b.next_obs,
        &b.mc_return,
        &b.terminal_obs,
    ];
    prop_assert!(all.iter().all(|v| v.iter().all(|x| x.is_finite())));
    prop_assert!(b.terminals.iter().all(|&t| t == 0.0 || t == 1.0));
    prop_assert!(b.terminal_discount.iter().all(|d| (0.0..=1.0).contains(d)));
    let mut prev = 0;
    for (i, &e) in d.episode.iter().enumerate() {
        let ok = if i == 0 {
            e == 0
        } else {
            e == prev || e == prev + 1
        };
        prop_assert!(ok, "episode[{}] = {} after {}", i, e, prev);
        prev = e;
    }
    // What later code does with an accepted file: its trajectory windows and returns.
    let _ = d.trajectory_returns();
    let _ = d.window(native::data::Window::Last(1));
    Ok(())
}

fn read_data(bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = Path::new("fuzz/task-3.safetensors");
    if let Ok(d) = read("parse_task_data", || parse_task_data(path, bytes))? {
        check_data(&d)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Sealed envelopes and packed sections.

fn read_sealed(bytes: &[u8]) -> Result<(), TestCaseError> {
    let opened = read("open_sealed", || {
        open_sealed(Path::new("fuzz.ckpt"), bytes, "fuzz checkpoint").map(<[u8]>::to_vec)
    })?;
    if let Ok(p) = opened {
        prop_assert_eq!(bytes.len(), p.len() + 40);
        prop_assert_eq!(&bytes[40..], &p[..]);
        prop_assert_eq!(seal_bytes(&p), bytes.to_vec());
    }
    Ok(())
}

fn read_packed(bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(sections) = read("unpack", || unpack(bytes))? {
        // Accepted bytes are exactly the packing of what was read.
        prop_assert_eq!(pack(&sections), bytes.to_vec());
    }
    Ok(())
}

fn sections() -> impl Strategy<Value = Vec<Vec<u8>>> {
    prop::collection::vec(prop::collection::vec(any::<u8>(), 0..40), 0..6)
}

// ---------------------------------------------------------------------------------------
// Agent states (collector checkpoints hold one).

const AGENT_OBS: usize = 5;
const AGENT_ACT: usize = 2;

#[derive(Clone, Copy, Debug)]
enum AgentKind {
    HostTd3,
    HostSac,
    TensorTd3,
    TensorSac,
}

fn agent_kind() -> impl Strategy<Value = AgentKind> {
    prop_oneof![
        Just(AgentKind::HostTd3),
        Just(AgentKind::HostSac),
        Just(AgentKind::TensorTd3),
        Just(AgentKind::TensorSac),
    ]
}

fn new_agent(kind: AgentKind, seed: u64) -> Box<dyn Agent> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let td3 = Td3Config {
        hidden: vec![8, 8],
        ..Td3Config::default()
    };
    let sac = SacConfig {
        hidden: vec![8, 8],
        ..SacConfig::default()
    };
    let (o, a) = (AGENT_OBS, AGENT_ACT);
    let dev = Default::default();
    match kind {
        AgentKind::HostTd3 => Box::new(HostTd3::new(o, a, td3, &mut rng)),
        AgentKind::HostSac => Box::new(HostSac::new(o, a, sac, &mut rng)),
        AgentKind::TensorTd3 => Box::new(Td3::<DefaultBackend>::new(o, a, td3, &mut rng, &dev)),
        AgentKind::TensorSac => Box::new(Sac::<DefaultBackend>::new(o, a, sac, &mut rng, &dev)),
    }
}

fn agent_state(kind: AgentKind) -> Vec<u8> {
    new_agent(kind, 1).save().unwrap()
}

/// The allocation limit of readers of burn records (tensor-engine agents, PEARL): a tensor
/// shape's Deserialize (smallvec's, inside burn) reserves the length a record declares
/// before reading it. That reservation is fallible (one the allocator refuses is an error,
/// not an abort) and never written, so any granted size is let through; the watch refuses
/// requests above [`HARD_CAP`], and the reader must then still return an error.
const BURN_RECORD_ALLOC: usize = HARD_CAP;

fn read_agent(kind: AgentKind, bytes: &[u8]) -> Result<(), TestCaseError> {
    let mut agent = new_agent(kind, 2);
    if let Ok(()) = read_within("Agent::load", BURN_RECORD_ALLOC, || agent.load(bytes))? {
        // A restored agent acts (a state of other sizes would fail here).
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let act = agent.act(&[0.1; AGENT_OBS], false, &mut rng);
        prop_assert_eq!(act.len(), AGENT_ACT);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// PEARL checkpoints.

const PEARL_SPEC: ContextSpec = ContextSpec {
    obs_dim: 2,
    act_dim: 2,
    next_obs: false,
};

fn pearl_config() -> PearlConfig {
    PearlConfig {
        hidden: vec![8],
        encoder_hidden: vec![8],
        z_dim: 2,
        tasks_per_step: 1,
        context_size: 4,
        batch_size: 4,
        ..PearlConfig::default()
    }
}

fn pearl_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        PearlLearner::<PearlBackend>::new(pearl_config(), PEARL_SPEC, &mut rng, &Default::default())
            .unwrap()
            .save()
            .unwrap()
    })
}

/// A host-engine PEARL learner's state of the same configuration.
fn host_pearl_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        HostPearl::new(pearl_config(), PEARL_SPEC, &mut rng)
            .unwrap()
            .save()
            .unwrap()
    })
}

/// Reads `bytes` as `pearl-train` and `finetune` do ([`Learner::load`]: a host-engine
/// checkpoint by its format section, anything else as a tensor-engine one).
fn read_pearl(bytes: &[u8]) -> Result<(), TestCaseError> {
    let loaded = read_within("Learner::load", BURN_RECORD_ALLOC, || Learner::load(bytes))?;
    if let Ok(l) = loaded {
        // The acting parts of a restored learner can be built.
        prop_assert!(l.agent().is_ok());
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Collector checkpoints.

fn collector_config() -> RunConfig {
    let mut c = RunConfig::new(EnvName::CheetahVel, vec![1], Mode::PerTask, Algo::Td3, 3);
    c.steps_per_task = 400;
    c.random_steps = 150;
    c.update_after = 180;
    c.batch_size = 16;
    c.replay_capacity = 1000;
    c.checkpoint_every = 0;
    c.td3.hidden = vec![8, 8];
    c.sac.hidden = vec![8, 8];
    c.engine = CollectorEngine::Host;
    c
}

fn collector_env() -> Box<dyn envs::Env> {
    envs::make(MujocoEnv::CheetahVel, &default_models_dir(), 1).unwrap()
}

/// A collector checkpoint after one episode of 200 steps (a few updates done).
fn collector_checkpoint() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let mut env = collector_env();
        let mut s = RunState::<DefaultBackend>::new(collector_config(), &env).unwrap();
        s.run_episode(&mut env).unwrap();
        let path = tmp_dir("collector-valid").join("checkpoint");
        s.save_checkpoint(&path).unwrap();
        std::fs::read(&path).unwrap()
    })
}

/// Edits of a collector checkpoint's replay, huge dimensions included (they once overflowed
/// `Replay::from_file`'s `rows * width`: `Reshape(Pos(0), [usize::MAX, 0, 1])` on `obs`,
/// the checkpoint sealed again).
fn replay_edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..4)
}

fn read_collector(bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = tmp_dir("collector").join("checkpoint");
    std::fs::write(&path, bytes).unwrap();
    let env = collector_env();
    let mut s = RunState::<DefaultBackend>::new(collector_config(), &env).unwrap();
    // A checkpoint that loads must also give its task files (the end of a resumed run): a
    // replay whose `terminals` had no rows once loaded and then indexed past them there.
    if read("RunState::load_checkpoint", || s.load_checkpoint(&path))?.is_ok() {
        let _ = read("RunState::task_data", || s.task_data())?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Rollout JSON.

fn rollout() -> &'static Rollout {
    static R: std::sync::OnceLock<Rollout> = std::sync::OnceLock::new();
    R.get_or_init(|| {
        let mut env = collector_env();
        let mut rec = Recorder::new(env.as_ref(), 4);
        env.reset(5);
        rec.start(env.as_ref());
        for t in 0..4 {
            let action = vec![0.1 * t as f32 - 0.2; env.act_dim()];
            let s = env.step(&action).unwrap();
            let (r, done) = (s.reward, s.terminated);
            rec.record(env.as_ref(), &action, r, done);
        }
        rec.finish(env.as_ref(), 5, "fuzz")
    })
}

fn rollout_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let path = tmp_dir("rollout-valid").join("rollout.json");
        rollout().save(&path).unwrap();
        std::fs::read(&path).unwrap()
    })
}

fn read_rollout(bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = tmp_dir("rollout").join("rollout.json");
    std::fs::write(&path, bytes).unwrap();
    if let Ok(r) = read("Rollout::load", || Rollout::load(&path))? {
        let t = r.steps;
        prop_assert_eq!((r.qpos.len(), r.qvel.len()), (t + 1, t + 1));
        prop_assert_eq!(
            (r.actions.len(), r.rewards.len(), r.terminated.len()),
            (t, t, t)
        );
        prop_assert!(r.actions.iter().all(|a| a.len() == r.act_dim));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Omniglot archives and PNGs.

/// A greyscale image of `side` x `side` with a pattern (ink where x + y is small).
fn image(side: usize, salt: usize) -> Vec<u8> {
    (0..side * side)
        .map(|i| {
            let (y, x) = (i / side, i % side);
            if (x + y + salt) % 7 < 3 {
                0
            } else {
                ((x * 37 + y * 11 + salt) % 256) as u8
            }
        })
        .collect()
}

fn png_bytes(side: usize, depth: png::BitDepth, pixels: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, side as u32, side as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(depth);
    enc.write_header()
        .unwrap()
        .write_image_data(pixels)
        .unwrap();
    out
}

/// One-bit rows of an image (ink below 128), as Omniglot stores them.
fn one_bit(side: usize, pixels: &[u8]) -> Vec<u8> {
    let row = side.div_ceil(8);
    let mut out = vec![0u8; row * side];
    for y in 0..side {
        for x in 0..side {
            if pixels[y * side + x] >= 128 {
                out[y * row + x / 8] |= 0x80 >> (x % 8);
            }
        }
    }
    out
}

/// The images of the valid archives: per part two characters of one drawing each, the first
/// 28 x 28 eight-bit, the second 105 x 105 one-bit (Omniglot's own format).
fn omniglot_pngs() -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for (p, part) in ["images_background", "images_evaluation"]
        .iter()
        .enumerate()
    {
        let small = image(28, p);
        out.push((
            format!("{part}/Alpha/character01/0001_01.png"),
            png_bytes(28, png::BitDepth::Eight, &small),
        ));
        let big = image(OMNIGLOT_SIDE, p + 3);
        out.push((
            format!("{part}/Alpha/character02/0002_01.png"),
            png_bytes(
                OMNIGLOT_SIDE,
                png::BitDepth::One,
                &one_bit(OMNIGLOT_SIDE, &big),
            ),
        ));
    }
    out
}

/// What the loader must return for the first training character (the 28 x 28 one).
fn expected_first_image() -> Vec<f32> {
    image(28, 0)
        .iter()
        .map(|&v| 1.0 - v as f32 / 255.0)
        .collect()
}

fn zip_of(entries: &[(String, Vec<u8>)], deflate: bool) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let method = if deflate {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in entries {
        w.start_file(name.as_str(), opts).unwrap();
        w.write_all(bytes).unwrap();
    }
    w.finish().unwrap().into_inner()
}

/// Writes the two archives of `entries` (split by part) into a fresh folder of `target`.
fn write_archives(target: &str, entries: &[(String, Vec<u8>)], deflate: bool) -> PathBuf {
    let root = tmp_dir(target);
    for part in ["images_background", "images_evaluation"] {
        let mine: Vec<(String, Vec<u8>)> = entries
            .iter()
            .filter(|(n, _)| n.starts_with(part))
            .cloned()
            .collect();
        std::fs::write(root.join(format!("{part}.zip")), zip_of(&mine, deflate)).unwrap();
    }
    root
}

fn read_omniglot(root: &Path) -> Result<(), TestCaseError> {
    if let Ok(split) = read("load_omniglot", || load_omniglot(root, 1))? {
        for set in [&split.train, &split.test] {
            for img in set.classes.iter().flatten() {
                prop_assert_eq!(img.len(), IMAGE_LEN);
                prop_assert!(img.iter().all(|v| (0.0..=1.0).contains(v)));
            }
        }
    }
    Ok(())
}

/// The CRC-32 of PNG chunks (ISO 3309), bit by bit.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose header (IHDR, with a valid checksum) declares other sizes and formats than
/// its image data holds: what the loader checks before it allocates the frame.
fn png_with_header(w: u32, h: u32, depth: u8, color: u8, interlace: u8) -> Vec<u8> {
    let valid = png_bytes(28, png::BitDepth::Eight, &image(28, 0));
    // Signature (8), IHDR length (4), "IHDR" (4), 13 bytes of fields, CRC (4).
    let mut out = valid[..8].to_vec();
    let mut chunk = b"IHDR".to_vec();
    chunk.extend(w.to_be_bytes());
    chunk.extend(h.to_be_bytes());
    chunk.extend([depth, color, 0, 0, interlace]);
    out.extend(13u32.to_be_bytes());
    out.extend(&chunk);
    out.extend(crc32(&chunk).to_be_bytes());
    out.extend(&valid[33..]);
    out
}

// ---------------------------------------------------------------------------------------
// The Meta-World worker protocol.

fn frame(status: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![status];
    out.extend((payload.len() as u32).to_le_bytes());
    out.extend(payload);
    out
}

/// Three frames: six f64 numbers, an error message, an empty answer.
fn valid_stream() -> (Vec<u8>, Vec<Response>) {
    let numbers: Vec<u8> = [1.5f64, -0.25, 3.0, 0.0, 1e300, -7.5]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let frames = vec![
        Ok(numbers.clone()),
        Err("worker error: oops".to_string()),
        Ok(Vec::new()),
    ];
    let mut wire = frame(0, &numbers);
    wire.extend(frame(1, b"worker error: oops"));
    wire.extend(frame(0, &[]));
    (wire, frames)
}

/// Reads frames until the stream ends or fails (at most 16), decoding every answer the way
/// the pool does; returns the frames read.
fn read_frames(bytes: &[u8]) -> Result<Vec<Response>, TestCaseError> {
    let mut r = bytes;
    let mut out = Vec::new();
    for _ in 0..16 {
        match read("read_response", || read_response(&mut r))? {
            Ok(Some(frame)) => {
                if let Ok(p) = &frame {
                    prop_assert!(p.len() <= protocol::MAX_FRAME);
                    if let Some(v) = protocol::f64s(p) {
                        prop_assert_eq!(v.len() * 8, p.len());
                    }
                    for n in [
                        0,
                        1,
                        6,
                        p.len() / 4,
                        p.len() / 4 + 1,
                        usize::MAX / 2,
                        usize::MAX,
                    ] {
                        if let Some(v) = read("u32s", || protocol::u32s(p, n))? {
                            prop_assert_eq!(v.len(), n);
                        }
                    }
                }
                out.push(frame);
            }
            Ok(None) | Err(_) => break,
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Conformance batch files (the `conformance` command checks them before the core runs).

const OBS: usize = 3;
const ACT: usize = 2;

fn conformance_model() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let mut c = MacawConfig::default();
        c.net.hidden = vec![6, 5];
        c.net.head_hidden = vec![4];
        c.net.latent_dim = 3;
        let m = MacawModel::<Cpu>::init("fuzz-env", OBS, ACT, c, 5, &Default::default());
        macaw_core::model_file::to_bytes(&m.unwrap())
    })
}

/// Two tasks, 6 inner and 5 outer transitions each, values from a fixed pattern.
fn conformance_batch() -> TensorFile {
    let mut f = TensorFile::default();
    for (prefix, n) in [("inner", 6usize), ("outer", 5)] {
        let v = |k: usize, lo: f32, span: f32| -> Vec<f32> {
            (0..k)
                .map(|i| lo + span * ((i * 7 % 11) as f32 / 11.0))
                .collect()
        };
        f.insert(
            format!("{prefix}.obs"),
            vec![2, n, OBS],
            v(2 * n * OBS, -1.0, 2.0),
        );
        f.insert(
            format!("{prefix}.actions"),
            vec![2, n, ACT],
            v(2 * n * ACT, -0.9, 1.8),
        );
        f.insert(
            format!("{prefix}.mc_return"),
            vec![2, n],
            v(2 * n, -2.0, 4.0),
        );
        f.insert(
            format!("{prefix}.terminal_obs"),
            vec![2, n, OBS],
            v(2 * n * OBS, -1.0, 2.0),
        );
        f.insert(
            format!("{prefix}.terminal_discount"),
            vec![2, n],
            v(2 * n, 0.5, 0.5),
        );
    }
    f
}

fn read_conformance(bytes: &[u8]) -> Result<(), TestCaseError> {
    let checked = read("check_conformance_batch", || {
        check_conformance_batch(bytes, OBS, ACT)
    })?;
    if checked.is_ok() {
        // A batch the command lets through reaches the core's computation.
        let out = read("conformance::run", || {
            macaw_core::conformance::run::<Cpu>(conformance_model(), bytes, &Default::default())
        })?;
        prop_assert!(out.is_ok(), "a checked batch failed: {:?}", out.err());
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The valid inputs read back (the properties below would pass for readers that refuse
// everything without these).

#[test]
fn valid_inputs_read_back_equal() {
    let path = tmp_dir("valid").join("task-3.safetensors");
    std::fs::write(&path, task_data_file()).unwrap();
    assert_eq!(read_task_data(&path).unwrap(), task_data());

    let sealed = seal_bytes(b"payload");
    assert_eq!(open_sealed(&path, &sealed, "x").unwrap(), b"payload");
    let parts: [&[u8]; 3] = [b"a", b"", b"ccc"];
    assert_eq!(unpack(&pack(&parts)).unwrap(), parts.to_vec());

    for kind in [
        AgentKind::HostTd3,
        AgentKind::HostSac,
        AgentKind::TensorTd3,
        AgentKind::TensorSac,
    ] {
        let state = agent_state(kind);
        let mut other = new_agent(kind, 2);
        assert_ne!(other.save().unwrap(), state, "{kind:?}: seeds differ");
        other.load(&state).unwrap();
        assert_eq!(other.save().unwrap(), state, "{kind:?} round trip");
    }

    let l = PearlLearner::<PearlBackend>::load(pearl_bytes(), &Default::default()).unwrap();
    assert_eq!(l.save().unwrap(), pearl_bytes());
    let l = Learner::load(host_pearl_bytes()).unwrap();
    assert_eq!(l.engine(), native::pearl::engine::PearlEngine::Host);
    assert_eq!(l.save().unwrap(), host_pearl_bytes());

    let env = collector_env();
    let mut s = RunState::<DefaultBackend>::new(collector_config(), &env).unwrap();
    let ckpt = tmp_dir("valid").join("checkpoint");
    std::fs::write(&ckpt, collector_checkpoint()).unwrap();
    s.load_checkpoint(&ckpt).unwrap();
    assert_eq!(s.task_data().unwrap()[0].len(), 200);

    let rpath = tmp_dir("valid").join("rollout.json");
    std::fs::write(&rpath, rollout_bytes()).unwrap();
    assert_eq!(&Rollout::load(&rpath).unwrap(), rollout());

    let root = write_archives("valid-omniglot", &omniglot_pngs(), true);
    let split = load_omniglot(&root, 2).unwrap();
    assert_eq!(split.train.classes.len(), 8, "2 characters x 4 rotations");
    assert_eq!(split.train.classes[0][0], expected_first_image());
    let big: Vec<f32> = image(OMNIGLOT_SIDE, 3)
        .iter()
        .map(|&v| if v >= 128 { 0.0 } else { 1.0 })
        .collect();
    assert_eq!(split.train.classes[4][0], resize_to_28(&big, OMNIGLOT_SIDE));

    let (wire, frames) = valid_stream();
    let mut r = wire.as_slice();
    for f in &frames {
        assert_eq!(&read_response(&mut r).unwrap().unwrap(), f);
    }
    assert!(read_response(&mut r).unwrap().is_none());

    let batch = conformance_batch().to_bytes();
    check_conformance_batch(&batch, OBS, ACT).unwrap();
    macaw_core::conformance::run::<Cpu>(conformance_model(), &batch, &Default::default()).unwrap();
}

// ---------------------------------------------------------------------------------------
// Properties.

proptest! {
    #![proptest_config(config("task_data", 1024))]

    #[test]
    fn task_data_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_data(&bytes)?;
    }

    #[test]
    fn task_data_mutated(ms in mutations()) {
        read_data(&mutated(task_data_file(), &ms))?;
    }

    /// Edited, then sealed again or without a checksum: into the field checks.
    #[test]
    fn task_data_edited(es in edits(), s in sealing()) {
        let file = TensorFile::from_bytes(task_data_file()).unwrap();
        read_data(&edited_sealed(&file, &es, s))?;
    }
}

proptest! {
    #![proptest_config(config("sealed_and_packed", 2048))]

    #[test]
    fn sealed_arbitrary_bytes(bytes in arbitrary_bytes(), magic in any::<bool>()) {
        // With the magic in front half of the time, so the digest check is reached.
        let bytes = if magic { [b"MACAWSH1".as_slice(), &bytes].concat() } else { bytes };
        read_sealed(&bytes)?;
    }

    #[test]
    fn sealed_mutated(payload in prop::collection::vec(any::<u8>(), 0..256), ms in mutations()) {
        read_sealed(&mutated(&seal_bytes(&payload), &ms))?;
    }

    #[test]
    fn unpack_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_packed(&bytes)?;
    }

    #[test]
    fn unpack_mutated(s in sections(), ms in mutations()) {
        let refs: Vec<&[u8]> = s.iter().map(Vec::as_slice).collect();
        read_packed(&mutated(&pack(&refs), &ms))?;
    }
}

proptest! {
    #![proptest_config(config("agent_state", 512))]

    #[test]
    fn agent_state_arbitrary_bytes(kind in agent_kind(), bytes in arbitrary_bytes()) {
        read_agent(kind, &bytes)?;
    }

    #[test]
    fn agent_state_mutated(kind in agent_kind(), ms in mutations()) {
        read_agent(kind, &mutated(&agent_state(kind), &ms))?;
    }

    /// One section changed, the packing valid: into each network's and optimiser's reader.
    #[test]
    fn agent_state_section_mutated(kind in agent_kind(), k in pos(), ms in mutations()) {
        read_agent(kind, &section_mutated(&agent_state(kind), k, &ms))?;
    }
}

proptest! {
    #![proptest_config(config("pearl_checkpoint", 384))]

    #[test]
    fn pearl_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_pearl(&bytes)?;
    }

    #[test]
    fn pearl_mutated(ms in mutations(), sealed in any::<bool>()) {
        let bytes = mutated(pearl_bytes(), &ms);
        // Unsealed bytes are read as they are; sealed ones after their digest is checked.
        read_pearl(&if sealed { seal_bytes(&bytes) } else { bytes })?;
    }

    #[test]
    fn pearl_section_mutated(k in pos(), ms in mutations()) {
        read_pearl(&section_mutated(pearl_bytes(), k, &ms))?;
    }

    #[test]
    fn host_pearl_mutated(ms in mutations(), sealed in any::<bool>()) {
        let bytes = mutated(host_pearl_bytes(), &ms);
        read_pearl(&if sealed { seal_bytes(&bytes) } else { bytes })?;
    }

    #[test]
    fn host_pearl_section_mutated(k in pos(), ms in mutations()) {
        read_pearl(&section_mutated(host_pearl_bytes(), k, &ms))?;
    }
}

proptest! {
    #![proptest_config(config("collector_checkpoint", 96))]

    #[test]
    fn collector_checkpoint_mutated(ms in mutations()) {
        read_collector(&mutated(collector_checkpoint(), &ms))?;
    }

    /// The payload changed and sealed again: past the digest, into the sections' readers.
    #[test]
    fn collector_checkpoint_resealed(k in pos(), ms in mutations()) {
        read_collector(&resealed(collector_checkpoint(), |p| section_mutated(p, k, &ms)))?;
    }

    /// The replay (a tensor file) edited and the checkpoint sealed again.
    #[test]
    fn collector_checkpoint_replay_edited(es in replay_edits()) {
        let bytes = resealed(collector_checkpoint(), |p| {
            let s = unpack(p).unwrap();
            let replay = TensorFile::from_bytes(s[2]).unwrap();
            let replay = edited(&replay, &es, false);
            pack(&[s[0], s[1], &replay])
        });
        read_collector(&bytes)?;
    }
}

proptest! {
    #![proptest_config(config("rollout", 1024))]

    #[test]
    fn rollout_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_rollout(&bytes)?;
    }

    #[test]
    fn rollout_mutated(ms in mutations()) {
        read_rollout(&mutated(rollout_bytes(), &ms))?;
    }
}

proptest! {
    #![proptest_config(config("omniglot", 256))]

    /// One PNG of the archives mutated (the archives themselves valid).
    #[test]
    fn omniglot_png_mutated(k in pos(), ms in mutations(), deflate in any::<bool>()) {
        let mut entries = omniglot_pngs();
        let k = k.of(entries.len());
        entries[k].1 = mutated(&entries[k].1, &ms);
        read_omniglot(&write_archives("omniglot-png", &entries, deflate))?;
    }

    #[test]
    fn omniglot_png_arbitrary_bytes(k in pos(), bytes in arbitrary_bytes()) {
        let mut entries = omniglot_pngs();
        let k = k.of(entries.len());
        entries[k].1 = bytes;
        read_omniglot(&write_archives("omniglot-png-any", &entries, false))?;
    }

    /// A header that declares other sizes, bit depths, colour types or interlacing.
    #[test]
    fn omniglot_png_header(
        k in pos(),
        w in prop::sample::select(vec![0u32, 1, 28, 105, 4096, 4097, 1 << 31, u32::MAX]),
        h in prop::sample::select(vec![0u32, 1, 28, 105, 4096, 4097, 1 << 31, u32::MAX]),
        depth in prop::sample::select(vec![1u8, 2, 4, 8, 16, 3]),
        color in prop::sample::select(vec![0u8, 2, 3, 4, 6, 1]),
        interlace in 0u8..3,
    ) {
        let mut entries = omniglot_pngs();
        let k = k.of(entries.len());
        entries[k].1 = png_with_header(w, h, depth, color, interlace);
        read_omniglot(&write_archives("omniglot-header", &entries, false))?;
    }

    /// An archive's bytes mutated.
    #[test]
    fn omniglot_zip_mutated(ms in mutations(), deflate in any::<bool>()) {
        let root = write_archives("omniglot-zip", &omniglot_pngs(), deflate);
        let zip = root.join("images_background.zip");
        let bytes = std::fs::read(&zip).unwrap();
        std::fs::write(&zip, mutated(&bytes, &ms)).unwrap();
        read_omniglot(&root)?;
    }

    #[test]
    fn omniglot_zip_arbitrary_bytes(bytes in arbitrary_bytes()) {
        let root = write_archives("omniglot-zip-any", &omniglot_pngs(), false);
        std::fs::write(root.join("images_evaluation.zip"), bytes).unwrap();
        read_omniglot(&root)?;
    }
}

proptest! {
    #![proptest_config(config("worker_protocol", 4096))]

    #[test]
    fn worker_frames_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_frames(&bytes)?;
    }

    #[test]
    fn worker_frames_mutated(ms in mutations()) {
        let (wire, frames) = valid_stream();
        let got = read_frames(&mutated(&wire, &ms))?;
        prop_assert!(got.len() <= frames.len() + 16);
    }
}

proptest! {
    #![proptest_config(config("conformance_batch", 512))]

    #[test]
    fn conformance_batch_arbitrary_bytes(bytes in header_then_bytes()) {
        read_conformance(&bytes)?;
    }

    #[test]
    fn conformance_batch_mutated(ms in mutations()) {
        read_conformance(&mutated(&conformance_batch().to_bytes(), &ms))?;
    }

    #[test]
    fn conformance_batch_edited(es in edits()) {
        read_conformance(&edited(&conformance_batch(), &es, false))?;
    }
}

// ---------------------------------------------------------------------------------------
// Inputs that failed once, kept as plain tests.

/// Agent state `bytes` with section `k` cut to half its length (the packing kept valid).
fn section_cut(bytes: &[u8], k: usize) -> Vec<u8> {
    let s = unpack(bytes).unwrap();
    let cut = &s[k][..s[k].len() / 2];
    let mut refs = s.clone();
    refs[k] = cut;
    pack(&refs)
}

/// Found by `agent_state_mutated` and `pearl_section_mutated`: burn's record reader unwraps
/// its decoding error, so a damaged network or optimiser section of a tensor-engine agent's
/// state or of a PEARL checkpoint was a panic inside burn-core instead of an error.
#[test]
fn damaged_burn_sections_are_errors() {
    for kind in [AgentKind::TensorTd3, AgentKind::TensorSac] {
        let state = agent_state(kind);
        let sections = unpack(&state).unwrap().len();
        // Section 0 holds the scalars; the others are burn records (networks, optimisers).
        for k in 1..sections {
            let err = new_agent(kind, 2)
                .load(&section_cut(&state, k))
                .unwrap_err();
            assert!(
                err.to_string().contains("truncated or corrupt"),
                "{kind:?} {k}: {err}"
            );
        }
    }
    for k in 1..10 {
        let err =
            PearlLearner::<PearlBackend>::load(&section_cut(pearl_bytes(), k), &Default::default())
                .err()
                .unwrap_or_else(|| panic!("PEARL section {k} cut in half was accepted"));
        assert!(
            err.to_string().contains("truncated or corrupt"),
            "{k}: {err}"
        );
    }
}

/// A network record of other sizes (a TD3 state of 16-unit layers loaded into an agent of
/// 8-unit layers) decodes fine, and burn loaded it without a word: the agent then held
/// tensors of the wrong shapes. The loader compares the shapes now.
#[test]
fn a_network_of_other_sizes_is_an_error() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let wide = Td3Config {
        hidden: vec![16, 16],
        ..Td3Config::default()
    };
    let dev = Default::default();
    let state = Td3::<DefaultBackend>::new(AGENT_OBS, AGENT_ACT, wide, &mut rng, &dev)
        .save()
        .unwrap();
    let err = new_agent(AgentKind::TensorTd3, 2).load(&state).unwrap_err();
    assert!(err.to_string().contains("shapes"), "{err}");
}

/// Found by `worker_frames_mutated`: `u32s` computed `4 * n` unchecked, an overflow panic
/// for a count beyond `usize::MAX / 4` instead of `None`.
#[test]
fn u32s_of_an_impossible_count_is_none() {
    let payload = [1u8, 0, 0, 0, 2, 0, 0, 0];
    assert_eq!(protocol::u32s(&payload, 2), Some(vec![1, 2]));
    for n in [usize::MAX / 4 + 1, usize::MAX / 2, usize::MAX] {
        assert_eq!(protocol::u32s(&payload, n), None, "n = {n}");
    }
}

/// Found by `agent_state_section_mutated` (as an abort, so proptest could not store it):
/// bincode without a limit allocates what a length says before reading, and a damaged
/// length of the record's first metadata string asked for about 5 * 10^18 bytes, which
/// ended the process ("memory allocation of ... bytes failed"). Here the length is 2^62.
#[test]
fn a_huge_length_in_a_burn_record_is_an_error() {
    for kind in [AgentKind::TensorTd3, AgentKind::TensorSac] {
        let state = agent_state(kind);
        let s = unpack(&state).unwrap();
        // bincode's varint: 253 then a u64 (little-endian) replaces the 1-byte length 3 of
        // the string "f32" at the start of the record's metadata.
        assert_eq!(
            s[1][0], 3,
            "{kind:?}: the record starts with a 3-byte string"
        );
        let mut actor = vec![253u8];
        actor.extend((1u64 << 62).to_le_bytes());
        actor.extend(&s[1][1..]);
        let mut refs = s.clone();
        refs[1] = &actor;
        let err = new_agent(kind, 2).load(&pack(&refs)).unwrap_err();
        assert!(
            err.to_string().contains("truncated or corrupt"),
            "{kind:?}: {err}"
        );
    }
}
