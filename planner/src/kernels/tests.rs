//! The kernels against burn's own layers, and the fused forms against the tensor forms.

use burn::module::Param;
use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
use burn::nn::{GroupNormConfig, PaddingConfig1d};
use burn::tensor::{Device, Distribution, Tensor};

use super::simd::{exp_fast, mish_fast};
use super::tensor::unfold_taps;
use super::*;

fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let d = (a - b).abs().max().into_data();
    d.try_to_vec::<f32>().expect("f32")[0]
}

/// `got_cm` (channel-major) equals `want` (batch-major) to 1e-5; `what` names the case.
fn assert_cm_close(want: Tensor<3>, got_cm: Tensor<3>, what: impl std::fmt::Display) {
    let d = max_abs_diff(want, to_channel_major(got_cm));
    assert!(d < 1e-5, "{what}: {d}");
}

fn rand3(shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
}

#[test]
fn conv1d_matches_burn() {
    let device = Device::flex();
    device.seed(7);
    // (in, out, kernel, stride, padding, batch, length): the U-Net's k5 p2, k3 s2 p1, 1x1.
    for &(cin, cout, k, s, p, b, l) in &[
        (14, 32, 5, 1, 2, 2, 32),
        (64, 32, 5, 1, 2, 3, 8),
        (32, 32, 3, 2, 1, 2, 16),
        (16, 16, 3, 2, 1, 1, 4),
        (64, 32, 1, 1, 0, 4, 8),
        (7, 5, 4, 1, 0, 2, 9),
        (6, 4, 3, 3, 2, 2, 11),
        // The horizon-4 U-Net's deepest rows: shorter than the kernel's reach.
        (16, 8, 5, 1, 2, 3, 2),
        (16, 8, 5, 1, 2, 3, 1),
    ] {
        let conv = Conv1dConfig::new(cin, cout, k)
            .with_stride(s)
            .with_padding(PaddingConfig1d::Explicit(p, p))
            .init(&device);
        let x = rand3([b, cin, l], &device);
        let want = conv.forward(x.clone());
        let what = format!("conv1d {cin}->{cout} k{k} s{s} p{p} b{b} l{l}");
        assert_cm_close(
            want.clone(),
            conv1d_cm(&conv, to_channel_major(x.clone())),
            &what,
        );
        let host = conv1d_fused_cm(&conv, to_channel_major(x)).expect("host unfold");
        assert_cm_close(want, host, format_args!("host {what}"));
    }
}

#[test]
fn reshaped_stride_taps_equal_stepped_slices() {
    let device = Device::flex();
    device.seed(9);
    // (kernel, stride, padding left, right, length): the U-Net's k3 s2 p1 and odd cases.
    for &(k, s, pl, pr, l) in &[
        (3, 2, 1, 1, 16),
        (3, 2, 1, 1, 5),
        (3, 3, 2, 2, 11),
        (4, 2, 0, 0, 9),
    ] {
        let x = rand3([3, 2, l], &device);
        let lo = (l + pl + pr - k) / s + 1;
        let a = unfold_taps(x.clone(), k, s, (pl, pr), lo, true);
        let b = unfold_taps(x, k, s, (pl, pr), lo, false);
        for (j, (a, b)) in a.into_iter().zip(b).enumerate() {
            assert_eq!(a.dims(), b.dims());
            let d = max_abs_diff(a, b);
            assert!(d == 0.0, "k{k} s{s} p{pl},{pr} l{l} tap {j}: {d}");
        }
    }
}

#[test]
fn conv_transpose1d_matches_burn() {
    let device = Device::flex();
    device.seed(8);
    for &(cin, cout, k, p, b, l) in &[
        (64, 64, 4, 1, 2, 4),
        (32, 32, 4, 1, 3, 16),
        (16, 8, 4, 1, 1, 1),
        (8, 6, 6, 2, 2, 5),
        (8, 6, 2, 0, 2, 5),
    ] {
        let conv = ConvTranspose1dConfig::new([cin, cout], k)
            .with_stride(2)
            .with_padding(p)
            .init(&device);
        let x = rand3([b, cin, l], &device);
        let want = conv.forward(x.clone());
        let what = format!("conv_t {cin}->{cout} k{k} p{p} b{b} l{l}");
        let got = conv_transpose1d_cm(&conv, to_channel_major(x.clone()));
        assert_cm_close(want.clone(), got, &what);
        let host = conv_transpose1d_fused_cm(&conv, to_channel_major(x)).expect("host");
        assert_cm_close(want, host, format_args!("host {what}"));
    }
}

#[test]
fn fused_conv_block_matches_burn_layers() {
    let device = Device::flex();
    device.seed(10);
    // Lengths 32, 8, 4 and 16 take `repeat_each`'s fixed-length loops, 3 its general one.
    let shapes = [
        (14, 32, 8, 2, 32),
        (64, 32, 8, 3, 8),
        (256, 256, 8, 2, 4),
        (16, 16, 8, 4, 16),
        (8, 16, 4, 3, 3),
    ];
    for &(cin, cout, g, b, l) in &shapes {
        let conv = Conv1dConfig::new(cin, cout, 5)
            .with_padding(PaddingConfig1d::Explicit(2, 2))
            .init(&device);
        let mut norm = GroupNormConfig::new(g, cout).init(&device);
        norm.gamma = Some(Param::from_tensor(Tensor::random(
            [cout],
            Distribution::Normal(1.0, 0.5),
            &device,
        )));
        let x = rand3([b, cin, l], &device);
        let add = Tensor::<2>::random([cout, b], Distribution::Default, &device);
        let res = rand3([cout, b, l], &device);
        let want = crate::nn::mish(norm.forward(conv.forward(x.clone())))
            + to_channel_major(add.clone().unsqueeze_dim::<3>(2))
            + to_channel_major(res.clone());
        let got = conv_block_fused_cm(&conv, &norm, to_channel_major(x), Some(add), Some(res))
            .expect("fused");
        assert_cm_close(
            want,
            got,
            format_args!("fused block {cin}->{cout} b{b} l{l}"),
        );
    }
}

#[test]
fn host_conv_block_refuses_inputs_of_the_wrong_length() {
    let device = Device::flex();
    let conv = Conv1dConfig::new(4, 8, 5)
        .with_padding(PaddingConfig1d::Explicit(2, 2))
        .init(&device);
    let norm = GroupNormConfig::new(4, 8).init(&device);
    let (b, l) = (3, 4);
    let x = vec![0.5f32; 4 * b * l];
    let (add, res) = (vec![0.1f32; 8 * b], vec![0.2f32; 8 * b * l]);
    let ok = conv_block_host(&conv, &norm, &x, [4, b, l], Some(&add), Some(&res));
    assert_eq!(ok.expect("right lengths").len(), 8 * b * l);
    for (x, add, res, what) in [
        (&x[1..], &add[..], &res[..], "input"),
        (&x[..], &add[1..], &res[..], "embedding"),
        (&x[..], &add[..], &res[..res.len() - 1], "residual"),
    ] {
        let err =
            conv_block_host(&conv, &norm, x, [4, b, l], Some(add), Some(res)).expect_err(what);
        assert!(err.to_string().contains(what), "{what}: {err}");
    }
}

#[test]
fn fused_conv_block_without_extras_and_with_offset_inputs_matches() {
    let device = Device::flex();
    device.seed(11);
    for &(cin, cout, g, b, l) in &[(8, 16, 8, 5, 4), (32, 64, 8, 4, 1), (16, 32, 4, 3, 2)] {
        let conv = Conv1dConfig::new(cin, cout, 5)
            .with_padding(PaddingConfig1d::Explicit(2, 2))
            .init(&device);
        let mut norm = GroupNormConfig::new(g, cout).init(&device);
        norm.beta = Some(Param::from_tensor(Tensor::random(
            [cout],
            Distribution::Normal(0.0, 0.5),
            &device,
        )));
        // A large common offset: the two-pass statistics must not lose the variance.
        let x = rand3([b, cin, l], &device) * 3.0 + 5.0;
        let want = crate::nn::mish(norm.forward(conv.forward(x.clone())));
        let got =
            conv_block_fused_cm(&conv, &norm, to_channel_major(x), None, None).expect("fused");
        assert_cm_close(
            want,
            got,
            format_args!("bare block {cin}->{cout} b{b} l{l}"),
        );
    }
}

#[test]
fn fast_exp_and_mish_match_the_library_ones() {
    let mut worst_exp = 0f32;
    let mut worst_mish = 0f32;
    for i in -20_000..=6_000 {
        let x = i as f32 * 0.005; // -100 .. 30
        let want = x.min(20.0).exp();
        if x >= -87.0 {
            worst_exp = worst_exp.max((exp_fast(x) - want).abs() / want);
        }
        let e = want;
        let n = e * (e + 2.0);
        let mish = x * n / (n + 2.0);
        worst_mish = worst_mish.max((mish_fast(x) - mish).abs() / mish.abs().max(1.0));
    }
    assert!(worst_exp < 5e-7, "exp relative error {worst_exp}");
    assert!(worst_mish < 1e-6, "mish error {worst_mish}");
    assert!(mish_fast(f32::NAN).is_nan());
}

#[test]
fn group_norm_matches_burn() {
    let device = Device::flex();
    device.seed(9);
    for &(c, g, b, l) in &[(32, 8, 2, 32), (256, 8, 3, 4), (16, 8, 1, 16), (6, 3, 2, 5)] {
        let mut norm = GroupNormConfig::new(g, c).init(&device);
        // Non-trivial affine parameters.
        norm.gamma = Some(Param::from_tensor(Tensor::random(
            [c],
            Distribution::Normal(1.0, 0.5),
            &device,
        )));
        norm.beta = Some(Param::from_tensor(Tensor::random(
            [c],
            Distribution::Normal(0.0, 0.5),
            &device,
        )));
        let x = rand3([b, c, l], &device) * 3.0 + 1.0;
        assert_cm_close(
            norm.forward(x.clone()),
            group_norm_cm(&norm, to_channel_major(x)),
            format_args!("group norm c{c} g{g} b{b} l{l}"),
        );
    }
}
