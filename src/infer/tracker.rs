//! One hand through a video: each frame's crop comes from the previous frame's hand, and both
//! the crop and the outputs are smoothed by One-Euro filters, so a still hand does not jitter
//! and a moving one is followed with little lag.
//!
//! The crop is placed as the training data places it: a square whose side is the projected
//! hand's larger extent divided by [`CROP_RATIO`]. The first frame (or the first after
//! [`HandTracker::reset`]) uses the crop given to [`HandTracker::start`], else the whole image.

use image::RgbaImage;

use crate::error::{Error, Result};
use crate::hand::{CropBox, Side};
use crate::infer::filter::{OneEuro, OneEuroParams};
use crate::infer::preprocess::{crop_for, CROP_RATIO};
use crate::infer::{Camera, Frame, Hand, HandReconstructor};

/// Filter settings of a [`HandTracker`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerOptions {
    /// For the crop's centre and side (in pixels).
    pub crop: OneEuroParams,
    /// For joints and vertices (2D in pixels; 3D in the output's units).
    pub hand: OneEuroParams,
    /// A crop that would be smaller than this many pixels is treated as a lost track.
    pub min_crop: f64,
}

impl Default for TrackerOptions {
    fn default() -> Self {
        Self {
            crop: OneEuroParams {
                min_cutoff: 1.0,
                beta: 0.01,
                d_cutoff: 1.0,
            },
            hand: OneEuroParams::default(),
            min_crop: 16.0,
        }
    }
}

/// Follows one hand of a known side from frame to frame.
pub struct HandTracker {
    side: Side,
    options: TrackerOptions,
    next_crop: Option<CropBox>,
    crop_filter: OneEuro,
    joints2d: OneEuro,
    joints3d: OneEuro,
    vertices: OneEuro,
    vertices_fine: OneEuro,
}

impl HandTracker {
    pub fn new(side: Side, options: TrackerOptions) -> Self {
        let hand = OneEuro::new(options.hand);
        Self {
            side,
            options,
            next_crop: None,
            crop_filter: OneEuro::new(options.crop),
            joints2d: hand.clone(),
            joints3d: hand.clone(),
            vertices: hand.clone(),
            vertices_fine: hand,
        }
    }

    /// Starts (or restarts) the track at `crop`, e.g. a detector's box through
    /// [`crate::infer::preprocess::crop_for`].
    pub fn start(&mut self, crop: CropBox) {
        self.reset();
        self.next_crop = Some(crop);
    }

    /// Forgets the track: the next frame starts from the whole image.
    pub fn reset(&mut self) {
        self.next_crop = None;
        for f in [
            &mut self.crop_filter,
            &mut self.joints2d,
            &mut self.joints3d,
            &mut self.vertices,
            &mut self.vertices_fine,
        ] {
            f.reset();
        }
    }

    /// The crop the next frame will be read from, if the track has one.
    pub fn next_crop(&self) -> Option<CropBox> {
        self.next_crop
    }

    /// The crop to read the next frame of a `width × height` video from.
    pub fn crop(&self, width: u32, height: u32) -> Result<CropBox> {
        match self.next_crop {
            Some(c) => Ok(c),
            None => crop_for(width, height, None),
        }
    }

    /// Takes the hand reconstructed from [`HandTracker::crop`]'s crop of the frame at `time`
    /// (seconds, increasing): smooths its joints and vertices and places the next crop.
    pub fn update(&mut self, mut hand: Hand, time: f64) -> Hand {
        self.next_crop = self.crop_after(&hand, time);
        self.joints2d
            .filter(time, bytemuck::cast_slice_mut(&mut hand.joints2d));
        self.joints3d.filter_points(time, &mut hand.joints3d);
        self.vertices.filter_points(time, &mut hand.vertices);
        self.vertices_fine
            .filter_points(time, &mut hand.vertices_fine);
        hand
    }

    /// [`HandTracker::crop`], the reconstruction and [`HandTracker::update`] in one call.
    pub fn track(
        &mut self,
        rec: &mut HandReconstructor,
        image: &RgbaImage,
        time: f64,
        camera: Option<Camera>,
    ) -> Result<Hand> {
        let frame = Frame {
            image,
            crop: self.crop(image.width(), image.height())?,
            side: self.side,
            camera,
        };
        let hand = rec
            .reconstruct(&[frame])?
            .pop()
            .ok_or_else(|| Error::InvalidArgument("the reconstructor returned no hand".into()))?;
        Ok(self.update(hand, time))
    }

    /// The smoothed crop around the hand's projected vertices, or `None` when it degenerates
    /// (the track restarts from the whole image).
    fn crop_after(&mut self, hand: &Hand, time: f64) -> Option<CropBox> {
        let c = hand.crop;
        let pixels: Vec<[f64; 2]> = hand
            .uv_coarse
            .iter()
            .map(|p| [c.x0 + p[0] as f64 * c.size, c.y0 + p[1] as f64 * c.size])
            .collect();
        let raw = CropBox::around(&pixels, 1.0 / CROP_RATIO).ok()?;
        let mut centre_side = [
            (raw.x0 + 0.5 * raw.size) as f32,
            (raw.y0 + 0.5 * raw.size) as f32,
            raw.size as f32,
        ];
        self.crop_filter.filter(time, &mut centre_side);
        let [cx, cy, size] = centre_side.map(f64::from);
        if !(size >= self.options.min_crop && cx.is_finite() && cy.is_finite()) {
            self.crop_filter.reset();
            return None;
        }
        Some(CropBox {
            x0: cx - 0.5 * size,
            y0: cy - 0.5 * size,
            size,
        })
    }
}
