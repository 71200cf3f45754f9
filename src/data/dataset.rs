//! [`Dataset`]: the samples of a dataset on disk, i2uv's layout or FreiHAND's, one at a time.

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};

use crate::data::format::{
    depth_file, image_file, mask_file, partial_dir, read_json, Meta, DEPTH_UNIT, FORMAT_FREIHAND,
    FORMAT_I2UV, MASK_VISIBLE, META_FILE, SCENES_FILE,
};
use crate::data::freihand::{count_images, read_sides, FreihandLabels, FreihandSet};
use crate::data::shards::ShardFile;
use crate::error::{Error, Result};
use crate::hand::{Intrinsics, Side};

/// One sample as stored.
#[derive(Clone, Debug)]
pub struct SampleData {
    pub index: usize,
    pub image: RgbImage,
    /// Intrinsics of `image`.
    pub k: Intrinsics,
    pub side: Side,
    pub joints3d: Vec<[f32; 3]>,
    pub vertices: Vec<[f32; 3]>,
    pub vertices_fine: Option<Vec<[f32; 3]>>,
    /// [`MASK_VISIBLE`] / [`crate::data::format::MASK_HIDDEN`] / 0, when known.
    pub mask: Option<GrayImage>,
    /// Hand depth in metres, 0 off the hand, when known.
    pub depth: Option<Vec<f32>>,
}

/// A label shard and the dataset indices it holds.
struct Shard {
    file: ShardFile,
    start: usize,
}

enum Source {
    Synth {
        shards: Vec<Shard>,
    },
    FreiHand {
        set: FreihandSet,
        labels: FreihandLabels,
        sides: Vec<Side>,
    },
}

/// A dataset on disk.
pub struct Dataset {
    pub dir: PathBuf,
    /// `meta.json`, when the dataset was written by i2uv.
    pub meta: Option<Meta>,
    len: usize,
    size: usize,
    source: Source,
}

fn read_image(path: &Path) -> Result<image::DynamicImage> {
    image::open(path).map_err(|e| Error::format(path, format!("cannot read the image: {e}")))
}

/// An image of `size` × `size`, as every image of a dataset is.
fn check_size(path: &Path, (w, h): (u32, u32), size: usize) -> Result<()> {
    if (w as usize, h as usize) != (size, size) {
        return Err(Error::format(
            path,
            format!("{w}×{h} pixels, the dataset's images are {size}×{size}"),
        ));
    }
    Ok(())
}

impl Dataset {
    /// A dataset written by `i2uv synth` (either format). A directory without `meta.json` is
    /// refused: it is incomplete (still `DIR.partial`) or not ours ([`Dataset::open_freihand`]
    /// reads FreiHAND's own).
    pub fn open(dir: &Path) -> Result<Self> {
        let meta_path = dir.join(META_FILE);
        if !meta_path.exists() {
            let partial = partial_dir(dir);
            return Err(Error::InvalidArgument(format!(
                "{}: no {META_FILE}, so not a complete i2uv dataset{}",
                dir.display(),
                if partial.exists() {
                    format!(" ({} is one still being written)", partial.display())
                } else {
                    String::new()
                }
            )));
        }
        let meta: Meta = read_json(&meta_path)?;
        let len = meta.count as usize;
        let size = meta.size;
        let source = match meta.format.as_str() {
            FORMAT_I2UV => {
                let mut shards = Vec::new();
                let mut next = 0u64;
                for s in &meta.shards {
                    if s.start != next {
                        return Err(Error::format(
                            &meta_path,
                            format!("shard {} starts at {}, expected {next}", s.file, s.start),
                        ));
                    }
                    let file = ShardFile::open(&dir.join(&s.file))?;
                    if file.len() as u64 != s.count {
                        return Err(Error::format(
                            file.path(),
                            format!("holds {} samples, meta.json says {}", file.len(), s.count),
                        ));
                    }
                    next += s.count;
                    shards.push(Shard {
                        file,
                        start: s.start as usize,
                    });
                }
                if next != meta.count {
                    return Err(Error::format(
                        &meta_path,
                        format!("shards hold {next} samples, count is {}", meta.count),
                    ));
                }
                Source::Synth { shards }
            }
            FORMAT_FREIHAND => {
                let mut d = Self::open_freihand(dir, "training")?;
                // Our FreiHAND-layout datasets record each sample's side in scenes.jsonl.
                let scenes = dir.join(SCENES_FILE);
                if scenes.is_file() {
                    let sides = read_sides(&scenes)?;
                    if let Source::FreiHand { sides: s, .. } = &mut d.source {
                        if sides.len() != s.len() {
                            return Err(Error::format(
                                &scenes,
                                format!("{} lines for {} samples", sides.len(), s.len()),
                            ));
                        }
                        *s = sides;
                    }
                }
                d.meta = Some(meta);
                return Ok(d);
            }
            other => {
                return Err(Error::format(
                    &meta_path,
                    format!("format '{other}': expected {FORMAT_I2UV} or {FORMAT_FREIHAND}"),
                ))
            }
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            meta: Some(meta),
            len,
            size,
            source,
        })
    }

    /// A FreiHAND-layout set (see [`crate::data::freihand`]): FreiHAND's own or one written
    /// with `--format freihand`. Hands are right hands.
    pub fn open_freihand(dir: &Path, set: &str) -> Result<Self> {
        let set = FreihandSet::new(dir, set);
        let labels = FreihandLabels::read(&set)?;
        let len = labels.sample_count(&set, count_images(&set.rgb_dir())?)?;
        let first_path = set.image_file(0);
        let first = read_image(&first_path)?;
        if first.width() != first.height() {
            return Err(Error::format(
                &first_path,
                format!(
                    "images must be square, found {}×{}",
                    first.width(),
                    first.height()
                ),
            ));
        }
        let n = labels.len();
        Ok(Self {
            dir: dir.to_path_buf(),
            meta: None,
            len,
            size: first.width() as usize,
            source: Source::FreiHand {
                set,
                labels,
                sides: vec![Side::Right; n],
            },
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The stored images' size.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Vertices per sample.
    pub fn vertex_count(&self) -> Result<usize> {
        Ok(self.sample(0)?.vertices.len())
    }

    pub fn sample(&self, i: usize) -> Result<SampleData> {
        if i >= self.len {
            return Err(Error::InvalidArgument(format!(
                "sample {i} of a dataset of {}",
                self.len
            )));
        }
        match &self.source {
            Source::Synth { shards } => {
                let shard = shards
                    .iter()
                    .find(|s| i >= s.start && i < s.start + s.file.len())
                    .ok_or_else(|| Error::format(&self.dir, format!("no shard holds {i}")))?;
                let (f, r) = (&shard.file, i - shard.start);
                let k = f.k(r)?;
                let side = f.side(r)?;
                let image_path = self.dir.join(image_file(i));
                let image = read_image(&image_path)?.to_rgb8();
                check_size(&image_path, image.dimensions(), self.size)?;
                let mask_path = self.dir.join(mask_file(i));
                let mask = read_image(&mask_path)?.to_luma8();
                check_size(&mask_path, mask.dimensions(), self.size)?;
                let depth_path = self.dir.join(depth_file(i));
                let depth = read_image(&depth_path)?.to_luma16();
                check_size(&depth_path, depth.dimensions(), self.size)?;
                let depth = depth
                    .as_raw()
                    .iter()
                    .map(|&d| (d as f64 * DEPTH_UNIT) as f32)
                    .collect();
                Ok(SampleData {
                    index: i,
                    image,
                    k: Intrinsics {
                        fx: k[0][0],
                        fy: k[1][1],
                        cx: k[0][2],
                        cy: k[1][2],
                    },
                    side,
                    joints3d: f.points_row("joints3d", r, Some(21))?,
                    vertices: f.points_row("vertices", r, None)?,
                    vertices_fine: Some(f.points_row("vertices_fine", r, None)?),
                    mask: Some(mask),
                    depth: Some(depth),
                })
            }
            Source::FreiHand { set, labels, sides } => {
                let label = i % labels.len();
                let image_path = set.image_file(i);
                let image = read_image(&image_path)?.to_rgb8();
                check_size(&image_path, image.dimensions(), self.size)?;
                let mask_path = set.mask_file(label);
                let mask = if mask_path.exists() {
                    let m = read_image(&mask_path)?.to_luma8();
                    check_size(&mask_path, m.dimensions(), self.size)?;
                    // JPEG: threshold back to the two values.
                    Some(GrayImage::from_fn(m.width(), m.height(), |x, y| {
                        image::Luma([if m.get_pixel(x, y)[0] >= 128 {
                            MASK_VISIBLE
                        } else {
                            0
                        }])
                    }))
                } else {
                    None
                };
                let m = labels.k[label];
                Ok(SampleData {
                    index: i,
                    image,
                    k: Intrinsics {
                        fx: m[0][0],
                        fy: m[1][1],
                        cx: m[0][2],
                        cy: m[1][2],
                    },
                    side: sides[label],
                    joints3d: labels.xyz[label].clone(),
                    vertices: labels.verts[label].clone(),
                    vertices_fine: None,
                    mask,
                    depth: None,
                })
            }
        }
    }
}
