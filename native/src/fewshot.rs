//! `native fewshot`: appendix C.1's comparison of MAML with weight-transform layers against
//! plain layers of equal width and of about equal parameter count, on 20-way 1-shot
//! episodes, with a loader for the Omniglot archives and the procedurally generated glyph
//! set of `macaw_core::fewshot` (a substitute, never Omniglot).
//!
//! Omniglot layout (as distributed): `images_background.zip` and `images_evaluation.zip`
//! (or the same folders unpacked), each `<alphabet>/<character>/<drawing>.png`, 105 x 105
//! one-bit images, black strokes on white. The Vinyals split sorts all 1,623 characters,
//! trains on the first 1,200 and tests on the other 423; each rotation by 90 degrees is a
//! class of its own.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::ProgressBar;
use macaw_core::fewshot::{
    Episodes, FewShotConfig, FewShotLearner, FewShotModel, GlyphSet, IMAGE_LEN, IMAGE_SIDE,
};
use macaw_core::Cpu;
use rand::SeedableRng;

use crate::plot::{line_chart, Series};

/// Side of Omniglot's image files.
pub const OMNIGLOT_SIDE: usize = 105;
/// Training characters of the Vinyals split.
pub const VINYALS_TRAIN_CHARACTERS: usize = 1200;

/// A training and a test set of classes.
#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    /// Meta-training classes.
    pub train: GlyphSet,
    /// Held-out classes.
    pub test: GlyphSet,
}

/// Resizes a `side x side` image to 28 x 28 by averaging the source area under each pixel.
pub fn resize_to_28(img: &[f32], side: usize) -> Vec<f32> {
    let scale = side as f32 / IMAGE_SIDE as f32;
    let mut out = vec![0.0f32; IMAGE_LEN];
    for oy in 0..IMAGE_SIDE {
        for ox in 0..IMAGE_SIDE {
            let (y0, y1) = (
                (oy as f32 * scale) as usize,
                (((oy + 1) as f32 * scale).ceil() as usize).min(side),
            );
            let (x0, x1) = (
                (ox as f32 * scale) as usize,
                (((ox + 1) as f32 * scale).ceil() as usize).min(side),
            );
            let mut sum = 0.0;
            for y in y0..y1 {
                for x in x0..x1 {
                    sum += img[y * side + x];
                }
            }
            out[oy * IMAGE_SIDE + ox] = sum / ((y1 - y0) * (x1 - x0)).max(1) as f32;
        }
    }
    out
}

/// Rotates a square 28 x 28 image by `quarter_turns` * 90 degrees.
pub fn rotate(img: &[f32], quarter_turns: usize) -> Vec<f32> {
    let n = IMAGE_SIDE;
    let mut cur = img.to_vec();
    for _ in 0..quarter_turns % 4 {
        let mut next = vec![0.0; IMAGE_LEN];
        for y in 0..n {
            for x in 0..n {
                next[x * n + (n - 1 - y)] = cur[y * n + x];
            }
        }
        cur = next;
    }
    cur
}

/// Decodes one Omniglot PNG into ink values in [0, 1] (1 = stroke), checking its size.
fn decode_png(bytes: &[u8], name: &str) -> Result<Vec<f32>> {
    let mut decoder = png::Decoder::new(bytes);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("{name} is not a readable PNG"))?;
    // The header's size, checked before the frame buffer is allocated: a small file may
    // declare a huge image.
    let (hw, hh) = (reader.info().width, reader.info().height);
    let accepted = [OMNIGLOT_SIDE as u32, IMAGE_SIDE as u32];
    if hw != hh || !accepted.contains(&hw) || hw > crate::limits::MAX_IMAGE_SIDE {
        bail!("{name} is {hw} x {hh}; Omniglot images are {OMNIGLOT_SIDE} x {OMNIGLOT_SIDE}");
    }
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("{name} is not a readable PNG"))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if w != h || (w != OMNIGLOT_SIDE && w != IMAGE_SIDE) {
        bail!("{name} is {w} x {h}; Omniglot images are {OMNIGLOT_SIDE} x {OMNIGLOT_SIDE}");
    }
    let channels = info.color_type.samples();
    let img: Vec<f32> = buf[..w * h * channels]
        .chunks(channels)
        .map(|px| 1.0 - px[0] as f32 / 255.0)
        .collect();
    Ok(if w == IMAGE_SIDE {
        img
    } else {
        resize_to_28(&img, w)
    })
}

/// Characters (`alphabet/character` -> drawings) of one Omniglot part, from a zip archive or
/// an unpacked folder.
fn read_part(root: &Path, part: &str) -> Result<BTreeMap<String, Vec<Vec<f32>>>> {
    let mut chars: BTreeMap<String, Vec<Vec<f32>>> = BTreeMap::new();
    let mut add = |path: &str, bytes: &[u8]| -> Result<()> {
        let parts: Vec<&str> = path.trim_matches('/').split('/').collect();
        let rel = if parts.first() == Some(&part) {
            &parts[1..]
        } else {
            &parts[..]
        };
        match rel {
            [_, _, file] if file.ends_with(".png") => {
                chars.entry(format!("{}/{}", rel[0], rel[1])).or_default().push(decode_png(bytes, path)?);
                Ok(())
            }
            [_, _, file] => bail!("{path}: not a PNG file ({file}); expected {part}/<alphabet>/<character>/<drawing>.png"),
            _ => bail!("{path}: expected {part}/<alphabet>/<character>/<drawing>.png"),
        }
    };
    let zip_path = root.join(format!("{part}.zip"));
    let dir = root.join(part);
    if zip_path.is_file() {
        let file = std::fs::File::open(&zip_path)
            .with_context(|| format!("opening {}", zip_path.display()))?;
        let mut archive = zip::ZipArchive::new(file)
            .with_context(|| format!("{} is not a zip archive", zip_path.display()))?;
        for i in 0..archive.len() {
            let mut entry = archive.by_index(i)?;
            if entry.is_dir() {
                continue;
            }
            let name = entry.name().to_string();
            let mut bytes = Vec::new();
            entry.read_to_end(&mut bytes)?;
            add(&name, &bytes)?;
        }
    } else if dir.is_dir() {
        for alphabet in sorted_dir(&dir)? {
            if !alphabet.is_dir() {
                bail!(
                    "{}: expected alphabet folders in {}",
                    alphabet.display(),
                    dir.display()
                );
            }
            for character in sorted_dir(&alphabet)? {
                for drawing in sorted_dir(&character)? {
                    let rel = drawing
                        .strip_prefix(root)
                        .unwrap_or(&drawing)
                        .to_string_lossy()
                        .replace('\\', "/");
                    add(&rel, &std::fs::read(&drawing)?)?;
                }
            }
        }
    } else {
        bail!(
            "neither {} nor {} exists",
            zip_path.display(),
            dir.display()
        );
    }
    if chars.is_empty() {
        bail!("{part} holds no character");
    }
    Ok(chars)
}

fn sorted_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    v.sort();
    Ok(v)
}

/// Loads Omniglot (both parts) with the Vinyals split: the first `train_characters`
/// characters in sorted order train, the rest test, each in four rotations.
pub fn load_omniglot(root: &Path, train_characters: usize) -> Result<Split> {
    let mut all: Vec<(String, Vec<Vec<f32>>)> = Vec::new();
    for part in ["images_background", "images_evaluation"] {
        all.extend(
            read_part(root, part)?
                .into_iter()
                .map(|(k, v)| (format!("{part}/{k}"), v)),
        );
    }
    if all.len() <= train_characters {
        bail!(
            "{} characters found, the split trains on {train_characters}",
            all.len()
        );
    }
    let rotated = |chars: &[(String, Vec<Vec<f32>>)]| GlyphSet {
        classes: chars
            .iter()
            .flat_map(|(_, imgs)| {
                (0..4).map(move |r| imgs.iter().map(|im| rotate(im, r)).collect())
            })
            .collect(),
    };
    Ok(Split {
        train: rotated(&all[..train_characters]),
        test: rotated(&all[train_characters..]),
    })
}

/// Writes a glyph set in Omniglot's unpacked layout (`images_background` then
/// `images_evaluation`, alphabets of 20 characters), as one-bit-looking greyscale PNGs.
pub fn write_omniglot_layout(
    set: &GlyphSet,
    side: usize,
    root: &Path,
    background_characters: usize,
) -> Result<()> {
    for (c, imgs) in set.classes.iter().enumerate() {
        let part = if c < background_characters {
            "images_background"
        } else {
            "images_evaluation"
        };
        let dir = root
            .join(part)
            .join(format!("Alphabet_{:03}", c / 20))
            .join(format!("character{:02}", c % 20 + 1));
        std::fs::create_dir_all(&dir)?;
        for (i, img) in imgs.iter().enumerate() {
            if img.len() != side * side {
                bail!("image {i} of class {c} is not {side} x {side}");
            }
            let file = std::fs::File::create(dir.join(format!("{:04}_{:02}.png", c + 1, i + 1)))?;
            let mut enc =
                png::Encoder::new(std::io::BufWriter::new(file), side as u32, side as u32);
            enc.set_color(png::ColorType::Grayscale);
            let pixels: Vec<u8> = img.iter().map(|v| if *v > 0.5 { 0 } else { 255 }).collect();
            enc.write_header()?.write_image_data(&pixels)?;
        }
    }
    Ok(())
}

/// The generated set with the Vinyals proportions: 1,623 characters x 20 drawings, the first
/// 1,200 characters for training, each in four rotations like Omniglot.
pub fn generated_split(seed: u64) -> Split {
    let set = GlyphSet::generated(1623, 20, seed);
    let rotated = |classes: &[Vec<Vec<f32>>]| GlyphSet {
        classes: classes
            .iter()
            .flat_map(|imgs| (0..4).map(move |r| imgs.iter().map(|im| rotate(im, r)).collect()))
            .collect(),
    };
    Split {
        train: rotated(&set.classes[..VINYALS_TRAIN_CHARACTERS]),
        test: rotated(&set.classes[VINYALS_TRAIN_CHARACTERS..]),
    }
}

/// One evaluation point of a run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EvalRow {
    /// Model.
    pub model: String,
    /// Meta-steps taken.
    pub step: usize,
    /// Mean query accuracy on held-out episodes.
    pub test_accuracy: f64,
    /// 95 % confidence half-width.
    pub ci95: f64,
    /// Mean training query accuracy since the last evaluation.
    pub train_accuracy: f64,
}

/// The settings of a few-shot run (`native fewshot`'s flags).
#[derive(Clone, Debug)]
pub struct FewShotRun {
    /// Classes per episode.
    pub ways: usize,
    /// Support examples per class.
    pub shots: usize,
    /// Episodes per meta-step.
    pub meta_batch: usize,
    /// Meta-training steps per model.
    pub steps: usize,
    /// Evaluate every this many steps.
    pub eval_every: usize,
    /// Held-out episodes per evaluation.
    pub eval_episodes: usize,
    /// Seed of initialisation, sampling and evaluation.
    pub seed: u64,
}

/// Meta-trains one model and evaluates it every `eval_every` steps.
pub fn train_model(
    args: &FewShotRun,
    split: &Split,
    model: FewShotModel,
    bar: &ProgressBar,
) -> Result<Vec<EvalRow>> {
    let mut cfg = FewShotConfig::for_model(model);
    cfg.ways = args.ways;
    cfg.shots = args.shots;
    cfg.meta_batch = args.meta_batch;
    let name = serde_json::to_value(model)?
        .as_str()
        .unwrap_or("model")
        .to_string();
    let device = Default::default();
    let mut learner = FewShotLearner::<Cpu>::new(cfg.clone(), args.seed, &device);
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed ^ 0x5eed);
    let mut rows = Vec::new();
    let (mut acc_sum, mut acc_n) = (0.0, 0usize);
    let evaluate =
        |learner: &FewShotLearner<Cpu>, step: usize, train_accuracy: f64| -> Result<EvalRow> {
            let (test_accuracy, ci95) =
                learner.evaluate(&split.test, args.eval_episodes, args.seed + 1)?;
            Ok(EvalRow {
                model: name.clone(),
                step,
                test_accuracy,
                ci95,
                train_accuracy,
            })
        };
    rows.push(evaluate(&learner, 0, f64::NAN)?);
    for step in 1..=args.steps {
        let ep = Episodes::<Cpu>::sample(&split.train, &cfg, cfg.meta_batch, &mut rng, &device)?;
        let (loss, acc) = learner.step(&ep)?;
        (acc_sum, acc_n) = (acc_sum + acc, acc_n + 1);
        bar.inc(1);
        bar.set_message(format!(
            "{name}: loss {loss:.3} acc {acc:.2} test {:.3}",
            rows.last().map_or(0.0, |r| r.test_accuracy)
        ));
        if step % args.eval_every == 0 || step == args.steps {
            rows.push(evaluate(&learner, step, acc_sum / acc_n as f64)?);
            (acc_sum, acc_n) = (0.0, 0);
        }
    }
    Ok(rows)
}

/// Writes `fewshot.csv` and `fewshot.png` (held-out accuracy against steps, one line per
/// model, titled `title`) into `out`.
pub fn write_outputs(out: &Path, rows: &[EvalRow], title: &str) -> Result<()> {
    crate::train::write_rows(&out.join("fewshot.csv"), rows)?;
    let mut by_model: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    for r in rows {
        by_model
            .entry(&r.model)
            .or_default()
            .push((r.step as f64, r.test_accuracy));
    }
    let series: Vec<Series> = by_model
        .into_iter()
        .map(|(name, points)| Series {
            name: name.to_string(),
            points,
        })
        .collect();
    line_chart(
        &out.join("fewshot.png"),
        title,
        "meta-training steps",
        "held-out accuracy",
        &series,
    )
}
