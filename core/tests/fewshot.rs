//! Few-shot MAML (appendix C.1): parameter counts, the generated glyph set, learning.

use macaw_core::fewshot::{
    Episodes, FewShotConfig, FewShotLearner, FewShotModel, GlyphSet, IMAGE_LEN,
};
use macaw_core::Cpu;
use rand::SeedableRng;

#[test]
fn parameter_counts_in_both_conventions() {
    let wt = FewShotConfig::for_model(FewShotModel::Wt);
    assert_eq!(
        wt.paper_param_count(),
        4_866_048,
        "the paper counts the transform matrices"
    );
    let full: usize = wt
        .widths()
        .windows(2)
        .map(|p| (p[0] * p[1] + p[1]) * 33 + 32)
        .sum();
    assert_eq!(
        wt.full_param_count(),
        full,
        "z, W^wt and b^wt of every layer"
    );
    assert_eq!(
        FewShotConfig::for_model(FewShotModel::Plain).paper_param_count(),
        152_596
    );
    assert_eq!(
        FewShotConfig::for_model(FewShotModel::Plain).full_param_count(),
        152_596
    );
    assert_eq!(
        FewShotConfig::for_model(FewShotModel::PlainWide).full_param_count(),
        4_896_720
    );
}

#[test]
fn generated_set_is_seeded_and_varied() {
    let a = GlyphSet::generated(5, 4, 3);
    assert_eq!(a, GlyphSet::generated(5, 4, 3), "same seed, same glyphs");
    assert_ne!(a, GlyphSet::generated(5, 4, 4));
    assert_eq!(a.classes[0].len(), 4);
    for class in &a.classes {
        for img in class {
            assert_eq!(img.len(), IMAGE_LEN);
            let ink = img.iter().filter(|v| **v > 0.0).count();
            assert!(
                ink > 20 && ink < IMAGE_LEN / 2,
                "a glyph has strokes, not a blot ({ink} pixels)"
            );
        }
        assert_ne!(class[0], class[1], "instances are jittered");
    }
    assert_ne!(a.classes[0][0], a.classes[1][0], "characters differ");
}

#[test]
fn episodes_reject_too_few_classes_or_images() {
    let cfg = FewShotConfig::for_model(FewShotModel::Plain);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let small = GlyphSet::generated(5, 10, 0);
    let err = Episodes::<Cpu>::sample(&small, &cfg, 1, &mut rng, &Default::default()).unwrap_err();
    assert!(err.to_string().contains("20-way"), "{err}");
    let few = GlyphSet::generated(25, 3, 0);
    let err = Episodes::<Cpu>::sample(&few, &cfg, 1, &mut rng, &Default::default()).unwrap_err();
    assert!(err.to_string().contains("needs 6"), "{err}");
}

#[test]
fn maml_learns_held_out_characters() {
    let set = GlyphSet::generated(120, 12, 1);
    let test = GlyphSet {
        classes: set.classes[100..].to_vec(),
    };
    let train = GlyphSet {
        classes: set.classes[..100].to_vec(),
    };
    let mut cfg = FewShotConfig::for_model(FewShotModel::Plain);
    cfg.ways = 5;
    cfg.net.hidden = vec![64, 64];
    cfg.meta_batch = 4;
    cfg.inner_lr = 0.4;
    let mut learner = FewShotLearner::<Cpu>::new(cfg.clone(), 0, &Default::default());
    let (before, _) = learner.evaluate(&test, 40, 9).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..150 {
        let ep =
            Episodes::<Cpu>::sample(&train, &cfg, cfg.meta_batch, &mut rng, &Default::default())
                .unwrap();
        learner.step(&ep).unwrap();
    }
    let (after, ci) = learner.evaluate(&test, 40, 9).unwrap();
    assert!(
        after > 0.5 && after > before + 0.1,
        "5-way accuracy {before:.3} -> {after:.3} (+- {ci:.3})"
    );
}
