//! 2D max pooling with PyTorch semantics: square kernel, stride and zero-free padding (padded
//! positions count as −∞, so they never win), dilation 1, `ceil_mode=False`. NaN propagates.

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "pool.wgsl";
const WORKGROUP: u32 = 256;

crate::uniform_struct! {
    struct Params {
        /// Output elements.
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        kernel: u32,
        stride: u32,
        pad: u32,
        _pad: [u32; 3],
    }
}

/// The output extent along one axis: `floor((size + 2·pad − kernel) / stride) + 1`, or 0 where
/// the padded input is smaller than the kernel or the stride is 0.
fn pooled(size: usize, kernel: usize, stride: usize, pad: usize) -> usize {
    let padded = size + 2 * pad;
    if stride == 0 || kernel == 0 || padded < kernel {
        0
    } else {
        (padded - kernel) / stride + 1
    }
}

/// The output shape of [`max_pool2d`] (PyTorch's floor formula). A spatial extent is 0 where no
/// window fits.
pub fn max_pool2d_output(shape: Shape, kernel: usize, stride: usize, pad: usize) -> Shape {
    Shape::new(
        shape.n,
        shape.c,
        pooled(shape.h, kernel, stride, pad),
        pooled(shape.w, kernel, stride, pad),
    )
}

/// Checks a max-pool's parameters and that `pooled` (named `what` in errors, e.g. "output" or
/// "grad_y") has the pooled shape of `x`; shared by the forward and the backward (`op`).
pub(crate) fn check_pool(
    op: &str,
    what: &str,
    x: Shape,
    pooled: Shape,
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Result<()> {
    if kernel == 0 || stride == 0 {
        return Err(Error::shape(
            op,
            format!("kernel {kernel} and stride {stride} must be positive"),
        ));
    }
    if 2 * pad > kernel {
        return Err(Error::shape(
            op,
            format!("padding {pad} exceeds half the kernel {kernel} (PyTorch's limit)"),
        ));
    }
    let expected = max_pool2d_output(x, kernel, stride, pad);
    if expected.is_empty() {
        return Err(Error::shape(
            op,
            format!("input {x} is smaller than the {kernel}×{kernel} kernel with padding {pad}"),
        ));
    }
    if pooled != expected {
        return Err(Error::shape(
            op,
            format!(
                "{what} {pooled} should be {expected} for input {x}, kernel {kernel}, stride {stride}, padding {pad}"
            ),
        ));
    }
    Ok(())
}

/// Records `out = max_pool2d(x, kernel, stride, pad)`; `out` must have
/// [`max_pool2d_output`]'s shape.
pub fn max_pool2d(
    rec: &mut Recorder,
    x: &Tensor,
    out: &Tensor,
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Result<()> {
    let (s, o) = (x.shape(), out.shape());
    check_pool("max_pool2d", "output", s, o, kernel, stride, pad)?;
    let len = o.len();
    let groups = grid_1d(len, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        in_h: s.h as u32,
        in_w: s.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
        kernel: kernel as u32,
        stride: stride as u32,
        pad: pad as u32,
        _pad: [0; 3],
    };
    let spec = ShaderSpec::new(SHADER, "max_pool2d", &[Access::Read, Access::ReadWrite]);
    rec.dispatch(&spec, &params, &[x, out], groups)
}

// ---------------------------------------------------------------------------------------------
// f64 CPU reference.

/// The flat input index (within the whole tensor) that the forward picks for each output, with
/// the GPU's rule: start at the window's first in-bounds element, replace when `v > m` or `v` is
/// NaN.
///
/// # Panics
/// If no window fits or `x.len() != shape.len()`.
pub fn max_pool2d_argmax_ref(
    shape: Shape,
    x: &[f64],
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Vec<usize> {
    assert_eq!(x.len(), shape.len(), "max_pool2d_argmax_ref: data vs shape");
    let o = max_pool2d_output(shape, kernel, stride, pad);
    assert!(
        !o.is_empty(),
        "max_pool2d_argmax_ref: no window fits {shape}"
    );
    let mut out = Vec::with_capacity(o.len());
    for plane in 0..shape.n * shape.c {
        let base = plane * shape.plane();
        for oy in 0..o.h {
            for ox in 0..o.w {
                let mut best = None::<(usize, f64)>;
                for ky in 0..kernel {
                    let Some(y) = (oy * stride + ky).checked_sub(pad).filter(|&y| y < shape.h)
                    else {
                        continue;
                    };
                    for kx in 0..kernel {
                        let Some(xx) = (ox * stride + kx)
                            .checked_sub(pad)
                            .filter(|&xx| xx < shape.w)
                        else {
                            continue;
                        };
                        let i = base + y * shape.w + xx;
                        let v = x[i];
                        match best {
                            None => best = Some((i, v)),
                            Some((_, m)) if v > m || v.is_nan() => best = Some((i, v)),
                            _ => {}
                        }
                    }
                }
                // pad ≤ kernel/2 keeps every window non-empty.
                out.push(best.map_or(base, |b| b.0));
            }
        }
    }
    out
}

/// CPU forward in f64 (same picks as the GPU).
pub fn max_pool2d_ref(
    shape: Shape,
    x: &[f64],
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Vec<f64> {
    max_pool2d_argmax_ref(shape, x, kernel, stride, pad)
        .into_iter()
        .map(|i| x[i])
        .collect()
}
