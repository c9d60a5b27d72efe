//! The model directory: head weights (safetensors) and `model.json`, written so that an
//! interruption at any moment leaves a loadable model, and checked completely on load.
//!
//! Each save writes the weights under a new name first, then the JSON that names them (both
//! atomically), then removes weight files no manifest refers to; so a manifest always points at
//! complete weights whose SHA-256 it records.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::augment::AugmentParams;
use super::backbone::BackboneInfo;
use super::data::{ClassInfo, NegativeSource};
use super::model::{Head, HeadConfig};
use crate::util;

pub const FORMAT: &str = "showtell-mod";
pub const FORMAT_VERSION: u32 = 2;
/// The best checkpoint (what `detect` loads).
pub const MODEL_JSON: &str = "model.json";
/// The latest completed epoch (same schema; loadable too).
pub const LAST_JSON: &str = "last.json";

/// Versions of the code that trained a model (pinned in Cargo.toml; a test checks Cargo.lock).
pub const CANDLE_VERSION: &str = "0.9.2";
pub const TRACT_VERSION: &str = "0.23.10";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WeightsRef {
    pub file: String,
    pub sha256: String,
    pub bytes: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetRef {
    pub annotations: String,
    pub annotations_sha256: String,
    pub images: usize,
    pub boxes: usize,
    pub train_images: usize,
    pub val_images: usize,
    /// Frames added as negatives (`--negatives`), counted in `images` and `train_images`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub negatives: Vec<NegativeSource>,
}

/// One epoch of the training log (losses are means over the epoch's steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub steps: usize,
    pub loss: f32,
    pub rpn_objectness: f32,
    pub rpn_box: f32,
    pub roi_class: f32,
    pub roi_box: f32,
    /// Internal validation mAP@.5 and mAP@[.5:.95]; `None` without validation images.
    pub val_map50: Option<f32>,
    pub val_map: Option<f32>,
    pub seconds: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingRecord {
    pub seed: u64,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub augment: Option<AugmentParams>,
    /// Augmented copies per training image whose features were cached (0 without augmentation).
    pub aug_variants: usize,
    /// Cosine learning-rate decay (else constant).
    pub cosine_lr: bool,
    pub val_fraction: f32,
    pub val_segments: usize,
    /// Worker threads training ran on. candle's reductions sum in an order that depends on it,
    /// so the same seed gives the same weights only with the same count (`train --threads N`).
    /// `None` in models written before it was recorded.
    #[serde(default)]
    pub threads: Option<usize>,
    /// `running`, `complete` or `interrupted`.
    pub status: String,
    /// Epoch (1-based) whose weights this manifest holds.
    pub epoch: usize,
    pub best_epoch: Option<usize>,
    pub log: Vec<EpochLog>,
    pub feature_seconds: f64,
    pub train_seconds: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Versions {
    pub showtell: String,
    /// [`crate::util::SOURCE_SHA256`] of the build that trained it (empty in models written
    /// before it was recorded): the version alone names every build between two releases.
    #[serde(default)]
    pub showtell_source_sha256: String,
    pub candle: String,
    pub tract: String,
}

impl Versions {
    pub fn current() -> Self {
        Self {
            showtell: env!("CARGO_PKG_VERSION").into(),
            showtell_source_sha256: crate::util::SOURCE_SHA256.into(),
            candle: CANDLE_VERSION.into(),
            tract: TRACT_VERSION.into(),
        }
    }
}

/// `model.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    /// In first-grasp order; detector class `k` is `classes[k]`.
    pub classes: Vec<ClassInfo>,
    pub backbone: BackboneInfo,
    pub config: HeadConfig,
    pub weights: WeightsRef,
    pub dataset: DatasetRef,
    pub training: TrainingRecord,
    pub versions: Versions,
}

/// Write `head` and `manifest` (whose `weights` is filled in here) as `json_name` in `dir`.
pub fn save(dir: &Path, json_name: &str, manifest: &Manifest, head: &Head) -> Result<Manifest> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let named: HashMap<String, Tensor> = head
        .named()
        .into_iter()
        .map(|(n, t)| (n.to_string(), t.detach()))
        .collect();
    let bytes =
        safetensors::serialize(&named, None).context("serialising head weights to safetensors")?;
    let sha = util::sha256_bytes(&bytes);
    let stem = json_name.trim_end_matches(".json");
    let file = format!(
        "{stem}-e{:03}-{}.safetensors",
        manifest.training.epoch,
        &sha[..12]
    );
    util::atomic_write(&dir.join(&file), &bytes)?;
    let mut m = manifest.clone();
    m.weights = WeightsRef {
        file,
        sha256: sha,
        bytes: bytes.len() as u64,
    };
    util::write_json(&dir.join(json_name), &m)?;
    remove_unreferenced(dir)?;
    Ok(m)
}

/// Delete `*.safetensors` in `dir` that neither manifest names.
fn remove_unreferenced(dir: &Path) -> Result<()> {
    let mut keep = Vec::new();
    for j in [MODEL_JSON, LAST_JSON] {
        let p = dir.join(j);
        if p.is_file()
            && let Ok(m) = util::read_json::<Manifest>(&p)
        {
            keep.push(m.weights.file);
        }
    }
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".safetensors") && !keep.contains(&name) {
            std::fs::remove_file(e.path()).ok();
        }
    }
    Ok(())
}

/// A loaded, verified model.
pub struct Loaded {
    pub manifest: Manifest,
    pub head: Head,
    pub dir: PathBuf,
}

/// Load `dir/model.json` (or a manifest path) and its weights, verifying format, hash, tensor
/// names and shapes, class count, and — when `backbone` is given — that it is the backbone the
/// head was trained on.
pub fn load(path: &Path, backbone: Option<&BackboneInfo>) -> Result<Loaded> {
    ensure!(
        path.exists(),
        "model {} not found (expected a directory written by `showtell train`)",
        path.display()
    );
    let (dir, json) = if path.is_dir() {
        (path.to_path_buf(), path.join(MODEL_JSON))
    } else {
        (
            path.parent().map(Path::to_path_buf).unwrap_or_default(),
            path.to_path_buf(),
        )
    };
    ensure!(
        json.is_file(),
        "{} not found: not a trained model directory (run `showtell train`)",
        json.display()
    );
    let raw: serde_json::Value = util::read_json(&json)?;
    let format = raw.get("format").and_then(|v| v.as_str()).unwrap_or("");
    ensure!(
        format == FORMAT,
        "{}: `format` is {format:?}, expected {FORMAT:?}",
        json.display()
    );
    let version = raw.get("format_version").and_then(|v| v.as_u64());
    ensure!(
        version == Some(FORMAT_VERSION as u64),
        "{}: `format_version` is {version:?}, this build reads {FORMAT_VERSION}",
        json.display()
    );
    let m: Manifest = serde_json::from_value(raw)
        .with_context(|| format!("{}: manifest fields", json.display()))?;
    ensure!(
        m.classes.len() == m.config.num_classes,
        "{}: {} classes listed but config.num_classes is {}",
        json.display(),
        m.classes.len(),
        m.config.num_classes
    );
    ensure!(
        m.backbone.c3_channels == m.config.c3_channels
            && m.backbone.c4_channels == m.config.c4_channels
            && m.backbone.c5_channels == m.config.c5_channels,
        "{}: backbone channel counts disagree with config",
        json.display()
    );
    if let Some(b) = backbone
        && b != &m.backbone
    {
        bail!(
            "{}: trained on backbone {} (sha256 {}), but the loaded backbone is {} (sha256 {})",
            json.display(),
            m.backbone.name,
            m.backbone.sha256,
            b.name,
            b.sha256
        );
    }
    let wpath = dir.join(&m.weights.file);
    let bytes = std::fs::read(&wpath).with_context(|| {
        format!(
            "reading weights {} (named in {})",
            wpath.display(),
            json.display()
        )
    })?;
    let sha = util::sha256_bytes(&bytes);
    ensure!(
        sha == m.weights.sha256,
        "{}: SHA-256 {sha} does not match {} recorded in {} (corrupt or replaced file)",
        wpath.display(),
        m.weights.sha256,
        json.display()
    );
    let named = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .with_context(|| format!("parsing {}", wpath.display()))?;
    let head = Head::from_named(&m.config, named)
        .with_context(|| format!("{} vs {}", wpath.display(), json.display()))?;
    Ok(Loaded {
        manifest: m,
        head,
        dir,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn recorded_versions_match_cargo_lock() {
        let lock =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock")).unwrap();
        for (name, v) in [
            ("candle-core", super::CANDLE_VERSION),
            ("tract-onnx", super::TRACT_VERSION),
        ] {
            let entry = format!("name = \"{name}\"\nversion = \"{v}\"");
            assert!(lock.contains(&entry), "Cargo.lock has no {name} {v}");
        }
    }
}
