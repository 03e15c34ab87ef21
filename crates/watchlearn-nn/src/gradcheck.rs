//! Autograd-versus-finite-difference gradient checks in f64.
//!
//! libtorch's autograd is trusted but our compositions of it (custom losses, soft-argmax,
//! grouped convs with odd strides) are not: this is the test harness that proves a backward
//! pass right. It is library code so every learning crate's tests can use it.

use tch::{Kind, Tensor};

/// Comparison of one input element's analytic and numerical derivative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GradientSample {
    pub input: usize,
    pub element: usize,
    pub analytic: f64,
    pub numerical: f64,
}

impl GradientSample {
    /// `|a − n| / max(|a|, |n|, floor)`; the floor keeps exact zeros from dividing by zero.
    pub fn relative_error(&self, floor: f64) -> f64 {
        (self.analytic - self.numerical).abs()
            / self.analytic.abs().max(self.numerical.abs()).max(floor)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct GradCheckReport {
    pub elements_checked: usize,
    /// The element with the largest relative error.
    pub worst: GradientSample,
    pub max_relative_error: f64,
    pub max_absolute_error: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum GradCheckError {
    #[error("input {0} is not a float64 tensor (finite differences need f64)")]
    NotDouble(usize),
    #[error("the function must return a scalar, got shape {0:?}")]
    NotScalar(Vec<i64>),
    #[error("input {0} received no gradient (is it used by the function?)")]
    NoGradient(usize),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

/// Compares autograd's gradient of the scalar `f(inputs)` against central differences with
/// step `eps`, for every element of every input. Inputs must be f64 leaf tensors; they are
/// not modified.
pub fn check_gradients(
    f: impl Fn(&[Tensor]) -> Tensor,
    inputs: &[Tensor],
    eps: f64,
    relative_floor: f64,
) -> Result<GradCheckReport, GradCheckError> {
    for (i, x) in inputs.iter().enumerate() {
        if x.kind() != Kind::Double {
            return Err(GradCheckError::NotDouble(i));
        }
    }
    let leaves: Vec<Tensor> = inputs
        .iter()
        .map(|x| x.detach().copy().set_requires_grad(true))
        .collect();
    let y = f(&leaves);
    if y.numel() != 1 {
        return Err(GradCheckError::NotScalar(y.size()));
    }
    let grads = Tensor::f_run_backward(&[&y], &leaves, false, false)?;
    let analytic: Vec<Vec<f64>> = grads
        .iter()
        .enumerate()
        .map(|(i, g)| {
            if !g.defined() {
                return Err(GradCheckError::NoGradient(i));
            }
            Ok(Vec::<f64>::try_from(g.flatten(0, -1))?)
        })
        .collect::<Result<_, _>>()?;

    let _no_grad = tch::no_grad_guard();
    let probes: Vec<Tensor> = inputs.iter().map(|x| x.detach().copy()).collect();
    let mut worst: Option<(f64, GradientSample)> = None;
    let mut max_abs: f64 = 0.0;
    let mut count = 0;
    for (input, analytic_grad) in analytic.iter().enumerate() {
        let flat = probes[input].view(-1);
        for (element, &analytic) in analytic_grad.iter().enumerate() {
            let index = element as i64;
            let original = flat.double_value(&[index]);
            let eval_at = |value: f64| -> f64 {
                let _ = flat.get(index).fill_(value);
                f(&probes).double_value(&[])
            };
            let plus = eval_at(original + eps);
            let minus = eval_at(original - eps);
            eval_at(original);
            let sample = GradientSample {
                input,
                element,
                analytic,
                numerical: (plus - minus) / (2.0 * eps),
            };
            let rel = sample.relative_error(relative_floor);
            max_abs = max_abs.max((sample.analytic - sample.numerical).abs());
            if worst.is_none_or(|(w, _)| rel > w) {
                worst = Some((rel, sample));
            }
            count += 1;
        }
    }
    let (max_relative_error, worst) = worst.ok_or(GradCheckError::NoGradient(0))?;
    Ok(GradCheckReport {
        elements_checked: count,
        worst,
        max_relative_error,
        max_absolute_error: max_abs,
    })
}
