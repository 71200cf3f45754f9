//! The weights file: safetensors with docs/conventions.md §2's names, the configuration in `__metadata__`.
//!
//! The names are the PyTorch `state_dict()` of the reference module (python/i2uv_ref.py), so a
//! model trained in PyTorch loads as is. Loading checks every key and shape against the
//! configuration and names the first thing wrong.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::io::{f16_to_f32, f32_to_f16, write_atomic};
use crate::model::config::ModelConfig;

#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A safetensors file's `__metadata__`.
pub type Metadata = HashMap<String, String>;
/// Named tensors, sorted by name.
pub type TensorMap = BTreeMap<String, Param>;

/// Every tensor a configuration has, with its shape, in `state_dict()` order.
pub fn expected_shapes(config: &ModelConfig) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    let mut conv = |name: String, o: usize, i: usize, k: usize| {
        out.push((format!("{name}.weight"), vec![o, i, k, k]));
    };
    let mut convs = Vec::new();
    let mut bns = Vec::new();
    let b = config.backbone_width;
    let bb = config.backbone;
    convs.push(("encoder.conv1".to_string(), b, 3, 7));
    bns.push(("encoder.bn1".to_string(), b));
    let mut inplanes = b;
    for (l, &blocks) in bb.blocks().iter().enumerate() {
        let width = b << l;
        let out_ch = width * bb.expansion();
        for j in 0..blocks {
            let p = format!("encoder.layer{}.{j}", l + 1);
            let stride = if l > 0 && j == 0 { 2 } else { 1 };
            if bb.bottleneck() {
                convs.push((format!("{p}.conv1"), width, inplanes, 1));
                bns.push((format!("{p}.bn1"), width));
                convs.push((format!("{p}.conv2"), width, width, 3));
                bns.push((format!("{p}.bn2"), width));
                convs.push((format!("{p}.conv3"), out_ch, width, 1));
                bns.push((format!("{p}.bn3"), out_ch));
            } else {
                convs.push((format!("{p}.conv1"), width, inplanes, 3));
                bns.push((format!("{p}.bn1"), width));
                convs.push((format!("{p}.conv2"), width, width, 3));
                bns.push((format!("{p}.bn2"), width));
            }
            if j == 0 && (stride != 1 || inplanes != out_ch) {
                convs.push((format!("{p}.downsample.0"), out_ch, inplanes, 1));
                bns.push((format!("{p}.downsample.1"), out_ch));
            }
            inplanes = out_ch;
        }
    }
    for (name, o, i, k) in convs {
        conv(name, o, i, k);
    }
    for (name, c) in bns {
        for field in ["weight", "bias", "running_mean", "running_var"] {
            out.push((format!("{name}.{field}"), vec![c]));
        }
    }
    let taps = config.tap_channels();
    let e = config.encoder_widths;
    let d = config.decoder_widths;
    for k in 1..=5 {
        out.push((
            format!("lateral.{k}.weight"),
            vec![e[k - 1], taps[k - 1], 3, 3],
        ));
        out.push((format!("lateral.{k}.bias"), vec![e[k - 1]]));
    }
    for i in (0..5).rev() {
        let cin = if i == 4 { e[4] } else { d[i + 1] };
        out.push((format!("decoder.up.{i}.conv.weight"), vec![d[i], cin, 3, 3]));
        for field in ["weight", "bias", "running_mean", "running_var"] {
            out.push((format!("decoder.up.{i}.bn.{field}"), vec![d[i]]));
        }
    }
    for i in (0..4).rev() {
        out.push((
            format!("decoder.fuse.{i}.conv.weight"),
            vec![d[i], e[i] + d[i] + 3, 3, 3],
        ));
        for field in ["weight", "bias", "running_mean", "running_var"] {
            out.push((format!("decoder.fuse.{i}.bn.{field}"), vec![d[i]]));
        }
    }
    for i in (0..5).rev() {
        out.push((format!("decoder.head.{i}.weight"), vec![3, d[i], 3, 3]));
        out.push((format!("decoder.head.{i}.bias"), vec![3]));
    }
    let [w1, w2] = config.sr_widths;
    for (n, o, i, k) in [(1, w1, 3, 9), (2, w2, w1, 5), (3, 3, w2, 5)] {
        out.push((format!("srnet.conv{n}.weight"), vec![o, i, k, k]));
        out.push((format!("srnet.conv{n}.bias"), vec![o]));
    }
    out
}

/// Keys PyTorch writes that carry nothing for inference.
fn ignored(key: &str) -> bool {
    key.ends_with("num_batches_tracked") || key.starts_with("encoder.fc.")
}

/// A full set of weights for one configuration.
#[derive(Clone, Debug)]
pub struct Weights {
    pub config: ModelConfig,
    pub params: BTreeMap<String, Param>,
}

fn shape_str(s: &[usize]) -> String {
    format!(
        "[{}]",
        s.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

impl Weights {
    /// Checks `params` against the configuration: every key present, none extra, shapes equal.
    pub fn new(
        config: ModelConfig,
        mut params: BTreeMap<String, Param>,
        what: &str,
    ) -> Result<Self> {
        config.validate()?;
        params.retain(|k, _| !ignored(k));
        let expected = expected_shapes(&config);
        for (key, shape) in &expected {
            match params.get(key) {
                None => {
                    return Err(Error::InvalidArgument(format!(
                        "{what}: missing tensor '{key}' (expected shape {})",
                        shape_str(shape)
                    )))
                }
                Some(p) if &p.shape != shape => {
                    return Err(Error::InvalidArgument(format!(
                        "{what}: tensor '{key}' has shape {}, the configuration ({}, widths {:?}/{:?}) needs {}",
                        shape_str(&p.shape),
                        config.backbone.name(),
                        config.encoder_widths,
                        config.decoder_widths,
                        shape_str(shape)
                    )))
                }
                Some(p) if p.data.len() != shape.iter().product::<usize>() => {
                    return Err(Error::InvalidArgument(format!(
                        "{what}: tensor '{key}' holds {} values for shape {}",
                        p.data.len(),
                        shape_str(shape)
                    )))
                }
                _ => {}
            }
        }
        if params.len() != expected.len() {
            let known: std::collections::HashSet<&str> =
                expected.iter().map(|(k, _)| k.as_str()).collect();
            let extra: Vec<&str> = params
                .keys()
                .map(String::as_str)
                .filter(|k| !known.contains(k))
                .take(5)
                .collect();
            return Err(Error::InvalidArgument(format!(
                "{what}: unexpected tensor(s) {} for a {} configuration",
                extra.join(", "),
                config.backbone.name()
            )));
        }
        Ok(Self { config, params })
    }

    /// Weights initialised as PyTorch initialises these layers: convs Kaiming-uniform with
    /// a = √5 (bound 1/√fan_in) and biases U(±1/√fan_in); BN weight 1, bias 0, mean 0, var 1.
    pub fn init(config: &ModelConfig, seed: u64) -> Result<Self> {
        let mut rng = Rng::new(seed);
        let mut params = BTreeMap::new();
        let shapes = expected_shapes(config);
        let fan_in: HashMap<String, usize> = shapes
            .iter()
            .filter(|(_, s)| s.len() == 4)
            .map(|(k, s)| {
                (
                    k.trim_end_matches(".weight").to_string(),
                    s[1] * s[2] * s[3],
                )
            })
            .collect();
        for (key, shape) in shapes {
            let len: usize = shape.iter().product();
            let data = if shape.len() == 4 {
                let bound = 1.0 / (fan_in[key.trim_end_matches(".weight")] as f32).sqrt();
                (0..len).map(|_| rng.uniform(-bound, bound)).collect()
            } else if let Some(layer) = key
                .strip_suffix(".bias")
                .filter(|l| fan_in.contains_key(*l))
            {
                let bound = 1.0 / (fan_in[layer] as f32).sqrt();
                (0..len).map(|_| rng.uniform(-bound, bound)).collect()
            } else if key.ends_with(".weight") || key.ends_with(".running_var") {
                vec![1.0; len]
            } else {
                vec![0.0; len]
            };
            params.insert(key, Param { shape, data });
        }
        Self::new(config.clone(), params, "initialised weights")
    }

    /// These weights with the SRNet tensors (`srnet.*`) of `other`: the two stages trained apart
    /// (`train --stage sr` only trains SRNet, on ground-truth maps) joined into one model. Both
    /// must agree on SRNet's configuration and S, and be trained for the same template (or
    /// `other` for none).
    pub fn with_srnet_from(&self, other: &Weights) -> Result<Self> {
        let (a, b) = (&self.config, &other.config);
        if a.sr_widths != b.sr_widths || a.sr_residual != b.sr_residual {
            return Err(Error::InvalidArgument(format!(
                "SRNet widths {:?} (residual {}) and {:?} (residual {}) differ",
                a.sr_widths, a.sr_residual, b.sr_widths, b.sr_residual
            )));
        }
        if a.input_size != b.input_size {
            return Err(Error::InvalidArgument(format!(
                "input sizes {} and {} differ",
                a.input_size, b.input_size
            )));
        }
        if b.template != a.template && b.template != "none" {
            return Err(Error::InvalidArgument(format!(
                "trained for templates '{}' and '{}'",
                a.template, b.template
            )));
        }
        let mut params = self.params.clone();
        for (key, p) in other.params.iter().filter(|(k, _)| k.starts_with("srnet.")) {
            params.insert(key.clone(), p.clone());
        }
        Self::new(self.config.clone(), params, "joined weights")
    }

    /// The element-wise mean of several weights files of one configuration and template (a
    /// "soup", or stochastic weight averaging over the ends of training runs): weights that
    /// descend from one another can average to a point better than each of them
    /// (docs/training.md, "Averaging weights"). Batch-norm statistics are averaged like the rest.
    /// Each input comes with the name that errors give it (its path, say).
    pub fn average(all: &[(&str, &Weights)]) -> Result<Self> {
        let Some(&(first_name, first)) = all.first() else {
            return Err(Error::InvalidArgument("no weights to average".to_string()));
        };
        for &(name, w) in &all[1..] {
            let (a, b) = (&first.config, &w.config);
            if a.template != b.template {
                return Err(Error::InvalidArgument(format!(
                    "{name} was trained for template '{}', {first_name} for '{}': only weights \
                     of one template average",
                    b.template, a.template
                )));
            }
            if a != b {
                let describe = |c: &ModelConfig| {
                    format!(
                        "{} width {}, S = {}, decoder {:?}, SRNet {:?}",
                        c.backbone.name(),
                        c.backbone_width,
                        c.input_size,
                        c.decoder_widths,
                        c.sr_widths
                    )
                };
                return Err(Error::InvalidArgument(format!(
                    "{name} ({}) and {first_name} ({}) are different networks: only weights of \
                     one configuration average",
                    describe(b),
                    describe(a)
                )));
            }
        }
        // Summed in f64 and rounded to f32 once.
        let scale = 1.0 / all.len() as f64;
        let mut params = BTreeMap::new();
        for (key, p) in &first.params {
            let mut sum = vec![0f64; p.data.len()];
            for (_, w) in all {
                // Same configuration, so `Weights::new` guaranteed the same keys and shapes.
                for (s, &v) in sum.iter_mut().zip(&w.params[key].data) {
                    *s += v as f64;
                }
            }
            let data = sum.iter().map(|&s| (s * scale) as f32).collect();
            params.insert(
                key.clone(),
                Param {
                    shape: p.shape.clone(),
                    data,
                },
            );
        }
        Self::new(first.config.clone(), params, "averaged weights")
    }

    pub fn get(&self, key: &str) -> Result<&Param> {
        self.params
            .get(key)
            .ok_or_else(|| Error::InvalidArgument(format!("weights lack '{key}'")))
    }

    /// Reads a weights file (f32, f16 or bf16 tensors), memory-mapped.
    pub fn load(path: &Path) -> Result<Self> {
        let (meta, params) = read_tensor_file(path)?;
        let meta = meta.ok_or_else(|| {
            Error::format(
                path,
                "no __metadata__: not an i2uv weights file (format=i2uv missing)",
            )
        })?;
        let what = path.display().to_string();
        let config = ModelConfig::from_metadata(&meta, &what)?;
        Self::new(config, params, &what)
    }

    /// The tensors that `save(_, true)` keeps in f32: those with a finite value beyond f16's
    /// range, which f16 would turn into infinity (a batch norm's running variance can grow there).
    pub fn tensors_beyond_f16(&self) -> Vec<&str> {
        self.params
            .iter()
            .filter(|(_, p)| beyond_f16(&p.data))
            .map(|(k, _)| k.as_str())
            .collect()
    }

    /// Writes the weights atomically, as f32 or f16 (f16 where every value fits; see
    /// [`Weights::tensors_beyond_f16`]).
    pub fn save(&self, path: &Path, half: bool) -> Result<()> {
        let bytes = serialize(
            self.params.iter().map(|(k, p)| (k.as_str(), p)),
            self.config.to_metadata(),
            half,
        )
        .map_err(|m| Error::format(path, m))?;
        write_atomic(path, &bytes)
    }
}

/// Decodes a tensor's bytes to f32.
pub fn decode(dtype: safetensors::Dtype, bytes: &[u8]) -> std::result::Result<Vec<f32>, String> {
    use safetensors::Dtype;
    let words = |n: usize| bytes.chunks_exact(n);
    match dtype {
        Dtype::F32 => Ok(words(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()),
        Dtype::F16 => Ok(words(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect()),
        Dtype::BF16 => Ok(words(2)
            .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
            .collect()),
        other => Err(format!(
            "dtype {other:?} is not supported (f32, f16 or bf16)"
        )),
    }
}

/// The largest finite f16.
const F16_MAX: f32 = 65504.0;

/// Whether f16 would turn a finite value of `data` into infinity.
fn beyond_f16(data: &[f32]) -> bool {
    data.iter().any(|x| x.is_finite() && x.abs() > F16_MAX)
}

/// Serialises tensors to safetensors bytes with `metadata`; with `half`, each tensor whose values
/// fit f16 is stored as f16 and the others as f32 (the reader takes either, tensor by tensor).
pub fn serialize<'a>(
    tensors: impl Iterator<Item = (&'a str, &'a Param)>,
    metadata: HashMap<String, String>,
    half: bool,
) -> std::result::Result<Vec<u8>, String> {
    let encoded: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = tensors
        .map(|(name, p)| {
            let (dtype, bytes) = if half && !beyond_f16(&p.data) {
                let bytes = p
                    .data
                    .iter()
                    .flat_map(|&x| f32_to_f16(x).to_le_bytes())
                    .collect();
                (safetensors::Dtype::F16, bytes)
            } else {
                let bytes = bytemuck::cast_slice(&p.data).to_vec();
                (safetensors::Dtype::F32, bytes)
            };
            (name.to_string(), dtype, p.shape.clone(), bytes)
        })
        .collect();
    let views = encoded
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| format!("tensor '{name}': {e}"))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    safetensors::serialize(views, Some(metadata)).map_err(|e| e.to_string())
}

/// Reads every tensor of a safetensors file (memory-mapped) as f32, with its metadata.
pub fn read_tensor_file(path: &Path) -> Result<(Option<Metadata>, TensorMap)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    // SAFETY: the map is read-only and dropped before this function returns; a file truncated
    // underneath us would fault, the usual caveat of mapped reads.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let bad = |e: safetensors::SafeTensorError| {
        Error::format(path, format!("not a readable safetensors file: {e}"))
    };
    let (_, header) = safetensors::SafeTensors::read_metadata(&map).map_err(bad)?;
    let tensors = safetensors::SafeTensors::deserialize(&map).map_err(bad)?;
    let mut params = BTreeMap::new();
    for (name, view) in tensors.tensors() {
        if ignored(&name) {
            continue;
        }
        let data = decode(view.dtype(), view.data())
            .map_err(|m| Error::format(path, format!("tensor '{name}': {m}")))?;
        params.insert(
            name,
            Param {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    Ok((header.metadata().clone(), params))
}

/// Writes tensors to a safetensors file atomically.
pub fn write_tensor_file(
    path: &Path,
    tensors: &BTreeMap<String, Param>,
    metadata: HashMap<String, String>,
) -> Result<()> {
    let bytes = serialize(
        tensors.iter().map(|(k, p)| (k.as_str(), p)),
        metadata,
        false,
    )
    .map_err(|m| Error::format(path, m))?;
    write_atomic(path, &bytes)
}
