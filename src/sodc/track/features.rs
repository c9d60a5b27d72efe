//! Per-frame dense descriptors for label propagation: EfficientNet-Lite0 c3 (stride 8) joined
//! with c4 (stride 16, upsampled), each part L2-normalised, one unit vector per stride-8 cell.
//!
//! The backbone runs once per frame and the result is shared by every seed; an optional disk
//! cache (f16, keyed by video, frame, backbone and settings) makes re-runs skip the backbone.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::models::{Backbone, ModelId, ModelPaths, imgops};

/// Cell size of the descriptor grid in analysis pixels (c3's stride).
pub const CELL: usize = 8;
const C3_DIM: usize = 40;
const C4_DIM: usize = 112;
/// The backbone's input sides must be multiples of its largest stride.
const PAD: usize = 32;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FeatureConfig {
    /// Share of the cosine similarity that comes from c4 (0 = c3 only, 1 = c4 only).
    pub c4_weight: f32,
    /// Analyse frames shrunk so their longer side is at most this (None: as given).
    pub max_side: Option<u32>,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            c4_weight: 0.5,
            max_side: None,
        }
    }
}

impl FeatureConfig {
    /// Channels of one descriptor.
    pub fn dim(&self) -> usize {
        match (self.c4_weight <= 0.0, self.c4_weight >= 1.0) {
            (true, _) => C3_DIM,
            (_, true) => C4_DIM,
            _ => C3_DIM + C4_DIM,
        }
    }

    /// Stable text of everything that changes the descriptors (part of the cache key).
    pub fn key(&self) -> String {
        // `native`: computed by `models::effnet_native`, whose sums differ from tract's in the
        // last bits, so descriptors cached from the tract runner are not mixed in. `code`: the
        // sources that compute descriptors (build.rs), so another build's are not either.
        format!(
            "c4w={:.4};max_side={:?};native;code={}",
            self.c4_weight,
            self.max_side,
            &env!("SHOWTELL_DESCRIPTOR_SOURCE_SHA256")[..16]
        )
    }

    /// The size frames are analysed at.
    pub fn analysis_size(&self, w: u32, h: u32) -> (u32, u32) {
        match self.max_side {
            Some(m) => crate::video::Resize::MaxSide(m).apply(w, h),
            None => (w, h),
        }
    }
}

/// One frame's descriptors: `dim` planes of `gw × gh` cells (channel-major, so correlation loops
/// run along contiguous rows), every cell a unit vector (or zero where the backbone gave zero).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameFeatures {
    pub gw: usize,
    pub gh: usize,
    pub dim: usize,
    pub data: Vec<f32>,
    /// Size of the image the backbone saw (before padding to ×32).
    pub analysis_size: (u32, u32),
}

impl FrameFeatures {
    pub fn cells(&self) -> usize {
        self.gw * self.gh
    }

    /// Channel `c` as a `gh × gw` plane.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.cells();
        &self.data[c * n..(c + 1) * n]
    }

    /// The descriptor of cell `i` (gathered across planes).
    pub fn vector(&self, i: usize) -> Vec<f32> {
        let n = self.cells();
        (0..self.dim).map(|c| self.data[c * n + i]).collect()
    }

    /// Squared length of cell `i`'s descriptor (0 where the backbone gave nothing).
    pub fn vector_norm2(&self, i: usize) -> f32 {
        let n = self.cells();
        (0..self.dim).map(|c| self.data[c * n + i].powi(2)).sum()
    }

    /// The same descriptors on a grid twice as coarse (2×2 means, renormalised): the tracker's
    /// wide search, which reaches twice as far for a quarter of the cells.
    pub fn pooled2(&self) -> FrameFeatures {
        let (gw, gh) = (self.gw.div_ceil(2), self.gh.div_ceil(2));
        let m = gw * gh;
        let mut data = vec![0f32; self.dim * m];
        for c in 0..self.dim {
            let src = self.plane(c);
            let dst = &mut data[c * m..(c + 1) * m];
            for y in 0..self.gh {
                for x in 0..self.gw {
                    dst[(y / 2) * gw + x / 2] += src[y * self.gw + x];
                }
            }
        }
        let mut norm = vec![0f32; m];
        for c in 0..self.dim {
            for (i, v) in data[c * m..(c + 1) * m].iter().enumerate() {
                norm[i] += v * v;
            }
        }
        for c in 0..self.dim {
            for (i, v) in data[c * m..(c + 1) * m].iter_mut().enumerate() {
                *v = if norm[i] > 0.0 {
                    *v / norm[i].sqrt()
                } else {
                    0.0
                };
            }
        }
        FrameFeatures {
            gw,
            gh,
            dim: self.dim,
            data,
            analysis_size: self.analysis_size,
        }
    }

    /// Test scenes: `cell(x, y)` gives each cell's descriptor (row by row), scattered into the
    /// channel-major planes; analysed at 8 pixels per cell.
    #[cfg(test)]
    pub(crate) fn from_cells(
        gw: usize,
        gh: usize,
        dim: usize,
        mut cell: impl FnMut(usize, usize) -> Vec<f32>,
    ) -> Self {
        let n = gw * gh;
        let mut data = vec![0f32; dim * n];
        for y in 0..gh {
            for x in 0..gw {
                let v = cell(x, y);
                debug_assert_eq!(v.len(), dim);
                for (c, a) in v.into_iter().enumerate() {
                    data[c * n + y * gw + x] = a;
                }
            }
        }
        Self {
            gw,
            gh,
            dim,
            data,
            analysis_size: (gw as u32 * 8, gh as u32 * 8),
        }
    }

    fn check(&self) -> Result<()> {
        ensure!(
            self.data.len() == self.dim * self.cells(),
            "feature buffer has {} values, expected {}×{}×{}",
            self.data.len(),
            self.dim,
            self.gh,
            self.gw
        );
        Ok(())
    }
}

/// Runs the backbone cut at c3/c4 (the stride-32 stages and the 1280-channel head are never
/// computed: they are a quarter of the network's cost and too coarse for masks).
pub struct FeatureExtractor {
    /// SHA-256 of the ONNX file (cache key).
    pub model_sha256: String,
    pub config: FeatureConfig,
    backbone: Backbone,
}

impl FeatureExtractor {
    pub fn load(paths: &ModelPaths, config: FeatureConfig) -> Result<Self> {
        Self::from_file(&paths.onnx(ModelId::EfficientNetLite0)?, config)
    }

    pub fn from_file(model: &Path, config: FeatureConfig) -> Result<Self> {
        ensure!(
            (0.0..=1.0).contains(&config.c4_weight),
            "c4 weight {} is outside 0..=1",
            config.c4_weight
        );
        ensure!(
            config.max_side.is_none_or(|m| m >= PAD as u32),
            "analysis max side {:?} is below {PAD} pixels",
            config.max_side
        );
        let model_sha256 = crate::util::sha256_file(model)
            .with_context(|| format!("{} (run `showtell models fetch`)", model.display()))?;
        Ok(Self {
            model_sha256,
            config,
            backbone: Backbone::from_file(model)?,
        })
    }

    /// Descriptors of `img` (resized to the analysis size first).
    pub fn extract(&self, img: &RgbImage) -> Result<FrameFeatures> {
        ensure!(img.width() > 0 && img.height() > 0, "empty image");
        let (aw, ah) = self.config.analysis_size(img.width(), img.height());
        let small;
        let img = if (aw, ah) != img.dimensions() {
            small = imgops::resize_rgb(img, aw, ah);
            &small
        } else {
            img
        };
        // `features_c4` checks the channel counts and that c3/c4 are the padded image at
        // strides 8 (`CELL`) and 16.
        let f = self.backbone.features_c4(img)?;
        let (gw, gh) = (f.c3.width, f.c3.height);
        let (c3, c4) = (&f.c3.data, &f.c4.data);
        let wt = self.config.c4_weight;
        let n = gw * gh;
        let mut data = Vec::with_capacity(self.config.dim() * n);
        if wt < 1.0 {
            let mut part = c3.to_vec();
            normalise_cells(&mut part, C3_DIM, n, (1.0 - wt).sqrt());
            data.extend_from_slice(&part);
        }
        if wt > 0.0 {
            let (sw, sh) = (gw / 2, gh / 2);
            let mut part = Vec::with_capacity(C4_DIM * n);
            for c in 0..C4_DIM {
                part.extend(imgops::resize_f32(
                    &c4[c * sw * sh..(c + 1) * sw * sh],
                    sw,
                    sh,
                    gw,
                    gh,
                ));
            }
            normalise_cells(&mut part, C4_DIM, n, wt.sqrt());
            data.extend_from_slice(&part);
        }
        let f = FrameFeatures {
            gw,
            gh,
            dim: self.config.dim(),
            data,
            analysis_size: (aw, ah),
        };
        f.check()?;
        Ok(f)
    }
}

/// Scale every cell's `dim`-vector of a channel-major buffer to length `len`.
fn normalise_cells(data: &mut [f32], dim: usize, cells: usize, len: f32) {
    let mut norm = vec![0f32; cells];
    for c in 0..dim {
        for (n, v) in norm.iter_mut().zip(&data[c * cells..(c + 1) * cells]) {
            *n += v * v;
        }
    }
    for n in &mut norm {
        *n = if *n > 1e-12 { len / n.sqrt() } else { 0.0 };
    }
    for c in 0..dim {
        for (v, n) in data[c * cells..(c + 1) * cells].iter_mut().zip(&norm) {
            *v *= n;
        }
    }
}

const MAGIC: &[u8; 8] = b"STFEAT1\n";

/// Descriptors on disk, one f16 file per frame, in a directory named by the hash of everything
/// they depend on; a file that does not parse is treated as missing and rewritten.
pub struct FeatureCache {
    dir: PathBuf,
}

/// What cached descriptors depend on.
#[derive(Clone, Debug, Serialize)]
pub struct CacheKey {
    /// SHA-256 of the video file (or of the frame list).
    pub video_sha256: String,
    /// How frames were selected and sized before analysis (fps, resize).
    pub selection: String,
    pub backbone_sha256: String,
    pub features: String,
}

impl CacheKey {
    fn digest(&self) -> String {
        let text = format!(
            "{}\n{}\n{}\n{}\n",
            self.video_sha256, self.selection, self.backbone_sha256, self.features
        );
        crate::util::sha256_bytes(text.as_bytes())[..24].to_string()
    }
}

/// `$SHOWTELL_CACHE/features`, else `<user cache dir>/showtell/features`.
pub fn default_cache_root() -> Result<PathBuf> {
    Ok(crate::util::cache_root()?.join("features"))
}

impl FeatureCache {
    pub fn open(root: &Path, key: &CacheKey) -> Result<Self> {
        let dir = root.join(key.digest());
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let k = dir.join("key.json");
        if !k.exists() {
            crate::util::write_json(&k, key)?;
        }
        Ok(Self { dir })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, frame: u32) -> PathBuf {
        self.dir.join(format!("{frame:06}.f16"))
    }

    pub fn get(&self, frame: u32) -> Option<FrameFeatures> {
        let mut bytes = Vec::new();
        std::fs::File::open(self.path(frame))
            .ok()?
            .read_to_end(&mut bytes)
            .ok()?;
        match decode(&bytes) {
            Ok(f) => Some(f),
            Err(e) => {
                tracing::warn!(
                    "ignoring cached features {}: {e:#}",
                    self.path(frame).display()
                );
                None
            }
        }
    }

    pub fn put(&self, frame: u32, f: &FrameFeatures) -> Result<()> {
        crate::util::atomic_write(&self.path(frame), &encode(f))
    }
}

/// Where a run keeps each frame's descriptors between the passes: the disk cache, or memory
/// (f16, half the size of the f32 maps) when caching is off.
pub enum FeatureStore {
    Disk(FeatureCache),
    Memory(Mutex<HashMap<u32, Arc<Vec<u8>>>>),
}

impl FeatureStore {
    pub fn memory() -> Self {
        FeatureStore::Memory(Mutex::new(HashMap::new()))
    }

    pub fn get(&self, frame: u32) -> Result<Option<FrameFeatures>> {
        match self {
            FeatureStore::Disk(c) => Ok(c.get(frame)),
            FeatureStore::Memory(m) => {
                let bytes = m
                    .lock()
                    .map_err(|_| anyhow::anyhow!("feature store poisoned"))?
                    .get(&frame)
                    .cloned();
                bytes.map(|b| decode(&b)).transpose()
            }
        }
    }

    pub fn put(&self, frame: u32, f: &FrameFeatures) -> Result<()> {
        match self {
            FeatureStore::Disk(c) => c.put(frame, f),
            FeatureStore::Memory(m) => {
                m.lock()
                    .map_err(|_| anyhow::anyhow!("feature store poisoned"))?
                    .insert(frame, Arc::new(encode(f)));
                Ok(())
            }
        }
    }

    /// The descriptors of `frame`, which must have been stored.
    pub fn load(&self, frame: u32) -> Result<Arc<FrameFeatures>> {
        self.get(frame)?
            .map(Arc::new)
            .with_context(|| format!("no descriptors stored for frame {frame}"))
    }
}

fn encode(f: &FrameFeatures) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + 20 + 2 * f.data.len());
    out.extend_from_slice(MAGIC);
    for v in [
        f.gw as u32,
        f.gh as u32,
        f.dim as u32,
        f.analysis_size.0,
        f.analysis_size.1,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in &f.data {
        out.extend_from_slice(&half::f16::from_f32(*v).to_le_bytes());
    }
    out
}

fn decode(bytes: &[u8]) -> Result<FrameFeatures> {
    ensure!(
        bytes.len() >= 28 && &bytes[..8] == MAGIC,
        "not a feature file"
    );
    let u = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let (gw, gh, dim) = (u(8) as usize, u(12) as usize, u(16) as usize);
    let n = gw
        .checked_mul(gh)
        .and_then(|c| c.checked_mul(dim))
        .context("feature size overflows")?;
    if bytes.len() != 28 + 2 * n {
        bail!(
            "{} bytes for {dim}×{gh}×{gw} values (expected {})",
            bytes.len(),
            28 + 2 * n
        );
    }
    let data = bytes[28..]
        .chunks_exact(2)
        .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
        .collect();
    let f = FrameFeatures {
        gw,
        gh,
        dim,
        data,
        analysis_size: (u(20), u(24)),
    };
    f.check()?;
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(gw: usize, gh: usize, dim: usize) -> FrameFeatures {
        let mut data: Vec<f32> = (0..gw * gh * dim)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        normalise_cells(&mut data, dim, gw * gh, 1.0);
        FrameFeatures {
            gw,
            gh,
            dim,
            data,
            analysis_size: (gw as u32 * 8 - 3, gh as u32 * 8),
        }
    }

    #[test]
    fn cells_are_unit_vectors() {
        let f = sample(5, 4, 7);
        for i in 0..f.cells() {
            let n: f32 = f.vector(i).iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-5, "cell {i}: {n}");
        }
    }

    #[test]
    fn cache_round_trips_in_f16_and_ignores_damage() {
        let root = tempfile::tempdir().unwrap();
        let key = CacheKey {
            video_sha256: "v".into(),
            selection: "all".into(),
            backbone_sha256: "b".into(),
            features: FeatureConfig::default().key(),
        };
        let cache = FeatureCache::open(root.path(), &key).unwrap();
        let f = sample(6, 3, 9);
        assert!(cache.get(4).is_none());
        cache.put(4, &f).unwrap();
        let g = cache.get(4).unwrap();
        assert_eq!(
            (g.gw, g.gh, g.dim, g.analysis_size),
            (6, 3, 9, f.analysis_size)
        );
        let err = f
            .data
            .iter()
            .zip(&g.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(err < 1e-3, "f16 error {err}");
        // Another key, another directory.
        let other = FeatureCache::open(
            root.path(),
            &CacheKey {
                video_sha256: "w".into(),
                ..key.clone()
            },
        )
        .unwrap();
        assert_ne!(other.dir(), cache.dir());
        assert!(other.get(4).is_none());
        // A truncated file is a miss, not an error.
        std::fs::write(cache.path(5), &encode(&f)[..40]).unwrap();
        assert!(cache.get(5).is_none());
    }

    #[test]
    fn config_dims_and_sizes() {
        let c = FeatureConfig {
            c4_weight: 0.0,
            max_side: Some(640),
        };
        assert_eq!(c.dim(), 40);
        assert_eq!(c.analysis_size(1280, 720), (640, 360));
        assert_eq!(FeatureConfig::default().dim(), 152);
        assert!(
            FeatureExtractor::from_file(Path::new("/nonexistent.onnx"), c)
                .err()
                .is_some_and(|e| format!("{e:#}").contains("/nonexistent.onnx"))
        );
    }
}
