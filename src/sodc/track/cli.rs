//! `showtell sodc track` and `showtell sodc track-vos` (dispatched from `sodc::cli`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail, ensure};

use super::features::{CacheKey, FeatureCache, FeatureExtractor, FeatureStore, default_cache_root};
use super::run::{self, TrackerConfig};
use super::{VideoRef, vos};
use crate::models::{self, ModelId, runtime};
use crate::sodc::seed::SeedSet;
use crate::util;
use crate::video::{self, Resize, SourceOptions};

/// Tracker settings shared by both commands (defaults are the measured ones).
#[derive(clap::Args, Debug, Clone)]
pub struct TuneArgs {
    /// JSON file with a full tracker configuration (`TrackerConfig`); flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Analyse frames shrunk to at most this long side (masks stay at the video's size).
    #[arg(long)]
    pub analysis_max_side: Option<u32>,
    /// Search window half-size, in 8-pixel cells.
    #[arg(long)]
    pub radius: Option<usize>,
    #[arg(long)]
    pub top_k: Option<usize>,
    #[arg(long)]
    pub temperature: Option<f32>,
    /// Recent frames kept in memory.
    #[arg(long)]
    pub recent: Option<usize>,
    /// Share of the similarity from the stride-16 map (0..1).
    #[arg(long)]
    pub c4_weight: Option<f32>,
    /// Worker threads (backbone and propagation); default: all cores.
    #[arg(long)]
    pub threads: Option<usize>,
}

impl TuneArgs {
    fn config(&self) -> Result<TrackerConfig> {
        let mut c: TrackerConfig = match &self.config {
            Some(p) => util::read_json(p)?,
            None => TrackerConfig::default(),
        };
        let p = &mut c.propagation;
        if let Some(v) = self.radius {
            p.affinity.radius = v;
        }
        if let Some(v) = self.top_k {
            ensure!(v >= 1, "--top-k must be at least 1");
            p.affinity.top_k = v;
        }
        if let Some(v) = self.temperature {
            ensure!(v > 0.0, "--temperature must be positive");
            p.affinity.temperature = v;
        }
        if let Some(v) = self.recent {
            ensure!(v >= 1, "--recent must be at least 1");
            p.recent = v;
        }
        if let Some(v) = self.c4_weight {
            c.features.c4_weight = v;
        }
        if self.analysis_max_side.is_some() {
            c.features.max_side = self.analysis_max_side;
        }
        Ok(c)
    }

    /// The tracker's config and backbone, and the backbone's record (for the outputs).
    fn setup(&self) -> Result<(TrackerConfig, FeatureExtractor, Vec<models::ModelRef>)> {
        let cfg = self.config()?;
        let threads = self
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        ensure!(threads >= 1, "--threads must be at least 1");
        runtime::set_threads(threads);
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .ok();
        let paths = models::ensure(&[ModelId::EfficientNetLite0])?;
        let ex = FeatureExtractor::load(&paths, cfg.features.clone())?;
        Ok((cfg, ex, paths.refs()?))
    }
}

#[derive(clap::Args, Debug)]
pub struct TrackArgs {
    /// The demonstration: an MP4/MOV file or a folder of JPEG/PNG frames.
    #[arg(long)]
    pub video: PathBuf,
    /// Seeds from step 1 (`showtell-seeds/1`, JSON or gzipped JSON).
    #[arg(long)]
    pub seeds: PathBuf,
    /// Track set to write (`.json` or `.json.gz`).
    #[arg(long)]
    pub out: PathBuf,
    /// Subsample the video to this rate (default: the seed set's rate).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Read frames at this long side (default: the seed set's frame size).
    #[arg(long)]
    pub max_side: Option<u32>,
    /// Keep descriptors only in memory (no feature cache on disk).
    #[arg(long)]
    pub no_cache: bool,
    /// Feature cache directory (default `$SHOWTELL_CACHE/features` or the user cache).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Also write the timings as JSON here.
    #[arg(long)]
    pub timings: Option<PathBuf>,
    #[command(flatten)]
    pub tune: TuneArgs,
}

pub fn run_track(a: TrackArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let seeds = SeedSet::load(&a.seeds)?;
    ensure!(
        !seeds.seeds.is_empty(),
        "{} holds no seeds: nothing to track",
        a.seeds.display()
    );
    let (cfg, ex, backbone) = a.tune.setup()?;
    let v = &seeds.video;
    // Read the frames the way the seeder did: its rate and its frame size.
    let fps = match a.fps {
        Some(f) => Some(f),
        None if v.fps > 0.0 => Some(v.fps),
        None => None,
    };
    let resize = match a.max_side {
        Some(0) => bail!("--max-side must be at least 1"),
        Some(m) => Some(Resize::MaxSide(m)),
        None => Some(Resize::Exact {
            width: v.width,
            height: v.height,
        }),
    };
    let opts = SourceOptions {
        fps,
        resize,
        ..SourceOptions::default()
    };
    let src =
        video::open(&a.video, &opts).with_context(|| format!("opening {}", a.video.display()))?;
    let info = src.info().clone();
    ensure!(
        (info.output_width, info.output_height) == (v.width, v.height),
        "{} is read at {}x{}, but the seeds in {} were made on {}x{} frames (pass the seeder's --max-side)",
        a.video.display(),
        info.output_width,
        info.output_height,
        a.seeds.display(),
        v.width,
        v.height
    );
    ensure!(
        info.selected.len() == v.num_frames as usize,
        "{} yields {} frames at {:?} fps, but the seeds in {} describe {} (pass the seeder's --fps)",
        a.video.display(),
        info.selected.len(),
        fps,
        a.seeds.display(),
        v.num_frames
    );
    let sha = crate::sodc::seed::frames::input_sha256(&a.video)?;
    if let Some(s) = &v.sha256
        && *s != sha
    {
        tracing::warn!(
            "{} has SHA-256 {sha}, the seed set records {s}: the seeds may come from another video",
            a.video.display()
        );
    }
    let store = if a.no_cache {
        FeatureStore::memory()
    } else {
        let root = match &a.cache_dir {
            Some(d) => d.clone(),
            None => default_cache_root()?,
        };
        let key = CacheKey {
            video_sha256: sha.clone(),
            selection: format!("fps={fps:?};size={}x{}", v.width, v.height),
            backbone_sha256: ex.model_sha256.clone(),
            features: cfg.features.key(),
        };
        let cache = FeatureCache::open(&root, &key)?;
        tracing::info!("feature cache {}", cache.dir().display());
        FeatureStore::Disk(cache)
    };
    let frames = src.map(|f| f.map(|f| f.image).map_err(anyhow::Error::from));
    let (mut set, mut timings) = run::track_seeds(frames, &seeds, &ex, &cfg, &store, true)?;
    set.video = VideoRef {
        sha256: Some(sha),
        path: Some(a.video.display().to_string()),
        fps: if v.fps > 0.0 { v.fps } else { info.fps },
        ..v.clone()
    };
    set.models = models::merge_refs(&backbone, &set.models);
    set.save(&a.out)?;
    timings.total_ms = start.elapsed().as_secs_f64() * 1e3;
    if let Some(p) = &a.timings {
        util::write_json(p, &timings)?;
    }
    let points: usize = set.tracks.iter().map(|t| t.points.len()).sum();
    println!(
        "{} seeds → {} tracks, {} track points → {}",
        seeds.seeds.len(),
        set.tracks.len(),
        points,
        a.out.display()
    );
    println!("{}", timings.summary());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct TrackVosArgs {
    /// Folder of the sequence's JPEG/PNG frames.
    #[arg(long)]
    pub frames: PathBuf,
    /// The object's mask on the first frame (PNG; any non-zero pixel is the object).
    #[arg(long)]
    pub first_mask: PathBuf,
    /// Output folder of `<frame name>.png` masks (0/255), replaced atomically.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the timings as JSON here.
    #[arg(long)]
    pub timings: Option<PathBuf>,
    #[command(flatten)]
    pub tune: TuneArgs,
}

pub fn run_track_vos(a: TrackVosArgs) -> Result<()> {
    let (cfg, ex, _) = a.tune.setup()?;
    let r = vos::track_folder(&a.frames, &a.first_mask, &ex, &cfg, true)?;
    vos::write_masks(&a.out, &r)?;
    if let Some(p) = &a.timings {
        util::write_json(p, &r.timings)?;
    }
    println!("{} masks → {}", r.masks.len(), a.out.display());
    println!("{}", r.timings.summary());
    Ok(())
}
