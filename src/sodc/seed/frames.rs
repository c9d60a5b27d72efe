//! The video as every seeder reads it: subsampled, resized, frames numbered by position.
//!
//! A seed set's frame numbers index this sequence (what the tracker and the dataset read with
//! the same options); [`Sampling`] keeps the source frame of each position so annotations and
//! users' clicks on the source video can be mapped both ways.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;

use super::Sampling;
use crate::models::{ModelId, ModelPaths};
use crate::sodc::track::VideoRef;
use crate::util;
use crate::video::{self, Resize, SourceOptions};

/// An opened seeder input: where it is, how it is read, and what it yields.
#[derive(Clone, Debug)]
pub struct SeedVideo {
    pub path: PathBuf,
    pub fps: Option<f64>,
    pub max_side: Option<u32>,
    pub video: VideoRef,
    pub sampling: Sampling,
}

impl SeedVideo {
    /// Open `path` (MP4/MOV or frame folder), subsampled to `fps`, shrunk to `max_side`.
    pub fn open(path: &Path, fps: Option<f64>, max_side: Option<u32>) -> Result<Self> {
        let opts = options(fps, max_side);
        let src =
            video::open(path, &opts).with_context(|| format!("opening {}", path.display()))?;
        let info = src.info().clone();
        drop(src);
        if info.selected.is_empty() {
            bail!("{}: no frames to read", path.display());
        }
        let sha256 = input_sha256(path)?;
        let seq_fps = fps.map_or(info.fps, |f| f.min(info.fps));
        Ok(Self {
            path: path.to_path_buf(),
            fps,
            max_side,
            video: VideoRef {
                num_frames: info.selected.len() as u32,
                width: info.output_width,
                height: info.output_height,
                fps: seq_fps,
                sha256: Some(sha256),
                path: Some(path.display().to_string()),
            },
            sampling: Sampling {
                fps,
                max_side,
                source_frames: info.selected.iter().map(|&i| i as u32).collect(),
                source_size: [info.width, info.height],
            },
        })
    }

    pub fn len(&self) -> usize {
        self.sampling.source_frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Output pixels per source pixel (x, y).
    pub fn scale(&self) -> (f32, f32) {
        let [sw, sh] = self.sampling.source_size;
        (
            self.video.width as f32 / sw.max(1) as f32,
            self.video.height as f32 / sh.max(1) as f32,
        )
    }

    /// Every frame with its position, in order.
    pub fn frames(&self) -> Result<impl Iterator<Item = Result<(u32, RgbImage)>> + use<>> {
        let src = video::open(&self.path, &options(self.fps, self.max_side))
            .with_context(|| format!("opening {}", self.path.display()))?;
        let selected = self.sampling.source_frames.clone();
        let path = self.path.clone();
        Ok(src.map(move |f| {
            let f = f.with_context(|| format!("reading {}", path.display()))?;
            let pos = selected
                .binary_search(&(f.index as u32))
                .map_err(|_| anyhow::anyhow!("{}: unexpected frame {}", path.display(), f.index))?;
            Ok((pos as u32, f.image))
        }))
    }

    /// Only the frames at `positions` (the others are decoded and dropped).
    pub fn frames_at(
        &self,
        positions: &BTreeSet<u32>,
    ) -> Result<impl Iterator<Item = Result<(u32, RgbImage)>> + use<>> {
        let want = positions.clone();
        let last = want.last().copied();
        Ok(self
            .frames()?
            .take_while(move |r| match (r, last) {
                (Ok((p, _)), Some(l)) => *p <= l,
                _ => true,
            })
            .filter(move |r| r.as_ref().map_or(true, |(p, _)| want.contains(p))))
    }

    /// Sequence position of a source frame, or an error that names the nearest ones read.
    pub fn position_of(&self, source_frame: u32, what: &str) -> Result<u32> {
        if let Some(p) = self.sampling.position(source_frame) {
            return Ok(p);
        }
        let sf = &self.sampling.source_frames;
        let i = sf.partition_point(|&f| f < source_frame);
        let near: Vec<String> = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| sf.get(k))
            .map(|f| f.to_string())
            .collect();
        bail!(
            "{what}: source frame {source_frame} is not among the frames read{} (nearest: {})",
            match self.fps {
                Some(f) => format!(" at {f} fps"),
                None => String::new(),
            },
            if near.is_empty() {
                "none".to_string()
            } else {
                near.join(", ")
            }
        )
    }
}

fn options(fps: Option<f64>, max_side: Option<u32>) -> SourceOptions {
    SourceOptions {
        fps,
        resize: max_side.map(Resize::MaxSide),
        ..SourceOptions::default()
    }
}

/// SHA-256 of an MP4 file; of a frame folder, of `"<name> <sha256>\n"` per image file in name
/// order (as `showtell synth` records frame folders).
pub fn input_sha256(path: &Path) -> Result<String> {
    if path.is_file() {
        return util::sha256_file(path);
    }
    let mut names: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("listing {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    names.sort_by(|a, b| natord::compare(&a.to_string_lossy(), &b.to_string_lossy()));
    util::frames_sha256(&names)
}

/// SHA-256 of the installed model files, keyed `model:<id>` (from each model's `asset.json`).
pub fn model_hashes(
    paths: &ModelPaths,
    ids: &[ModelId],
) -> Result<std::collections::BTreeMap<String, String>> {
    Ok(paths
        .refs_of(ids)?
        .into_iter()
        .map(|r| (format!("model:{}", r.id), r.onnx_sha256))
        .collect())
}
