//! 2D joints on real photos against an outside reference: MediaPipe Hands' landmarks, written by
//! `python/mediapipe_landmarks.py` (docs/validation.md, "Real photos").
//!
//! - [`LandmarkFile`]: the reference file, checked on load (21 finite landmarks per hand, a box
//!   that is the landmarks' bounding box and not empty).
//! - [`TrainingFraming`]: how the synthetic training crops frame a hand, measured on the scene
//!   sampler itself. The training crop is placed around the projected *mesh* (the whole hand
//!   surface, larger side ≈ 3/4 of the crop), but a landmark box spans only the joints, which lie
//!   inside the surface. So the crop for a landmark box is sized by the mean ratio of the *joint*
//!   box to the crop in training, and placed where the joint box sits in a training crop on
//!   average. The same measurement gives the constant predictor: the mean crop-normalised joints.
//! - [`score_2d`]: errors in hand-box diagonals (the diagonal of the reference's box) and
//!   PCK@[`PCK_THRESHOLD`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hand::{CropBox, Side};
use crate::infer::preprocess::{self, HandBox};
use crate::infer::{Frame, HandReconstructor};
use crate::synth::assets::Assets;
use crate::synth::scene::Scene;
use crate::synth::SynthConfig;

/// The `format` value of a landmark file.
pub const FORMAT: &str = "i2uv-landmarks";
pub const JOINTS: usize = 21;
/// PCK threshold in hand-box diagonals.
pub const PCK_THRESHOLD: f64 = 0.2;
/// How far (pixels) a file's box may lie from the landmarks' bounding box (the writer rounds to
/// 0.01 px).
const BOX_TOLERANCE: f64 = 0.02;
/// Scene samples behind [`TrainingFraming::generic`].
pub const FRAMING_SAMPLES: usize = 1000;

/// A landmark file: photos and, per photo, the hands the reference found.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LandmarkFile {
    pub format: String,
    #[serde(default)]
    pub source: String,
    pub images: Vec<PhotoLandmarks>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PhotoLandmarks {
    /// File name, relative to the photos folder.
    pub image: String,
    pub width: u32,
    pub height: u32,
    pub hands: Vec<ReferenceHand>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReferenceHand {
    /// The real side (the writer corrects MediaPipe's mirrored label).
    pub side: Side,
    #[serde(default)]
    pub score: f64,
    /// `[x, y, w, h]` in pixels: the landmarks' bounding box.
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    /// 21 points in image pixels (centres at integers), FreiHAND order.
    pub landmarks: Vec<[f64; 2]>,
}

impl ReferenceHand {
    pub fn hand_box(&self) -> HandBox {
        let [x, y, w, h] = self.bbox;
        HandBox { x, y, w, h }
    }

    /// The box's diagonal in pixels: the unit of the errors.
    pub fn diagonal(&self) -> f64 {
        self.bbox[2].hypot(self.bbox[3])
    }
}

/// The bounding box of `points`.
pub fn bounding_box(points: &[[f64; 2]]) -> HandBox {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    HandBox {
        x: lo[0],
        y: lo[1],
        w: hi[0] - lo[0],
        h: hi[1] - lo[1],
    }
}

impl LandmarkFile {
    /// Reads and checks `path`; every error names the file and, where it applies, the photo and
    /// the hand.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses and checks `text` (`path` only names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let file: Self = serde_json::from_str(text)
            .map_err(|e| Error::format(path, format!("not a landmark file: {e}")))?;
        file.check(path)?;
        Ok(file)
    }

    fn check(&self, path: &Path) -> Result<()> {
        if self.format != FORMAT {
            return Err(Error::format(
                path,
                format!("format '{}', expected '{FORMAT}'", self.format),
            ));
        }
        for photo in &self.images {
            if photo.image.is_empty() || photo.width == 0 || photo.height == 0 {
                return Err(Error::format(
                    path,
                    format!(
                        "photo '{}' of {}×{} pixels: a name and a size are needed",
                        photo.image, photo.width, photo.height
                    ),
                ));
            }
            for (k, hand) in photo.hands.iter().enumerate() {
                let fail =
                    |m: String| Error::format(path, format!("{} hand {k}: {m}", photo.image));
                if hand.landmarks.len() != JOINTS {
                    return Err(fail(format!(
                        "{} landmarks, expected {JOINTS}",
                        hand.landmarks.len()
                    )));
                }
                if hand.landmarks.iter().flatten().any(|v| !v.is_finite())
                    || hand.bbox.iter().any(|v| !v.is_finite())
                {
                    return Err(fail("a landmark or the box is not a finite number".into()));
                }
                let b = bounding_box(&hand.landmarks);
                let want = [b.x, b.y, b.w, b.h];
                if want
                    .iter()
                    .zip(&hand.bbox)
                    .any(|(a, b)| (a - b).abs() > BOX_TOLERANCE)
                {
                    return Err(fail(format!(
                        "box {:?} is not the landmarks' bounding box {want:?}",
                        hand.bbox
                    )));
                }
                if hand.diagonal() <= 0.0 {
                    return Err(fail("the landmarks' box is empty".into()));
                }
            }
        }
        Ok(())
    }

    pub fn hand_count(&self) -> usize {
        self.images.iter().map(|p| p.hands.len()).sum()
    }
}

/// 2D joint errors of one hand or a set of hands.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Score2d {
    /// Mean joint distance in hand-box diagonals.
    pub mean_error: f64,
    /// Share of joints within [`PCK_THRESHOLD`] diagonals (`d <= t`).
    pub pck: f64,
    /// Per joint (FreiHAND order), in diagonals; over several hands the mean per joint.
    pub joint_errors: Vec<f64>,
    pub hands: usize,
}

/// `pred` against `reference` (same length, pixels), in units of `diagonal` pixels.
pub fn score_2d(pred: &[[f64; 2]], reference: &[[f64; 2]], diagonal: f64) -> Result<Score2d> {
    if pred.len() != reference.len() || pred.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "2D score of {} predicted against {} reference joints",
            pred.len(),
            reference.len()
        )));
    }
    if !(diagonal > 0.0 && diagonal.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "2D score in units of a diagonal of {diagonal} pixels"
        )));
    }
    let joint_errors: Vec<f64> = pred
        .iter()
        .zip(reference)
        .map(|(p, r)| (p[0] - r[0]).hypot(p[1] - r[1]) / diagonal)
        .collect();
    let n = joint_errors.len() as f64;
    Ok(Score2d {
        mean_error: joint_errors.iter().sum::<f64>() / n,
        pck: joint_errors.iter().filter(|&&e| e <= PCK_THRESHOLD).count() as f64 / n,
        joint_errors,
        hands: 1,
    })
}

/// The scores of several hands pooled: every joint of every hand weighs the same.
pub fn pool(scores: &[Score2d]) -> Result<Score2d> {
    let first = scores
        .first()
        .ok_or_else(|| Error::InvalidArgument("pooling the scores of no hand".into()))?;
    let joints = first.joint_errors.len();
    if scores.iter().any(|s| s.joint_errors.len() != joints) {
        return Err(Error::InvalidArgument(
            "pooling scores of different joint counts".into(),
        ));
    }
    let hands: usize = scores.iter().map(|s| s.hands).sum();
    let w = |s: &Score2d| s.hands as f64 / hands as f64;
    let joint_errors = (0..joints)
        .map(|j| scores.iter().map(|s| w(s) * s.joint_errors[j]).sum())
        .collect();
    Ok(Score2d {
        mean_error: scores.iter().map(|s| w(s) * s.mean_error).sum(),
        pck: scores.iter().map(|s| w(s) * s.pck).sum(),
        joint_errors,
        hands,
    })
}

/// How the synthetic training crops frame a hand, in crop-normalised coordinates (x = column / S,
/// docs/conventions.md §3.2) of the right-hand frame the network sees (left samples mirrored).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrainingFraming {
    /// Network input size S (the mirror is x ↦ (S − 1)/S − x).
    pub size: usize,
    pub samples: usize,
    /// Mean over samples of the joints' box larger side over the crop side.
    pub joint_ratio: f64,
    /// Mean centre of the joints' box.
    pub box_centre: [f64; 2],
    /// Mean of each joint: the constant predictor.
    pub mean_joints: Vec<[f64; 2]>,
}

impl TrainingFraming {
    /// From the crop-normalised joints of training samples (each already in the right-hand
    /// frame).
    pub fn from_samples(size: usize, samples: &[Vec<[f64; 2]>]) -> Result<Self> {
        if samples.is_empty() || samples.iter().any(|s| s.len() != JOINTS) {
            return Err(Error::InvalidArgument(format!(
                "training framing needs samples of {JOINTS} joints"
            )));
        }
        let n = samples.len() as f64;
        let (mut ratio, mut centre) = (0.0, [0.0; 2]);
        let mut mean_joints = vec![[0.0; 2]; JOINTS];
        for s in samples {
            let b = bounding_box(s);
            ratio += b.w.max(b.h) / n;
            centre[0] += (b.x + 0.5 * b.w) / n;
            centre[1] += (b.y + 0.5 * b.h) / n;
            for (m, p) in mean_joints.iter_mut().zip(s) {
                m[0] += p[0] / n;
                m[1] += p[1] / n;
            }
        }
        if !(ratio > 0.0 && ratio.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "training joints span {ratio} crops"
            )));
        }
        Ok(Self {
            size,
            samples: samples.len(),
            joint_ratio: ratio,
            box_centre: centre,
            mean_joints,
        })
    }

    /// Measured on `samples` scenes of the synthetic generator (seed `seed`, crop size `size`,
    /// both sides, as `i2uv synth` draws them); scene sampling only, nothing is rendered.
    pub fn measure(assets: &Assets, seed: u64, size: usize, samples: usize) -> Result<Self> {
        let config = SynthConfig::new(seed, size);
        config.validate()?;
        let s = size as f64;
        let mirror = (s - 1.0) / s;
        let mut joints = Vec::with_capacity(samples);
        for index in 0..samples as u64 {
            let scene = Scene::sample(assets, &config, None, index)?;
            let side = scene.side;
            joints.push(
                scene
                    .joints
                    .iter()
                    .map(|&j| {
                        let p = scene.project(j);
                        let x = p[0] / s;
                        match side {
                            Side::Right => [x, p[1] / s],
                            Side::Left => [mirror - x, p[1] / s],
                        }
                    })
                    .collect(),
            );
        }
        Self::from_samples(size, &joints)
    }

    /// [`TrainingFraming::measure`] on [`FRAMING_SAMPLES`] scenes of seed 0 of the template of
    /// `assets`.
    pub fn generic(assets: &Assets, size: usize) -> Result<Self> {
        Self::measure(assets, 0, size, FRAMING_SAMPLES)
    }

    /// Crop-normalised x of the right-hand frame → the crop's own (unmirrored) x for `side`.
    fn unmirror(&self, x: f64, side: Side) -> f64 {
        match side {
            Side::Right => x,
            Side::Left => (self.size as f64 - 1.0) / self.size as f64 - x,
        }
    }

    /// The square crop that frames the joints' box `b` of a `side` hand as training crops frame
    /// theirs: side = larger box side / `joint_ratio`, the box centre at `box_centre`.
    pub fn crop(&self, b: &HandBox, side: Side) -> Result<CropBox> {
        let extent = b.w.max(b.h);
        if !(extent > 0.0 && extent.is_finite() && b.x.is_finite() && b.y.is_finite()) {
            return Err(Error::InvalidArgument(format!("hand box {b:?} is empty")));
        }
        let size = extent / self.joint_ratio;
        let cx = self.unmirror(self.box_centre[0], side);
        Ok(CropBox {
            x0: b.x + 0.5 * b.w - cx * size,
            y0: b.y + 0.5 * b.h - self.box_centre[1] * size,
            size,
        })
    }

    /// The constant predictor's joints for a `side` hand read from `crop`, in photo pixels.
    pub fn constant_joints(&self, crop: &CropBox, side: Side) -> Vec<[f64; 2]> {
        self.mean_joints
            .iter()
            .map(|p| {
                [
                    crop.x0 + self.unmirror(p[0], side) * crop.size,
                    crop.y0 + p[1] * crop.size,
                ]
            })
            .collect()
    }
}

/// One hand of a photo: where it was read from and both predictors' scores.
#[derive(Clone, Debug, Serialize)]
pub struct HandResult {
    pub image: String,
    /// The hand's index in the photo's list.
    pub hand: usize,
    pub side: Side,
    pub score: f64,
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    pub diagonal: f64,
    pub crop: CropBox,
    /// Our joints and the constant predictor's, photo pixels.
    pub joints2d: Vec<[f64; 2]>,
    pub constant2d: Vec<[f64; 2]>,
    /// Our fine mesh's vertices, photo pixels: for pictures, not written to the report.
    #[serde(skip)]
    pub fine2d: Vec<[f64; 2]>,
    pub ours: Score2d,
    pub constant: Score2d,
}

/// Every hand of a landmark file, and the pooled scores.
#[derive(Clone, Debug, Serialize)]
pub struct PhotoReport {
    pub landmarks_source: String,
    pub photos: usize,
    pub framing: TrainingFraming,
    pub hands: Vec<HandResult>,
    pub ours: Score2d,
    pub constant: Score2d,
}

/// Runs `rec` on every hand of `file`, photos read from `dir`: each hand cropped from its
/// landmark box by `framing` (left hands mirrored by the reconstructor), our 2D joints and the
/// constant predictor's scored against the landmarks. `progress(1)` after each photo.
pub fn evaluate(
    rec: &mut HandReconstructor,
    file: &LandmarkFile,
    dir: &Path,
    framing: &TrainingFraming,
    mut progress: impl FnMut(usize),
) -> Result<PhotoReport> {
    if framing.size != rec.input_size() {
        return Err(Error::InvalidArgument(format!(
            "training framing measured at S = {}, the network takes {}",
            framing.size,
            rec.input_size()
        )));
    }
    let mut hands = Vec::new();
    for photo in &file.images {
        if photo.hands.is_empty() {
            progress(1);
            continue;
        }
        let path = dir.join(&photo.image);
        let image = preprocess::load_image(&path)?;
        if (image.width(), image.height()) != (photo.width, photo.height) {
            return Err(Error::format(
                &path,
                format!(
                    "{}×{} pixels, but the landmarks were found on {}×{}",
                    image.width(),
                    image.height(),
                    photo.width,
                    photo.height
                ),
            ));
        }
        let frames = photo
            .hands
            .iter()
            .map(|h| {
                Ok(Frame {
                    image: &image,
                    crop: framing.crop(&h.hand_box(), h.side)?,
                    side: h.side,
                    camera: None,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let ours = rec.reconstruct(&frames)?;
        for (k, ((h, frame), out)) in photo.hands.iter().zip(&frames).zip(ours).enumerate() {
            let joints2d: Vec<[f64; 2]> = out
                .joints2d
                .iter()
                .map(|p| [p[0] as f64, p[1] as f64])
                .collect();
            let constant2d = framing.constant_joints(&frame.crop, h.side);
            let diagonal = h.diagonal();
            hands.push(HandResult {
                image: photo.image.clone(),
                hand: k,
                side: h.side,
                score: h.score,
                bbox: h.bbox,
                diagonal,
                crop: frame.crop,
                ours: score_2d(&joints2d, &h.landmarks, diagonal)?,
                constant: score_2d(&constant2d, &h.landmarks, diagonal)?,
                joints2d,
                constant2d,
                fine2d: crate::infer::export::photo_pixels(&out.uv_fine, &out.crop),
            });
        }
        progress(1);
    }
    if hands.is_empty() {
        return Err(Error::InvalidArgument(
            "the landmark file has no hand to evaluate".into(),
        ));
    }
    let pooled = |f: fn(&HandResult) -> &Score2d| {
        pool(&hands.iter().map(|h| f(h).clone()).collect::<Vec<_>>())
    };
    Ok(PhotoReport {
        landmarks_source: file.source.clone(),
        photos: file.images.len(),
        framing: framing.clone(),
        ours: pooled(|h| &h.ours)?,
        constant: pooled(|h| &h.constant)?,
        hands,
    })
}

impl PhotoReport {
    /// The report as a text table: one row per hand, then all hands.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{} hands in {} photos; errors in hand-box diagonals, PCK@{PCK_THRESHOLD}\n\
             {:<32} {:>5} {:>8} {:>10} {:>8} {:>10} {:>8}\n",
            self.hands.len(),
            self.photos,
            "photo / hand",
            "side",
            "diag px",
            "ours err",
            "ours PCK",
            "const err",
            "const PCK"
        );
        let row = |name: String, side: &str, diag: String, o: &Score2d, c: &Score2d| {
            format!(
                "{name:<32} {side:>5} {diag:>8} {:>10.3} {:>8.3} {:>10.3} {:>8.3}\n",
                o.mean_error, o.pck, c.mean_error, c.pck
            )
        };
        for h in &self.hands {
            let side = match h.side {
                Side::Right => "right",
                Side::Left => "left",
            };
            out += &row(
                format!("{} #{}", h.image, h.hand),
                side,
                format!("{:.1}", h.diagonal),
                &h.ours,
                &h.constant,
            );
        }
        out += &row(
            "all hands".into(),
            "",
            String::new(),
            &self.ours,
            &self.constant,
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn scores_on_hand_made_numbers() {
        // Box 30 × 40: diagonal 50. Errors 0, 5, 10, 15 px = 0, 0.1, 0.2, 0.3 diagonals.
        let r = [[0.0, 0.0], [30.0, 40.0], [10.0, 10.0], [20.0, 5.0]];
        let p = [[0.0, 0.0], [33.0, 44.0], [10.0, 20.0], [11.0, 17.0]];
        let s = score_2d(&p, &r, 50.0).unwrap();
        assert!(close(s.mean_error, 0.15), "{s:?}");
        // 0.2 itself counts (d <= t).
        assert!(close(s.pck, 0.75), "{s:?}");
        assert!(close(s.joint_errors[3], 0.3));
        let same = score_2d(&r, &r, 50.0).unwrap();
        assert_eq!((same.mean_error, same.pck), (0.0, 1.0));

        let pooled = pool(&[s.clone(), same]).unwrap();
        assert_eq!(pooled.hands, 2);
        assert!(close(pooled.mean_error, 0.075) && close(pooled.pck, 0.875));
        assert!(close(pooled.joint_errors[3], 0.15));

        assert!(score_2d(&p[..3], &r, 50.0).is_err());
        assert!(score_2d(&p, &r, 0.0).is_err());
        assert!(pool(&[]).is_err());
    }

    #[test]
    fn framing_places_crops_and_mirrors_left_hands() {
        // Two samples: every joint at (0.4, 0.5) but one pair spanning 0.6 wide, 0.3 high.
        let mut a = vec![[0.4, 0.5]; JOINTS];
        a[1] = [0.1, 0.5];
        a[2] = [0.7, 0.8];
        let mut b = vec![[0.4, 0.5]; JOINTS];
        b[3] = [0.4, 0.2];
        b[4] = [0.4, 0.8];
        let f = TrainingFraming::from_samples(4, &[a, b]).unwrap();
        assert!(close(f.joint_ratio, 0.6));
        // Box centres (0.4, 0.65) and (0.4, 0.5).
        assert!(close(f.box_centre[0], 0.4) && close(f.box_centre[1], 0.575));
        assert!(close(f.mean_joints[0][0], 0.4) && close(f.mean_joints[1][0], 0.25));

        // A 60 × 30 px box at (100, 200): crop side 100, box centre (130, 215) at 0.4, 0.575.
        let hb = HandBox {
            x: 100.0,
            y: 200.0,
            w: 60.0,
            h: 30.0,
        };
        let c = f.crop(&hb, Side::Right).unwrap();
        assert!(
            close(c.size, 100.0) && close(c.x0, 90.0) && close(c.y0, 157.5),
            "{c:?}"
        );
        // Left: the centre sits at (S − 1)/S − 0.4 = 0.35 of the crop.
        let l = f.crop(&hb, Side::Left).unwrap();
        assert!(close(l.x0, 95.0) && close(l.y0, 157.5), "{l:?}");
        let right = f.constant_joints(&c, Side::Right);
        assert!(close(right[0][0], 130.0) && close(right[0][1], 207.5));
        let left = f.constant_joints(&l, Side::Left);
        assert!(close(left[1][0], 95.0 + 0.5 * 100.0) && close(left[0][0], 130.0));

        let empty = HandBox {
            w: 0.0,
            h: 0.0,
            ..hb
        };
        assert!(f.crop(&empty, Side::Right).is_err());
        assert!(TrainingFraming::from_samples(4, &[]).is_err());
    }

    #[test]
    fn landmark_files_are_checked() {
        let path = Path::new("lm.json");
        let hand = |n: usize, bbox: &str| {
            let pts: Vec<String> = (0..n).map(|i| format!("[{}, {}]", i, 2 * i)).collect();
            format!(
                r#"{{"format": "i2uv-landmarks", "images": [{{"image": "a.jpg", "width": 64,
                "height": 64, "hands": [{{"side": "left", "score": 0.9, "box": {bbox},
                "landmarks": [{}]}}]}}]}}"#,
                pts.join(",")
            )
        };
        let good = LandmarkFile::parse(&hand(21, "[0, 0, 20, 40]"), path).unwrap();
        assert_eq!(good.hand_count(), 1);
        let h = &good.images[0].hands[0];
        assert_eq!(h.side, Side::Left);
        assert!(close(h.diagonal(), 20f64.hypot(40.0)));

        let err = |text: &str| LandmarkFile::parse(text, path).unwrap_err().to_string();
        let e = err(&hand(20, "[0, 0, 19, 38]"));
        assert!(e.contains("lm.json") && e.contains("a.jpg hand 0") && e.contains("20 landmarks"));
        assert!(err(&hand(21, "[0, 0, 20, 41]")).contains("bounding box"));
        assert!(
            err("{\"format\": \"i2uv-landmarks\", \"images\": [").contains("not a landmark file")
        );
        assert!(err(&hand(21, "[0, 0, 20, 40]").replace("i2uv-landmarks", "x")).contains("format"));
        let e = err(&hand(1, "[0, 0, 0, 0]"));
        assert!(e.contains("1 landmarks"), "{e}");
    }
}
