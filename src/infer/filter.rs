//! The One-Euro filter (Casiez et al., CHI 2012) for joints and vertices of a video stream: a
//! first-order low-pass whose cut-off rises with the speed, so slow motion is smoothed (no
//! jitter) and fast motion follows with little lag.

/// One-Euro parameters: `min_cutoff` (Hz), `beta` (speed coefficient), `d_cutoff` (Hz, for the
/// derivative).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OneEuroParams {
    pub min_cutoff: f64,
    pub beta: f64,
    pub d_cutoff: f64,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        Self {
            min_cutoff: 1.0,
            beta: 0.007,
            d_cutoff: 1.0,
        }
    }
}

fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff);
    1.0 / (1.0 + tau / dt)
}

/// A One-Euro filter over a fixed number of values (e.g. 21 × 3 joint coordinates).
#[derive(Clone, Debug)]
pub struct OneEuro {
    pub params: OneEuroParams,
    x: Vec<f64>,
    dx: Vec<f64>,
    last_t: Option<f64>,
}

impl OneEuro {
    pub fn new(params: OneEuroParams) -> Self {
        Self {
            params,
            x: Vec::new(),
            dx: Vec::new(),
            last_t: None,
        }
    }

    /// Forgets the history (a new track).
    pub fn reset(&mut self) {
        self.last_t = None;
    }

    /// Filters `values` observed at time `t` (seconds, increasing) in place.
    pub fn filter(&mut self, t: f64, values: &mut [f32]) {
        let dt = match self.last_t {
            Some(prev) if t > prev && self.x.len() == values.len() => t - prev,
            _ => {
                self.x = values.iter().map(|&v| v as f64).collect();
                self.dx = vec![0.0; values.len()];
                self.last_t = Some(t);
                return;
            }
        };
        self.last_t = Some(t);
        let ad = alpha(self.params.d_cutoff, dt);
        for (i, v) in values.iter_mut().enumerate() {
            let raw = *v as f64;
            let d = (raw - self.x[i]) / dt;
            self.dx[i] += ad * (d - self.dx[i]);
            let cutoff = self.params.min_cutoff + self.params.beta * self.dx[i].abs();
            let a = alpha(cutoff, dt);
            self.x[i] += a * (raw - self.x[i]);
            *v = self.x[i] as f32;
        }
    }

    /// Filters points in place.
    pub fn filter_points(&mut self, t: f64, points: &mut [[f32; 3]]) {
        let flat: &mut [f32] = bytemuck::cast_slice_mut(points);
        self.filter(t, flat);
    }
}
