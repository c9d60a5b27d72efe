//! `showtell train` and `showtell detect`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail, ensure};
use clap::Args;
use serde::Serialize;

use super::augment::AugmentParams;
use super::backbone::{FeatureExtractor, TractBackbone};
use super::data::{CocoFile, Dataset};
use super::train::{TrainOptions, train};
use super::{Detection, Detector};
use crate::primitives::draw::{contact_sheet, draw_labeled_box, palette};
use crate::util;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// COCO dataset: a directory with annotations.json (or coco_gt.json), or the JSON file.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Model directory to write (model.json, weights, last.json).
    #[arg(long)]
    pub out: PathBuf,
    /// The paper's fast on-robot setting: 5 epochs.
    #[arg(long)]
    pub fast: bool,
    /// Epochs (default 10, or 5 with --fast).
    #[arg(long)]
    pub epochs: Option<usize>,
    #[arg(long, default_value_t = 10)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train without augmentation, as the paper's evaluation did.
    #[arg(long)]
    pub eval_protocol: bool,
    /// Fraction of each time segment held out for validation.
    #[arg(long, default_value_t = 0.15)]
    pub val_fraction: f32,
    /// Number of contiguous time segments the validation frames are taken from.
    #[arg(long, default_value_t = 5)]
    pub val_segments: usize,
    /// Channels of the thin map RoIs are pooled from (default 64).
    #[arg(long)]
    pub roi_channels: Option<usize>,
    /// EfficientNet-Lite0 ONNX (default: $SHOWTELL_BACKBONE, else the model cache).
    #[arg(long)]
    pub backbone: Option<PathBuf>,
    /// Threads for the backbone (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// Model directory written by `showtell train`.
    #[arg(long)]
    pub model: PathBuf,
    /// An image, a folder of images (JPEG/PNG, by name), or a COCO JSON whose images to run on.
    pub input: PathBuf,
    /// Results JSON (COCO results with labels, xyxy boxes and frame indices).
    #[arg(long, default_value = "detections.json")]
    pub out: PathBuf,
    /// Also write each frame with its boxes drawn into this folder.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Also write a contact sheet (PNG) of 12 evenly spaced frames with their detections.
    #[arg(long)]
    pub sheet: Option<PathBuf>,
    /// Keep detections scoring above this.
    #[arg(long)]
    pub score_thresh: Option<f32>,
    /// Per-class NMS IoU threshold.
    #[arg(long)]
    pub nms: Option<f32>,
    #[arg(long)]
    pub max_detections: Option<usize>,
    /// Frames per second of a frame folder, for timestamps.
    #[arg(long)]
    pub fps: Option<f64>,
    #[arg(long)]
    pub backbone: Option<PathBuf>,
    #[arg(long)]
    pub threads: Option<usize>,
}

fn threads(n: Option<usize>) -> usize {
    n.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn load_backbone(path: Option<&Path>, threads: usize) -> Result<Arc<TractBackbone>> {
    let p = TractBackbone::locate(path)?;
    TractBackbone::set_threads(threads);
    Ok(Arc::new(TractBackbone::from_file(&p)?))
}

pub fn run_train(a: TrainArgs) -> Result<()> {
    let dataset = Dataset::load(&a.dataset)?;
    let backbone = load_backbone(a.backbone.as_deref(), threads(a.threads))?;
    let base = if a.fast {
        TrainOptions::fast()
    } else {
        TrainOptions::default()
    };
    let opts = TrainOptions {
        epochs: a.epochs.unwrap_or(base.epochs),
        batch_size: a.batch_size,
        lr: a.lr,
        seed: a.seed,
        augment: (!a.eval_protocol).then(AugmentParams::default),
        val_fraction: a.val_fraction,
        val_segments: a.val_segments,
        roi_channels: a.roi_channels,
    };
    static STOP: AtomicBool = AtomicBool::new(false);
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            // Second Ctrl-C: the checkpoints on disk are complete at every instant.
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: stopping after this step (Ctrl-C again to quit now)");
    })
    .context("installing the Ctrl-C handler")?;
    tracing::info!(
        "training on {} ({} images, {} classes), {} epochs, {}",
        dataset.annotations_path.display(),
        dataset.items.len(),
        dataset.classes.len(),
        opts.epochs,
        if opts.augment.is_some() {
            "with augmentation"
        } else {
            "evaluation protocol (no augmentation)"
        }
    );
    let report = train(&dataset, backbone.as_ref(), &opts, &a.out, &STOP)?;
    let m = &report.best;
    eprintln!(
        "{} model in {}: best epoch {:?} (val mAP@.5 {}), cached features {:.1} s, training {:.1} s{}",
        if report.interrupted {
            "interrupted;"
        } else {
            "done:"
        },
        a.out.display(),
        m.training.best_epoch,
        m.training
            .log
            .iter()
            .find(|l| Some(l.epoch) == m.training.best_epoch)
            .and_then(|l| l.val_map50)
            .map(|v| format!("{v:.4}"))
            .unwrap_or_else(|| "n/a".into()),
        report.feature_seconds,
        report.train_seconds,
        if opts.augment.is_some() {
            " (augmented images' features computed inside training)"
        } else {
            ""
        }
    );
    if report.interrupted {
        // A usable model exists, but the run did not finish: let scripts notice.
        bail!(
            "training interrupted after epoch {}; {} holds the best epoch so far",
            m.training.epoch,
            a.out.display()
        );
    }
    Ok(())
}

/// One entry of the results file: COCO's result fields plus what a robot needs.
#[derive(Serialize)]
struct ResultEntry {
    image_id: u64,
    category_id: u64,
    /// COCO `[x, y, w, h]`.
    bbox: [f32; 4],
    score: f32,
    label: String,
    class: usize,
    bbox_xyxy: [f32; 4],
    file_name: String,
    frame_index: usize,
    timestamp: Option<f64>,
}

struct InputFrame {
    path: PathBuf,
    /// Unique overlay file name (COCO datasets reuse frame names across scenes).
    overlay_name: String,
    image_id: u64,
    frame_index: usize,
    timestamp: Option<f64>,
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref(),
        Some("jpg" | "jpeg" | "png")
    )
}

fn overlay_name(path: &Path, index: usize) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    format!("{}.jpg", stem.unwrap_or_else(|| index.to_string()))
}

fn list_inputs(input: &Path, fps: Option<f64>) -> Result<Vec<InputFrame>> {
    let ts = |i: usize| fps.map(|f| i as f64 / f);
    if input.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(input)
            .with_context(|| format!("listing {}", input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        files.sort();
        ensure!(
            !files.is_empty(),
            "{}: no JPEG or PNG files",
            input.display()
        );
        return Ok(files
            .into_iter()
            .enumerate()
            .map(|(i, path)| InputFrame {
                overlay_name: overlay_name(&path, i),
                path,
                image_id: i as u64,
                frame_index: i,
                timestamp: ts(i),
            })
            .collect());
    }
    ensure!(input.is_file(), "{} not found", input.display());
    let ext = input
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "json" => {
            let coco: CocoFile = util::read_json(input)?;
            let root = input.parent().unwrap_or(Path::new("."));
            let mut images = coco.images;
            images.sort_by_key(|im| (im.frame_index.unwrap_or(usize::MAX), im.id));
            Ok(images
                .into_iter()
                .enumerate()
                .map(|(i, im)| InputFrame {
                    overlay_name: format!(
                        "{}.jpg",
                        Path::new(&im.file_name)
                            .with_extension("")
                            .to_string_lossy()
                            .replace(['/', '\\'], "_")
                    ),
                    path: root.join(&im.file_name),
                    image_id: im.id,
                    frame_index: im.frame_index.unwrap_or(i),
                    timestamp: im.timestamp.or(ts(im.frame_index.unwrap_or(i))),
                })
                .collect())
        }
        "jpg" | "jpeg" | "png" => Ok(vec![InputFrame {
            overlay_name: overlay_name(input, 0),
            path: input.to_path_buf(),
            image_id: 0,
            frame_index: 0,
            timestamp: ts(0),
        }]),
        "mp4" | "mov" | "m4v" => bail!(
            "{}: video input is not wired in yet (src/video); decode it to a frame folder and pass that",
            input.display()
        ),
        _ => bail!(
            "{}: unsupported input (expected an image, a folder of images, or a COCO JSON)",
            input.display()
        ),
    }
}

pub fn run_detect(a: DetectArgs) -> Result<()> {
    let backbone = load_backbone(a.backbone.as_deref(), threads(a.threads))?;
    let mut det = Detector::load(&a.model, backbone as Arc<dyn FeatureExtractor>)?;
    if let Some(v) = a.score_thresh {
        ensure!(
            (0.0..1.0).contains(&v),
            "--score-thresh must be in [0, 1), got {v}"
        );
        det.params.score_thresh = v;
    }
    if let Some(v) = a.nms {
        ensure!((0.0..=1.0).contains(&v), "--nms must be in [0, 1], got {v}");
        det.params.nms = v;
    }
    if let Some(v) = a.max_detections {
        det.params.max_detections = v;
    }
    let frames = list_inputs(&a.input, a.fps)?;
    let pb = util::progress(frames.len() as u64, "detect");
    let mut results = Vec::new();
    let mut total = std::time::Duration::ZERO;
    let sheet_every = frames.len().div_ceil(12).max(1);
    let mut tiles = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let img = image::open(&f.path)
            .with_context(|| format!("reading {}", f.path.display()))?
            .to_rgb8();
        let t = std::time::Instant::now();
        let (dets, _) = det.detect_timed(&img)?;
        total += t.elapsed();
        let name = f
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let want_tile = a.sheet.is_some() && k % sheet_every == 0;
        if a.overlay.is_some() || want_tile {
            let mut canvas = img.clone();
            draw_detections(&mut canvas, &dets);
            if let Some(dir) = &a.overlay {
                util::save_image(&dir.join(&f.overlay_name), &canvas)?;
            }
            if want_tile {
                tiles.push((canvas, format!("{} ({} det.)", f.frame_index, dets.len())));
            }
        }
        for d in dets {
            results.push(ResultEntry {
                image_id: f.image_id,
                category_id: d.category_id,
                bbox: d.bbox.to_xywh(),
                score: d.score,
                label: d.label,
                class: d.class,
                bbox_xyxy: [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1],
                file_name: name.clone(),
                frame_index: f.frame_index,
                timestamp: f.timestamp,
            });
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    util::write_json(&a.out, &results)?;
    if let Some(p) = &a.sheet {
        util::save_image(p, &contact_sheet(&tiles, 4, 320))?;
    }
    eprintln!(
        "{} detections on {} frames ({:.1} ms per frame) → {}",
        results.len(),
        frames.len(),
        total.as_secs_f64() * 1e3 / frames.len().max(1) as f64,
        a.out.display()
    );
    Ok(())
}

/// Boxes with "label score" captions in the class colours.
pub fn draw_detections(img: &mut image::RgbImage, dets: &[Detection]) {
    for d in dets {
        draw_labeled_box(
            img,
            &d.bbox,
            &format!("{} {:.2}", d.label, d.score),
            palette(d.class),
        );
    }
}
