//! Loss curves as a PNG, with no plotting dependency: axes, grid, tick marks with numeric labels,
//! a legend and anti-aliased 2.5 px lines, text in a built-in 5 × 7 bitmap font (with descenders,
//! drawn at 2×).
//!
//! A figure is one or more [`Panel`]s stacked vertically (e.g. the training losses on a log
//! axis above the validation error in mm on a linear one), each with its own axes and legend.
//! [`write_loss_plot`] makes the usual loss + validation figure. Non-finite points, and points with y ≤ 0 on a log
//! axis, are left out (the line is broken there); an empty panel still gets its axes; a lone
//! point is drawn as a dot. Files are written atomically.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::error::Result;
use crate::hand::render::write_png;

/// One curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    /// (x, y), drawn in the given order.
    pub points: Vec<(f64, f64)>,
    pub color: [u8; 3],
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>, color: [u8; 3]) -> Self {
        Self {
            name: name.into(),
            points,
            color,
        }
    }
}

/// One set of axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Logarithmic y axis (decades); points with y ≤ 0 are left out.
    pub log_y: bool,
    pub series: Vec<Series>,
}

/// Distinct colours for series, in order (Tableau 10).
pub const PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// Figure width in pixels; each panel is [`PANEL_HEIGHT`] high, below a title bar.
pub const WIDTH: u32 = 1000;
pub const PANEL_HEIGHT: u32 = 420;
const TITLE_HEIGHT: u32 = 44;

/// Writes the training losses (top panel, against "step": a log y axis when every finite y is
/// positive, else linear) and, when `validation` is not empty, the validation errors below them
/// (linear axis, "error (mm)").
pub fn write_loss_plot(
    path: &Path,
    title: &str,
    losses: &[Series],
    validation: &[Series],
) -> Result<()> {
    let positive = losses
        .iter()
        .flat_map(|s| &s.points)
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .all(|p| p.1 > 0.0);
    let mut panels = vec![Panel {
        title: "training loss".into(),
        x_label: "step".into(),
        y_label: if positive { "loss (log)" } else { "loss" }.into(),
        log_y: positive,
        series: losses.to_vec(),
    }];
    if !validation.is_empty() {
        panels.push(Panel {
            title: "validation".into(),
            x_label: "step".into(),
            y_label: "error (mm)".into(),
            log_y: false,
            series: validation.to_vec(),
        });
    }
    write_plot(path, title, &panels)
}

/// Writes panels stacked vertically under `title`.
pub fn write_plot(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    write_png(path, &render_plot(title, panels))
}

/// The figure as an image: [`WIDTH`] × (title bar + panels · [`PANEL_HEIGHT`]).
pub fn render_plot(title: &str, panels: &[Panel]) -> RgbImage {
    let h = TITLE_HEIGHT + PANEL_HEIGHT * panels.len().max(1) as u32;
    let mut c = Canvas::new(WIDTH as usize, h as usize);
    let scale = 3;
    let tw = text_width(title, scale) as f64;
    c.text(
        ((WIDTH as f64 - tw) / 2.0).max(4.0) as i64,
        12,
        title,
        scale,
        TEXT,
    );
    let left = left_margin(panels);
    for (i, p) in panels.iter().enumerate() {
        draw_panel(
            &mut c,
            (TITLE_HEIGHT + i as u32 * PANEL_HEIGHT) as i64,
            left,
            p,
        );
    }
    c.image()
}

const TEXT: [u8; 3] = [30, 30, 30];
const AXIS: [u8; 3] = [70, 70, 70];
const GRID: [u8; 3] = [225, 225, 225];
const MINOR_GRID: [u8; 3] = [242, 242, 242];
/// Glyphs are drawn at this many pixels per font pixel.
const FONT: i64 = 2;

/// An axis: the data range (in transformed units for log), and how values map onto it.
struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
}

impl Axis {
    fn t(&self, v: f64) -> f64 {
        if self.log {
            v.log10()
        } else {
            v
        }
    }

    /// 0 … 1 along the axis.
    fn frac(&self, v: f64) -> f64 {
        (self.t(v) - self.lo) / (self.hi - self.lo)
    }

    fn from_values(values: impl Iterator<Item = f64>, log: bool) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values {
            let t = if log { v.log10() } else { v };
            lo = lo.min(t);
            hi = hi.max(t);
        }
        if !lo.is_finite() {
            return if log {
                Self {
                    lo: -1.0,
                    hi: 1.0,
                    log,
                }
            } else {
                Self {
                    lo: 0.0,
                    hi: 1.0,
                    log,
                }
            };
        }
        let span = hi - lo;
        let (lo, hi) = if span <= f64::EPSILON * lo.abs().max(hi.abs()).max(1e-300) {
            let d = if log { 0.5 } else { (lo.abs() * 0.1).max(1e-9) };
            let d = if lo == 0.0 && !log { 1.0 } else { d };
            (lo - d, hi + d)
        } else {
            (lo - 0.05 * span, hi + 0.05 * span)
        };
        Self { lo, hi, log }
    }

    /// (major ticks with labels, minor ticks) in data units, inside the range.
    fn ticks(&self, target: usize) -> (Vec<(f64, String)>, Vec<f64>) {
        if self.log {
            let (d0, d1) = (self.lo.floor() as i32, self.hi.ceil() as i32);
            let inside = |v: f64| {
                let t = v.log10();
                t >= self.lo - 1e-9 && t <= self.hi + 1e-9
            };
            let values = |mults: &[f64]| -> Vec<f64> {
                (d0..=d1)
                    .flat_map(|d| mults.iter().map(move |m| m * 10f64.powi(d)))
                    .filter(|&v| inside(v))
                    .collect()
            };
            let decades = values(&[1.0]);
            if (2..=3).contains(&decades.len()) {
                // A few decades: 1, 2 and 5 labelled.
                let major = values(&[1.0, 2.0, 5.0])
                    .into_iter()
                    .map(|v| (v, format_significant(v)))
                    .collect();
                return (major, values(&[3.0, 4.0, 6.0, 7.0, 8.0, 9.0]));
            }
            if decades.len() >= 4 {
                // Many decades: every k-th labelled, minor ticks only when all are.
                let k = decades.len().div_ceil(target).max(1);
                let major = decades
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| i % k == 0)
                    .map(|(_, &v)| (v, format_significant(v)))
                    .collect();
                let minor = if k == 1 {
                    values(&[2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
                } else {
                    Vec::new()
                };
                return (major, minor);
            }
            for mults in [
                &[1.0, 2.0, 5.0][..],
                &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
            ] {
                let ticks = values(mults);
                if ticks.len() >= 3 {
                    let major = ticks.iter().map(|&v| (v, format_significant(v))).collect();
                    return (major, Vec::new());
                }
            }
            // A narrow range with few round values: linear ticks on the values.
            let lin = Axis {
                lo: 10f64.powf(self.lo),
                hi: 10f64.powf(self.hi),
                log: false,
            };
            return lin.ticks(target);
        }
        let step = nice_step((self.hi - self.lo) / target as f64);
        let decimals = (-step.log10().floor()).max(0.0) as usize;
        let mut major = Vec::new();
        let first = (self.lo / step).ceil() as i64;
        let last = (self.hi / step).floor() as i64;
        for k in first..=last {
            let v = k as f64 * step;
            major.push((v, format_linear(v, step, decimals)));
        }
        (major, Vec::new())
    }
}

/// The 1–2–5 step nearest above `raw`.
fn nice_step(raw: f64) -> f64 {
    if !(raw > 0.0 && raw.is_finite()) {
        return 1.0;
    }
    let e = 10f64.powf(raw.log10().floor());
    let m = raw / e;
    let n = if m <= 1.0 {
        1.0
    } else if m <= 2.0 {
        2.0
    } else if m <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * e
}

fn format_linear(v: f64, step: f64, decimals: usize) -> String {
    let a = v.abs();
    if a < step * 1e-6 {
        return "0".into();
    }
    if a >= 1e6 || step < 1e-4 {
        return format_significant(v);
    }
    format!("{v:.decimals$}")
}

/// Up to 3 significant digits, exponent notation outside [1e-3, 1e5).
fn format_significant(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.')
        } else {
            m
        };
        return format!("{m}e{e}");
    }
    let digits = (2 - a.log10().floor() as i64).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A panel's axes and ticks: (x axis, y axis, y major, y minor, x major).
type Ticks = Vec<(f64, String)>;

fn panel_axes(panel: &Panel) -> (Axis, Axis, Ticks, Vec<f64>, Ticks) {
    let log = panel.log_y;
    let pts = || {
        panel
            .series
            .iter()
            .flat_map(|s| s.points.iter().filter(|p| usable(p, log)))
    };
    let xa = Axis::from_values(pts().map(|p| p.0), false);
    let ya = Axis::from_values(pts().map(|p| p.1), log);
    let (yt, ymt) = ya.ticks(6);
    let (xt, _) = xa.ticks(8);
    (xa, ya, yt, ymt, xt)
}

fn usable(p: &(f64, f64), log: bool) -> bool {
    p.0.is_finite() && p.1.is_finite() && (!log || p.1 > 0.0)
}

/// The plot area's left edge: room for the y label and the widest y tick label of any panel,
/// so that stacked panels share their x extent.
fn left_margin(panels: &[Panel]) -> i64 {
    let label_w = panels
        .iter()
        .flat_map(|p| panel_axes(p).2)
        .map(|(_, s)| text_width(&s, FONT))
        .max()
        .unwrap_or(0);
    12 + 7 * FONT + 12 + label_w + 10
}

fn draw_panel(c: &mut Canvas, top: i64, left: i64, panel: &Panel) {
    let log = panel.log_y;
    let usable = |p: &&(f64, f64)| usable(p, log);
    let pts = || {
        panel
            .series
            .iter()
            .flat_map(|s| s.points.iter().filter(usable))
    };
    let (xa, ya, yt, ymt, xt) = panel_axes(panel);
    let glyph_h = 7 * FONT;
    let right = WIDTH as i64 - 24;
    let ptop = top + if panel.title.is_empty() { 16 } else { 40 };
    let pbot = top + PANEL_HEIGHT as i64 - 58;
    if !panel.title.is_empty() {
        let tw = text_width(&panel.title, FONT);
        c.text((left + right - tw) / 2, top + 12, &panel.title, FONT, TEXT);
    }
    let px = |x: f64| left as f64 + xa.frac(x) * (right - left) as f64;
    let py = |y: f64| pbot as f64 - ya.frac(y) * (pbot - ptop) as f64;
    // Grid.
    for &v in &ymt {
        c.hline(left, right, py(v).round() as i64, MINOR_GRID);
    }
    for (v, _) in &yt {
        c.hline(left, right, py(*v).round() as i64, GRID);
    }
    for (v, _) in &xt {
        c.vline(px(*v).round() as i64, ptop, pbot, GRID);
    }
    // Curves, clipped to the plot area.
    let clip = (left as f64, ptop as f64, right as f64, pbot as f64);
    for s in &panel.series {
        let mut cov = Coverage::new(clip);
        let mut run: Vec<(f64, f64)> = Vec::new();
        // Sparse series (validation every so often) get a dot at each point.
        let sparse = s.points.iter().filter(usable).count() <= 60;
        let flush = |run: &mut Vec<(f64, f64)>, cov: &mut Coverage| {
            if run.len() == 1 || sparse {
                for &p in run.iter() {
                    cov.disc(p, 3.0);
                }
            }
            for w in run.windows(2) {
                cov.segment(w[0], w[1], 1.25);
            }
            run.clear();
        };
        for p in &s.points {
            if usable(&p) {
                run.push((px(p.0), py(p.1)));
            } else {
                flush(&mut run, &mut cov);
            }
        }
        flush(&mut run, &mut cov);
        cov.paint(c, s.color);
    }
    // Axes box, ticks and labels.
    c.hline(left, right, ptop, AXIS);
    c.hline(left, right, pbot, AXIS);
    c.vline(left, ptop, pbot, AXIS);
    c.vline(right, ptop, pbot, AXIS);
    for &v in &ymt {
        let y = py(v).round() as i64;
        c.hline(left - 3, left, y, AXIS);
    }
    for (v, s) in &yt {
        let y = py(*v).round() as i64;
        c.hline(left - 6, left, y, AXIS);
        c.hline(left - 6, left, y + 1, AXIS);
        c.text(
            left - 10 - text_width(s, FONT),
            y - glyph_h / 2,
            s,
            FONT,
            TEXT,
        );
    }
    for (v, s) in &xt {
        let x = px(*v).round() as i64;
        c.vline(x, pbot, pbot + 6, AXIS);
        c.vline(x + 1, pbot, pbot + 6, AXIS);
        let w = text_width(s, FONT);
        let tx = (x - w / 2).clamp(0, WIDTH as i64 - w);
        c.text(tx, pbot + 10, s, FONT, TEXT);
    }
    let xw = text_width(&panel.x_label, FONT);
    c.text(
        (left + right - xw) / 2,
        pbot + 32,
        &panel.x_label,
        FONT,
        TEXT,
    );
    let yw = text_width(&panel.y_label, FONT);
    c.text_up(12, (ptop + pbot + yw) / 2, &panel.y_label, FONT, TEXT);
    if pts().next().is_none() {
        let msg = "no data";
        let w = text_width(msg, FONT);
        c.text(
            (left + right - w) / 2,
            (ptop + pbot) / 2 - glyph_h / 2,
            msg,
            FONT,
            AXIS,
        );
    }
    // Legend, top right inside the plot.
    let named: Vec<&Series> = panel.series.iter().filter(|s| !s.name.is_empty()).collect();
    if !named.is_empty() {
        let row = glyph_h + 8;
        let name_w = named
            .iter()
            .map(|s| text_width(&s.name, FONT))
            .max()
            .unwrap_or(0);
        let (bw, bh) = (12 + 28 + 8 + name_w + 12, 8 + row * named.len() as i64);
        let (bx, by) = (right - 10 - bw, ptop + 10);
        c.fill_rect(bx, by, bx + bw, by + bh, [255, 255, 255], 0.88);
        c.hline(bx, bx + bw, by, [190, 190, 190]);
        c.hline(bx, bx + bw, by + bh, [190, 190, 190]);
        c.vline(bx, by, by + bh, [190, 190, 190]);
        c.vline(bx + bw, by, by + bh, [190, 190, 190]);
        for (i, s) in named.iter().enumerate() {
            let y = by + 8 + i as i64 * row;
            let mid = (y + glyph_h / 2) as f64;
            let mut cov = Coverage::new((0.0, 0.0, WIDTH as f64, c.h as f64));
            cov.segment((bx as f64 + 12.0, mid), (bx as f64 + 40.0, mid), 1.5);
            cov.paint(c, s.color);
            c.text(bx + 48, y, &s.name, FONT, TEXT);
        }
    }
}

/// Anti-aliased coverage of one curve: the maximum over its segments, so joints are not
/// painted twice.
struct Coverage {
    clip: (f64, f64, f64, f64),
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
    cov: Vec<f32>,
}

impl Coverage {
    fn new(clip: (f64, f64, f64, f64)) -> Self {
        let (x0, y0) = (clip.0.floor() as i64, clip.1.floor() as i64);
        let w = (clip.2.ceil() as i64 - x0 + 1).max(1) as usize;
        let h = (clip.3.ceil() as i64 - y0 + 1).max(1) as usize;
        Self {
            clip,
            x0,
            y0,
            w,
            h,
            cov: vec![0.0; w * h],
        }
    }

    /// A capsule of half-width `hw` around the segment a–b (pixel centres at +0.5).
    fn segment(&mut self, a: (f64, f64), b: (f64, f64), hw: f64) {
        let r = hw + 1.0;
        let xs = (a.0.min(b.0) - r).max(self.clip.0).floor() as i64;
        let xe = (a.0.max(b.0) + r).min(self.clip.2).ceil() as i64;
        let ys = (a.1.min(b.1) - r).max(self.clip.1).floor() as i64;
        let ye = (a.1.max(b.1) + r).min(self.clip.3).ceil() as i64;
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in ys..ye {
            for x in xs..xe {
                let (qx, qy) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 {
                    (((qx - a.0) * dx + (qy - a.1) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let d = (qx - a.0 - t * dx).hypot(qy - a.1 - t * dy);
                self.add(x, y, (hw + 0.5 - d).clamp(0.0, 1.0) as f32);
            }
        }
    }

    fn disc(&mut self, c: (f64, f64), r: f64) {
        self.segment(c, c, r);
    }

    fn add(&mut self, x: i64, y: i64, v: f32) {
        if v <= 0.0 {
            return;
        }
        let (i, j) = (x - self.x0, y - self.y0);
        if i >= 0 && j >= 0 && (i as usize) < self.w && (j as usize) < self.h {
            let at = j as usize * self.w + i as usize;
            self.cov[at] = self.cov[at].max(v);
        }
    }

    fn paint(&self, c: &mut Canvas, color: [u8; 3]) {
        for j in 0..self.h {
            for i in 0..self.w {
                let v = self.cov[j * self.w + i];
                if v > 0.0 {
                    c.blend(self.x0 + i as i64, self.y0 + j as i64, color, v);
                }
            }
        }
    }
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<[f32; 3]>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            px: vec![[255.0; 3]; w * h],
        }
    }

    fn blend(&mut self, x: i64, y: i64, color: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h {
            return;
        }
        let p = &mut self.px[y as usize * self.w + x as usize];
        for k in 0..3 {
            p[k] += (color[k] as f32 - p[k]) * alpha;
        }
    }

    fn hline(&mut self, x0: i64, x1: i64, y: i64, color: [u8; 3]) {
        for x in x0..=x1 {
            self.blend(x, y, color, 1.0);
        }
    }

    fn vline(&mut self, x: i64, y0: i64, y1: i64, color: [u8; 3]) {
        for y in y0..=y1 {
            self.blend(x, y, color, 1.0);
        }
    }

    fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: [u8; 3], alpha: f32) {
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.blend(x, y, color, alpha);
            }
        }
    }

    /// Text with its top-left corner at (x, y), `scale` pixels per font pixel.
    fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, color: [u8; 3]) {
        self.glyphs(s, scale, color, |gx, gy| (x + gx, y + gy));
    }

    /// Text running upwards, starting at (x, y) (its baseline to the right).
    fn text_up(&mut self, x: i64, y: i64, s: &str, scale: i64, color: [u8; 3]) {
        self.glyphs(s, scale, color, |gx, gy| (x + gy, y - gx));
    }

    /// Paints the pixels of `s` laid out left to right, mapped through `to`.
    fn glyphs(&mut self, s: &str, scale: i64, color: [u8; 3], to: impl Fn(i64, i64) -> (i64, i64)) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let ox = k as i64 * 6 * scale;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                let (px, py) = to(ox + col * scale + dx, row as i64 * scale + dy);
                                self.blend(px, py, color, 1.0);
                            }
                        }
                    }
                }
            }
        }
    }

    fn image(&self) -> RgbImage {
        let mut img = RgbImage::new(self.w as u32, self.h as u32);
        for (i, p) in self.px.iter().enumerate() {
            let q = [
                p[0].round().clamp(0.0, 255.0) as u8,
                p[1].round().clamp(0.0, 255.0) as u8,
                p[2].round().clamp(0.0, 255.0) as u8,
            ];
            img.put_pixel((i % self.w) as u32, (i / self.w) as u32, Rgb(q));
        }
        img
    }
}

/// Width in pixels of `s` at `scale` (6 font pixels per character, the last gap dropped).
fn text_width(s: &str, scale: i64) -> i64 {
    let n = s.chars().count() as i64;
    if n == 0 {
        0
    } else {
        (6 * n - 1) * scale
    }
}

/// The glyph of `c`: a 5 × 7 body and two descender rows (used by g, j, p, q, y and the comma),
/// bit 4 the leftmost column. Unknown characters are a box.
pub fn glyph(c: char) -> [u8; 9] {
    match c {
        'g' => return [0x00, 0x00, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        'j' => return [0x02, 0x00, 0x06, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'p' => return [0x00, 0x00, 0x1E, 0x11, 0x11, 0x11, 0x1E, 0x10, 0x10],
        'q' => return [0x00, 0x00, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x01],
        'y' => return [0x00, 0x00, 0x11, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        ',' => return [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C, 0x04, 0x08],
        _ => {}
    }
    let r: [u8; 7] = match c {
        ' ' => [0; 7],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        'a' => [0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E],
        'c' => [0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E],
        'd' => [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F],
        'e' => [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'f' => [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E],
        'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E],
        't' => [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06],
        'u' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D],
        'v' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'w' => [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A],
        'x' => [0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11],
        'z' => [0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '[' => [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E],
        ']' => [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '*' => [0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00],
        '\'' => [0x0C, 0x04, 0x08, 0x00, 0x00, 0x00, 0x00],
        '^' => [0x04, 0x0A, 0x11, 0x00, 0x00, 0x00, 0x00],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        '!' => [0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x04],
        '?' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04],
        '|' => [0x04; 7],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    };
    [r[0], r[1], r[2], r[3], r[4], r[5], r[6], 0, 0]
}
