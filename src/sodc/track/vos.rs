//! Semi-supervised video object segmentation with the tracker (the DAVIS protocol: the first
//! frame's mask is given, every later frame is predicted), to measure it with `eval-vos`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};

use super::features::{FeatureExtractor, FeatureStore};
use super::propagate::{PassSeed, run_pass};
use super::run::{Timings, TrackerConfig, compute_features, masks_of};
use crate::eval::vos::load_mask_png;
use crate::primitives::Mask;
use crate::video::{FolderSource, SourceOptions};

/// Masks of a frame folder, one per frame, starting from `first_mask` on the first frame.
pub struct VosResult {
    /// File stems of the frames (`00000`, …), in order.
    pub names: Vec<String>,
    pub masks: Vec<Mask>,
    pub timings: Timings,
}

/// Track the object of `first_mask` (a PNG, any non-zero pixel is the object) through the
/// JPEG/PNG frames of `frames_dir`.
pub fn track_folder(
    frames_dir: &Path,
    first_mask: &Path,
    extractor: &FeatureExtractor,
    cfg: &TrackerConfig,
    progress: bool,
) -> Result<VosResult> {
    let start = std::time::Instant::now();
    let src = FolderSource::open(frames_dir, &SourceOptions::default())
        .with_context(|| format!("opening the frames in {}", frames_dir.display()))?;
    let names: Vec<String> = src
        .files()
        .iter()
        .map(|f| {
            f.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    let (w, h) = (src.info().output_width, src.info().output_height);
    let mask = load_mask_png(first_mask)?;
    ensure!(
        mask.width() == w && mask.height() == h,
        "first mask {} is {}x{}, the frames in {} are {w}x{h}",
        first_mask.display(),
        mask.width(),
        mask.height(),
        frames_dir.display()
    );
    ensure!(
        !mask.is_empty(),
        "first mask {} has no object pixels",
        first_mask.display()
    );
    let n = names.len() as u64;
    let pb = if progress {
        crate::util::progress(2 * n, "track-vos")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let store = FeatureStore::memory();
    let mut timings = Timings::default();
    use crate::video::VideoSource;
    let frames = src
        .enumerate()
        .map(|(i, f)| f.map(|f| (i as u32, f.image)).map_err(anyhow::Error::from));
    let num = compute_features(frames, extractor, &store, &mut timings, &|| pb.inc(1))?;
    let order: Vec<u32> = (0..num).collect();
    let seed = PassSeed {
        frame: 0,
        mask,
        score: 1.0,
    };
    let get = |f: u32| store.load(f);
    let wall = std::time::Instant::now();
    let (points, pass) = run_pass(&order, &[seed], &get, (w, h), &cfg.propagation, &|| {
        pb.inc(1)
    })?;
    pb.finish_and_clear();
    timings.passes_ms = wall.elapsed().as_secs_f64() * 1e3;
    timings.forward = pass;
    let masks = masks_of(&points[0], num, (w, h))?;
    timings.total_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok(VosResult {
        names,
        masks,
        timings,
    })
}

/// Write `<out>/<name>.png` masks (0/255) atomically as one directory.
pub fn write_masks(out: &Path, r: &VosResult) -> Result<PathBuf> {
    let staged = crate::util::StagedDir::new(out)?;
    for (name, m) in r.names.iter().zip(&r.masks) {
        let p = staged.path().join(format!("{name}.png"));
        let mut buf = std::io::Cursor::new(Vec::new());
        m.to_gray()
            .write_to(&mut buf, image::ImageFormat::Png)
            .with_context(|| format!("encoding {}", p.display()))?;
        crate::util::atomic_write(&p, buf.get_ref())?;
    }
    staged.commit()
}
