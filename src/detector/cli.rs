//! `showtell train` and `showtell detect`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail, ensure};
use clap::Args;
use serde::Serialize;

use super::augment::AugmentParams;
use super::backbone::{EffNetBackbone, FeatureExtractor};
use super::data::{Dataset, ImageRef, annotation_file, is_coco, load_images};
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
    /// Frames of the place the detector will work in, with none of the objects (a video, a
    /// folder of JPEG/PNG images, or a COCO dataset without annotations, such as `showtell
    /// synth --workspace-of` writes); repeatable. Every region of them is background, and
    /// copy-paste puts the objects onto them. Training only: validation stays on the dataset.
    #[arg(long)]
    pub negatives: Vec<PathBuf>,
    /// Take every N-th frame of each --negatives source.
    #[arg(long, default_value_t = 1)]
    pub negatives_every: usize,
    /// The paper's fast on-robot setting: 5 epochs.
    #[arg(long)]
    pub fast: bool,
    /// Epochs (default 20, or 5 with --fast; the paper used 10).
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
    /// Augmented copies of each training image whose features are computed once (with
    /// augmentation on); training draws among them and the original.
    #[arg(long, default_value_t = 2)]
    pub aug_variants: usize,
    /// Let the neck read the backbone's c5 map too (slower: the backbone is then not cut at c4).
    #[arg(long)]
    pub with_c5: bool,
    /// Width of the box head's two FC layers (default 256).
    #[arg(long)]
    pub fc_dim: Option<usize>,
    /// RoIAlign output side in bins (default 7).
    #[arg(long)]
    pub roi_size: Option<usize>,
    /// Fraction of positives among the RoIs sampled per image (default 0.25).
    #[arg(long)]
    pub roi_positive_fraction: Option<f32>,
    /// Decay the learning rate to 0 along a cosine over the run (default: constant, as the paper).
    #[arg(long)]
    pub cosine_lr: bool,
    /// Largest in-plane rotation drawn by the affine augmentation, in degrees (default 180:
    /// any angle; the paper used 15).
    #[arg(long)]
    pub rotation_deg: Option<f32>,
    /// Resize frames by this factor before the backbone (training and detection; boxes are
    /// reported in the original pixels).
    #[arg(long)]
    pub input_scale: Option<f32>,
    /// Probability that an augmented copy gets objects cut out (by their masks) from other
    /// training frames pasted onto it (default 0.5; 0 turns copy-paste off).
    #[arg(long)]
    pub paste_p: Option<f32>,
    /// Largest hue shift of the colour jitter, in turns of the colour wheel (default 0: hues
    /// are kept, since colour tells look-alike parts apart; the paper used 0.1).
    #[arg(long)]
    pub hue: Option<f32>,
    /// EfficientNet-Lite0 ONNX (default: the model cache, fetched on first use).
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
    /// An image, a folder of images (JPEG/PNG, by name), an MP4/MOV video, or a COCO JSON (or
    /// dataset directory) whose images to run on.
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

fn load_backbone(path: Option<&Path>, threads: usize) -> Result<Arc<EffNetBackbone>> {
    EffNetBackbone::set_threads(threads);
    // The native c3/c4 path runs on rayon's global pool; `build_global` fails only when the
    // pool already exists (then its size stands).
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .ok();
    Ok(Arc::new(EffNetBackbone::load(path)?))
}

pub fn run_train(a: TrainArgs) -> Result<()> {
    let mut dataset = Dataset::load(&a.dataset)?;
    for p in &a.negatives {
        let k = dataset.add_negatives(p, a.negatives_every)?;
        tracing::info!("negatives: {k} frames of {}", p.display());
    }
    let n_threads = threads(a.threads);
    let backbone = load_backbone(a.backbone.as_deref(), n_threads)?;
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
        augment: (!a.eval_protocol).then(|| {
            let mut p = AugmentParams::default();
            if let Some(r) = a.rotation_deg {
                p.rotation_deg = r;
            }
            if let Some(q) = a.paste_p {
                p.paste_p = q;
            }
            if let Some(h) = a.hue {
                p.hue = h;
            }
            p
        }),
        val_fraction: a.val_fraction,
        val_segments: a.val_segments,
        roi_channels: a.roi_channels,
        aug_variants: a.aug_variants,
        use_c5: a.with_c5,
        fc_dim: a.fc_dim,
        roi_size: a.roi_size,
        roi_positive_fraction: a.roi_positive_fraction,
        input_scale: a.input_scale,
        cosine_lr: a.cosine_lr,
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
        "training on {} ({} images, {} of them negatives, {} classes), {} epochs, {}",
        dataset.annotations_path.display(),
        dataset.items.len(),
        dataset.negatives,
        dataset.classes.len(),
        opts.epochs,
        if opts.augment.is_some() {
            "with augmentation"
        } else {
            "evaluation protocol (no augmentation)"
        }
    );
    // Feature caching runs one backbone pass per worker of the current rayon pool: `--threads`
    // bounds it as it bounds tract's executor.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(n_threads)
        .build()
        .context("starting the training threads")?;
    let report = pool.install(|| train(&dataset, backbone.as_ref(), &opts, &a.out, &STOP))?;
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
            format!(
                " (features include {} augmented copies per training image)",
                opts.aug_variants
            )
        } else {
            String::new()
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
    image_id: i64,
    category_id: i64,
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
    /// Image file, or `video#NNNNN`.
    name: String,
    /// Unique overlay file name (COCO datasets reuse frame names across scenes).
    overlay_name: String,
    image_id: i64,
    frame_index: usize,
    timestamp: Option<f64>,
}

type FrameIter = Box<dyn Iterator<Item = Result<(InputFrame, image::RgbImage)>>>;

fn is_image(p: &Path) -> bool {
    matches!(extension(p).as_str(), "jpg" | "jpeg" | "png")
}

fn extension(p: &Path) -> String {
    p.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default()
}

fn overlay_name(path: &Path, index: usize) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    format!("{}.jpg", stem.unwrap_or_else(|| index.to_string()))
}

fn read_image(p: &Path) -> Result<image::RgbImage> {
    Ok(image::open(p)
        .with_context(|| format!("reading {}", p.display()))?
        .to_rgb8())
}

/// The frames to run on and their count; images are decoded as they are consumed (a COCO
/// dataset's video frames are decoded up front, each video once).
fn list_inputs(input: &Path, fps: Option<f64>) -> Result<(usize, FrameIter)> {
    let ts = move |i: usize| fps.map(|f| i as f64 / f);
    let is_coco = is_coco(input);
    if input.is_dir() && !is_coco {
        let mut files: Vec<PathBuf> = std::fs::read_dir(input)
            .with_context(|| format!("listing {}", input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        files.sort();
        ensure!(
            !files.is_empty(),
            "{}: no JPEG or PNG files (and no COCO annotation file)",
            input.display()
        );
        let n = files.len();
        let it = files.into_iter().enumerate().map(move |(i, path)| {
            let img = read_image(&path)?;
            let f = InputFrame {
                overlay_name: overlay_name(&path, i),
                name: path.display().to_string(),
                image_id: i as i64,
                frame_index: i,
                timestamp: ts(i),
            };
            Ok((f, img))
        });
        return Ok((n, Box::new(it)));
    }
    ensure!(
        input.exists(),
        "{} not found (expected an image, a folder, a video or a COCO JSON)",
        input.display()
    );
    if is_coco {
        let ann = annotation_file(input)?;
        let gt = crate::coco::CocoGt::load(&ann)?;
        let root = ann.parent().unwrap_or(Path::new("."));
        let mut images = gt.images;
        images.sort_by_key(|im| (im.frame_index.unwrap_or(usize::MAX), im.id));
        let mut frames = Vec::with_capacity(images.len());
        let mut refs = Vec::with_capacity(images.len());
        for (i, im) in images.into_iter().enumerate() {
            let name = im.file_name.with_context(|| {
                format!("{}: image id {} has no file_name", ann.display(), im.id)
            })?;
            refs.push(ImageRef::parse(root, &name)?);
            let frame_index = im.frame_index.unwrap_or(i);
            frames.push(InputFrame {
                overlay_name: format!("{}.jpg", name.replace(['/', '\\', '#', '.'], "_")),
                name,
                image_id: im.id,
                frame_index,
                timestamp: ts(frame_index),
            });
        }
        let n = frames.len();
        let it: FrameIter = if refs.iter().all(|r| matches!(r, ImageRef::File(_))) {
            Box::new(frames.into_iter().zip(refs).map(|(f, r)| match r {
                ImageRef::File(p) => Ok((f, read_image(&p)?)),
                ImageRef::VideoFrame { .. } => bail!("internal: video frame in a file list"),
            }))
        } else {
            let imgs = load_images(&refs)?;
            Box::new(frames.into_iter().zip(imgs).map(Ok))
        };
        return Ok((n, it));
    }
    match extension(input).as_str() {
        "jpg" | "jpeg" | "png" => {
            let f = InputFrame {
                overlay_name: overlay_name(input, 0),
                name: input.display().to_string(),
                image_id: 0,
                frame_index: 0,
                timestamp: ts(0),
            };
            Ok((
                1,
                Box::new(std::iter::once(read_image(input).map(|i| (f, i)))),
            ))
        }
        _ => {
            let opts = crate::video::SourceOptions {
                folder_fps: fps,
                ..Default::default()
            };
            let src = crate::video::open(input, &opts)
                .with_context(|| format!("opening {} as a video", input.display()))?;
            let n = src.info().selected.len();
            let stem = input
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let path = input.display().to_string();
            let it = src.map(move |fr| {
                let fr = fr.with_context(|| format!("decoding {path}"))?;
                let f = InputFrame {
                    name: format!("{path}#{:05}", fr.index),
                    overlay_name: format!("{stem}_{:05}.jpg", fr.index),
                    image_id: fr.index as i64,
                    frame_index: fr.index,
                    timestamp: Some(fr.timestamp),
                };
                Ok((f, fr.image))
            });
            Ok((n, Box::new(it)))
        }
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
    let (count, frames) = list_inputs(&a.input, a.fps)?;
    let pb = util::progress(count as u64, "detect");
    let mut results = Vec::new();
    let mut total = std::time::Duration::ZERO;
    let sheet_every = count.div_ceil(12).max(1);
    let mut tiles = Vec::new();
    let mut n_frames = 0usize;
    for (k, fr) in frames.enumerate() {
        let (f, img) = fr?;
        let t = std::time::Instant::now();
        let (dets, _) = det.detect_timed(&img)?;
        total += t.elapsed();
        n_frames += 1;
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
                file_name: f.name.clone(),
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
        n_frames,
        total.as_secs_f64() * 1e3 / n_frames.max(1) as f64,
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
