//! A finished sample (scene + pictures + 2D labels) and the generator that makes them.

use std::ops::Range;

use image::{GrayImage, RgbImage};

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::synth::render::{Pending, Rendered, Renderer};
use crate::synth::{Assets, PhotoLibrary, Scene, SynthConfig, MASK_VISIBLE};

/// Render batch used unless asked otherwise (16 tiles of 256² fit any adapter).
pub const DEFAULT_BATCH: usize = 16;

#[derive(Clone, Debug)]
pub struct Sample {
    pub scene: Scene,
    pub image: RgbImage,
    /// [`crate::synth::MASK_VISIBLE`] / [`crate::synth::MASK_HIDDEN`] / 0.
    pub mask: GrayImage,
    /// Hand depth Z in metres, S × S row-major, 0 off the hand.
    pub depth: Vec<f32>,
    /// The joints projected into the crop (pixels).
    pub joints2d: Vec<[f32; 2]>,
    /// Whether a joint's pixel shows the hand (not an occluder or the forearm), inside the crop.
    pub joints_visible: Vec<bool>,
}

impl Sample {
    pub fn new(scene: Scene, rendered: Rendered) -> Result<Self> {
        let s = scene.size as u32;
        let image = RgbImage::from_raw(s, s, rendered.rgb)
            .ok_or_else(|| Error::InvalidArgument("rendered image of the wrong size".into()))?;
        let mut image = scene.look.camera_fx.apply(image)?;
        scene.look.photo_edge.apply(&mut image);
        let mask = GrayImage::from_raw(s, s, rendered.mask)
            .ok_or_else(|| Error::InvalidArgument("rendered mask of the wrong size".into()))?;
        let joints2d: Vec<[f32; 2]> = scene
            .joints
            .iter()
            .map(|&j| {
                let q = scene.project(j);
                [q[0] as f32, q[1] as f32]
            })
            .collect();
        let joints_visible = joints2d
            .iter()
            .map(|q| {
                let (x, y) = (q[0].round(), q[1].round());
                x >= 0.0
                    && y >= 0.0
                    && x < s as f32
                    && y < s as f32
                    && mask.get_pixel(x as u32, y as u32)[0] == MASK_VISIBLE
            })
            .collect();
        Ok(Self {
            scene,
            image,
            mask,
            depth: rendered.depth,
            joints2d,
            joints_visible,
        })
    }

    /// Pixels of the hand's silhouette and the share of them that is seen.
    pub fn coverage(&self) -> (usize, f32) {
        let hand = self.mask.as_raw().iter().filter(|&&m| m > 0).count();
        let seen = self
            .mask
            .as_raw()
            .iter()
            .filter(|&&m| m == MASK_VISIBLE)
            .count();
        (
            hand,
            if hand > 0 {
                seen as f32 / hand as f32
            } else {
                0.0
            },
        )
    }
}

/// Samples (scene sampling on the CPU, rendering on the GPU) for one configuration.
pub struct Generator {
    pub config: SynthConfig,
    pub assets: Assets,
    pub photos: Option<PhotoLibrary>,
    /// Name recorded in meta.json.
    pub template_name: String,
    renderer: Renderer,
}

impl Generator {
    pub fn new(
        ctx: &GpuContext,
        config: SynthConfig,
        assets: Assets,
        photos: Option<PhotoLibrary>,
        batch: usize,
    ) -> Result<Self> {
        config.validate()?;
        let renderer = Renderer::new(ctx, &assets, config.size, batch)?;
        Ok(Self {
            config,
            assets,
            photos,
            template_name: "generic-hand".into(),
            renderer,
        })
    }

    /// The generic hand, no photographs, [`DEFAULT_BATCH`].
    pub fn generic(ctx: &GpuContext, config: SynthConfig) -> Result<Self> {
        Self::new(ctx, config, Assets::generic()?, None, DEFAULT_BATCH)
    }

    pub fn batch(&self) -> usize {
        self.renderer.batch
    }

    pub fn scene(&mut self, index: u64) -> Result<Scene> {
        Scene::sample(&self.assets, &self.config, self.photos.as_mut(), index)
    }

    /// Samples `indices`, in order, to `sink`. Scene sampling of one batch overlaps the
    /// rendering of the previous one.
    pub fn run(
        &mut self,
        ctx: &GpuContext,
        indices: Range<u64>,
        mut sink: impl FnMut(Sample) -> Result<()>,
    ) -> Result<()> {
        let batch = self.renderer.batch as u64;
        let mut pending: Option<(Vec<Scene>, Pending)> = None;
        let mut start = indices.start;
        while start < indices.end || pending.is_some() {
            let next = if start < indices.end {
                let end = (start + batch).min(indices.end);
                let scenes = (start..end)
                    .map(|i| self.scene(i))
                    .collect::<Result<Vec<_>>>()?;
                start = end;
                let refs: Vec<&Scene> = scenes.iter().collect();
                let p = self.renderer.submit(ctx, &refs)?;
                Some((scenes, p))
            } else {
                None
            };
            if let Some((scenes, p)) = pending.take() {
                let rendered = self.renderer.collect(ctx, p)?;
                for (scene, r) in scenes.into_iter().zip(rendered) {
                    sink(Sample::new(scene, r)?)?;
                }
            }
            pending = next;
        }
        Ok(())
    }

    /// The samples `indices` (distinct, any order), in memory, each rendered on the atlas tile
    /// [`Generator::run`] gives it (index mod [`Generator::batch`]), so that they equal those
    /// `run` (and the dataset writer) makes with this batch bit for bit.
    pub fn samples(&mut self, ctx: &GpuContext, indices: &[u64]) -> Result<Vec<Sample>> {
        let batch = self.renderer.batch as u64;
        let mut order: Vec<usize> = (0..indices.len()).collect();
        order.sort_by_key(|&k| indices[k]);
        if let Some(w) = order.windows(2).find(|w| indices[w[0]] == indices[w[1]]) {
            return Err(Error::InvalidArgument(format!(
                "sample {} asked for twice in one call",
                indices[w[0]]
            )));
        }
        let mut out: Vec<Option<Sample>> = vec![None; indices.len()];
        // One submission per block of `batch` consecutive indices.
        for group in order.chunk_by(|&a, &b| indices[a] / batch == indices[b] / batch) {
            let scenes = group
                .iter()
                .map(|&k| self.scene(indices[k]))
                .collect::<Result<Vec<_>>>()?;
            let refs: Vec<&Scene> = scenes.iter().collect();
            let tiles: Vec<usize> = group
                .iter()
                .map(|&k| (indices[k] % batch) as usize)
                .collect();
            let pending = self.renderer.submit_on(ctx, &refs, &tiles)?;
            let rendered = self.renderer.collect(ctx, pending)?;
            for ((&k, scene), r) in group.iter().zip(scenes).zip(rendered) {
                out[k] = Some(Sample::new(scene, r)?);
            }
        }
        out.into_iter()
            .zip(indices)
            .map(|(s, i)| {
                s.ok_or_else(|| Error::InvalidArgument(format!("sample {i} was not rendered")))
            })
            .collect()
    }

    /// The samples `indices` in memory.
    pub fn generate(&mut self, ctx: &GpuContext, indices: Range<u64>) -> Result<Vec<Sample>> {
        let mut out = Vec::with_capacity((indices.end - indices.start) as usize);
        self.run(ctx, indices, |s| {
            out.push(s);
            Ok(())
        })?;
        Ok(out)
    }
}
