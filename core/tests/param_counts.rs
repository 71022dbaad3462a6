//! Parameter counts equal the reference's.

use macaw_core::config::LayerKind;
use macaw_core::layout::plain_mlp_params;
use macaw_core::model::layout_for;
use macaw_core::MacawConfig;

#[test]
fn weight_transform_counts_match_the_reference() {
    let c = MacawConfig::default();
    for (env, obs, act, policy, value) in [
        ("cheetah", 20, 6, 2_663_263, 2_262_901),
        ("ant", 27, 8, 2_760_829, 2_333_601),
        ("walker", 17, 6, 2_632_963, 2_232_601),
    ] {
        let l = layout_for(&c, obs, act);
        assert_eq!(l.policy_params(), policy, "{env} policy incl. head");
        assert_eq!(l.value_params(), value, "{env} value");
    }
}

#[test]
fn step_sizes_are_one_per_tensor() {
    let l = layout_for(&MacawConfig::default(), 20, 6);
    // 4 value layers + 4 policy layers + 2 head layers, 3 tensors each, plus c.
    let steps: usize = l
        .tensors
        .iter()
        .filter(|t| t.name.ends_with(".step"))
        .map(|t| t.numel())
        .sum();
    assert_eq!(steps, 30);
    assert!(l.index_of("adv_coef").is_some());
}

#[test]
fn plain_mlp_counts_match_appendix_c1() {
    assert_eq!(plain_mlp_params(&[784, 128, 128, 128, 128, 20]), 152_596);
    assert_eq!(
        plain_mlp_params(&[784, 1150, 1150, 1150, 1150, 20]),
        4_896_720
    );
    let mut c = MacawConfig::default();
    c.net.layer_kind = LayerKind::Plain;
    c.net.advantage_head = false;
    c.net.hidden = vec![128; 4];
    let l = layout_for(&c, 784, 20);
    assert_eq!(
        l.value_params(),
        plain_mlp_params(&[784, 128, 128, 128, 128, 1])
    );
    assert_eq!(l.policy_params(), 152_596);
}
