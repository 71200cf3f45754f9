//! Gradient checks shared by every backward op.
//!
//! Two checks per op: the f64 CPU backward against central finite differences of the f64 CPU
//! forward (tolerance [`CPU_TOLERANCE`]), and the GPU backward against the CPU backward
//! (tolerance [`GPU_TOLERANCE`]). Each op module exposes `gradcheck(ctx, rng) -> Vec<GradCheckRow>`;
//! the tests assert every row and `i2uv gradcheck` prints them as a table.
//!
//! A leaf: it uses nothing else of the crate, so the ops' checks need neither `train` nor `gpu`.

/// CPU backward vs finite differences (relative L2 over the whole gradient).
pub const CPU_TOLERANCE: f64 = 1e-6;
/// GPU backward (f32) vs CPU backward (f64).
pub const GPU_TOLERANCE: f64 = 1e-4;

/// One line of the gradient-check table.
#[derive(Clone, Debug)]
pub struct GradCheckRow {
    /// The op and which gradient, e.g. `conv2d k3 s2 / d_input`.
    pub op: String,
    /// Input shape(s), human readable.
    pub shape: String,
    /// `cpu-vs-fd` or `gpu-vs-cpu`.
    pub check: &'static str,
    /// Largest absolute difference.
    pub max_abs: f64,
    /// Relative L2 error: |a − b| / |b|.
    pub rel: f64,
    pub tolerance: f64,
}

impl GradCheckRow {
    pub fn passed(&self) -> bool {
        self.rel.is_finite() && self.rel <= self.tolerance
    }

    /// Compares `actual` with `expected` (any float type convertible to f64).
    pub fn compare(
        op: impl Into<String>,
        shape: impl Into<String>,
        check: &'static str,
        actual: &[f64],
        expected: &[f64],
        tolerance: f64,
    ) -> Self {
        let (max_abs, rel) = errors(actual, expected);
        Self {
            op: op.into(),
            shape: shape.into(),
            check,
            max_abs,
            rel,
            tolerance,
        }
    }

    /// CPU backward (`analytic`) vs finite differences (`numeric`).
    pub fn cpu(
        op: impl Into<String>,
        shape: impl Into<String>,
        analytic: &[f64],
        numeric: &[f64],
    ) -> Self {
        Self::compare(op, shape, "cpu-vs-fd", analytic, numeric, CPU_TOLERANCE)
    }

    /// GPU backward (`gpu`, f32) vs CPU backward (`cpu`, f64).
    pub fn gpu(op: impl Into<String>, shape: impl Into<String>, gpu: &[f32], cpu: &[f64]) -> Self {
        let gpu: Vec<f64> = gpu.iter().map(|&v| v as f64).collect();
        Self::compare(op, shape, "gpu-vs-cpu", &gpu, cpu, GPU_TOLERANCE)
    }
}

/// (max |a − b|, |a − b|₂ / |b|₂); NaN anywhere gives NaN, so a poisoned output fails.
pub fn errors(actual: &[f64], expected: &[f64]) -> (f64, f64) {
    if actual.len() != expected.len() {
        return (f64::NAN, f64::NAN);
    }
    let mut max_abs = 0.0f64;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (&a, &b) in actual.iter().zip(expected) {
        let d = a - b;
        if !d.is_finite() {
            return (f64::NAN, f64::NAN);
        }
        max_abs = max_abs.max(d.abs());
        num += d * d;
        den += b * b;
    }
    let rel = if den > 0.0 {
        (num / den).sqrt()
    } else {
        num.sqrt()
    };
    (max_abs, rel)
}

/// Central finite differences of a scalar function `f` at `x` with step `h`: the numeric
/// gradient, one entry per element of `x`.
pub fn finite_differences(f: impl Fn(&[f64]) -> f64, x: &[f64], h: f64) -> Vec<f64> {
    let mut x = x.to_vec();
    (0..x.len())
        .map(|i| {
            let x0 = x[i];
            x[i] = x0 + h;
            let plus = f(&x);
            x[i] = x0 - h;
            let minus = f(&x);
            x[i] = x0;
            (plus - minus) / (2.0 * h)
        })
        .collect()
}

/// A fixed random projection ⟨w, y⟩ turns a forward with many outputs into a scalar whose
/// gradient w.r.t. the outputs is `w`: the upstream gradient used by every check.
pub fn dot(w: &[f64], y: &[f64]) -> f64 {
    w.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// Prints rows as a table (the `i2uv gradcheck` output).
pub fn format_table(rows: &[GradCheckRow]) -> String {
    let mut s = format!(
        "{:<44} {:<28} {:<11} {:>10} {:>10} {:>8}  ok\n",
        "op", "shape", "check", "max abs", "rel", "tol"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<44} {:<28} {:<11} {:>10.2e} {:>10.2e} {:>8.0e}  {}\n",
            r.op,
            r.shape,
            r.check,
            r.max_abs,
            r.rel,
            r.tolerance,
            if r.passed() { "yes" } else { "NO" }
        ));
    }
    s
}
