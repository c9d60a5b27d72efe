//! Training: feature caching, the epoch loop with augmentation, validation, checkpoints.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use half::f16;
use image::RgbImage;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::augment::{AugmentParams, augment};
use super::backbone::FeatureExtractor;
use super::data::{Dataset, Split, time_split};
use super::infer::{AnchorCache, InferParams, detect_input};
use super::map::{ImageEval, mean_ap};
use super::model::{Head, HeadConfig, NeckInput};
use super::store::{self, DatasetRef, EpochLog, Manifest, TrainingRecord, Versions, WeightsRef};
use super::targets::{TrainSample, batch_losses};
use crate::primitives::BBox;
use crate::util;

/// Training settings; defaults are the paper's (Adam, lr 3e-4, 10 epochs, batch 10).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub seed: u64,
    /// `None` is the paper's evaluation protocol (no augmentation).
    pub augment: Option<AugmentParams>,
    pub val_fraction: f32,
    pub val_segments: usize,
    /// Channels of the map RoIs are pooled from (default 64; see [`HeadConfig`]).
    pub roi_channels: Option<usize>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            epochs: 10,
            batch_size: 10,
            lr: 3e-4,
            seed: 0,
            augment: Some(AugmentParams::default()),
            val_fraction: 0.15,
            val_segments: 5,
            roi_channels: None,
        }
    }
}

impl TrainOptions {
    /// The paper's quick on-robot setting.
    pub fn fast() -> Self {
        Self {
            epochs: 5,
            ..Self::default()
        }
    }
}

/// Frozen neck input stored as f16 (half the memory of f32; features are O(1) activations, and
/// f16's 3 significant digits are far below the noise the head learns through).
struct CachedInput {
    h4: usize,
    w4: usize,
    x4: Vec<f16>,
    x5: Vec<f16>,
    image_size: (u32, u32),
}

impl CachedInput {
    fn new(n: &NeckInput) -> Self {
        Self {
            h4: n.h4,
            w4: n.w4,
            x4: n.x4.iter().map(|&v| f16::from_f32(v)).collect(),
            x5: n.x5.iter().map(|&v| f16::from_f32(v)).collect(),
            image_size: n.image_size,
        }
    }

    fn expand(&self) -> NeckInput {
        NeckInput {
            h4: self.h4,
            w4: self.w4,
            x4: self.x4.iter().map(|v| v.to_f32()).collect(),
            x5: self.x5.iter().map(|v| v.to_f32()).collect(),
            image_size: self.image_size,
        }
    }
}

/// What a finished (or interrupted) run reports.
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub best: Manifest,
    pub interrupted: bool,
    pub feature_seconds: f64,
    pub train_seconds: f64,
}

fn neck_input(backbone: &dyn FeatureExtractor, img: &RgbImage) -> Result<NeckInput> {
    let f = backbone.extract(img)?;
    f.validate(backbone.info())?;
    NeckInput::from_features(&f)
}

/// Train on `dataset` and write the model directory `out`. `stop` is polled between steps: when
/// set, training ends after the current step, keeping the last completed epoch's checkpoint.
pub fn train(
    dataset: &Dataset,
    backbone: &dyn FeatureExtractor,
    opts: &TrainOptions,
    out: &Path,
    stop: &AtomicBool,
) -> Result<TrainReport> {
    ensure!(opts.epochs > 0, "epochs must be at least 1");
    ensure!(opts.batch_size > 0, "batch size must be at least 1");
    ensure!(
        opts.lr > 0.0 && opts.lr.is_finite(),
        "learning rate must be positive, got {}",
        opts.lr
    );
    let n = dataset.items.len();
    let split: Split = time_split(n, opts.val_fraction, opts.val_segments);
    ensure!(
        !split.train.is_empty(),
        "{}: no training images after the split",
        dataset.annotations_path.display()
    );
    if dataset.items.iter().all(|it| it.boxes.is_empty()) {
        bail!(
            "{}: no usable boxes: nothing to learn",
            dataset.annotations_path.display()
        );
    }
    let info = backbone.info().clone();
    let mut config = HeadConfig::new(
        info.c3_channels,
        info.c4_channels,
        info.c5_channels,
        dataset.classes.len(),
    );
    if let Some(c) = opts.roi_channels {
        ensure!(c > 0, "roi channels must be at least 1");
        config.roi_channels = c;
    }

    // Features of every image without augmentation, computed once: validation always uses
    // them, and so does training under the evaluation protocol. With augmentation, training
    // images are kept decoded and their features recomputed per augmented copy.
    let t_feat = Instant::now();
    let pb = util::progress(n as u64, "features");
    let mut cached: Vec<Option<CachedInput>> = (0..n).map(|_| None).collect();
    let mut images: Vec<Option<RgbImage>> = (0..n).map(|_| None).collect();
    let need_cache: Vec<bool> = {
        let mut v = vec![false; n];
        for &i in &split.val {
            v[i] = true;
        }
        if opts.augment.is_none() {
            for &i in &split.train {
                v[i] = true;
            }
        }
        v
    };
    for (i, item) in dataset.items.iter().enumerate() {
        let img = dataset.load_image(item)?;
        if need_cache[i] {
            let ni = neck_input(backbone, &img)
                .with_context(|| format!("features of {}", item.path.display()))?;
            cached[i] = Some(CachedInput::new(&ni));
        }
        if !need_cache[i] {
            images[i] = Some(img);
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let feature_seconds = t_feat.elapsed().as_secs_f64();

    let head = Head::init(&config, opts.seed)?;
    let (head, vars) = head.into_vars()?;
    let mut opt = AdamW::new(
        vars,
        ParamsAdamW {
            lr: opts.lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            // Adam, as in the paper: no decoupled weight decay.
            weight_decay: 0.0,
        },
    )?;
    let anchors = AnchorCache::default();
    let mut shuffle_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5348_5546);
    let mut sample_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5341_4d50);
    let mut aug_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x4155_4721);

    let mut record = TrainingRecord {
        seed: opts.seed,
        epochs: opts.epochs,
        batch_size: opts.batch_size,
        lr: opts.lr,
        augment: opts.augment.clone(),
        val_fraction: opts.val_fraction,
        val_segments: opts.val_segments,
        status: "running".into(),
        epoch: 0,
        best_epoch: None,
        log: Vec::new(),
        feature_seconds,
        train_seconds: 0.0,
    };
    let base = Manifest {
        format: store::FORMAT.into(),
        format_version: store::FORMAT_VERSION,
        classes: dataset.classes.clone(),
        backbone: info.clone(),
        config: config.clone(),
        weights: WeightsRef {
            file: String::new(),
            sha256: String::new(),
            bytes: 0,
        },
        dataset: DatasetRef {
            annotations: dataset.annotations_path.display().to_string(),
            annotations_sha256: dataset.annotations_sha256.clone(),
            images: n,
            boxes: dataset.items.iter().map(|it| it.boxes.len()).sum(),
            train_images: split.train.len(),
            val_images: split.val.len(),
        },
        training: record.clone(),
        versions: Versions::current(),
    };

    let steps_per_epoch = split.train.len().div_ceil(opts.batch_size);
    let pb = util::progress((steps_per_epoch * opts.epochs) as u64, "train");
    let t_train = Instant::now();
    let mut best: Option<(Manifest, (f32, f32))> = None;
    let mut interrupted = false;
    let infer = InferParams::from_head(&head);
    'epochs: for epoch in 1..=opts.epochs {
        let t_epoch = Instant::now();
        let mut order = split.train.clone();
        order.shuffle(&mut shuffle_rng);
        let mut sums = [0f64; 5];
        let mut steps = 0usize;
        for chunk in order.chunks(opts.batch_size) {
            if stop.load(Ordering::SeqCst) {
                interrupted = true;
                break 'epochs;
            }
            // Owned per-step inputs (augmented or expanded from the cache).
            let mut inputs: Vec<(NeckInput, Vec<BBox>, Vec<usize>)> =
                Vec::with_capacity(chunk.len());
            for &i in chunk {
                let item = &dataset.items[i];
                match (&opts.augment, &images[i], &cached[i]) {
                    (Some(ap), Some(img), _) => {
                        let (aimg, b, l) =
                            augment(img, &item.boxes, &item.labels, ap, &mut aug_rng);
                        let ni = neck_input(backbone, &aimg).with_context(|| {
                            format!("features of augmented {}", item.path.display())
                        })?;
                        inputs.push((ni, b, l));
                    }
                    (_, _, Some(c)) => {
                        inputs.push((c.expand(), item.boxes.clone(), item.labels.clone()))
                    }
                    _ => bail!("internal: no input prepared for {}", item.path.display()),
                }
            }
            let batch: Vec<TrainSample<'_>> = inputs
                .iter()
                .map(|(ni, b, l)| TrainSample {
                    input: ni,
                    boxes: b,
                    labels: l,
                })
                .collect();
            let losses = batch_losses(&head, &anchors, &batch, &mut sample_rng)?;
            let total = losses.total.to_scalar::<f32>()?;
            ensure!(
                total.is_finite(),
                "loss became {total} at epoch {epoch}, step {}: training diverged",
                steps + 1
            );
            opt.backward_step(&losses.total)?;
            for (s, v) in sums.iter_mut().zip([
                total,
                losses.rpn_objectness,
                losses.rpn_box,
                losses.roi_class,
                losses.roi_box,
            ]) {
                *s += v as f64;
            }
            steps += 1;
            pb.inc(1);
            pb.set_message(format!(
                "epoch {epoch}/{} loss {:.3}{}",
                opts.epochs,
                sums[0] / steps as f64,
                best.as_ref()
                    .map(|(_, s)| format!(" best val mAP@.5 {:.3}", s.0))
                    .unwrap_or_default()
            ));
        }
        let val = validate(&head, &anchors, &infer, dataset, &split, &cached)?;
        let mean = |k: usize| (sums[k] / steps.max(1) as f64) as f32;
        record.log.push(EpochLog {
            epoch,
            steps,
            loss: mean(0),
            rpn_objectness: mean(1),
            rpn_box: mean(2),
            roi_class: mean(3),
            roi_box: mean(4),
            val_map50: val.map(|v| v.0),
            val_map: val.map(|v| v.1),
            seconds: t_epoch.elapsed().as_secs_f64(),
        });
        record.epoch = epoch;
        record.train_seconds = t_train.elapsed().as_secs_f64();
        let score = val.unwrap_or((0.0, 0.0));
        // Ties go to the later epoch: equally accurate, but trained longer on the boxes.
        let improves = best
            .as_ref()
            .is_none_or(|(_, s)| val.is_none() || (score.0, score.1) >= (s.0, s.1));
        if improves {
            record.best_epoch = Some(epoch);
        }
        let mut m = base.clone();
        m.training = record.clone();
        store::save(out, store::LAST_JSON, &m, &head)?;
        if improves {
            let saved = store::save(out, store::MODEL_JSON, &m, &head)?;
            best = Some((saved, score));
        }
        tracing::info!(
            "epoch {epoch}/{}: loss {:.4} (rpn obj {:.4} box {:.4}, roi cls {:.4} box {:.4}), val mAP@.5 {}, {:.1} s",
            opts.epochs,
            mean(0),
            mean(1),
            mean(2),
            mean(3),
            mean(4),
            val.map(|v| format!("{:.4}", v.0))
                .unwrap_or_else(|| "n/a".into()),
            t_epoch.elapsed().as_secs_f64()
        );
    }
    pb.finish_and_clear();
    let train_seconds = t_train.elapsed().as_secs_f64();
    let Some((mut best_m, _)) = best else {
        bail!("interrupted before the first epoch finished: no model written");
    };
    // Final status on both manifests (their weights are unchanged, so this rewrite is safe).
    let status = if interrupted {
        "interrupted"
    } else {
        "complete"
    };
    for name in [store::LAST_JSON, store::MODEL_JSON] {
        let p = out.join(name);
        let mut m: Manifest = util::read_json(&p)?;
        m.training.status = status.into();
        m.training.log = record.log.clone();
        m.training.best_epoch = record.best_epoch;
        m.training.train_seconds = train_seconds;
        util::write_json(&p, &m)?;
        if name == store::MODEL_JSON {
            best_m = m;
        }
    }
    Ok(TrainReport {
        best: best_m,
        interrupted,
        feature_seconds,
        train_seconds,
    })
}

/// Internal mAP on the validation images (cached, unaugmented features).
fn validate(
    head: &Head,
    anchors: &AnchorCache,
    params: &InferParams,
    dataset: &Dataset,
    split: &Split,
    cached: &[Option<CachedInput>],
) -> Result<Option<(f32, f32)>> {
    if split.val.is_empty() {
        return Ok(None);
    }
    let mut dets = Vec::with_capacity(split.val.len());
    let mut times = Default::default();
    for &i in &split.val {
        let c = cached[i]
            .as_ref()
            .context("internal: validation features missing")?;
        let d = detect_input(head, anchors, &c.expand(), params, &mut times)?;
        dets.push(
            d.into_iter()
                .map(|d| (d.class, d.score, d.bbox))
                .collect::<Vec<_>>(),
        );
    }
    let evals: Vec<ImageEval<'_>> = split
        .val
        .iter()
        .zip(&dets)
        .map(|(&i, d)| ImageEval {
            gt_boxes: &dataset.items[i].boxes,
            gt_labels: &dataset.items[i].labels,
            detections: d,
        })
        .collect();
    Ok(mean_ap(&evals, head.config.num_classes))
}
