//! The metrics of docs/conventions.md §6, computed as FreiHAND's evaluation computes them
//! (`lmb-freiburg/freihand`, `eval.py` and `utils/eval_util.py`), in f64.
//!
//! Per sample, for joints `xyz` [21, 3] and vertices `verts` [V, 3] (metres):
//! - unaligned errors: the Euclidean distance of each joint / vertex;
//! - scale-and-translation aligned joints ([`align_sc_tr`]): the prediction scaled so that the
//!   wrist → thumb-tip distance (keypoints 0 and 4) matches the GT, then moved onto the GT wrist;
//! - Procrustes-aligned ([`align_w_scale`]): both centred, each divided by its Frobenius norm
//!   (+1e-8), `R, s = scipy.linalg.orthogonal_procrustes(gt, pred)` (no determinant fix), the
//!   prediction mapped as `pred · Rᵀ · s · s_gt + mean_gt`;
//! - a mesh that is not the GT topology is aligned with the transform estimated from the joints
//!   ([`align_by_trafo`]); exactly as FreiHAND's code does, that transform does *not* divide the
//!   mesh by the prediction's norm (a quirk of the reference we keep so numbers are comparable);
//! - F-score at 5 and 15 mm on vertices: precision = share of GT vertices whose nearest predicted
//!   vertex is closer than the threshold (strict `<`), recall the other way round, F = 2PR/(P+R)
//!   (0 when both are 0).
//!
//! Over the dataset: per keypoint the mean distance and PCK(t) = share with `d <= t` over
//! `t = linspace(0, 0.05, 100)`; AUC = trapz(pck, t) / trapz(1, t); the reported mean error and
//! AUC are the means over keypoints (vertices count as keypoints for the mesh figures); F-scores
//! are means over samples.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub type P3 = [f64; 3];

/// PCK thresholds, as FreiHAND: `linspace(0, 0.05, 100)` metres.
pub const PCK_MAX: f64 = 0.05;
pub const PCK_STEPS: usize = 100;
/// F-score thresholds in metres.
pub const F_THRESHOLDS: [f64; 2] = [0.005, 0.015];

/// Converts f32 points to f64.
pub fn to_f64(points: &[[f32; 3]]) -> Vec<P3> {
    points
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect()
}

fn mean(points: &[P3]) -> P3 {
    let mut m = [0.0; 3];
    for p in points {
        for k in 0..3 {
            m[k] += p[k];
        }
    }
    let n = points.len().max(1) as f64;
    [m[0] / n, m[1] / n, m[2] / n]
}

fn sub(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dist(a: P3, b: P3) -> f64 {
    let d = sub(a, b);
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

type M3 = [[f64; 3]; 3];

fn matmul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn transpose(a: &M3) -> M3 {
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = a[j][i];
        }
    }
    t
}

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi: (eigenvalues, eigenvectors as
/// columns), sorted by decreasing eigenvalue.
#[allow(clippy::needless_range_loop)]
fn sym_eigen(mut a: M3) -> ([f64; 3], M3) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..64 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let diag = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2);
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // a ← Jᵀ a J with J the rotation in the (p, q) plane.
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let vals = [a[idx[0]][idx[0]], a[idx[1]][idx[1]], a[idx[2]][idx[2]]];
    let mut vecs = [[0.0; 3]; 3];
    for (col, &i) in idx.iter().enumerate() {
        for row in 0..3 {
            vecs[row][col] = v[row][i];
        }
    }
    (vals, vecs)
}

fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: P3) -> P3 {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if n > 0.0 {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        [1.0, 0.0, 0.0]
    }
}

/// `scipy.linalg.orthogonal_procrustes(a, b)`: R (orthogonal, reflections allowed) minimising
/// ‖a·R − b‖ and the scale = sum of the singular values of aᵀb.
pub fn orthogonal_procrustes(a: &[P3], b: &[P3]) -> (M3, f64) {
    // M = aᵀ b = U Σ Vᵀ; R = U Vᵀ.
    let mut m = [[0.0; 3]; 3];
    for (p, q) in a.iter().zip(b) {
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += p[i] * q[j];
            }
        }
    }
    let (ev, v) = sym_eigen(matmul(&transpose(&m), &m));
    let sigma = ev.map(|e| e.max(0.0).sqrt());
    let scale = sigma.iter().sum();
    // u_i = M v_i / σ_i; complete a rank-deficient basis with cross products.
    let col = |mat: &M3, j: usize| [mat[0][j], mat[1][j], mat[2][j]];
    let mut u = [[0.0f64; 3]; 3];
    let tol = sigma[0].max(1e-300) * 1e-12;
    for j in 0..3 {
        let vj = col(&v, j);
        let mv = [
            (0..3).map(|k| m[0][k] * vj[k]).sum::<f64>(),
            (0..3).map(|k| m[1][k] * vj[k]).sum::<f64>(),
            (0..3).map(|k| m[2][k] * vj[k]).sum::<f64>(),
        ];
        u[j] = if sigma[j] > tol {
            [mv[0] / sigma[j], mv[1] / sigma[j], mv[2] / sigma[j]]
        } else if j == 2 {
            normalise(cross(u[0], u[1]))
        } else {
            let seed = if u[0][0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            normalise(cross(u[0], seed))
        };
    }
    // R = Σ_j u_j v_jᵀ
    let mut r = [[0.0; 3]; 3];
    for (j, uj) in u.iter().enumerate() {
        let vj = col(&v, j);
        for row in 0..3 {
            for c in 0..3 {
                r[row][c] += uj[row] * vj[c];
            }
        }
    }
    (r, scale)
}

/// The similarity transform of [`align_w_scale`]: (R, s, s_gt, mean_gt − mean_pred), FreiHAND's
/// `return_trafo=True` tuple.
#[derive(Clone, Copy, Debug)]
pub struct Trafo {
    pub rotation: M3,
    pub scale: f64,
    pub gt_norm: f64,
    pub translation: P3,
}

fn apply_rs(p: P3, r: &M3, k: f64) -> P3 {
    // p · Rᵀ · k (p as a row vector)
    [
        (r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2]) * k,
        (r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2]) * k,
        (r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2]) * k,
    ]
}

fn frob(points: &[P3]) -> f64 {
    points
        .iter()
        .map(|p| p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        .sum::<f64>()
        .sqrt()
}

/// FreiHAND's `align_w_scale(gt, pred)`: the prediction Procrustes-aligned to the GT, and the
/// transform.
pub fn align_w_scale(gt: &[P3], pred: &[P3]) -> (Vec<P3>, Trafo) {
    let t1 = mean(gt);
    let t2 = mean(pred);
    let mut a: Vec<P3> = gt.iter().map(|&p| sub(p, t1)).collect();
    let mut b: Vec<P3> = pred.iter().map(|&p| sub(p, t2)).collect();
    let s1 = frob(&a) + 1e-8;
    let s2 = frob(&b) + 1e-8;
    for p in &mut a {
        *p = p.map(|x| x / s1);
    }
    for p in &mut b {
        *p = p.map(|x| x / s2);
    }
    let (r, s) = orthogonal_procrustes(&a, &b);
    let aligned = b
        .iter()
        .map(|&p| {
            let q = apply_rs(p, &r, s * s1);
            [q[0] + t1[0], q[1] + t1[1], q[2] + t1[2]]
        })
        .collect();
    (
        aligned,
        Trafo {
            rotation: r,
            scale: s,
            gt_norm: s1,
            translation: sub(t1, t2),
        },
    )
}

/// FreiHAND's `align_by_trafo(mtx, trafo)`: `(mtx − mean(mtx))·Rᵀ·s·s1 + t + mean(mtx)`.
pub fn align_by_trafo(points: &[P3], trafo: &Trafo) -> Vec<P3> {
    let m = mean(points);
    points
        .iter()
        .map(|&p| {
            let q = apply_rs(sub(p, m), &trafo.rotation, trafo.scale * trafo.gt_norm);
            [
                q[0] + trafo.translation[0] + m[0],
                q[1] + trafo.translation[1] + m[1],
                q[2] + trafo.translation[2] + m[2],
            ]
        })
        .collect()
}

/// FreiHAND's `align_sc_tr(gt, pred)` on 21 joints: scale by the wrist → thumb-tip distance, then
/// put the wrist on the GT wrist.
pub fn align_sc_tr(gt: &[P3], pred: &[P3]) -> Vec<P3> {
    let s = dist(pred[4], pred[0]);
    let s_gt = dist(gt[4], gt[0]);
    let k = if s > 0.0 { s_gt / s } else { s_gt };
    let root = pred[0].map(|x| x * k);
    pred.iter()
        .map(|&p| {
            let q = p.map(|x| x * k);
            [
                q[0] - root[0] + gt[0][0],
                q[1] - root[1] + gt[0][1],
                q[2] - root[2] + gt[0][2],
            ]
        })
        .collect()
}

/// F-score, precision and recall at `threshold` (FreiHAND's `calculate_fscore`).
pub fn fscore(gt: &[P3], pred: &[P3], threshold: f64) -> (f64, f64, f64) {
    if gt.is_empty() || pred.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    let nearest = |from: &[P3], to: &[P3]| -> Vec<f64> {
        from.iter()
            .map(|&p| to.iter().map(|&q| dist(p, q)).fold(f64::INFINITY, f64::min))
            .collect()
    };
    let d1 = nearest(gt, pred);
    let d2 = nearest(pred, gt);
    let precision = d1.iter().filter(|&&d| d < threshold).count() as f64 / d1.len() as f64;
    let recall = d2.iter().filter(|&&d| d < threshold).count() as f64 / d2.len() as f64;
    let f = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    (f, precision, recall)
}

/// FreiHAND's `EvalUtil`: per-keypoint distances over the dataset.
#[derive(Clone, Debug, Default)]
pub struct KeypointErrors {
    per_kp: Vec<Vec<f64>>,
}

/// Mean error (metres), AUC and the PCK curve (mean over keypoints).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Measures {
    pub mean: f64,
    pub auc: f64,
    pub pck: Vec<f64>,
}

/// `linspace(0, 0.05, 100)`.
pub fn thresholds() -> Vec<f64> {
    (0..PCK_STEPS)
        .map(|i| PCK_MAX * i as f64 / (PCK_STEPS - 1) as f64)
        .collect()
}

fn trapz(y: &[f64], x: &[f64]) -> f64 {
    y.windows(2)
        .zip(x.windows(2))
        .map(|(y, x)| 0.5 * (y[0] + y[1]) * (x[1] - x[0]))
        .sum()
}

impl KeypointErrors {
    pub fn feed(&mut self, gt: &[P3], pred: &[P3]) -> Result<()> {
        if gt.len() != pred.len() {
            return Err(Error::InvalidArgument(format!(
                "{} GT points but {} predicted",
                gt.len(),
                pred.len()
            )));
        }
        if self.per_kp.is_empty() {
            self.per_kp = vec![Vec::new(); gt.len()];
        } else if self.per_kp.len() != gt.len() {
            return Err(Error::InvalidArgument(format!(
                "{} points, earlier samples had {}",
                gt.len(),
                self.per_kp.len()
            )));
        }
        for (k, (g, p)) in gt.iter().zip(pred).enumerate() {
            self.per_kp[k].push(dist(*g, *p));
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.per_kp.first().is_none_or(|v| v.is_empty())
    }

    /// FreiHAND's `get_measures(0, 0.05, 100)`.
    pub fn measures(&self) -> Option<Measures> {
        if self.is_empty() {
            return None;
        }
        let t = thresholds();
        let norm = trapz(&vec![1.0; t.len()], &t);
        let k = self.per_kp.len() as f64;
        let mut mean = 0.0;
        let mut auc = 0.0;
        let mut curve = vec![0.0; t.len()];
        for d in &self.per_kp {
            mean += d.iter().sum::<f64>() / d.len() as f64 / k;
            let pck: Vec<f64> = t
                .iter()
                .map(|&th| d.iter().filter(|&&x| x <= th).count() as f64 / d.len() as f64)
                .collect();
            auc += trapz(&pck, &t) / norm / k;
            for (c, p) in curve.iter_mut().zip(&pck) {
                *c += p / k;
            }
        }
        Some(Measures {
            mean,
            auc,
            pck: curve,
        })
    }
}

/// Everything FreiHAND's `eval.py` reports, accumulated over samples.
#[derive(Clone, Debug, Default)]
pub struct Evaluator {
    pub xyz: KeypointErrors,
    pub xyz_sc_tr: KeypointErrors,
    pub xyz_pa: KeypointErrors,
    pub mesh: KeypointErrors,
    pub mesh_pa: KeypointErrors,
    fscores: Vec<[f64; 2]>,
    fscores_pa: Vec<[f64; 2]>,
}

/// One figure in millimetres with its AUC.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Figure {
    /// Mean error in millimetres.
    pub mean_mm: f64,
    /// Area under the PCK curve over 0–50 mm.
    pub auc: f64,
}

impl From<Measures> for Figure {
    fn from(m: Measures) -> Self {
        Self {
            mean_mm: m.mean * 1000.0,
            auc: m.auc,
        }
    }
}

/// The summary of an evaluation (JSON of `i2uv eval --json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Report {
    pub samples: usize,
    /// Unaligned joints (MPJPE) and PCK AUC.
    pub joints: Figure,
    /// Joints aligned in scale and translation (FreiHAND's `align_sc_tr`).
    pub joints_sc_tr: Figure,
    /// PA-MPJPE and PA PCK AUC.
    pub joints_pa: Figure,
    /// Unaligned vertices (MPVPE), only for the GT topology.
    pub mesh: Option<Figure>,
    /// PA-MPVPE and PCV AUC, only for the GT topology.
    pub mesh_pa: Option<Figure>,
    pub f5: f64,
    pub f15: f64,
    pub f5_pa: f64,
    pub f15_pa: f64,
}

impl Evaluator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one sample: GT joints and vertices, predicted joints and vertices. The predicted mesh
    /// may have another topology than the GT one; then only F-scores are computed for it, with the
    /// alignment taken from the joints.
    pub fn feed(
        &mut self,
        gt_xyz: &[P3],
        gt_verts: &[P3],
        pred_xyz: &[P3],
        pred_verts: &[P3],
    ) -> Result<()> {
        if gt_xyz.len() < 5 {
            return Err(Error::InvalidArgument(format!(
                "{} joints: the FreiHAND metrics need 21",
                gt_xyz.len()
            )));
        }
        let same = gt_verts.len() == pred_verts.len();
        self.xyz.feed(gt_xyz, pred_xyz)?;
        if same {
            self.mesh.feed(gt_verts, pred_verts)?;
        }
        self.xyz_sc_tr
            .feed(gt_xyz, &align_sc_tr(gt_xyz, pred_xyz))?;
        let (xyz_al, trafo) = align_w_scale(gt_xyz, pred_xyz);
        self.xyz_pa.feed(gt_xyz, &xyz_al)?;
        let verts_al = if same {
            let (v, _) = align_w_scale(gt_verts, pred_verts);
            self.mesh_pa.feed(gt_verts, &v)?;
            v
        } else {
            align_by_trafo(pred_verts, &trafo)
        };
        let mut f = [0.0; 2];
        let mut fa = [0.0; 2];
        for (i, &t) in F_THRESHOLDS.iter().enumerate() {
            f[i] = fscore(gt_verts, pred_verts, t).0;
            fa[i] = fscore(gt_verts, &verts_al, t).0;
        }
        self.fscores.push(f);
        self.fscores_pa.push(fa);
        Ok(())
    }

    pub fn samples(&self) -> usize {
        self.fscores.len()
    }

    pub fn report(&self) -> Result<Report> {
        let n = self.samples();
        if n == 0 {
            return Err(Error::InvalidArgument("no samples were evaluated".into()));
        }
        let avg = |v: &[[f64; 2]], i: usize| v.iter().map(|f| f[i]).sum::<f64>() / n as f64;
        let fig = |k: &KeypointErrors| k.measures().map(Figure::from);
        Ok(Report {
            samples: n,
            joints: fig(&self.xyz).expect("fed"),
            joints_sc_tr: fig(&self.xyz_sc_tr).expect("fed"),
            joints_pa: fig(&self.xyz_pa).expect("fed"),
            mesh: fig(&self.mesh),
            mesh_pa: fig(&self.mesh_pa),
            f5: avg(&self.fscores, 0),
            f15: avg(&self.fscores, 1),
            f5_pa: avg(&self.fscores_pa, 0),
            f15_pa: avg(&self.fscores_pa, 1),
        })
    }
}

impl Report {
    /// A human-readable table.
    pub fn table(&self) -> String {
        let mut s = format!("samples: {}\n", self.samples);
        let row = |name: &str, f: &Figure| {
            format!("{name:<28} {:>9.2} mm   AUC {:.4}\n", f.mean_mm, f.auc)
        };
        s += &row("MPJPE (unaligned)", &self.joints);
        s += &row("MPJPE (scale+translation)", &self.joints_sc_tr);
        s += &row("PA-MPJPE", &self.joints_pa);
        match (&self.mesh, &self.mesh_pa) {
            (Some(m), Some(p)) => {
                s += &row("MPVPE (unaligned)", m);
                s += &row("PA-MPVPE", p);
            }
            _ => s += "MPVPE: n/a (predicted mesh is not the GT topology)\n",
        }
        s += &format!(
            "F@5mm {:.4}  F@15mm {:.4}  (unaligned)\nF@5mm {:.4}  F@15mm {:.4}  (Procrustes-aligned)\n",
            self.f5, self.f15, self.f5_pa, self.f15_pa
        );
        s
    }
}
