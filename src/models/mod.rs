//! Pretrained models: pinned assets, the local cache, and each model family with its own pre- and
//! post-processing, run by tract; the backbone's c3/c4 cut, the hot path of tracking and
//! detection, runs natively (`effnet_native`), checked against tract.
//!
//! Call [`ensure`] with the models a stage needs; on a fresh machine it fetches and converts them
//! (minutes, once), later it only checks that they are present.

pub mod backbone;
pub mod cli;
pub mod effnet_export;
pub mod effnet_native;
pub mod fetch;
pub mod hand_landmarks;
pub mod imgops;
pub mod manifest;
pub mod palm;
pub mod runtime;
pub mod sam;
pub mod ssd;
pub mod torch_pickle;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub use backbone::{Backbone, Features};
pub use hand_landmarks::{Hand, HandDetector, HandLandmarker};
pub use palm::{Palm, PalmDetector};
pub use sam::{Embedding, Prompt, Sam, SamMask};
pub use ssd::{Detection, Ssd};

/// The pinned models (ids as in `models/manifest.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ModelId {
    EfficientNetLite0,
    PalmDetection,
    HandLandmarks,
    SamEncoder,
    SamDecoder,
    SsdOidv4,
}

impl ModelId {
    pub const ALL: [ModelId; 6] = [
        ModelId::EfficientNetLite0,
        ModelId::PalmDetection,
        ModelId::HandLandmarks,
        ModelId::SamEncoder,
        ModelId::SamDecoder,
        ModelId::SsdOidv4,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ModelId::EfficientNetLite0 => "efficientnet_lite0",
            ModelId::PalmDetection => "palm_detection",
            ModelId::HandLandmarks => "hand_landmarks",
            ModelId::SamEncoder => "sam_encoder",
            ModelId::SamDecoder => "sam_decoder",
            ModelId::SsdOidv4 => "ssd_oidv4",
        }
    }

    pub fn parse(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .with_context(|| {
                let known: Vec<&str> = Self::ALL.iter().map(|m| m.as_str()).collect();
                format!("unknown model `{s}` (known: {})", known.join(", "))
            })
    }
}

impl std::fmt::Display for ModelId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// File name of the runnable model inside each model's cache directory.
pub const MODEL_FILE: &str = "model.onnx";

/// Where the installed models are.
#[derive(Debug, Clone)]
pub struct ModelPaths {
    root: PathBuf,
    dirs: BTreeMap<ModelId, PathBuf>,
}

impl ModelPaths {
    /// The ONNX file of `id`.
    pub fn onnx(&self, id: ModelId) -> Result<PathBuf> {
        Ok(self.dir(id)?.join(MODEL_FILE))
    }

    /// The cache directory of `id` (model file, extra files, `asset.json`).
    pub fn dir(&self, id: ModelId) -> Result<&Path> {
        match self.dirs.get(&id) {
            Some(p) => Ok(p),
            None => bail!("model {id} was not requested from models::ensure"),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// What each requested model is, from its install record, so that an output (a dataset)
    /// names the exact weights that shaped it.
    pub fn refs(&self) -> Result<Vec<ModelRef>> {
        let ids: Vec<ModelId> = self.dirs.keys().copied().collect();
        self.refs_of(&ids)
    }

    /// [`Self::refs`] of just `ids` (each must have been requested).
    pub fn refs_of(&self, ids: &[ModelId]) -> Result<Vec<ModelRef>> {
        ids.iter()
            .map(|&id| {
                let path = self.dir(id)?.join(fetch::ASSET_FILE);
                let rec: fetch::AssetRecord = crate::util::read_json(&path)?;
                let onnx = rec
                    .files
                    .iter()
                    .find(|f| f.name == MODEL_FILE)
                    .with_context(|| format!("{}: no {MODEL_FILE} recorded", path.display()))?;
                Ok(ModelRef {
                    id: id.as_str().to_string(),
                    source_sha256: rec.source_sha256,
                    onnx_sha256: onnx.sha256.clone(),
                })
            })
            .collect()
    }
}

/// A pinned model as used: its id, the SHA-256 of the source file the manifest pins, and of the
/// ONNX file that ran (as recorded when it was installed and converted).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ModelRef {
    pub id: String,
    pub source_sha256: String,
    pub onnx_sha256: String,
}

/// `a` and `b` together, each model once (sorted by id).
pub fn merge_refs(a: &[ModelRef], b: &[ModelRef]) -> Vec<ModelRef> {
    let mut all: Vec<ModelRef> = a.iter().chain(b).cloned().collect();
    all.sort();
    all.dedup();
    all
}

/// The cache directory: `$SHOWTELL_MODELS`, else `<user cache dir>/showtell/models`.
pub fn cache_root() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("SHOWTELL_MODELS") {
        return Ok(PathBuf::from(p));
    }
    let base = dirs::cache_dir()
        .context("no user cache directory (set SHOWTELL_MODELS to choose where models go)")?;
    Ok(base.join("showtell").join("models"))
}

/// Make sure `ids` are installed in the cache, fetching and converting what is missing.
///
/// Safe to call from parallel processes (tests): the fetch holds a file lock, and a process that
/// waited for it finds the models installed.
pub fn ensure(ids: &[ModelId]) -> Result<ModelPaths> {
    let root = cache_root()?;
    ensure_in(&root, ids)
}

/// [`ensure`] with an explicit cache directory.
pub fn ensure_in(root: &Path, ids: &[ModelId]) -> Result<ModelPaths> {
    let manifest = manifest::Manifest::builtin()?;
    let missing: Vec<ModelId> = ids
        .iter()
        .copied()
        .filter(|&id| fetch::installed(root, &manifest, id).is_err())
        .collect();
    if !missing.is_empty() {
        fetch::fetch(root, &manifest, &missing, &fetch::FetchOptions::default())?;
    }
    let dirs = ids.iter().map(|&id| (id, root.join(id.as_str()))).collect();
    Ok(ModelPaths {
        root: root.to_path_buf(),
        dirs,
    })
}
