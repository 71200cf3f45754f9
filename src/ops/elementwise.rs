//! Element-wise kernels: add, ReLU, sigmoid and the fused add + ReLU of a residual block.

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, Recorder, ShaderSpec, Tensor};

const UNARY: &str = "elementwise_unary.wgsl";
const BINARY: &str = "elementwise_binary.wgsl";
const WORKGROUP: u32 = 256;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unary {
    Relu,
    Sigmoid,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binary {
    Add,
    AddRelu,
}

crate::uniform_struct! {
    struct Params {
        len: u32,
        /// Invocations per row of the dispatch grid (grid_1d splits large tensors over y).
        row: u32,
        _pad: [u32; 2],
    }
}

fn params(len: usize, groups: [u32; 3]) -> Params {
    Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        _pad: [0; 2],
    }
}

fn same_shape(op: &str, a: &Tensor, b: &Tensor) -> Result<()> {
    if a.shape() != b.shape() {
        return Err(Error::shape(
            op,
            format!("operands {} and {} differ", a.shape(), b.shape()),
        ));
    }
    Ok(())
}

pub fn unary(rec: &mut Recorder, op: Unary, x: &Tensor, out: &Tensor) -> Result<()> {
    let name = match op {
        Unary::Relu => "relu",
        Unary::Sigmoid => "sigmoid",
    };
    same_shape(name, x, out)?;
    let len = x.shape().len();
    let groups = grid_1d(len, WORKGROUP);
    let spec = ShaderSpec::new(UNARY, name, &[Access::Read, Access::ReadWrite]);
    rec.dispatch(&spec, &params(len, groups), &[x, out], groups)
}

pub fn binary(rec: &mut Recorder, op: Binary, a: &Tensor, b: &Tensor, out: &Tensor) -> Result<()> {
    let name = match op {
        Binary::Add => "add",
        Binary::AddRelu => "add_relu",
    };
    same_shape(name, a, b)?;
    same_shape(name, a, out)?;
    let len = a.shape().len();
    let groups = grid_1d(len, WORKGROUP);
    let spec = ShaderSpec::new(
        BINARY,
        name,
        &[Access::Read, Access::Read, Access::ReadWrite],
    );
    rec.dispatch(&spec, &params(len, groups), &[a, b, out], groups)
}

/// CPU reference in f64.
pub fn unary_ref(op: Unary, x: &[f32]) -> Vec<f32> {
    x.iter()
        .map(|&v| {
            let v = v as f64;
            (match op {
                Unary::Relu => v.max(0.0),
                Unary::Sigmoid => 1.0 / (1.0 + (-v).exp()),
            }) as f32
        })
        .collect()
}

/// CPU reference in f64.
pub fn binary_ref(op: Binary, a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let s = x as f64 + y as f64;
            (match op {
                Binary::Add => s,
                Binary::AddRelu => s.max(0.0),
            }) as f32
        })
        .collect()
}
