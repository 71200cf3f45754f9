//! Samples rendered as training reads them (`--data synth:SEED[:COUNT]`): a
//! [`SampleSource`] over the same [`Generator`] that `i2uv synth` writes with, so a run needs no
//! dataset on disk and sees a new picture every sample.
//!
//! Sample i is what `i2uv synth --seed SEED` writes as its sample i, read back as
//! [`crate::data::Dataset::sample`] would: the picture, mask and labels bit for bit (PNG is
//! lossless and the labels are stored as f32), K rounded to f32 and the depth quantised to
//! [`DEPTH_UNIT`] steps as the files hold them.

use crate::data::{SampleData, SampleSource};
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::hand::{Intrinsics, DEFAULT_SYNERGY_RATE};
use crate::synth::sample::DEFAULT_BATCH;
use crate::synth::writer::depth_image;
use crate::synth::{
    Assets, Generator, PhotoLibrary, Sample, SynthConfig, DEFAULT_DISTRACTOR_RATE,
    DEFAULT_EDGE_RATE, DEPTH_UNIT,
};

/// The generator as a loader's source: epoch e renders indices e·count … (e + 1)·count − 1.
pub struct LiveSource {
    ctx: GpuContext,
    generator: Generator,
    count: usize,
}

impl LiveSource {
    /// `config` (its size is the loader's S), `count` samples per epoch, rendered on `ctx`'s
    /// device with `i2uv synth`'s default render batch, each sample on the tile that command
    /// gives it, so that the samples equal its files bit for bit (with `photos`, those of
    /// `i2uv synth --backgrounds` on the same folder and photo rate). Give it a device of its own
    /// when another thread submits work to `ctx`'s: on lavapipe a submission waits for the one
    /// running, and two threads' submissions and waits on one device can stall each other.
    pub fn new(
        ctx: &GpuContext,
        config: SynthConfig,
        assets: Assets,
        photos: Option<PhotoLibrary>,
        count: usize,
    ) -> Result<Self> {
        let generator = Generator::new(ctx, config, assets, photos, DEFAULT_BATCH)?;
        Ok(Self {
            ctx: ctx.clone(),
            generator,
            count,
        })
    }

    pub fn generator(&self) -> &Generator {
        &self.generator
    }
}

/// Sample `s` as a dataset written by `i2uv synth` gives it back.
pub fn sample_data(s: Sample) -> SampleData {
    let sc = s.scene;
    let size = sc.size;
    // The label shards hold f32; the depth PNG, steps of DEPTH_UNIT.
    let f32_round = |x: f64| x as f32 as f64;
    let depth = depth_image(&s.depth, size)
        .as_raw()
        .iter()
        .map(|&d| (d as f64 * DEPTH_UNIT) as f32)
        .collect();
    SampleData {
        index: sc.index as usize,
        image: s.image,
        k: Intrinsics {
            fx: f32_round(sc.k.fx),
            fy: f32_round(sc.k.fy),
            cx: f32_round(sc.k.cx),
            cy: f32_round(sc.k.cy),
        },
        side: sc.side,
        joints3d: sc.joints,
        vertices: sc.vertices,
        vertices_fine: Some(sc.vertices_fine),
        mask: Some(s.mask),
        depth: Some(depth),
    }
}

impl SampleSource for LiveSource {
    fn name(&self) -> String {
        let g = &self.generator;
        let mut notes = Vec::new();
        if g.config.synergy_rate != DEFAULT_SYNERGY_RATE {
            notes.push(format!("synergy rate {}", g.config.synergy_rate));
        }
        if g.config.distractor_rate != DEFAULT_DISTRACTOR_RATE {
            notes.push(format!("distractor rate {}", g.config.distractor_rate));
        }
        if g.config.edge_rate != DEFAULT_EDGE_RATE {
            notes.push(format!("edge rate {}", g.config.edge_rate));
        }
        if let Some(p) = &g.photos {
            notes.push(format!(
                "backgrounds {}, {} photos, rate {}",
                p.root.display(),
                p.len(),
                g.config.photo_rate
            ));
        }
        let data = format!("synth:{}:{}", g.config.seed, self.count);
        if notes.is_empty() {
            data
        } else {
            format!("{data} ({})", notes.join("; "))
        }
    }

    fn len(&self) -> usize {
        self.count
    }

    fn streams(&self) -> bool {
        true
    }

    fn vertex_counts(&mut self) -> Result<(usize, Option<usize>)> {
        let a = &self.generator.assets;
        Ok((a.model.vertex_count(), Some(a.fine.vertex_count())))
    }

    fn samples(&mut self, indices: &[usize]) -> Result<Vec<SampleData>> {
        let indices: Vec<u64> = indices.iter().map(|&i| i as u64).collect();
        let samples = self.generator.samples(&self.ctx, &indices)?;
        Ok(samples.into_iter().map(sample_data).collect())
    }
}
