//! The Omniglot loader on small archives the test writes itself, in the real layout, and
//! its errors on malformed ones.

use std::io::Write;
use std::path::Path;

use macaw_core::fewshot::{GlyphSet, IMAGE_LEN};
use native::fewshot::{load_omniglot, resize_to_28, rotate, write_omniglot_layout, OMNIGLOT_SIDE};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("macaw-fewshot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn png_bytes(side: usize, ink: impl Fn(usize, usize) -> bool) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, side as u32, side as u32);
        enc.set_color(png::ColorType::Grayscale);
        let px: Vec<u8> = (0..side * side)
            .map(|i| if ink(i / side, i % side) { 0 } else { 255 })
            .collect();
        enc.write_header().unwrap().write_image_data(&px).unwrap();
    }
    out
}

/// A zip archive `part.zip` with `chars` characters of 2 drawings each.
fn write_zip(root: &Path, part: &str, chars: usize, side: usize) {
    let file = std::fs::File::create(root.join(format!("{part}.zip"))).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::SimpleFileOptions::default();
    for c in 0..chars {
        for d in 0..2 {
            zip.start_file(
                format!("{part}/Alphabet/character{c:02}/{c:04}_{d:02}.png"),
                opts,
            )
            .unwrap();
            zip.write_all(&png_bytes(side, |y, x| {
                y < side / 2 && x / 8 == (c * 3 + d) % (side / 8)
            }))
            .unwrap();
        }
    }
    zip.finish().unwrap();
}

#[test]
fn loads_zip_archives_with_the_split_and_rotations() {
    let root = tmp("zip");
    write_zip(&root, "images_background", 3, OMNIGLOT_SIDE);
    write_zip(&root, "images_evaluation", 2, OMNIGLOT_SIDE);
    let split = load_omniglot(&root, 4).unwrap();
    assert_eq!(
        split.train.len(),
        4 * 4,
        "4 training characters in 4 rotations"
    );
    assert_eq!(split.test.len(), 4, "1 test character in 4 rotations");
    let img = &split.train.classes[0][0];
    assert_eq!(img.len(), IMAGE_LEN);
    assert!(
        img.iter().any(|v| *v > 0.5) && img.iter().all(|v| (0.0..=1.0).contains(v)),
        "ink is 1, paper 0"
    );
    assert_eq!(split.train.classes[1][0], rotate(img, 1));
    assert_eq!(rotate(&rotate(img, 2), 2), *img);
}

#[test]
fn generated_layout_round_trips_through_the_loader() {
    let root = tmp("generated");
    let set = GlyphSet::generated_at(6, 3, 4, OMNIGLOT_SIDE);
    write_omniglot_layout(&set, OMNIGLOT_SIDE, &root, 4).unwrap();
    let split = load_omniglot(&root, 5).unwrap();
    assert_eq!(split.train.len(), 20);
    assert_eq!(split.test.len(), 4);
    let expected = resize_to_28(
        &set.classes[0][0]
            .iter()
            .map(|v| if *v > 0.5 { 1.0 } else { 0.0 })
            .collect::<Vec<_>>(),
        OMNIGLOT_SIDE,
    );
    let got = &split.train.classes[0][0];
    let err = expected
        .iter()
        .zip(got)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-2, "max pixel difference {err}");
}

#[test]
fn malformed_archives_are_rejected_with_a_reason() {
    let root = tmp("missing");
    let err = load_omniglot(&root, 1).unwrap_err().to_string();
    assert!(err.contains("images_background"), "{err}");

    let root = tmp("wrong-size");
    write_zip(&root, "images_background", 2, 50);
    write_zip(&root, "images_evaluation", 1, 50);
    let err = load_omniglot(&root, 1).unwrap_err().to_string();
    assert!(err.contains("50 x 50"), "{err}");

    let root = tmp("not-png");
    let dir = root.join("images_background/Alphabet/character01");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), b"hello").unwrap();
    write_zip(&root, "images_evaluation", 1, OMNIGLOT_SIDE);
    let err = load_omniglot(&root, 1).unwrap_err().to_string();
    assert!(err.contains("not a PNG"), "{err}");

    let root = tmp("corrupt-png");
    let dir = root.join("images_background/Alphabet/character01");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("0001_01.png"), b"\x89PNG garbage").unwrap();
    write_zip(&root, "images_evaluation", 1, OMNIGLOT_SIDE);
    let err = load_omniglot(&root, 1).unwrap_err().to_string();
    assert!(err.contains("not a readable PNG"), "{err}");
}
