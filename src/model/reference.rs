//! The whole network on the CPU, from the ops' f64 references and the unfolded weights.
//!
//! It shares no code with the GPU path beyond the references themselves: batch norm is applied
//! as its own step (not folded), activations and residuals separately, the decoder's
//! concatenation is materialised. A test checks the GPU forward against it without PyTorch.

use crate::cpu::HostTensor;
use crate::error::Result;
use crate::gpu::Shape;
use crate::model::layers::BN_EPS;
use crate::model::network::Outputs;
use crate::model::weights::Weights;
use crate::ops::batch_norm::batch_norm_ref;
use crate::ops::conv2d::{conv2d_ref, Activation, Conv2dDesc, Conv2dParams};
use crate::ops::elementwise::{binary_ref, unary_ref, Binary, Unary};
use crate::ops::grid_sample::grid_sample_uv_ref;
use crate::ops::pool::max_pool2d_ref;
use crate::ops::upsample::upsample_bilinear2x_ref;

struct Cpu<'a> {
    w: &'a Weights,
}

impl Cpu<'_> {
    fn conv(&self, x: &HostTensor, name: &str, bias: bool, stride: usize) -> Result<HostTensor> {
        let weight = self.w.get(&format!("{name}.weight"))?;
        let (cout, k) = (weight.shape[0], weight.shape[2]);
        let desc = Conv2dDesc {
            cin: weight.shape[1],
            cout,
            kernel: k,
            stride,
            pad: k / 2,
        };
        let bias = if bias {
            Some(self.w.get(&format!("{name}.bias"))?.data.clone())
        } else {
            None
        };
        let params = Conv2dParams::with_bias(desc, weight.data.clone(), bias, Activation::None);
        Ok(conv2d_ref(&[x], &params, None))
    }

    fn bn(&self, x: &HostTensor, name: &str) -> Result<HostTensor> {
        let p = |f: &str| {
            self.w
                .get(&format!("{name}.{f}"))
                .map(|p| p.data.as_slice())
        };
        Ok(batch_norm_ref(
            x,
            p("weight")?,
            p("bias")?,
            p("running_mean")?,
            p("running_var")?,
            BN_EPS,
        ))
    }

    fn conv_bn(&self, x: &HostTensor, conv: &str, bn: &str, stride: usize) -> Result<HostTensor> {
        let y = self.conv(x, conv, false, stride)?;
        self.bn(&y, bn)
    }
}

fn relu(x: HostTensor) -> HostTensor {
    HostTensor::new(x.shape, unary_ref(Unary::Relu, &x.data))
}

fn sigmoid(x: HostTensor) -> HostTensor {
    HostTensor::new(x.shape, unary_ref(Unary::Sigmoid, &x.data))
}

fn add(a: &HostTensor, b: &HostTensor) -> HostTensor {
    HostTensor::new(a.shape, binary_ref(Binary::Add, &a.data, &b.data))
}

fn concat(parts: &[&HostTensor]) -> HostTensor {
    let s = parts[0].shape;
    let c: usize = parts.iter().map(|p| p.shape.c).sum();
    let mut data = Vec::with_capacity(s.n * c * s.plane());
    for n in 0..s.n {
        for p in parts {
            let per = p.shape.c * s.plane();
            data.extend_from_slice(&p.data[n * per..(n + 1) * per]);
        }
    }
    HostTensor::new(Shape::new(s.n, c, s.h, s.w), data)
}

/// Runs the network on the CPU: `image` is [N, 3, S, S], normalised.
pub fn forward(w: &Weights, image: &HostTensor) -> Result<Outputs> {
    let cpu = Cpu { w };
    let bb = w.config.backbone;
    let c1 = relu(cpu.conv_bn(image, "encoder.conv1", "encoder.bn1", 2)?);
    let mut x = max_pool2d_ref(&c1, 3, 2, 1);
    let mut taps = vec![c1];
    for (l, &blocks) in bb.blocks().iter().enumerate() {
        for j in 0..blocks {
            let p = format!("encoder.layer{}.{j}", l + 1);
            let stride = if l > 0 && j == 0 { 2 } else { 1 };
            let cb = |x: &HostTensor, n: usize, s: usize| {
                cpu.conv_bn(x, &format!("{p}.conv{n}"), &format!("{p}.bn{n}"), s)
            };
            let out = if bb.bottleneck() {
                let t = relu(cb(&x, 1, 1)?);
                let t = relu(cb(&t, 2, stride)?);
                cb(&t, 3, 1)?
            } else {
                let t = relu(cb(&x, 1, stride)?);
                cb(&t, 2, 1)?
            };
            let identity = if w.params.contains_key(&format!("{p}.downsample.0.weight")) {
                cpu.conv_bn(
                    &x,
                    &format!("{p}.downsample.0"),
                    &format!("{p}.downsample.1"),
                    stride,
                )?
            } else {
                x.clone()
            };
            x = relu(add(&out, &identity));
        }
        taps.push(x.clone());
    }
    let e = taps
        .iter()
        .enumerate()
        .map(|(k, t)| cpu.conv(t, &format!("lateral.{}", k + 1), true, 1))
        .collect::<Result<Vec<_>>>()?;
    let up_bn = |x: &HostTensor, name: String| -> Result<HostTensor> {
        Ok(relu(cpu.conv_bn(
            x,
            &format!("{name}.conv"),
            &format!("{name}.bn"),
            1,
        )?))
    };
    let head = |x: &HostTensor, i: usize| -> Result<HostTensor> {
        Ok(sigmoid(cpu.conv(
            x,
            &format!("decoder.head.{i}"),
            true,
            1,
        )?))
    };
    let mut d_prime = up_bn(&upsample_bilinear2x_ref(&e[4]), "decoder.up.4".into())?;
    let mut uv = vec![head(&d_prime, 4)?];
    for i in (0..4).rev() {
        let prev = uv.last().expect("coarser first");
        let a = upsample_bilinear2x_ref(&grid_sample_uv_ref(&e[i], prev));
        let d = up_bn(
            &upsample_bilinear2x_ref(&d_prime),
            format!("decoder.up.{i}"),
        )?;
        let cat = concat(&[&a, &d, &upsample_bilinear2x_ref(prev)]);
        d_prime = up_bn(&cat, format!("decoder.fuse.{i}"))?;
        uv.push(head(&d_prime, i)?);
    }
    uv.reverse();
    let s1 = relu(cpu.conv(&uv[0], "srnet.conv1", true, 1)?);
    let s2 = relu(cpu.conv(&s1, "srnet.conv2", true, 1)?);
    let mut sr = cpu.conv(&s2, "srnet.conv3", true, 1)?;
    if w.config.sr_residual {
        sr = add(&sr, &uv[0]);
    }
    Ok(Outputs { uv, sr })
}
