//! Widening a trained backbone without changing what the network computes (Net2WiderNet,
//! Chen, Goodfellow and Shlens 2016), so that a run can go on from trained weights with more
//! capacity instead of starting again.
//!
//! With k = new width / old width, every encoder channel c of C becomes the k channels c, c + C,
//! …, c + (k − 1)·C. Each copy takes c's incoming weights and batch-norm parameters, so all copies
//! hold c's value (in training mode too: their batch statistics are c's). Every weight that reads
//! c is split between its k copies in shares that sum to one, so each consumer's sum is unchanged.
//! The shares are drawn at random (each in [0.75, 1.25] before they are normalised), weight by
//! weight: equal shares would give the copies equal gradients forever, and the wider network
//! would never be more than the narrow one.

use std::collections::BTreeMap;

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::model::weights::{expected_shapes, Param, Weights};

/// `w` with a backbone of base width `width` (a multiple of its own), computing the same
/// outputs up to f32 rounding; `seed` draws the shares. The decoder, laterals' outputs and SRNet
/// keep their widths; the laterals' weights are split over their widened inputs.
pub fn widen_backbone(w: &Weights, width: usize, seed: u64) -> Result<Weights> {
    let old = w.config.backbone_width;
    if width < old || width % old != 0 {
        return Err(Error::InvalidArgument(format!(
            "backbone width {width} is not a multiple of the weights' {old} (widening copies every channel a whole number of times)"
        )));
    }
    let k = width / old;
    let mut config = w.config.clone();
    config.backbone_width = width;
    let mut rng = Rng::new(seed);
    let mut params = BTreeMap::new();
    for (key, shape) in expected_shapes(&config) {
        let p = w.get(&key)?;
        let widened = if p.shape == shape {
            p.clone()
        } else {
            widen_tensor(&key, p, &shape, k, &mut rng)?
        };
        params.insert(key, widened);
    }
    Weights::new(config, params, "widened weights")
}

/// One tensor: its first dimension (the output channels, or a batch norm's channels) copied k
/// times, and for a conv its second (the input channels) split k ways.
fn widen_tensor(key: &str, p: &Param, shape: &[usize], k: usize, rng: &mut Rng) -> Result<Param> {
    let ratio = |d: usize| match shape[d] / p.shape[d] {
        r if (r == 1 || r == k) && shape[d] == r * p.shape[d] => Ok(r),
        _ => Err(Error::InvalidArgument(format!(
            "'{key}': cannot widen shape {:?} to {shape:?} by {k}",
            p.shape
        ))),
    };
    if shape.len() != p.shape.len() || !(shape.len() == 1 || shape.len() == 4) {
        return Err(Error::InvalidArgument(format!(
            "'{key}': cannot widen shape {:?} to {shape:?}",
            p.shape
        )));
    }
    let copies_out = ratio(0)?;
    if shape.len() == 1 {
        let data = (0..shape[0])
            .map(|j| p.data[j % p.shape[0]])
            .collect::<Vec<_>>();
        return Ok(Param {
            shape: shape.to_vec(),
            data,
        });
    }
    let split_in = ratio(1)?;
    let (outs, ins, taps) = (p.shape[0], p.shape[1], p.shape[2] * p.shape[3]);
    let mut data = vec![0f32; shape.iter().product()];
    let mut shares = vec![0f64; split_in];
    for o in 0..copies_out * outs {
        for i in 0..ins {
            for t in 0..taps {
                draw_shares(&mut shares, rng);
                let weight = p.data[((o % outs) * ins + i) * taps + t];
                for (c, share) in shares.iter().enumerate() {
                    let i_new = c * ins + i;
                    data[(o * split_in * ins + i_new) * taps + t] = (weight as f64 * share) as f32;
                }
            }
        }
    }
    Ok(Param {
        shape: shape.to_vec(),
        data,
    })
}

/// Shares that sum to one, each within ±25 % of 1/len before normalising (exactly 1 for len 1).
fn draw_shares(shares: &mut [f64], rng: &mut Rng) {
    if shares.len() == 1 {
        shares[0] = 1.0;
        return;
    }
    for s in shares.iter_mut() {
        *s = 0.75 + 0.5 * rng.next_f64();
    }
    let sum: f64 = shares.iter().sum();
    shares.iter_mut().for_each(|s| *s /= sum);
}
