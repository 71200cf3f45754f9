//! Fitting the 21-keypoint regressor R (J = R · V) of a rigged template.
//!
//! Each keypoint gets a sparse, convex combination of the template vertices nearest to it at
//! rest (weights ≥ 0 summing to 1, so the regressor commutes with rotations and translations).
//! The weights are the non-negative least-squares fit that makes the combination follow the
//! skeleton's keypoint at rest and over a set of random poses: under linear blend skinning a
//! vertex moves linearly in its bones' transforms, so a combination that balances the vertices
//! around a joint follows the joint in every pose, not just in the ones it was fitted on.

use glam::DVec3;

use crate::cpu::Rng;
use crate::error::Result;
use crate::hand::pose::{HandPose, HandShape};
use crate::hand::skinning::{to_d, HandModel, Side};

/// How many rest-nearest vertices each keypoint may use.
pub const CANDIDATES: usize = 40;
/// Random poses the fit uses besides the rest pose.
pub const FIT_POSES: usize = 60;

/// Fits the regressor of `model` (whose own regressor is ignored); returns it dense [21, V].
pub fn fit_regressor(model: &HandModel, seed: u64) -> Result<Vec<f32>> {
    let v = model.vertex_count();
    let rest: Vec<DVec3> = model.template.positions.iter().map(|&p| to_d(p)).collect();
    let shape = HandShape::default();
    let mut rng = Rng::new(seed);
    let mut poses = vec![HandPose::default()];
    for _ in 0..FIT_POSES {
        poses.push(HandPose::random(&mut rng, &model.rig.dofs, false));
    }
    // Posed vertices and skeleton keypoints for every pose.
    let mut samples = Vec::with_capacity(poses.len());
    for p in &poses {
        let skel = model.skeleton(p, &shape)?;
        let posed = model.pose(p, &shape, Side::Right)?;
        let verts: Vec<DVec3> = posed.vertices.iter().map(|&x| to_d(x)).collect();
        samples.push((verts, skel.keypoints));
    }
    let mut out = vec![0.0f32; 21 * v];
    for k in 0..21 {
        let target = samples[0].1[k];
        let mut order: Vec<usize> = (0..v).collect();
        order.sort_by(|&a, &b| {
            let da = (rest[a] - target).length_squared();
            let db = (rest[b] - target).length_squared();
            da.total_cmp(&db).then(a.cmp(&b))
        });
        let cand = &order[..CANDIDATES.min(v)];
        let weights = fit_one(cand, &samples, k);
        for (&i, &w) in cand.iter().zip(&weights) {
            out[k * v + i] = w as f32;
        }
    }
    Ok(out)
}

/// Non-negative weights over `cand` summing to 1 that best follow keypoint `k` over `samples`.
fn fit_one(cand: &[usize], samples: &[(Vec<DVec3>, Vec<DVec3>)], k: usize) -> Vec<f64> {
    let n = cand.len();
    // Normal equations of Σ_poses ‖Σ_i c_i (v_i − j)‖² + λ (Σ c − 1)²; in millimetres so the
    // terms are of order one.
    let lambda = 1e3;
    let mut g = vec![0.0f64; n * n];
    let h = vec![lambda; n];
    for (verts, kps) in samples {
        let rel: Vec<DVec3> = cand.iter().map(|&i| (verts[i] - kps[k]) * 1e3).collect();
        for a in 0..n {
            for b in 0..n {
                g[a * n + b] += rel[a].dot(rel[b]);
            }
        }
    }
    for a in 0..n {
        for b in 0..n {
            g[a * n + b] += lambda;
        }
        g[a * n + a] += 1e-6;
    }
    // Coordinate descent on the convex quadratic with c ≥ 0.
    let mut c = vec![1.0 / n as f64; n];
    let mut gc: Vec<f64> = (0..n)
        .map(|a| (0..n).map(|b| g[a * n + b] * c[b]).sum())
        .collect();
    for _ in 0..4000 {
        let mut change = 0.0f64;
        for a in 0..n {
            let grad = gc[a] - h[a];
            let new = (c[a] - grad / g[a * n + a]).max(0.0);
            let d = new - c[a];
            if d != 0.0 {
                for b in 0..n {
                    gc[b] += g[b * n + a] * d;
                }
                c[a] = new;
                change = change.max(d.abs());
            }
        }
        if change < 1e-12 {
            break;
        }
    }
    // Drop negligible weights and make the sum exactly one.
    for x in &mut c {
        if *x < 1e-4 {
            *x = 0.0;
        }
    }
    let sum: f64 = c.iter().sum();
    if sum > 0.0 {
        for x in &mut c {
            *x /= sum;
        }
    }
    c
}
