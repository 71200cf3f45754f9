//! Building GPU conv layers from named weights, with batch norm folded in at load time.

use crate::error::Result;
use crate::gpu::GpuContext;
use crate::model::weights::Weights;
use crate::ops::batch_norm::fold_batch_norm;
use crate::ops::conv2d::{Activation, Conv2d, Conv2dDesc, Conv2dParams};

pub const BN_EPS: f32 = 1e-5;

/// Host parameters of `{conv}.weight` (+ `{conv}.bias` when `bias`), with the batch norm
/// `{bn}.*` folded into the weights and shift: BN(W∗x + b) = (s·W)∗x + (s·b + β − s·μ).
pub fn conv_params(
    w: &Weights,
    conv: &str,
    bn: Option<&str>,
    bias: bool,
    stride: usize,
    activation: Activation,
) -> Result<Conv2dParams> {
    let weight = w.get(&format!("{conv}.weight"))?;
    let [cout, cin, k, _] = [
        weight.shape[0],
        weight.shape[1],
        weight.shape[2],
        weight.shape[3],
    ];
    let desc = Conv2dDesc {
        cin,
        cout,
        kernel: k,
        stride,
        pad: k / 2,
    };
    let bias = if bias {
        w.get(&format!("{conv}.bias"))?.data.clone()
    } else {
        vec![0.0; cout]
    };
    let mut weights = weight.data.clone();
    let mut shift = bias;
    if let Some(bn) = bn {
        let p = |f: &str| w.get(&format!("{bn}.{f}")).map(|p| p.data.as_slice());
        let (scale, bn_shift) = fold_batch_norm(
            p("weight")?,
            p("bias")?,
            p("running_mean")?,
            p("running_var")?,
            BN_EPS,
        )?;
        let per_out = cin * k * k;
        for o in 0..cout {
            for v in &mut weights[o * per_out..(o + 1) * per_out] {
                *v *= scale[o];
            }
            shift[o] = shift[o] * scale[o] + bn_shift[o];
        }
    }
    Ok(Conv2dParams {
        desc,
        weight: weights,
        scale: vec![1.0; cout],
        shift,
        activation,
    })
}

pub fn conv(
    ctx: &GpuContext,
    w: &Weights,
    conv: &str,
    bn: Option<&str>,
    bias: bool,
    stride: usize,
    activation: Activation,
) -> Result<Conv2d> {
    Conv2d::new(ctx, &conv_params(w, conv, bn, bias, stride, activation)?)
}
