//! Checkpoints: the weights, the optimiser's moments and where the run stands (step, RNG
//! state), in one safetensors file, so that a resumed run continues bit for bit.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::cpu::HostTensor;
use crate::error::{Error, Result};
use crate::gpu::Shape;
use crate::model::config::ModelConfig;
use crate::model::weights::{read_tensor_file, write_tensor_file, Param, Weights};
use crate::train::net::Stage;

pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const EMA_WEIGHTS_FILE: &str = "weights-ema.safetensors";
/// The folder of `--snapshot-every`'s weights files, `step-NNNNNN.safetensors`.
pub const SNAPSHOT_DIR: &str = "snapshots";

/// The options a run must be resumed with: they fix its data order and its step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunIdentity {
    pub stage: Stage,
    pub batch: usize,
    pub seed: u64,
}

/// Where a run stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResumePoint {
    pub step: u64,
    pub rng: u64,
    pub run: RunIdentity,
}

/// A checkpoint read back: the network's tensors (by weight name), the optimiser's state (by
/// its own names) and the resume point.
pub struct Checkpoint {
    pub tensors: BTreeMap<String, Param>,
    pub optimizer: Vec<(String, HostTensor)>,
    pub resume: ResumePoint,
}

const OPTIMIZER_PREFIX: &str = "optimizer.";

/// Writes `weights`, the optimiser `state` and `resume` to `path`, atomically.
pub fn write_checkpoint(
    path: &Path,
    weights: &Weights,
    state: Vec<(String, HostTensor)>,
    resume: &ResumePoint,
) -> Result<()> {
    let mut tensors = weights.params.clone();
    for (name, t) in state {
        tensors.insert(
            format!("{OPTIMIZER_PREFIX}{name}"),
            Param {
                shape: t.shape.dims().to_vec(),
                data: t.data,
            },
        );
    }
    let mut meta: HashMap<String, String> = weights.config.to_metadata();
    meta.insert("checkpoint_step".into(), resume.step.to_string());
    meta.insert("checkpoint_rng".into(), resume.rng.to_string());
    meta.insert("checkpoint_stage".into(), resume.run.stage.name().into());
    meta.insert("checkpoint_batch".into(), resume.run.batch.to_string());
    meta.insert("checkpoint_seed".into(), resume.run.seed.to_string());
    write_tensor_file(path, &tensors, meta)
}

/// Reads a checkpoint of a network configured as `config` (its template aside), written by a
/// run with the identity `run`; anything else is an error naming the file.
pub fn read_checkpoint(path: &Path, config: &ModelConfig, run: &RunIdentity) -> Result<Checkpoint> {
    let (meta, tensors) = read_tensor_file(path)?;
    let meta = meta.ok_or_else(|| Error::format(path, "no metadata: not a checkpoint"))?;
    let get = |k: &str| {
        meta.get(k)
            .ok_or_else(|| Error::format(path, format!("not an i2uv checkpoint: lacks '{k}'")))
    };
    let theirs = ModelConfig::from_metadata(&meta, &path.display().to_string())?;
    let mut mine = config.clone();
    mine.template = theirs.template.clone();
    if theirs != mine {
        return Err(Error::format(
            path,
            "the checkpoint's configuration differs from this run's",
        ));
    }
    for (key, want) in [
        ("checkpoint_stage", run.stage.name().to_string()),
        ("checkpoint_batch", run.batch.to_string()),
        ("checkpoint_seed", run.seed.to_string()),
    ] {
        let have = get(key)?;
        if *have != want {
            return Err(Error::format(
                path,
                format!("{key} is {have}, this run has {want}: resume with the same options"),
            ));
        }
    }
    let parse = |k: &str| -> Result<u64> {
        get(k)?
            .parse()
            .map_err(|_| Error::format(path, format!("'{k}' is not a number")))
    };
    let resume = ResumePoint {
        step: parse("checkpoint_step")?,
        rng: parse("checkpoint_rng")?,
        run: *run,
    };
    let optimizer = tensors
        .iter()
        .filter_map(|(k, p)| {
            k.strip_prefix(OPTIMIZER_PREFIX).map(|n| {
                let shape = match p.shape.as_slice() {
                    [a, b, c, d] => Shape::new(*a, *b, *c, *d),
                    _ => Shape::new(1, p.data.len(), 1, 1),
                };
                (n.to_string(), HostTensor::new(shape, p.data.clone()))
            })
        })
        .collect();
    Ok(Checkpoint {
        tensors,
        optimizer,
        resume,
    })
}
