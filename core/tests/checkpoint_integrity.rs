//! A checkpoint is verified when it is read: a flipped bit anywhere is an error (checksum),
//! and so are a checkpoint without a checksum, an optimiser step count that disagrees with
//! the model, and negative second moments.

mod common;

use macaw_core::tensor_file::TensorFile;
use macaw_core::{checkpoint, Cpu, MacawModel, MetaLearner};

fn trained_bytes() -> Vec<u8> {
    let config = common::small_config();
    let model =
        MacawModel::<Cpu>::init("test-env", 3, 2, config.clone(), 3, &Default::default()).unwrap();
    let mut l = MetaLearner::new(model.layout.clone(), config, model.params.clone()).unwrap();
    for step in 0..2 {
        let i = common::random_batch(10 + step, 2, 9, 3, 2);
        let o = common::random_batch(20 + step, 2, 8, 3, 2);
        l.step(&i, &o).unwrap();
    }
    checkpoint::to_bytes(&model.info, &l)
}

fn load(bytes: &[u8]) -> Result<(), String> {
    checkpoint::from_bytes::<Cpu>(bytes, &Default::default())
        .map(|_| ())
        .map_err(|e| e.to_string())
}

/// Offset of the tensor data (after the safetensors header).
fn data_start(bytes: &[u8]) -> usize {
    8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize
}

#[test]
fn a_sealed_checkpoint_round_trips() {
    let bytes = trained_bytes();
    let file = TensorFile::from_bytes(&bytes).unwrap();
    assert_eq!(checkpoint::verify_checksum(&file), Ok(true));
    let (info, l) = checkpoint::from_bytes::<Cpu>(&bytes, &Default::default()).unwrap();
    assert_eq!((info.train_steps, l.optimizer.step), (2, 2));
}

#[test]
fn a_flipped_bit_in_the_payload_is_a_checksum_error() {
    let bytes = trained_bytes();
    let start = data_start(&bytes);
    // Bits in several places of the tensor data: a low mantissa bit changes a value by one
    // ulp, which every other check would accept.
    for at in [start, start + (bytes.len() - start) / 2, bytes.len() - 1] {
        let mut bad = bytes.clone();
        bad[at] ^= 1;
        let err = load(&bad).unwrap_err();
        assert!(err.contains("checksum mismatch"), "byte {at}: {err}");
    }
}

#[test]
fn changed_metadata_is_a_checksum_error() {
    let bytes = trained_bytes();
    let mut file = TensorFile::from_bytes(&bytes).unwrap();
    let key = "macaw_checkpoint";
    let header = file.metadata[key].replace("\"step\":2", "\"step\":3");
    assert_ne!(header, file.metadata[key]);
    file.metadata.insert(key.into(), header);
    let err = load(&file.to_bytes()).unwrap_err();
    assert!(err.contains("checksum mismatch"), "{err}");
}

#[test]
fn a_checkpoint_without_a_checksum_is_refused() {
    let mut file = TensorFile::from_bytes(&trained_bytes()).unwrap();
    file.metadata.remove(checkpoint::CHECKSUM_KEY);
    let err = load(&file.to_bytes()).unwrap_err();
    assert!(err.contains("without a checksum"), "{err}");
}

#[test]
fn a_step_header_that_disagrees_with_the_model_is_refused() {
    let mut file = TensorFile::from_bytes(&trained_bytes()).unwrap();
    file.metadata
        .insert("macaw_checkpoint".into(), r#"{"step":1000000}"#.into());
    checkpoint::seal(&mut file);
    let err = load(&file.to_bytes()).unwrap_err();
    assert!(
        err.contains("step 1000000") && err.contains("train_steps 2"),
        "{err}"
    );
}

#[test]
fn negative_second_moments_are_refused() {
    let mut file = TensorFile::from_bytes(&trained_bytes()).unwrap();
    let name = file
        .tensors
        .keys()
        .find(|k| k.starts_with("adam.v."))
        .unwrap()
        .clone();
    file.tensors.get_mut(&name).unwrap().data[0] = -1e-3;
    checkpoint::seal(&mut file);
    let err = load(&file.to_bytes()).unwrap_err();
    assert!(err.contains(&name) && err.contains("negative"), "{err}");
}

#[test]
fn the_digest_sees_every_part_of_a_file() {
    let mut f = TensorFile::default();
    f.insert("a", vec![2], vec![1.0, 2.0]);
    f.metadata.insert("k".into(), "v".into());
    let d = checkpoint::content_digest(&f);
    assert_eq!(d.len(), 64);
    let mut g = f.clone();
    g.tensors.get_mut("a").unwrap().shape = vec![2, 1];
    assert_ne!(checkpoint::content_digest(&g), d, "shape");
    let mut g = f.clone();
    g.metadata.insert("k".into(), "w".into());
    assert_ne!(checkpoint::content_digest(&g), d, "metadata");
    let mut g = f.clone();
    g.tensors.get_mut("a").unwrap().data[1] = f32::from_bits(2.0f32.to_bits() ^ 1);
    assert_ne!(checkpoint::content_digest(&g), d, "one bit");
    // Sealing adds the checksum key, which the digest leaves out.
    let mut g = f.clone();
    checkpoint::seal(&mut g);
    assert_eq!(checkpoint::content_digest(&g), d);
    assert_eq!(checkpoint::verify_checksum(&f), Ok(false));
}
