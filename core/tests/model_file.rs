//! Model files: bit-exact round trip, typed errors for bad files, and the conformance output.

mod common;

use macaw_core::conformance;
use macaw_core::model_file::{self, ModelFileError};
use macaw_core::tensor_file::TensorFile;
use macaw_core::{Cpu, MacawModel};

fn model() -> MacawModel<Cpu> {
    MacawModel::<Cpu>::init(
        "test-env",
        3,
        2,
        common::small_config(),
        5,
        &Default::default(),
    )
    .unwrap()
}

fn load(bytes: &[u8]) -> Result<MacawModel<Cpu>, ModelFileError> {
    model_file::from_bytes::<Cpu>(bytes, &Default::default())
}

#[test]
fn round_trip_is_bit_exact() {
    let m = model();
    let bytes = model_file::to_bytes(&m);
    let back = load(&bytes).unwrap();
    assert_eq!(back.info, m.info);
    assert_eq!(back.params.to_host(), m.params.to_host());
    assert_eq!(model_file::to_bytes(&back), bytes);
}

#[test]
fn file_is_plain_safetensors_with_named_tensors() {
    let file = TensorFile::from_bytes(&model_file::to_bytes(&model())).unwrap();
    let z = &file.tensors["value.0.z"];
    assert_eq!(z.shape, vec![3], "vectors are stored rank 1");
    assert_eq!(file.tensors["value.0.w"].shape, vec![3 * 6 + 6, 3]);
    assert!(file.metadata["macaw"].contains("\"format_version\":1"));
}

#[test]
fn truncated_and_corrupt_files_are_reported() {
    let bytes = model_file::to_bytes(&model());
    let err = load(&bytes[..bytes.len() / 2]).unwrap_err();
    assert!(matches!(err, ModelFileError::Container(_)), "{err}");
    assert!(err.to_string().contains("truncated or corrupt"));
    assert!(matches!(
        load(b"not a model").unwrap_err(),
        ModelFileError::Container(_)
    ));
    assert!(matches!(
        load(&[]).unwrap_err(),
        ModelFileError::Container(_)
    ));
}

fn edited(f: impl FnOnce(&mut TensorFile)) -> Result<MacawModel<Cpu>, ModelFileError> {
    let mut file = TensorFile::from_bytes(&model_file::to_bytes(&model())).unwrap();
    f(&mut file);
    load(&file.to_bytes())
}

#[test]
fn mismatched_files_are_reported_by_name() {
    let e = edited(|f| {
        f.tensors.remove("policy.body.1.w");
    });
    assert!(matches!(e, Err(ModelFileError::MissingTensor(ref n)) if n == "policy.body.1.w"));
    let e = edited(|f| f.insert("value.0.w", vec![2, 2], vec![0.0; 4]));
    assert!(matches!(e, Err(ModelFileError::Shape { ref name, .. }) if name == "value.0.w"));
    let e = edited(|f| f.insert("extra", vec![1], vec![0.0]));
    assert!(matches!(e, Err(ModelFileError::UnexpectedTensor(ref n)) if n == "extra"));
    let e = edited(|f| f.tensors.get_mut("value.0.b").unwrap().data[0] = f32::NAN);
    assert!(matches!(e, Err(ModelFileError::NonFinite(ref n)) if n == "value.0.b"));
    let e = edited(|f| {
        f.metadata.clear();
    });
    assert!(matches!(e, Err(ModelFileError::MissingMetadata)));
    let e = edited(|f| {
        let m = f.metadata["macaw"].replace("\"format_version\":1", "\"format_version\":99");
        f.metadata.insert("macaw".into(), m);
    });
    assert!(matches!(
        e,
        Err(ModelFileError::Unsupported { version: 99, .. })
    ));
    let e = edited(|f| {
        let m = f.metadata["macaw"].replace("\"latent_dim\":3", "\"latent_dim\":4");
        f.metadata.insert("macaw".into(), m);
    });
    assert!(
        matches!(e, Err(ModelFileError::Shape { .. })),
        "config says latent 4, tensors have 3"
    );
    let e = edited(|f| {
        f.metadata.insert("macaw".into(), "{".into());
    });
    assert!(matches!(e, Err(ModelFileError::BadMetadata(_))));
}

#[test]
fn conformance_writes_adapted_parameters_and_gradients() {
    let m = model();
    let inner = common::random_batch(1, 2, 9, 3, 2);
    let outer = common::random_batch(2, 2, 8, 3, 2);
    let batch = conformance::batch_file(&inner, &outer).to_bytes();
    let out =
        conformance::run::<Cpu>(&model_file::to_bytes(&m), &batch, &Default::default()).unwrap();
    let file = TensorFile::from_bytes(&out).unwrap();
    for spec in &m.layout.tensors {
        let g = &file.tensors[&format!("grad.{}", spec.name)];
        assert_eq!(g.shape, spec.file_shape, "{}", spec.name);
        // With one inner step the adapted head is never used again, so its step sizes get
        // no gradient; every other tensor does.
        let head_step = spec.name.starts_with("policy.head") && spec.name.ends_with(".step");
        assert_eq!(
            g.data.iter().any(|v| *v != 0.0),
            !head_step,
            "gradient of {}",
            spec.name
        );
        if !spec.name.ends_with(".step") && spec.name != "adv_coef" {
            let a = &file.tensors[&format!("adapted.{}", spec.name)];
            let mut shape = vec![2];
            shape.extend(&spec.file_shape);
            assert_eq!(a.shape, shape, "{}", spec.name);
        }
    }
    // The adapted W^wt differs from the meta W^wt by the rank-one step, per task.
    let w = &file.tensors["adapted.value.0.w"];
    let w0 = &m.params.to_host()[m.layout.index_of("value.0.w").unwrap()];
    let n = w0.len();
    assert!(w.data[..n].iter().zip(w0).any(|(a, b)| a != b));
    assert_ne!(&w.data[..n], &w.data[n..], "tasks adapt differently");
    assert_eq!(file.tensors["loss.policy_outer"].shape, vec![2]);
    let mut bad = TensorFile::from_bytes(&batch).unwrap();
    bad.tensors.remove("outer.obs");
    let err = conformance::run::<Cpu>(
        &model_file::to_bytes(&m),
        &bad.to_bytes(),
        &Default::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("outer.obs"), "{err}");
}

#[test]
fn absurd_sizes_in_metadata_are_rejected_not_overflowed() {
    let e = edited(|f| {
        let m = f.metadata["macaw"].replace("\"obs_dim\":3", "\"obs_dim\":4000000000000");
        f.metadata.insert("macaw".into(), m);
    });
    assert!(
        matches!(e, Err(ModelFileError::BadMetadata(ref m)) if m.contains("exceed")),
        "{e:?}"
    );
}

#[test]
fn checked_size_counts_every_scalar() {
    let m = model();
    let n = macaw_core::model::checked_size(m.config(), 3, 2).unwrap();
    assert_eq!(
        n as usize,
        m.layout.tensors.iter().map(|t| t.numel()).sum::<usize>()
    );
    let mut plain = m.config().clone();
    plain.net.layer_kind = macaw_core::LayerKind::Plain;
    let l = macaw_core::model::layout_for(&plain, 3, 2);
    assert_eq!(
        macaw_core::model::checked_size(&plain, 3, 2).unwrap() as usize,
        l.tensors.iter().map(|t| t.numel()).sum::<usize>()
    );
}

/// The observation normalisation of a model file: a standard deviation that is 0, negative
/// or not finite, a mean that is not finite, a wrong length or only one of the two is an
/// error that names the field; a valid one loads. (JSON has no NaN: a non-finite value comes
/// from a number beyond f32's range, which parses as infinity.)
#[test]
fn bad_observation_normalisation_is_reported_by_name() {
    let mut m = model();
    m.info.obs_mean = Some(vec![0.5; 3]);
    m.info.obs_std = Some(vec![0.75; 3]);
    let ok = load(&model_file::to_bytes(&m)).unwrap();
    assert_eq!(ok.info.obs_std, Some(vec![0.75; 3]));
    let with = |mean: &str, std: &str| {
        edited(|f| {
            let json = f.metadata["macaw"].clone();
            let mut header: serde_json::Value = serde_json::from_str(&json).unwrap();
            header["obs_mean"] = serde_json::from_str(mean).unwrap();
            header["obs_std"] = serde_json::from_str(std).unwrap();
            f.metadata.insert("macaw".into(), header.to_string());
        })
    };
    let mean = "[0, 0, 0]";
    let cases = [
        (
            mean,
            "[1, 0, 1]",
            "obs_std[1] must be positive and finite, got 0",
        ),
        (
            mean,
            "[1, 1, -2]",
            "obs_std[2] must be positive and finite, got -2",
        ),
        (
            mean,
            "[1, 1e39, 1]",
            "obs_std[1] must be positive and finite, got inf",
        ),
        (
            mean,
            "[-1e39, 1, 1]",
            "obs_std[0] must be positive and finite, got -inf",
        ),
        (
            "[0, 1e39, 0]",
            "[1, 1, 1]",
            "obs_mean[1] must be finite, got inf",
        ),
        (mean, "[1, 1]", "obs_std has 2 values, obs_dim is 3"),
        ("[0, 0, 0, 0]", "[1, 1, 1]", "obs_mean has 4 values"),
        (mean, "null", "given together"),
        ("null", "[1, 1, 1]", "given together"),
    ];
    for (mean, std, needle) in cases {
        let err = with(mean, std).unwrap_err();
        assert!(
            matches!(err, ModelFileError::BadMetadata(_)) && err.to_string().contains(needle),
            "{mean} / {std}: {err} lacks {needle:?}"
        );
    }
    // The check is also public, for models that never were a file.
    m.info.obs_std = Some(vec![0.75, 0.0, 0.75]);
    assert!(model_file::check_normalization(&m.info).is_err());
}
