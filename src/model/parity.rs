//! Comparing the GPU forward with a fixture written by `python/make_fixture.py`: a directory
//! holding `weights.safetensors` and `io.safetensors` (`image` and every output).

use std::path::Path;

use crate::cpu::{relative_l2, HostTensor};
use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Shape};
use crate::model::network::{HandNet, Outputs};
use crate::model::weights::{read_tensor_file, Param, Weights};

/// The outputs a fixture holds, by their names in the file.
pub const OUTPUT_NAMES: [&str; 6] = ["uv4", "uv3", "uv2", "uv1", "uv0", "sr"];

impl Outputs {
    /// The output called `name` (`uv0`..`uv4` or `sr`).
    pub fn get(&self, name: &str) -> Option<&HostTensor> {
        match name {
            "sr" => Some(&self.sr),
            _ => name
                .strip_prefix("uv")
                .and_then(|l| l.parse::<usize>().ok())
                .and_then(|l| self.uv.get(l)),
        }
    }
}

pub fn to_host(p: &Param, what: &str) -> Result<HostTensor> {
    match p.shape.as_slice() {
        &[n, c, h, w] => Ok(HostTensor::new(Shape::new(n, c, h, w), p.data.clone())),
        s => Err(Error::InvalidArgument(format!(
            "{what} has shape {s:?}, expected 4 dimensions (NCHW)"
        ))),
    }
}

/// Relative L2 error of each output of the GPU forward against the fixture in `dir`.
pub fn check_fixture(ctx: &GpuContext, dir: &Path) -> Result<Vec<(String, f64)>> {
    let weights = Weights::load(&dir.join("weights.safetensors"))?;
    let io_path = dir.join("io.safetensors");
    let (_, io) = read_tensor_file(&io_path)?;
    let get = |k: &str| {
        io.get(k)
            .ok_or_else(|| Error::format(&io_path, format!("no tensor '{k}'")))
    };
    let image = to_host(get("image")?, "image")?;
    let net = HandNet::new(ctx, &weights)?;
    let forward = net.plan(ctx, image.shape.n, false)?;
    // Poisoned outputs: an element the forward leaves unwritten shows up as an infinite error.
    for t in forward.uv.iter().chain([&forward.sr]) {
        t.upload(ctx, &vec![f32::NAN; t.shape().len()])?;
    }
    forward.run(ctx, &image.data)?;
    let out = forward.outputs(ctx)?;
    OUTPUT_NAMES
        .iter()
        .map(|&k| {
            let expected = get(k)?;
            let got = out.get(k).expect("every output name exists");
            if got.shape.dims().as_slice() != expected.shape.as_slice() {
                return Err(Error::format(
                    &io_path,
                    format!(
                        "'{k}' has shape {:?}, the network gives {}",
                        expected.shape, got.shape
                    ),
                ));
            }
            Ok((k.to_string(), relative_l2(&got.data, &expected.data)))
        })
        .collect()
}
