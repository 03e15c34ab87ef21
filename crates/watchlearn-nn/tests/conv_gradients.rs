//! libtorch's backward passes for the convolutions our models are built from — depthwise
//! (groups = channels) and transposed — agree with central finite differences in f64.

use tch::{Kind, Tensor};
use watchlearn_nn::gradcheck::{GradCheckReport, check_gradients};

/// Near the optimum ∛ε_f64 ≈ 6e-6 for central differences: rounding and truncation balance.
const EPS: f64 = 1e-5;
const TOLERANCE: f64 = 1e-6;
/// Relative error is measured against max(|analytic|, |numerical|, FLOOR).
const FLOOR: f64 = 1e-3;

fn randn(shape: &[i64]) -> Tensor {
    Tensor::randn(shape, (Kind::Double, tch::Device::Cpu))
}

/// A random weighting turns the output into a scalar whose gradient exercises every element;
/// `tanh` makes the function non-linear so that the finite differences are not trivially exact.
fn weighted_tanh_sum(out: &Tensor, weights: &Tensor) -> Tensor {
    (out.tanh() * weights).sum(Kind::Double)
}

fn assert_within_tolerance(what: &str, report: &GradCheckReport) {
    println!(
        "{what}: {} elements, max relative error {:.2e}",
        report.elements_checked, report.max_relative_error
    );
    assert!(
        report.max_relative_error < TOLERANCE,
        "{what}: relative error {:.3e} at {:?}",
        report.max_relative_error,
        report.worst
    );
}

#[test]
fn depthwise_conv_gradients_match_finite_differences() {
    tch::manual_seed(11);
    let channels = 4;
    for (stride, padding, dilation) in [(1, 1, 1), (2, 1, 1), (1, 2, 2)] {
        let input = randn(&[2, channels, 7, 7]);
        let weight = randn(&[channels, 1, 3, 3]);
        let bias = randn(&[channels]);
        let probe_shape = input
            .conv2d(
                &weight,
                Some(&bias),
                [stride; 2],
                [padding; 2],
                [dilation; 2],
                channels,
            )
            .size();
        let weights = randn(&probe_shape);
        let report = check_gradients(
            |t| {
                let out = t[0].conv2d(
                    &t[1],
                    Some(&t[2]),
                    [stride; 2],
                    [padding; 2],
                    [dilation; 2],
                    channels,
                );
                weighted_tanh_sum(&out, &weights)
            },
            &[input, weight, bias],
            EPS,
            FLOOR,
        )
        .unwrap();
        assert_within_tolerance(
            &format!("depthwise stride {stride} pad {padding} dil {dilation}"),
            &report,
        );
    }
}

#[test]
fn conv_transpose_gradients_match_finite_differences() {
    tch::manual_seed(12);
    // (in, out, groups, stride, padding, output_padding): plain 2x upsampling as in the U-net
    // decoder and CycleGAN, a grouped variant, and an odd output padding.
    for (c_in, c_out, groups, stride, padding, output_padding) in
        [(3, 2, 1, 2, 1, 0), (4, 4, 4, 2, 1, 1), (2, 3, 1, 3, 0, 2)]
    {
        let input = randn(&[2, c_in, 4, 4]);
        let weight = randn(&[c_in, c_out / groups, 3, 3]);
        let bias = randn(&[c_out]);
        let forward = |t: &[Tensor]| {
            t[0].conv_transpose2d(
                &t[1],
                Some(&t[2]),
                [stride; 2],
                [padding; 2],
                [output_padding; 2],
                groups,
                [1; 2],
            )
        };
        let weights = randn(
            &forward(&[
                input.shallow_clone(),
                weight.shallow_clone(),
                bias.shallow_clone(),
            ])
            .size(),
        );
        let report = check_gradients(
            |t| weighted_tanh_sum(&forward(t), &weights),
            &[input, weight, bias],
            EPS,
            FLOOR,
        )
        .unwrap();
        assert_within_tolerance(
            &format!("conv_transpose in {c_in} out {c_out} groups {groups} stride {stride}"),
            &report,
        );
    }
}

#[test]
fn gradient_check_catches_a_wrong_backward() {
    tch::manual_seed(13);
    // d/dx (sg(x) · x) is x for autograd (sg = stop-gradient) but 2x numerically.
    let report = check_gradients(
        |t| (t[0].detach() * &t[0]).sum(Kind::Double),
        &[randn(&[5])],
        EPS,
        FLOOR,
    )
    .unwrap();
    assert!(report.max_relative_error > 0.4, "{report:?}");
}
