//! The run's log: one JSON line per step or validation pass (`log.jsonl`), and its plot.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};

pub const LOG_FILE: &str = "log.jsonl";
pub const PLOT_FILE: &str = "loss.png";

/// One logged step.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct StepLog {
    pub step: u64,
    pub epoch: u64,
    pub lr: f32,
    /// The weighted total loss.
    pub loss: f32,
    /// Unweighted terms by name (`uv0`, `grad0`, `verts0`, ...).
    pub terms: BTreeMap<String, f32>,
    pub samples_per_s: f32,
}

/// One validation pass.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ValLog {
    pub step: u64,
    pub epoch: u64,
    pub samples: usize,
    pub pa_mpjpe_mm: f64,
    pub pa_mpvpe_mm: f64,
}

/// A line of `log.jsonl`.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum LogLine {
    Val { val: ValLog },
    Step(StepLog),
}

/// Reads `log.jsonl` (missing: empty).
pub fn read_log(path: &Path) -> Result<Vec<LogLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(path, e)),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| Error::format(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

pub fn write_log(path: &Path, lines: &[LogLine]) -> Result<()> {
    let mut text = String::new();
    for l in lines {
        let json = serde_json::to_string(l)
            .map_err(|e| Error::format(path, format!("cannot encode a log line: {e}")))?;
        text.push_str(&json);
        text.push('\n');
    }
    crate::io::write_atomic(path, text.as_bytes())
}

/// The loss curve (per step and smoothed) and the validation errors, as one PNG.
pub fn plot_log(path: &Path, lines: &[LogLine]) -> Result<()> {
    use crate::train::plot::{write_loss_plot, Series};
    let steps: Vec<(f64, f64)> = lines
        .iter()
        .filter_map(|l| match l {
            LogLine::Step(s) => Some((s.step as f64, s.loss as f64)),
            _ => None,
        })
        .collect();
    // An exponential moving average shows the trend under the per-batch noise.
    let mut smooth = Vec::with_capacity(steps.len());
    let mut avg = None;
    for &(x, y) in &steps {
        let a = avg.map_or(y, |a: f64| 0.98 * a + 0.02 * y);
        avg = Some(a);
        smooth.push((x, a));
    }
    let val = |pick: fn(&ValLog) -> f64| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| match l {
                LogLine::Val { val } => Some((val.step as f64, pick(val))),
                _ => None,
            })
            .filter(|(_, y)| y.is_finite())
            .collect()
    };
    let series = vec![
        Series {
            name: "train loss".into(),
            points: steps,
            color: [170, 190, 230],
        },
        Series {
            name: "train loss (EMA)".into(),
            points: smooth,
            color: [30, 70, 200],
        },
    ];
    let val_series = vec![
        Series {
            name: "val PA-MPJPE mm".into(),
            points: val(|v| v.pa_mpjpe_mm),
            color: [220, 60, 40],
        },
        Series {
            name: "val PA-MPVPE mm".into(),
            points: val(|v| v.pa_mpvpe_mm),
            color: [240, 160, 30],
        },
    ];
    write_loss_plot(path, "i2uv training", &series, &val_series)
}
