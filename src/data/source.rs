//! Where a [`super::Loader`]'s samples come from: a dataset on disk, or anything else that makes
//! [`SampleData`] from an index (the synthetic renderer, `synth::live`), and the `--data`
//! argument that names one ([`DataSpec`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::data::{Dataset, SampleData};
use crate::error::{Error, Result};

/// Samples by index, for a loader's worker thread.
pub trait SampleSource: Send {
    /// What it is, for messages (a directory, `synth:SEED:COUNT`).
    fn name(&self) -> String;
    /// Samples per epoch.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// False (a dataset): every epoch is a reshuffle of 0 … len − 1. True (a generator): epoch
    /// e serves the fresh indices e·len … (e + 1)·len − 1, in order.
    fn streams(&self) -> bool {
        false
    }
    /// Vertices per sample, coarse and fine (None when the samples have no fine vertices).
    fn vertex_counts(&mut self) -> Result<(usize, Option<usize>)>;
    /// The samples `indices`, in order.
    fn samples(&mut self, indices: &[usize]) -> Result<Vec<SampleData>>;
}

impl SampleSource for Arc<Dataset> {
    fn name(&self) -> String {
        self.dir.display().to_string()
    }

    fn len(&self) -> usize {
        Dataset::len(self)
    }

    fn vertex_counts(&mut self) -> Result<(usize, Option<usize>)> {
        let first = self.sample(0)?;
        Ok((
            first.vertices.len(),
            first.vertices_fine.as_ref().map(|f| f.len()),
        ))
    }

    fn samples(&mut self, indices: &[usize]) -> Result<Vec<SampleData>> {
        indices.iter().map(|&i| self.sample(i)).collect()
    }
}

/// Samples per epoch of `synth:SEED` when no COUNT is given.
pub const DEFAULT_SYNTH_EPOCH: u64 = 10_000;

/// What `--data` names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DataSpec {
    /// A dataset written by `i2uv synth` (either layout).
    Dir(PathBuf),
    /// `synth:SEED[:COUNT]`: samples rendered in the process as they are needed, COUNT per epoch
    /// (epoch e: indices e·COUNT … (e + 1)·COUNT − 1 of seed SEED).
    Synth { seed: u64, count: u64 },
}

impl DataSpec {
    /// `synth:SEED`, `synth:SEED:COUNT`, or a directory (write `./synth:…` for a directory of
    /// that name).
    pub fn parse(text: &str) -> Result<Self> {
        let Some(rest) = text.strip_prefix("synth:") else {
            return Ok(Self::Dir(PathBuf::from(text)));
        };
        let bad = |why: String| {
            Error::InvalidArgument(format!(
                "--data {text}: {why} (expected synth:SEED or synth:SEED:COUNT, e.g. synth:1:5000)"
            ))
        };
        let mut parts = rest.split(':');
        let seed = parts.next().unwrap_or_default();
        let seed: u64 = seed
            .parse()
            .map_err(|_| bad(format!("the seed '{seed}' is not a non-negative integer")))?;
        let count = match parts.next() {
            None => DEFAULT_SYNTH_EPOCH,
            Some(c) => match c.parse::<u64>() {
                Ok(n) if n > 0 => n,
                _ => return Err(bad(format!("the count '{c}' is not a positive integer"))),
            },
        };
        if let Some(extra) = parts.next() {
            return Err(bad(format!("'{extra}' after the count")));
        }
        // The loader keeps indices in usize; an epoch must fit.
        if usize::try_from(count).is_err() {
            return Err(bad(format!("the count {count} is too large")));
        }
        Ok(Self::Synth { seed, count })
    }

    /// The directory, when it is one.
    pub fn dir(&self) -> Option<&Path> {
        match self {
            Self::Dir(p) => Some(p),
            Self::Synth { .. } => None,
        }
    }
}

impl std::str::FromStr for DataSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

impl std::fmt::Display for DataSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Dir(p) => write!(f, "{}", p.display()),
            Self::Synth { seed, count } => write!(f, "synth:{seed}:{count}"),
        }
    }
}

impl From<PathBuf> for DataSpec {
    fn from(p: PathBuf) -> Self {
        Self::Dir(p)
    }
}

impl From<&Path> for DataSpec {
    fn from(p: &Path) -> Self {
        Self::Dir(p.to_path_buf())
    }
}
