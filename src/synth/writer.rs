//! Writing a dataset to disk, in i2uv's layout ([`crate::data::format`]) or FreiHAND's
//! ([`crate::data::freihand`]).
//!
//! Either is written into `DIR.partial` (with a marker file) and renamed to `DIR` once complete,
//! `meta.json` written last: a partial dataset is never found at `DIR`, and a reader refuses a
//! directory without `meta.json` unless told it is FreiHAND's own.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::sync_channel;

use serde::{Deserialize, Serialize};

use crate::data::format::{
    depth_file, image_file, mask_file, partial_dir, shard_file, BackgroundsMeta, Meta, ShardMeta,
    TemplateMeta, FORMAT_FREIHAND, FORMAT_I2UV, META_FILE, SCENES_FILE,
};
use crate::data::freihand::FreihandSet;
use crate::data::shards::{ShardBuilder, LABEL_TENSORS};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::io::write_atomic;
use crate::synth::{
    shape_vector, side_code, template_hash, Generator, Sample, DEPTH_UNIT, GENERATOR_VERSION,
    MASK_HIDDEN, MASK_VISIBLE,
};

/// Marks a directory being written.
const PARTIAL_MARKER: &str = ".i2uv-synth-incomplete";
/// Samples per label shard unless asked otherwise.
pub const DEFAULT_SHARD: usize = 1000;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    I2uv,
    FreiHand,
}

impl std::str::FromStr for DatasetFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "i2uv" => Ok(Self::I2uv),
            "freihand" => Ok(Self::FreiHand),
            other => Err(Error::InvalidArgument(format!(
                "format '{other}': i2uv or freihand"
            ))),
        }
    }
}

pub struct WriteOptions {
    pub out: PathBuf,
    pub count: u64,
    pub format: DatasetFormat,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
    pub shard_size: usize,
}

#[derive(Clone, Debug)]
pub struct WriteReport {
    pub dir: PathBuf,
    pub count: u64,
    pub seconds: f64,
    pub bytes: u64,
}

impl WriteReport {
    pub fn per_second(&self) -> f64 {
        self.count as f64 / self.seconds.max(1e-9)
    }
}

fn io<T>(path: &Path, r: std::io::Result<T>) -> Result<T> {
    r.map_err(|e| Error::io(path, e))
}

fn is_dataset(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join(META_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<Meta>(&t).ok())
        .is_some()
}

/// Prepares `out.partial` (clearing a leftover of ours) and checks that `out` may be written.
fn prepare(out: &Path, overwrite: bool) -> Result<PathBuf> {
    if out.as_os_str().is_empty() || out.file_name().is_none() {
        return Err(Error::InvalidArgument(format!(
            "--out {}: not a directory name",
            out.display()
        )));
    }
    if out.exists() {
        let empty = std::fs::read_dir(out)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !overwrite && !empty {
            return Err(Error::InvalidArgument(format!(
                "{} exists: pass --overwrite to replace it",
                out.display()
            )));
        }
        if !empty && !is_dataset(out) {
            return Err(Error::InvalidArgument(format!(
                "{} exists and is not a dataset written by i2uv synth (no readable {META_FILE}): refusing to replace it",
                out.display()
            )));
        }
    }
    let partial = partial_dir(out);
    if partial.exists() {
        if partial.join(PARTIAL_MARKER).exists() {
            io(&partial, std::fs::remove_dir_all(&partial))?;
        } else {
            return Err(Error::InvalidArgument(format!(
                "{} exists and was not left by i2uv synth: move it away",
                partial.display()
            )));
        }
    }
    io(&partial, std::fs::create_dir_all(&partial))?;
    io(
        &partial,
        std::fs::write(
            partial.join(PARTIAL_MARKER),
            "i2uv synth is writing this dataset; it is incomplete until renamed\n",
        ),
    )?;
    Ok(partial)
}

fn png_bytes<P, C>(path: &Path, img: &image::ImageBuffer<P, C>) -> Result<Vec<u8>>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut bytes = Vec::new();
    let encoder = image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    );
    img.write_with_encoder(encoder)
        .map_err(|e| Error::format(path, format!("PNG encoding failed: {e}")))?;
    Ok(bytes)
}

fn jpeg_bytes<P, C>(path: &Path, img: &image::ImageBuffer<P, C>) -> Result<Vec<u8>>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95);
    img.write_with_encoder(encoder)
        .map_err(|e| Error::format(path, format!("JPEG encoding failed: {e}")))?;
    Ok(bytes)
}

/// The 16-bit depth picture: Z / [`DEPTH_UNIT`], 0 off the hand.
pub fn depth_image(depth: &[f32], size: usize) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
    let data = depth
        .iter()
        .map(|&z| {
            if z > 0.0 {
                (z as f64 / DEPTH_UNIT).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    image::ImageBuffer::from_raw(size as u32, size as u32, data).unwrap_or_default()
}

fn k_matrix(k: &crate::hand::Intrinsics) -> [[f64; 3]; 3] {
    [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]
}

/// Appends sample `s`'s row of every label tensor to `shard`.
fn add_sample(shard: &mut ShardBuilder, s: &Sample) {
    use safetensors::Dtype;
    let sc = &s.scene;
    shard.push("index", Dtype::I64, &[], &(sc.index as i64).to_le_bytes());
    shard.push("side", Dtype::I32, &[], &side_code(sc.side).to_le_bytes());
    let k = k_matrix(&sc.k);
    shard.f32s("K", &[3, 3], k.iter().flatten().map(|&x| x as f32));
    let c = k_matrix(&sc.camera);
    shard.f32s("camera_K", &[3, 3], c.iter().flatten().map(|&x| x as f32));
    shard.f32s(
        "crop",
        &[3],
        [sc.crop.x0, sc.crop.y0, sc.crop.size]
            .into_iter()
            .map(|x| x as f32),
    );
    shard.f32s("joints3d", &[21, 3], sc.joints.iter().flatten().copied());
    shard.f32s("joints2d", &[21, 2], s.joints2d.iter().flatten().copied());
    let vis: Vec<u8> = s.joints_visible.iter().map(|&v| v as u8).collect();
    shard.push("joints_visible", Dtype::U8, &[21], &vis);
    let v = sc.vertices.len();
    shard.f32s("vertices", &[v, 3], sc.vertices.iter().flatten().copied());
    let vf = sc.vertices_fine.len();
    shard.f32s(
        "vertices_fine",
        &[vf, 3],
        sc.vertices_fine.iter().flatten().copied(),
    );
    shard.f32s("pose", &[24], sc.pose.to_vector().into_iter());
    shard.f32s("shape", &[14], shape_vector(&sc.shape).into_iter());
    shard.f32s("translation", &[3], sc.translation.into_iter());
    let (pixels, seen) = s.coverage();
    shard.f32s("visible_fraction", &[], std::iter::once(seen));
    shard.push(
        "hand_pixels",
        Dtype::I32,
        &[],
        &(pixels as i32).to_le_bytes(),
    );
    shard.end_row();
}

/// A JSON array written one element at a time.
struct JsonArray {
    path: PathBuf,
    out: BufWriter<std::fs::File>,
    first: bool,
}

impl JsonArray {
    fn create(path: PathBuf) -> Result<Self> {
        let file = io(&path, std::fs::File::create(&path))?;
        let mut out = BufWriter::new(file);
        io(&path, out.write_all(b"["))?;
        Ok(Self {
            path,
            out,
            first: true,
        })
    }

    fn push(&mut self, value: &impl Serialize) -> Result<()> {
        if !self.first {
            io(&self.path, self.out.write_all(b", "))?;
        }
        self.first = false;
        serde_json::to_writer(&mut self.out, value)
            .map_err(|e| Error::format(&self.path, e.to_string()))
    }

    fn finish(mut self) -> Result<()> {
        io(&self.path, self.out.write_all(b"]\n"))?;
        io(&self.path, self.out.flush())
    }
}

enum Sink {
    I2uv {
        dir: PathBuf,
        shard: ShardBuilder,
        shard_size: usize,
        shards: Vec<ShardMeta>,
    },
    FreiHand {
        set: FreihandSet,
        arrays: Box<[JsonArray; 5]>,
    },
}

impl Sink {
    fn new(dir: &Path, format: DatasetFormat, shard_size: usize) -> Result<Self> {
        Ok(match format {
            DatasetFormat::I2uv => {
                for sub in ["images", "masks", "depth", "labels"] {
                    io(&dir.join(sub), std::fs::create_dir_all(dir.join(sub)))?;
                }
                Sink::I2uv {
                    dir: dir.to_path_buf(),
                    shard: ShardBuilder::new(0),
                    shard_size: shard_size.max(1),
                    shards: Vec::new(),
                }
            }
            DatasetFormat::FreiHand => {
                let set = FreihandSet::new(dir, "training");
                for sub in [set.rgb_dir(), set.mask_dir()] {
                    io(&sub, std::fs::create_dir_all(&sub))?;
                }
                let a = |name: &str| JsonArray::create(set.label_file(name));
                let arrays = Box::new([a("K")?, a("xyz")?, a("verts")?, a("scale")?, a("mano")?]);
                Sink::FreiHand { set, arrays }
            }
        })
    }

    /// Bytes written for one sample.
    fn write(&mut self, s: &Sample) -> Result<u64> {
        let i = s.scene.index;
        match self {
            Sink::I2uv {
                dir,
                shard,
                shard_size,
                shards,
            } => {
                let files = [
                    (dir.join(image_file(i as usize)), png_bytes(dir, &s.image)?),
                    (dir.join(mask_file(i as usize)), png_bytes(dir, &s.mask)?),
                    (
                        dir.join(depth_file(i as usize)),
                        png_bytes(dir, &depth_image(&s.depth, s.scene.size))?,
                    ),
                ];
                let mut bytes = 0;
                for (path, data) in &files {
                    io(path, std::fs::write(path, data))?;
                    bytes += data.len() as u64;
                }
                add_sample(shard, s);
                if shard.count as usize >= *shard_size {
                    bytes += Self::flush_shard(dir, shard, shards)?;
                }
                Ok(bytes)
            }
            Sink::FreiHand { set, arrays } => {
                let rgb = jpeg_bytes(&set.root, &s.image)?;
                let seen = image::GrayImage::from_fn(s.mask.width(), s.mask.height(), |x, y| {
                    image::Luma([if s.mask.get_pixel(x, y)[0] == MASK_VISIBLE {
                        255
                    } else {
                        0
                    }])
                });
                let mask = jpeg_bytes(&set.root, &seen)?;
                let rgb_path = set.jpeg_file(i as usize);
                io(&rgb_path, std::fs::write(&rgb_path, &rgb))?;
                let mask_path = set.mask_file(i as usize);
                io(&mask_path, std::fs::write(&mask_path, &mask))?;
                let sc = &s.scene;
                let [k, xyz, verts, scale, mano] = &mut **arrays;
                k.push(&k_matrix(&sc.k))?;
                xyz.push(&sc.joints)?;
                verts.push(&sc.vertices)?;
                let (a, b) = (sc.joints[9], sc.joints[10]);
                let bone =
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
                scale.push(&bone)?;
                let mut params = sc.pose.to_vector();
                params.extend_from_slice(&shape_vector(&sc.shape));
                params.extend_from_slice(&sc.translation);
                mano.push(&[params])?;
                Ok((rgb.len() + mask.len()) as u64)
            }
        }
    }

    fn flush_shard(
        dir: &Path,
        shard: &mut ShardBuilder,
        shards: &mut Vec<ShardMeta>,
    ) -> Result<u64> {
        if shard.count == 0 {
            return Ok(0);
        }
        let file = shard_file(shards.len());
        let path = dir.join(&file);
        shard.write(&path)?;
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        shards.push(ShardMeta {
            file,
            start: shard.start,
            count: shard.count,
        });
        *shard = ShardBuilder::new(shard.start + shard.count);
        Ok(bytes)
    }

    fn finish(self) -> Result<Vec<ShardMeta>> {
        match self {
            Sink::I2uv {
                dir,
                mut shard,
                mut shards,
                ..
            } => {
                Self::flush_shard(&dir, &mut shard, &mut shards)?;
                Ok(shards)
            }
            Sink::FreiHand { arrays, .. } => {
                for a in *arrays {
                    a.finish()?;
                }
                Ok(Vec::new())
            }
        }
    }
}

/// `meta.json` for what `generator` makes into `count` samples of `format`.
pub fn meta_for(
    generator: &Generator,
    count: u64,
    format: DatasetFormat,
    shards: Vec<ShardMeta>,
) -> Result<Meta> {
    let c = &generator.config;
    let a = &generator.assets;
    let mut files = BTreeMap::new();
    let mut tensors = BTreeMap::new();
    match format {
        DatasetFormat::I2uv => {
            files.insert("images".into(), "images/%08d.png: S × S RGB".into());
            files.insert(
                "masks".into(),
                format!(
                    "masks/%08d.png: {MASK_VISIBLE} hand seen, {MASK_HIDDEN} hand hidden by an occluder or the forearm, 0 other"
                ),
            );
            files.insert(
                "depth".into(),
                format!("depth/%08d.png: 16-bit, hand depth Z = value × {DEPTH_UNIT} m (amodal), 0 off the hand"),
            );
            files.insert(
                "labels".into(),
                "labels/%05d.safetensors: see `tensors`, `shards`".into(),
            );
            for (name, what) in LABEL_TENSORS {
                tensors.insert(name.to_string(), what.to_string());
            }
        }
        DatasetFormat::FreiHand => {
            files.insert("rgb".into(), "training/rgb/%08d.jpg".into());
            files.insert(
                "mask".into(),
                "training/mask/%08d.jpg: 255 where the hand is seen".into(),
            );
            files.insert("K".into(), "training_K.json".into());
            files.insert("xyz".into(), "training_xyz.json: 21 × 3, metres".into());
            files.insert(
                "verts".into(),
                format!(
                    "training_verts.json: {} × 3 (the template's topology), metres",
                    a.model.vertex_count()
                ),
            );
            files.insert(
                "scale".into(),
                "training_scale.json: length of the bone between joints 9 and 10".into(),
            );
            files.insert(
                "mano".into(),
                "training_mano.json: [[pose 24, shape 14, translation 3]], i2uv's parameters, NOT MANO".into(),
            );
        }
    }
    files.insert(
        "scenes".into(),
        "scenes.jsonl: one JSON line per sample".into(),
    );
    Ok(Meta {
        format: match format {
            DatasetFormat::I2uv => FORMAT_I2UV.into(),
            DatasetFormat::FreiHand => FORMAT_FREIHAND.into(),
        },
        generator: "i2uv synth".into(),
        generator_version: GENERATOR_VERSION,
        crate_version: env!("CARGO_PKG_VERSION").into(),
        seed: c.seed,
        count,
        size: c.size,
        side: c.side,
        occluder_rate: c.occluder_rate,
        photo_rate: if generator.photos.is_some() {
            c.photo_rate
        } else {
            0.0
        },
        synergy_rate: c.synergy_rate,
        distractor_rate: c.distractor_rate,
        edge_rate: c.edge_rate,
        backgrounds: generator.photos.as_ref().map(|p| BackgroundsMeta {
            files: p.len(),
            fingerprint: p.fingerprint(),
        }),
        template: TemplateMeta {
            name: generator.template_name.clone(),
            hash: template_hash(&a.model)?,
            vertices: a.model.vertex_count(),
            fine_vertices: a.fine.vertex_count(),
            faces: a.model.template.face_count(),
        },
        render_batch: generator.batch(),
        shards,
        depth_unit_m: DEPTH_UNIT,
        mask_visible: MASK_VISIBLE,
        mask_hidden: MASK_HIDDEN,
        conventions: "camera frame OpenCV (x right, y down, z forward), metres; K maps to pixels of the S × S image with pixel centres at integer coordinates; joints in FreiHAND order (docs/conventions.md §4)".into(),
        files,
        tensors,
    })
}

fn dir_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| match e.file_type() {
                    Ok(t) if t.is_dir() => dir_size(&e.path()),
                    _ => e.metadata().map(|m| m.len()).unwrap_or(0),
                })
                .sum()
        })
        .unwrap_or(0)
}

/// Generates `opts.count` samples (indices 0 … count − 1) into `opts.out`, calling
/// `progress(done, total)` as samples are written.
pub fn write_dataset(
    ctx: &GpuContext,
    generator: &mut Generator,
    opts: &WriteOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<WriteReport> {
    if opts.count == 0 {
        return Err(Error::InvalidArgument("--count must be at least 1".into()));
    }
    let start = std::time::Instant::now();
    let partial = prepare(&opts.out, opts.overwrite)?;
    let written = AtomicU64::new(0);
    let total = opts.count;
    let result: Result<Vec<ShardMeta>> = std::thread::scope(|scope| {
        let (tx, rx) = sync_channel::<(Sample, String)>(2 * generator.batch().max(8));
        let dir = partial.clone();
        let written_ref = &written;
        let format = opts.format;
        let shard_size = opts.shard_size;
        let writer = scope.spawn(move || -> Result<Vec<ShardMeta>> {
            let mut sink = Sink::new(&dir, format, shard_size)?;
            let scenes_path = dir.join(SCENES_FILE);
            let mut scenes = BufWriter::new(io(&scenes_path, std::fs::File::create(&scenes_path))?);
            for (sample, line) in rx {
                sink.write(&sample)?;
                io(&scenes_path, writeln!(scenes, "{line}"))?;
                written_ref.fetch_add(1, Ordering::Relaxed);
            }
            io(&scenes_path, scenes.flush())?;
            sink.finish()
        });
        let names: Option<Vec<String>> = generator
            .photos
            .as_ref()
            .map(|p| (0..p.len()).map(|i| p.name(i)).collect());
        let generated = generator.run(ctx, 0..total, |sample| {
            let photo = match (&names, sample.scene.look.background.photo) {
                (Some(names), Some(p)) => names.get(p.photo).map(String::as_str),
                _ => None,
            };
            let summary = sample.scene.summary(photo).to_string();
            tx.send((sample, summary))
                .map_err(|_| Error::InvalidArgument("the dataset writer stopped early".into()))?;
            progress(written.load(Ordering::Relaxed), total);
            Ok(())
        });
        drop(tx);
        let wrote = writer
            .join()
            .map_err(|_| Error::InvalidArgument("the dataset writer thread panicked".into()))?;
        // A writer error explains a generator's "stopped early"; report it first.
        let shards = wrote?;
        generated?;
        Ok(shards)
    });
    let shards = result?;
    progress(total, total);
    let meta = meta_for(generator, total, opts.format, shards)?;
    let text =
        serde_json::to_string_pretty(&meta).map_err(|e| Error::format(&partial, e.to_string()))?;
    write_atomic(&partial.join(META_FILE), text.as_bytes())?;
    io(&partial, std::fs::remove_file(partial.join(PARTIAL_MARKER)))?;
    // Swap the finished dataset in; an older one at `out` is removed only after that.
    let old = if opts.out.exists() {
        let mut name = opts.out.file_name().unwrap_or_default().to_os_string();
        name.push(format!(".old-{}", std::process::id()));
        let old = opts.out.with_file_name(name);
        io(&opts.out, std::fs::rename(&opts.out, &old))?;
        Some(old)
    } else {
        None
    };
    io(&opts.out, std::fs::rename(&partial, &opts.out))?;
    if let Some(old) = old {
        io(&old, std::fs::remove_dir_all(&old))?;
    }
    let bytes = dir_size(&opts.out);
    Ok(WriteReport {
        dir: opts.out.clone(),
        count: total,
        seconds: start.elapsed().as_secs_f64(),
        bytes,
    })
}
