//! The paper's losses (§3.3, docs/conventions.md §5) on the GPU, with f64 CPU references.
//!
//! For one UV map level with prediction P and ground truth G, both [N, 3, R, R], mask M
//! [1, 1, R, R] (the layout's 0/1 mask, broadcast over N and channels) and d = P − G:
//! - **E_UV** = Σ M·|d| / (3·N·ΣM), the masked L1 mean over channels and texels.
//! - **E_grad** = E_u + E_v, each a masked L1 mean of finite differences: along u (columns) the
//!   pairs ((r, c), (r, c+1)), along v (rows) ((r, c), (r+1, c)); a pair counts when both texels
//!   are in M (pair weight M·M, so a soft mask would weigh pairs by the product).
//!   E_u = Σ_pairs w·|ΔP − ΔG| / (3·N·Σ_pairs w), E_v likewise. The paper writes
//!   |∂(P·M) − ∂(G·M)|; multiplying by M before differencing would also compare pairs that
//!   straddle the mask border (a jump from the value to 0), so only pairs inside M count here.
//! - **E_verts** = Σ |uv_to_mesh(P) − V_gt| / (3·N·V), the L1 mean over vertices and xyz, both in
//!   UV-map units (docs/conventions.md §3), `uv_to_mesh` being [`UvToMesh`] (bilinear, align_corners=True).
//! - **E_joints** = Σ |R·(uv_to_mesh(P) − V_gt)| / (3·N·J), the L1 mean over the J keypoints of
//!   the regressor R [J, V] (J = R·V, docs/conventions.md §4): the prediction's keypoints against
//!   those of the ground-truth mesh. Not one of the paper's terms; it weighs the fingertips, where
//!   the keypoint error concentrates, beyond their share of the vertices.
//! - Level loss = λ_uv·E_UV + λ_grad·E_grad + λ_verts·E_verts + λ_joints·E_joints
//!   ([`LossWeights`]: 1, 1, 1 and 0 unless set).
//!   The network's loss sums the levels I^0..I^3 with equal weights (the trainer records one
//!   [`UvLoss`] per level, all with `accumulate = false`, each into its own gradient buffer);
//!   SRNet's loss is E_UV_SR + E_verts_SR on the fine map and template: a [`UvLoss`] with
//!   [`LossWeights::SR`] (λ_grad = 0; E_grad's value is still reported).
//! - Decisions: a term whose count is 0 (empty mask, no valid pair) is 0 with gradient 0; the L1
//!   subgradient at 0 is 0 (WGSL `sign`); term values are the unweighted means, in f32, written to
//!   `terms[4·slot .. 4·slot + 4]` as (E_UV, E_grad, E_verts, E_joints).
//!
//! GPU: seven dispatches per level, all gathers (no atomics, bit-identical run to run):
//! `uv_to_mesh` (P → vertices), `loss_joints` (per keypoint: the residual's sign and |·| sums),
//! `loss_verts` (∂/∂vertices of E_verts and E_joints, per-vertex |·| sums),
//! `uv_to_mesh_backward` (∂/∂vertices → map, the transpose gather of [`UvToMesh`]),
//! `loss_rows` (per (n, row) sums for E_UV, E_u, E_v), `loss_grad_map` (per texel: E_UV and E_grad
//! derivatives from the texel and its 4 neighbours, plus the E_verts map, plus the old gradient
//! when accumulating), `loss_reduce` (one workgroup, fixed-order sums → terms). The counts ΣM and
//! Σw are computed once on the host from the mask in [`UvLoss::new`].

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{download_many, grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::hand::uv::{map_shape, vertex_shape, UvSampler, UvToMesh};

const SHADER: &str = "loss.wgsl";
const WORKGROUP: u32 = 256;
const ROWS_WORKGROUP: u32 = 64;
const JOINTS_WORKGROUP: u32 = 64;

/// Values a level loss writes per slot of the terms buffer, in [`TERM_NAMES`] order.
pub const TERMS_PER_LEVEL: usize = 4;
/// The names of a level's terms, as logged (with the level's tag appended).
pub const TERM_NAMES: [&str; TERMS_PER_LEVEL] = ["uv", "grad", "verts", "joints"];

/// The λ of the four terms of a level loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub uv: f32,
    pub grad: f32,
    pub verts: f32,
    pub joints: f32,
}

impl Default for LossWeights {
    /// The paper's loss: E_UV + E_grad + E_verts, no keypoint term.
    fn default() -> Self {
        Self {
            uv: 1.0,
            grad: 1.0,
            verts: 1.0,
            joints: 0.0,
        }
    }
}

impl LossWeights {
    /// SRNet's loss E_UV_SR + E_verts_SR (paper §3.3).
    pub const SR: LossWeights = LossWeights {
        uv: 1.0,
        grad: 0.0,
        verts: 1.0,
        joints: 0.0,
    };

    /// The λ in [`TERM_NAMES`] order.
    pub fn as_array(&self) -> [f32; TERMS_PER_LEVEL] {
        [self.uv, self.grad, self.verts, self.joints]
    }
}

crate::uniform_struct! {
    #[derive(Default)]
    struct Params {
        len: u32,
        row: u32,
        batch: u32,
        res: u32,
        vertices: u32,
        accumulate: u32,
        slot: u32,
        joints: u32,
        inv_uv: f32,
        inv_u: f32,
        inv_v: f32,
        inv_verts: f32,
        w_uv: f32,
        w_grad: f32,
        w_verts: f32,
        w_joints: f32,
        inv_joints: f32,
        _pad0: u32,
        _pad1: u32,
        _pad2: u32,
    }
}

/// The counts behind the means: ΣM, Σ pair weights along u and v.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaskCounts {
    pub mask: f64,
    pub pairs_u: f64,
    pub pairs_v: f64,
}

impl MaskCounts {
    /// Counts of an [R, R] mask (row-major).
    pub fn of(mask: &[f64], res: usize) -> Result<Self> {
        if mask.len() != res * res {
            return Err(Error::shape(
                "uv_loss",
                format!("mask of {} values for R = {res}", mask.len()),
            ));
        }
        let mut out = Self {
            mask: 0.0,
            pairs_u: 0.0,
            pairs_v: 0.0,
        };
        for r in 0..res {
            for c in 0..res {
                let m = mask[r * res + c];
                out.mask += m;
                if c + 1 < res {
                    out.pairs_u += m * mask[r * res + c + 1];
                }
                if r + 1 < res {
                    out.pairs_v += m * mask[(r + 1) * res + c];
                }
            }
        }
        Ok(out)
    }
}

fn inverse_mean(count: f64, per: usize) -> f64 {
    if count > 0.0 {
        1.0 / (count * per as f64)
    } else {
        0.0
    }
}

/// The loss of one UV map level: planned once for (batch, R), recorded into the training step.
pub struct UvLoss {
    pub batch: usize,
    pub res: usize,
    pub vertex_count: usize,
    pub weights: LossWeights,
    pub counts: MaskCounts,
    mask: Tensor,
    to_mesh: UvToMesh,
    /// uv_to_mesh(P) [N, V, 3].
    verts_pred: Tensor,
    /// ∂L/∂vertices [N, V, 3] (λ_verts included).
    verts_grad: Tensor,
    /// Its uv_to_mesh backward [N, 3, R, R].
    verts_grad_map: Tensor,
    /// Per (n, row): (Σ M|d|, Σ_u w|Δd|, Σ_v w|Δd|), [N·R·3].
    row_sums: Tensor,
    /// Per (n, vertex): Σ_c |d|, [N·V].
    vert_sums: Tensor,
    /// The keypoint regressor R [J, V] (zeros until [`UvLoss::with_regressor`]).
    regressor: Tensor,
    joint_count: usize,
    has_regressor: bool,
    /// Per (n, keypoint, channel): sign of R·(V_pred − V_gt), [N·J·3].
    joint_sign: Tensor,
    /// Per (n, keypoint): Σ_c |R·(V_pred − V_gt)|, [N·J].
    joint_sums: Tensor,
}

impl UvLoss {
    /// Plans the loss of maps [batch, 3, R, R] with `mask` [1, 1, R, R] (downloaded once to
    /// count ΣM and the valid pairs) and the vertex sampler of the same R.
    pub fn new(
        ctx: &GpuContext,
        mask: &Tensor,
        sampler: &UvSampler,
        weights: LossWeights,
        batch: usize,
    ) -> Result<Self> {
        let res = sampler.res;
        let want = Shape::new(1, 1, res, res);
        if mask.shape() != want {
            return Err(Error::shape(
                "uv_loss",
                format!(
                    "mask {} should be {want} for the sampler's R = {res}",
                    mask.shape()
                ),
            ));
        }
        if batch == 0 {
            return Err(Error::InvalidArgument("uv_loss: batch 0".into()));
        }
        for (name, w) in TERM_NAMES.into_iter().zip(weights.as_array()) {
            if !w.is_finite() {
                return Err(Error::InvalidArgument(format!(
                    "uv_loss: weight λ_{name} = {w} is not finite"
                )));
            }
        }
        let host: Vec<f64> = mask.download(ctx)?.iter().map(|&m| m as f64).collect();
        if let Some(bad) = host.iter().find(|m| !m.is_finite() || **m < 0.0) {
            return Err(Error::InvalidArgument(format!(
                "uv_loss: mask value {bad} (masks are 0/1)"
            )));
        }
        let counts = MaskCounts::of(&host, res)?;
        let v = sampler.vertex_count;
        let j = crate::hand::rig::KEYPOINT_NAMES.len();
        Ok(Self {
            batch,
            res,
            vertex_count: v,
            weights,
            counts,
            mask: mask.clone(),
            to_mesh: UvToMesh::new(ctx, sampler)?,
            verts_pred: Tensor::empty(ctx, vertex_shape(batch, v), "loss vertices")?,
            verts_grad: Tensor::empty(ctx, vertex_shape(batch, v), "loss vertex gradient")?,
            verts_grad_map: Tensor::empty(ctx, map_shape(batch, res), "loss vertex gradient map")?,
            row_sums: Tensor::empty(ctx, Shape::flat(batch * res * 3), "loss row sums")?,
            vert_sums: Tensor::empty(ctx, Shape::flat(batch * v), "loss vertex sums")?,
            regressor: Tensor::filled(ctx, Shape::flat(j * v), 0.0, "loss regressor")?,
            joint_count: j,
            has_regressor: false,
            joint_sign: Tensor::empty(ctx, Shape::flat(batch * j * 3), "loss keypoint signs")?,
            joint_sums: Tensor::empty(ctx, Shape::flat(batch * j), "loss keypoint sums")?,
        })
    }

    /// Sets the keypoint regressor R of E_joints: [J, V] row-major, V the sampler's vertices
    /// (the template's `rig.regressor`, or [`crate::hand::FineHand::regressor`] on the fine mesh).
    pub fn with_regressor(mut self, ctx: &GpuContext, regressor: &[f32]) -> Result<Self> {
        let v = self.vertex_count;
        if regressor.is_empty() || regressor.len() % v != 0 {
            return Err(Error::shape(
                "uv_loss",
                format!(
                    "regressor of {} values is not [J, {v}] for the sampler's {v} vertices",
                    regressor.len()
                ),
            ));
        }
        if let Some(bad) = regressor.iter().find(|w| !w.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "uv_loss: regressor weight {bad} is not finite"
            )));
        }
        let j = regressor.len() / v;
        self.regressor = Tensor::from_data(ctx, Shape::flat(j * v), regressor, "loss regressor")?;
        if j != self.joint_count {
            self.joint_count = j;
            self.joint_sign =
                Tensor::empty(ctx, Shape::flat(self.batch * j * 3), "loss keypoint signs")?;
            self.joint_sums =
                Tensor::empty(ctx, Shape::flat(self.batch * j), "loss keypoint sums")?;
        }
        self.has_regressor = true;
        Ok(self)
    }

    fn params(&self, len: usize, groups: [u32; 3], per_group: u32) -> Params {
        let n = self.batch;
        Params {
            len: len as u32,
            row: groups[0] * per_group,
            batch: n as u32,
            res: self.res as u32,
            vertices: self.vertex_count as u32,
            joints: self.joint_count as u32,
            inv_uv: inverse_mean(self.counts.mask, 3 * n) as f32,
            inv_u: inverse_mean(self.counts.pairs_u, 3 * n) as f32,
            inv_v: inverse_mean(self.counts.pairs_v, 3 * n) as f32,
            inv_verts: inverse_mean(self.vertex_count as f64, 3 * n) as f32,
            w_uv: self.weights.uv,
            w_grad: self.weights.grad,
            w_verts: self.weights.verts,
            w_joints: self.weights.joints,
            inv_joints: inverse_mean(self.joint_count as f64, 3 * n) as f32,
            ..Params::default()
        }
    }

    /// Writes dL/dP (λ-weighted sum of the four terms; `accumulate` adds to grad_pred) and the
    /// four unweighted term values into terms[slot*4 .. slot*4+4] of a small terms buffer (f32,
    /// deterministic reductions).
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        rec: &mut Recorder,
        pred: &Tensor,
        gt: &Tensor,
        gt_vertices: &Tensor,
        grad_pred: &Tensor,
        accumulate: bool,
        terms: &Tensor,
        slot: usize,
    ) -> Result<()> {
        let (n, res, v) = (self.batch, self.res, self.vertex_count);
        let want_m = map_shape(n, res);
        let want_v = vertex_shape(n, v);
        for (what, t, want) in [
            ("prediction", pred, want_m),
            ("ground truth", gt, want_m),
            ("gradient", grad_pred, want_m),
            ("ground-truth vertices", gt_vertices, want_v),
        ] {
            if t.shape() != want {
                return Err(Error::shape(
                    "uv_loss",
                    format!(
                        "{what} {} should be {want} (planned for N = {n}, R = {res}, V = {v})",
                        t.shape()
                    ),
                ));
            }
        }
        let need = TERMS_PER_LEVEL * (slot + 1);
        if terms.shape().len() < need {
            return Err(Error::shape(
                "uv_loss",
                format!(
                    "terms buffer {} has no room for slot {slot} (needs {need} values)",
                    terms.shape()
                ),
            ));
        }
        if self.weights.joints != 0.0 && !self.has_regressor {
            return Err(Error::InvalidArgument(format!(
                "uv_loss: λ_joints = {} needs the keypoint regressor (UvLoss::with_regressor)",
                self.weights.joints
            )));
        }
        for (what, t) in [("prediction", pred), ("ground truth", gt)] {
            if grad_pred.same_buffer(t) {
                return Err(Error::InvalidArgument(format!(
                    "uv_loss: the gradient buffer is the {what}"
                )));
            }
        }
        // Vertices, the keypoints' residual signs, the vertices' gradient.
        self.to_mesh.record(rec, pred, &self.verts_pred)?;
        let len = n * self.joint_count;
        let groups = grid_1d(len, JOINTS_WORKGROUP);
        let spec = ShaderSpec::new(
            SHADER,
            "loss_joints",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
            ],
        );
        rec.dispatch(
            &spec,
            &self.params(len, groups, JOINTS_WORKGROUP),
            &[
                &self.verts_pred,
                gt_vertices,
                &self.regressor,
                &self.joint_sign,
                &self.joint_sums,
            ],
            groups,
        )?;
        let len = n * v;
        let groups = grid_1d(len, WORKGROUP);
        let spec = ShaderSpec::new(
            SHADER,
            "loss_verts",
            &[
                Access::Read,
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
                Access::Read,
                Access::Read,
            ],
        );
        rec.dispatch(
            &spec,
            &self.params(len, groups, WORKGROUP),
            &[
                &self.verts_pred,
                gt_vertices,
                &self.verts_grad,
                &self.vert_sums,
                &self.regressor,
                &self.joint_sign,
            ],
            groups,
        )?;
        self.to_mesh
            .record_backward(rec, &self.verts_grad, &self.verts_grad_map)?;
        // Row sums of E_UV and E_grad.
        let len = n * res;
        let groups = grid_1d(len, ROWS_WORKGROUP);
        let spec = ShaderSpec::new(
            SHADER,
            "loss_rows",
            &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(
            &spec,
            &self.params(len, groups, ROWS_WORKGROUP),
            &[&self.mask, pred, gt, &self.row_sums],
            groups,
        )?;
        // The map gradient.
        let len = n * res * res;
        let groups = grid_1d(len, WORKGROUP);
        let mut p = self.params(len, groups, WORKGROUP);
        p.accumulate = accumulate as u32;
        let spec = ShaderSpec::new(
            SHADER,
            "loss_grad_map",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
            ],
        );
        rec.dispatch(
            &spec,
            &p,
            &[&self.mask, pred, gt, &self.verts_grad_map, grad_pred],
            groups,
        )?;
        // The values.
        let mut p = self.params(n * res, [1, 1, 1], 1);
        p.slot = slot as u32;
        let spec = ShaderSpec::new(
            SHADER,
            "loss_reduce",
            &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(
            &spec,
            &p,
            &[&self.row_sums, &self.vert_sums, &self.joint_sums, terms],
            [1, 1, 1],
        )
    }
}

// ---------------------------------------------------------------------------------------------
// f64 CPU references.

fn check_len(op: &str, what: &str, len: usize, want: usize) -> Result<()> {
    if len != want {
        return Err(Error::shape(
            op,
            format!("{what} has {len} values, expected {want}"),
        ));
    }
    Ok(())
}

/// `sign` with sign(0) = 0, as WGSL's.
fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn check_maps(
    op: &str,
    pred: &[f64],
    gt: &[f64],
    mask: &[f64],
    n: usize,
    res: usize,
) -> Result<()> {
    check_len(op, "prediction", pred.len(), n * 3 * res * res)?;
    check_len(op, "ground truth", gt.len(), n * 3 * res * res)?;
    check_len(op, "mask", mask.len(), res * res)
}

/// E_UV and ∂E_UV/∂P (f64): maps [N, 3, R, R], mask [R, R].
pub fn uv_term_ref(
    pred: &[f64],
    gt: &[f64],
    mask: &[f64],
    n: usize,
    res: usize,
) -> Result<(f64, Vec<f64>)> {
    check_maps("uv_loss E_UV", pred, gt, mask, n, res)?;
    let plane = res * res;
    let inv = inverse_mean(MaskCounts::of(mask, res)?.mask, 3 * n);
    let mut value = 0.0;
    let mut grad = vec![0.0; pred.len()];
    for (o, (p, g)) in pred.iter().zip(gt).enumerate() {
        let m = mask[o % plane];
        let d = p - g;
        value += m * d.abs();
        grad[o] = m * sgn(d) * inv;
    }
    Ok((value * inv, grad))
}

/// E_grad = E_u + E_v and ∂E_grad/∂P (f64).
pub fn grad_term_ref(
    pred: &[f64],
    gt: &[f64],
    mask: &[f64],
    n: usize,
    res: usize,
) -> Result<(f64, Vec<f64>)> {
    check_maps("uv_loss E_grad", pred, gt, mask, n, res)?;
    let plane = res * res;
    let counts = MaskCounts::of(mask, res)?;
    let inv_u = inverse_mean(counts.pairs_u, 3 * n);
    let inv_v = inverse_mean(counts.pairs_v, 3 * n);
    let (mut su, mut sv) = (0.0, 0.0);
    let mut grad = vec![0.0; pred.len()];
    let d = |o: usize| pred[o] - gt[o];
    for pl in 0..n * 3 {
        for r in 0..res {
            for c in 0..res {
                let k = r * res + c;
                let o = pl * plane + k;
                // (a, b, step, inverse count) for the pairs starting at this texel.
                for (ok, step, inv, sum) in [
                    (c + 1 < res, 1, inv_u, &mut su),
                    (r + 1 < res, res, inv_v, &mut sv),
                ] {
                    if !ok {
                        continue;
                    }
                    let w = mask[k] * mask[k + step];
                    let delta = d(o + step) - d(o);
                    *sum += w * delta.abs();
                    let g = w * sgn(delta) * inv;
                    grad[o + step] += g;
                    grad[o] -= g;
                }
            }
        }
    }
    Ok((su * inv_u + sv * inv_v, grad))
}

/// uv_to_mesh(P) [N, V, 3] (f64), after checking that `gt_vertices` has that shape too.
fn predicted_vertices(
    op: &str,
    sampler: &UvSampler,
    pred: &[f64],
    gt_vertices: &[f64],
    n: usize,
) -> Result<Vec<f64>> {
    let want = n * sampler.vertex_count * 3;
    check_len(op, "ground-truth vertices", gt_vertices.len(), want)?;
    sampler.uv_to_mesh_ref(pred, n)
}

/// E_verts and ∂E_verts/∂P (f64): `gt_vertices` [N, V, 3].
pub fn verts_term_ref(
    sampler: &UvSampler,
    pred: &[f64],
    gt_vertices: &[f64],
    n: usize,
) -> Result<(f64, Vec<f64>)> {
    let v = sampler.vertex_count;
    let verts = predicted_vertices("uv_loss E_verts", sampler, pred, gt_vertices, n)?;
    let inv = inverse_mean(v as f64, 3 * n);
    let mut value = 0.0;
    let mut dv = vec![0.0; verts.len()];
    for (i, (a, b)) in verts.iter().zip(gt_vertices).enumerate() {
        value += (a - b).abs();
        dv[i] = sgn(a - b) * inv;
    }
    Ok((value * inv, sampler.uv_to_mesh_backward_ref(&dv, n)?))
}

/// E_joints and ∂E_joints/∂P (f64): `regressor` [J, V], `gt_vertices` [N, V, 3].
pub fn joints_term_ref(
    sampler: &UvSampler,
    regressor: &[f64],
    pred: &[f64],
    gt_vertices: &[f64],
    n: usize,
) -> Result<(f64, Vec<f64>)> {
    let v = sampler.vertex_count;
    if regressor.is_empty() || regressor.len() % v != 0 {
        return Err(Error::shape(
            "uv_loss E_joints",
            format!("regressor of {} values for {v} vertices", regressor.len()),
        ));
    }
    let j = regressor.len() / v;
    let verts = predicted_vertices("uv_loss E_joints", sampler, pred, gt_vertices, n)?;
    let inv = inverse_mean(j as f64, 3 * n);
    let mut value = 0.0;
    let mut dv = vec![0.0; verts.len()];
    for b in 0..n {
        for row in regressor.chunks_exact(v) {
            for c in 0..3 {
                let at = |x: usize| (b * v + x) * 3 + c;
                let e: f64 = row
                    .iter()
                    .enumerate()
                    .map(|(x, w)| w * (verts[at(x)] - gt_vertices[at(x)]))
                    .sum();
                value += e.abs();
                let g = sgn(e) * inv;
                for (x, w) in row.iter().enumerate() {
                    dv[at(x)] += w * g;
                }
            }
        }
    }
    Ok((value * inv, sampler.uv_to_mesh_backward_ref(&dv, n)?))
}

/// A level loss in f64: the four unweighted terms, the weighted total and its gradient.
#[derive(Clone, Debug)]
pub struct LevelLossRef {
    /// (E_UV, E_grad, E_verts, E_joints); E_joints is 0 without a regressor.
    pub terms: [f64; TERMS_PER_LEVEL],
    pub total: f64,
    pub grad: Vec<f64>,
}

/// The f64 reference of [`UvLoss::record`] (mask [R, R], maps [N, 3, R, R], vertices [N, V, 3],
/// the regressor [J, V] of [`UvLoss::with_regressor`] if one was set).
#[allow(clippy::too_many_arguments)]
pub fn level_loss_ref(
    sampler: &UvSampler,
    mask: &[f64],
    weights: LossWeights,
    regressor: Option<&[f64]>,
    pred: &[f64],
    gt: &[f64],
    gt_vertices: &[f64],
    n: usize,
) -> Result<LevelLossRef> {
    let res = sampler.res;
    let (e_uv, g_uv) = uv_term_ref(pred, gt, mask, n, res)?;
    let (e_grad, g_grad) = grad_term_ref(pred, gt, mask, n, res)?;
    let (e_verts, g_verts) = verts_term_ref(sampler, pred, gt_vertices, n)?;
    let (e_joints, g_joints) = match regressor {
        Some(r) => joints_term_ref(sampler, r, pred, gt_vertices, n)?,
        None => (0.0, vec![0.0; pred.len()]),
    };
    let terms = [e_uv, e_grad, e_verts, e_joints];
    let w = weights.as_array().map(|x| x as f64);
    let grad = (0..pred.len())
        .map(|i| w[0] * g_uv[i] + w[1] * g_grad[i] + w[2] * g_verts[i] + w[3] * g_joints[i])
        .collect();
    Ok(LevelLossRef {
        total: terms.iter().zip(w).map(|(t, w)| t * w).sum(),
        terms,
        grad,
    })
}

// ---------------------------------------------------------------------------------------------
// Gradient checks.

/// Random inputs for a level loss whose L1 kinks are all at least `margin` away, so that central
/// finite differences with a step ≪ margin see a linear function: P random; G = P − d with
/// d = ±(margin + U(0, margin)) in a checkerboard over (r + c + channel), so |d| ≥ margin and
/// every neighbour difference |Δd| ≥ 2·margin; GT vertices = uv_to_mesh(P) − s·(margin + U) with
/// one random sign s per (sample, channel), so that any convex regressor row (weights ≥ 0 summing
/// to 1, as the template's) puts the keypoint residual at least `margin` from its kink too.
pub struct LossInputs {
    pub pred: Vec<f64>,
    pub gt: Vec<f64>,
    pub gt_vertices: Vec<f64>,
}

impl LossInputs {
    pub fn random(sampler: &UvSampler, n: usize, margin: f64, rng: &mut Rng) -> Result<Self> {
        let res = sampler.res;
        let plane = res * res;
        let pred: Vec<f64> = (0..n * 3 * plane)
            .map(|_| rng.uniform(-1.0, 1.0) as f64)
            .collect();
        let gt = pred
            .iter()
            .enumerate()
            .map(|(o, p)| {
                let (ch, k) = ((o / plane) % 3, o % plane);
                let s = if (k / res + k % res + ch) % 2 == 0 {
                    1.0
                } else {
                    -1.0
                };
                p - s * (margin + margin * rng.next_f64())
            })
            .collect();
        let signs: Vec<f64> = (0..n * 3)
            .map(|_| if rng.next_f64() < 0.5 { -1.0 } else { 1.0 })
            .collect();
        let per_sample = 3 * sampler.vertex_count;
        let gt_vertices = sampler
            .uv_to_mesh_ref(&pred, n)?
            .into_iter()
            .enumerate()
            .map(|(i, x)| {
                let s = signs[(i / per_sample) * 3 + i % 3];
                x - s * (margin + margin * rng.next_f64())
            })
            .collect();
        Ok(Self {
            pred,
            gt,
            gt_vertices,
        })
    }
}

fn to_f32(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

/// The gradient checks of the losses and of uv_to_mesh's backward, on the shipped hand template
/// at R = 16 with batch 2 (the mask is the layout's own).
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    use crate::hand::uv::{UvLayout, DEFAULT_PADDING};
    let model = crate::hand::HandModel::generic()?;
    let (res, n) = (16, 2);
    let layout = UvLayout::build(&model.template, res, DEFAULT_PADDING)?;
    let sampler = UvSampler::new(&model.template, res)?;
    let mask: Vec<f64> = layout.mask().iter().map(|&m| m as f64).collect();
    let v = sampler.vertex_count;
    let regressor32 = &model.rig.regressor;
    let regressor: Vec<f64> = regressor32.iter().map(|&w| w as f64).collect();
    let shape = format!("N={n} R={res} V={v}");
    // Step 1e-5 against kinks ≥ 1e-2 away: every FD stays on one linear piece.
    let h = 1e-5;
    let inputs = LossInputs::random(&sampler, n, 1e-2, rng)?;
    let (p, g, gv) = (&inputs.pred, &inputs.gt, &inputs.gt_vertices);
    let mut rows = Vec::new();

    // CPU analytic vs FD, per term.
    let (_, a) = uv_term_ref(p, g, &mask, n, res)?;
    let fd = finite_differences(
        |x| uv_term_ref(x, g, &mask, n, res).map_or(f64::NAN, |r| r.0),
        p,
        h,
    );
    rows.push(GradCheckRow::cpu("uv_loss E_UV / d_pred", &shape, &a, &fd));
    let (_, a) = grad_term_ref(p, g, &mask, n, res)?;
    let fd = finite_differences(
        |x| grad_term_ref(x, g, &mask, n, res).map_or(f64::NAN, |r| r.0),
        p,
        h,
    );
    rows.push(GradCheckRow::cpu(
        "uv_loss E_grad / d_pred",
        &shape,
        &a,
        &fd,
    ));
    let (_, a) = verts_term_ref(&sampler, p, gv, n)?;
    let fd = finite_differences(
        |x| verts_term_ref(&sampler, x, gv, n).map_or(f64::NAN, |r| r.0),
        p,
        h,
    );
    rows.push(GradCheckRow::cpu(
        "uv_loss E_verts / d_pred",
        &shape,
        &a,
        &fd,
    ));
    let (_, a) = joints_term_ref(&sampler, &regressor, p, gv, n)?;
    let fd = finite_differences(
        |x| joints_term_ref(&sampler, &regressor, x, gv, n).map_or(f64::NAN, |r| r.0),
        p,
        h,
    );
    rows.push(GradCheckRow::cpu(
        "uv_loss E_joints / d_pred",
        &shape,
        &a,
        &fd,
    ));

    // uv_to_mesh backward: f64 reference vs FD of ⟨w, uv_to_mesh(x)⟩ (linear: any step works).
    let w: Vec<f64> = (0..n * v * 3)
        .map(|_| rng.uniform(-1.0, 1.0) as f64)
        .collect();
    let a = sampler.uv_to_mesh_backward_ref(&w, n)?;
    let fd = finite_differences(
        |x| {
            sampler
                .uv_to_mesh_ref(x, n)
                .map_or(f64::NAN, |y| dot(&w, &y))
        },
        p,
        h,
    );
    rows.push(GradCheckRow::cpu("uv_to_mesh / d_map", &shape, &a, &fd));

    // GPU: uv_to_mesh backward and the weighted level loss.
    let to_mesh = UvToMesh::new(ctx, &sampler)?;
    let gw = Tensor::from_data(
        ctx,
        vertex_shape(n, v),
        &to_f32(&w),
        "gradcheck grad vertices",
    )?;
    let gm = Tensor::filled(ctx, map_shape(n, res), f32::NAN, "gradcheck grad map")?;
    let mut rec = Recorder::new(ctx);
    to_mesh.record_backward(&mut rec, &gw, &gm)?;
    rec.run()?;
    rows.push(GradCheckRow::gpu(
        "uv_to_mesh / d_map",
        &shape,
        &gm.download(ctx)?,
        &a,
    ));

    let mixed = LossWeights {
        uv: 0.7,
        grad: 1.3,
        verts: 0.4,
        joints: 0.9,
    };
    let r = Some(regressor.as_slice());
    let total_fd = finite_differences(
        |x| level_loss_ref(&sampler, &mask, mixed, r, x, g, gv, n).map_or(f64::NAN, |l| l.total),
        p,
        h,
    );
    let expected = level_loss_ref(&sampler, &mask, mixed, r, p, g, gv, n)?;
    rows.push(GradCheckRow::cpu(
        "uv_loss weighted / d_pred",
        &shape,
        &expected.grad,
        &total_fd,
    ));
    let mask_t = Tensor::from_data(ctx, Shape::new(1, 1, res, res), &layout.mask(), "mask")?;
    let pred_t = Tensor::from_data(ctx, map_shape(n, res), &to_f32(p), "gradcheck pred")?;
    let gt_t = Tensor::from_data(ctx, map_shape(n, res), &to_f32(g), "gradcheck gt")?;
    let gv_t = Tensor::from_data(
        ctx,
        vertex_shape(n, v),
        &to_f32(gv),
        "gradcheck gt vertices",
    )?;
    let unit = |uv, grad, verts, joints| LossWeights {
        uv,
        grad,
        verts,
        joints,
    };
    for (name, weights) in [
        ("E_UV", unit(1.0, 0.0, 0.0, 0.0)),
        ("E_grad", unit(0.0, 1.0, 0.0, 0.0)),
        ("E_verts", unit(0.0, 0.0, 1.0, 0.0)),
        ("E_joints", unit(0.0, 0.0, 0.0, 1.0)),
        ("weighted", mixed),
    ] {
        let expected = level_loss_ref(&sampler, &mask, weights, r, p, g, gv, n)?;
        let loss =
            UvLoss::new(ctx, &mask_t, &sampler, weights, n)?.with_regressor(ctx, regressor32)?;
        let grad_t = Tensor::filled(ctx, map_shape(n, res), f32::NAN, "gradcheck grad")?;
        let terms = Tensor::filled(
            ctx,
            Shape::flat(2 * TERMS_PER_LEVEL),
            f32::NAN,
            "gradcheck terms",
        )?;
        let mut rec = Recorder::new(ctx);
        loss.record(&mut rec, &pred_t, &gt_t, &gv_t, &grad_t, false, &terms, 1)?;
        rec.run()?;
        let out = download_many(ctx, &[&grad_t, &terms])?;
        rows.push(GradCheckRow::gpu(
            format!("uv_loss {name} / d_pred"),
            &shape,
            &out[0],
            &expected.grad,
        ));
        if name == "weighted" {
            rows.push(GradCheckRow::gpu(
                "uv_loss values (E_UV, E_grad, E_verts, E_joints)",
                &shape,
                &out[1][TERMS_PER_LEVEL..],
                &expected.terms,
            ));
        }
    }
    Ok(rows)
}
