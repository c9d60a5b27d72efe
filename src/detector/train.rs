//! Training: feature caching, the epoch loop with augmentation, validation, checkpoints.

use std::borrow::Cow;
use std::collections::HashSet;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use half::f16;
use image::RgbImage;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use tract_linalg::multithread::{Executor, multithread_tract_scope};

use super::augment::{AugmentParams, augment};
use super::backbone::FeatureExtractor;
use super::data::{BoxMask, Dataset, Item, Split};
use super::infer::{AnchorCache, InferParams, detect_input};
use super::model::{Head, HeadConfig, NeckInput};
use super::paste::Cutout;
use super::store::{self, DatasetRef, EpochLog, Manifest, TrainingRecord, Versions, WeightsRef};
use super::targets::{TrainSample, batch_losses};
use crate::coco::{CocoDetection, CocoGt};
use crate::primitives::BBox;
use crate::util;

/// Training settings; defaults are the paper's (Adam, lr 3e-4, batch 10) except the epochs.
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
    /// Augmented copies of each training image whose features are computed once, before
    /// training; each step draws one of them or the original. The paper augments afresh every
    /// step, which means a backbone pass per image per epoch (the dominant training cost);
    /// a few fixed variants keep most of the benefit at a fraction of the cost. Default 2: on the
    /// demo's test scenes, 2 and 3 copies scored alike (mean mAP@.5 over seeds 0–2: 0.639 with
    /// 2, 0.650 with 3; the seed alone moves it by ±0.1) and 9 did no better than 3, and 2
    /// keeps training of a 150-frame demonstration under 150 s.
    pub aug_variants: usize,
    /// Let the neck read c5 (the stride-32, 1280-channel map); off by default, see
    /// [`HeadConfig::use_c5`].
    pub use_c5: bool,
    /// Box-head overrides (defaults in [`HeadConfig::new`]): FC width, RoIAlign output side,
    /// fraction of positives among the sampled RoIs.
    pub fc_dim: Option<usize>,
    pub roi_size: Option<usize>,
    pub roi_positive_fraction: Option<f32>,
    /// Resize frames by this factor before the backbone (default 1); see
    /// [`HeadConfig::input_scale`].
    pub input_scale: Option<f32>,
    /// Cosine decay of the learning rate from `lr` to 0 over the run (per step), instead of
    /// the paper's constant rate.
    pub cosine_lr: bool,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            // The paper's 10 drew fresh augmentations every step; here each image has a few
            // augmented copies cached, and a second pass over them still helps. Issue 6's
            // report: 20 beat 10 on all 3 seeds and 2 test sets (mean mAP@.5 0.701 → 0.767 on
            // the demo's 3 scenes, 0.584 → 0.680 on 10 others), at about 35 s more training.
            // 30 is not better for the product: on the demo's scenes (seeds 0/1/2) it lifts the
            // ground-truth-trained detector (0.814/0.756/0.731 → 0.826/0.794/0.748) but lowers
            // the SODC-trained one on two seeds (0.764/0.698/0.688 → 0.701/0.674/0.755), likely
            // because longer training learns the SODC labels' misses as background. Validating
            // and saving an average of the weights (EMA, decay 0.99 per step) was tried too and
            // scored lower at seeds 1/2 (0.756/0.731 → 0.749/0.712), so it was not kept; so did
            // the plain mean of the last 10 epochs' weights (SWA; demo seed 0, training seeds
            // 0/1/2: 0.837/0.752/0.768 → 0.831/0.748/0.730). Regularising the head did not
            // help either (stop 23, training seed = demo seed 0/1/2): dropout 0.5 after fc6 and
            // fc7, as the original Fast R-CNN head had, gave 0.816/0.627/0.539 against
            // 0.837/0.777/0.538, and dropping 20 % of the frozen feature channels per image
            // gave 0.793 at seed 0.
            epochs: 20,
            batch_size: 10,
            lr: 3e-4,
            seed: 0,
            augment: Some(AugmentParams::default()),
            val_fraction: 0.15,
            val_segments: 5,
            roi_channels: None,
            aug_variants: 2,
            use_c5: false,
            fc_dim: None,
            roi_size: None,
            roi_positive_fraction: None,
            input_scale: None,
            cosine_lr: false,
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
pub(crate) struct CachedInput {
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

fn neck_input(backbone: &dyn FeatureExtractor, img: &RgbImage, c5: bool) -> Result<NeckInput> {
    let f = backbone.extract(img, c5)?;
    f.validate(backbone.info())?;
    NeckInput::from_features(&f)
}

/// One cached training input: features of the original image or of an augmented copy, with
/// the boxes that go with it.
struct Variant {
    input: CachedInput,
    boxes: Vec<BBox>,
    labels: Vec<usize>,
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
    if let Some(a) = &opts.augment {
        a.validate()?;
    }
    let n = dataset.items.len();
    let split: Split = dataset.split(opts.val_fraction, opts.val_segments);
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
    config.use_c5 = opts.use_c5;
    if let Some(f) = opts.fc_dim {
        ensure!(f > 0, "fc dim must be at least 1");
        config.fc_dim = f;
    }
    if let Some(r) = opts.roi_size {
        ensure!((1..=32).contains(&r), "roi size must be in 1..=32, got {r}");
        config.roi_align.out_h = r;
        config.roi_align.out_w = r;
    }
    if let Some(p) = opts.roi_positive_fraction {
        ensure!(
            p > 0.0 && p <= 1.0,
            "roi positive fraction must be in (0, 1], got {p}"
        );
        config.roi_head.positive_fraction = p;
    }
    if let Some(sc) = opts.input_scale {
        ensure!(
            sc > 0.05 && sc <= 4.0,
            "input scale must be in (0.05, 4], got {sc}"
        );
        config.input_scale = sc;
    }
    let c5 = config.use_c5;

    // Features of every image, and of `aug_variants` augmented copies of each training image,
    // computed once: validation uses the originals, training draws among all of them.
    let t_feat = Instant::now();
    let mut images = dataset.load_images()?;
    // Everything below works on the frames the backbone sees (resized by the input scale);
    // validation maps detections back to the dataset's pixels.
    let items: Vec<Item> = if config.input_scale == 1.0 {
        dataset.items.clone()
    } else {
        let mut v = Vec::with_capacity(n);
        for (item, img) in dataset.items.iter().zip(images.iter_mut()) {
            let seen = config.backbone_input(img).into_owned();
            v.push(item.resized(seen.width(), seen.height()));
            *img = seen;
        }
        v
    };
    let n_variants = if opts.augment.is_some() {
        opts.aug_variants
    } else {
        0
    };
    let is_train: Vec<bool> = {
        let mut v = vec![false; n];
        for &i in &split.train {
            v[i] = true;
        }
        v
    };
    // Objects that copy-paste may cut out: from training frames only, so validation stays unseen.
    let pastes = opts
        .augment
        .as_ref()
        .is_some_and(|a| a.paste_p > 0.0 && a.paste_max > 0);
    let pool: Vec<Cutout> = if n_variants > 0 && pastes {
        split
            .train
            .iter()
            .flat_map(|&i| {
                let (item, img) = (&items[i], &images[i]);
                item.masks
                    .iter()
                    .zip(&item.labels)
                    .filter_map(|(m, &l)| m.as_ref().and_then(|m| Cutout::new(img, m, l)))
            })
            .collect()
    } else {
        Vec::new()
    };
    // Jobs in a fixed order: each image's original, then its augmented copies. Each job draws
    // from its own RNG stream (keyed by image and copy), so the cache does not depend on how
    // jobs are spread over threads.
    let jobs: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| {
            let copies = if is_train[i] { n_variants } else { 0 };
            (0..=copies).map(move |k| (i, k))
        })
        .collect();
    // Each image's masks as `augment` takes them, built once rather than once per copy.
    let masks: Vec<Vec<Option<&BoxMask>>> = items
        .iter()
        .map(|it| it.masks.iter().map(Option::as_ref).collect())
        .collect();
    let pb = util::progress(jobs.len() as u64, "features");
    let mut variants: Vec<Vec<Variant>> = (0..n).map(|_| Vec::new()).collect();
    // One single-threaded backbone pass (with its augmentation) per rayon worker beats one
    // pass at a time on all cores: parts of a pass (augmentation warps, the non-matmul ops)
    // use one core. The `sort` demonstration's 406 passes: median 61 s instead of 67 s on 2
    // cores (5 alternating runs each). A batch of a few jobs per worker bounds the features in
    // flight.
    let batch_len = 4 * rayon::current_num_threads().max(1);
    for batch in jobs.chunks(batch_len) {
        if stop.load(Ordering::SeqCst) {
            bail!(
                "interrupted before the first epoch finished (while caching features): no model written"
            );
        }
        let computed: Vec<Result<Variant>> = batch
            .par_iter()
            .map(|&(i, k)| {
                let (item, img) = (&items[i], &images[i]);
                let what = || format!("features of {}", item.image.display());
                let (aimg, boxes, labels) = match (&opts.augment, k) {
                    (Some(ap), 1..) => {
                        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x4155_4721);
                        rng.set_stream(((i as u64) << 16) | k as u64);
                        let (a, b, l) = augment(
                            img,
                            &item.boxes,
                            &item.labels,
                            &masks[i],
                            &pool,
                            ap,
                            &mut rng,
                        );
                        (Cow::Owned(a), b, l)
                    }
                    _ => (Cow::Borrowed(img), item.boxes.clone(), item.labels.clone()),
                };
                let input = multithread_tract_scope(Executor::SingleThread, || {
                    neck_input(backbone, &aimg, c5)
                })
                .with_context(what)?;
                Ok(Variant {
                    input: CachedInput::new(&input),
                    boxes,
                    labels,
                })
            })
            .collect();
        for (&(i, _), v) in batch.iter().zip(computed) {
            variants[i].push(v?);
            pb.inc(1);
        }
    }
    drop(images);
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
    let mut pick_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5049_434b);

    let mut record = TrainingRecord {
        seed: opts.seed,
        epochs: opts.epochs,
        batch_size: opts.batch_size,
        lr: opts.lr,
        augment: opts.augment.clone(),
        aug_variants: n_variants,
        cosine_lr: opts.cosine_lr,
        val_fraction: opts.val_fraction,
        val_segments: opts.val_segments,
        threads: Some(rayon::current_num_threads()),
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
            negatives: dataset.negative_sources.clone(),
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
            // A random cached variant of each image (the original or an augmented copy).
            let mut inputs: Vec<(NeckInput, &[BBox], &[usize])> = Vec::with_capacity(chunk.len());
            for &i in chunk {
                let vs = &variants[i];
                let v = &vs[pick_rng.random_range(0..vs.len())];
                inputs.push((v.input.expand(), &v.boxes, &v.labels));
            }
            let batch: Vec<TrainSample<'_>> = inputs
                .iter()
                .map(|&(ref ni, b, l)| TrainSample {
                    input: ni,
                    boxes: b,
                    labels: l,
                })
                .collect();
            if opts.cosine_lr {
                let total_steps = (steps_per_epoch * opts.epochs).max(1) as f64;
                let done = ((epoch - 1) * steps_per_epoch + steps) as f64;
                let f = 0.5 * (1.0 + (std::f64::consts::PI * done / total_steps).cos());
                opt.set_learning_rate(opts.lr * f);
            }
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
        let val = validate(&head, &anchors, &infer, dataset, &items, &split, &variants)?;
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

/// pycocotools mAP@.5 and mAP@[.5:.95] ([`crate::eval`]) on the validation images (original,
/// unaugmented features); `None` when they hold no ground truth.
fn validate(
    head: &Head,
    anchors: &AnchorCache,
    params: &InferParams,
    dataset: &Dataset,
    scaled: &[Item],
    split: &Split,
    variants: &[Vec<Variant>],
) -> Result<Option<(f32, f32)>> {
    if split.val.is_empty() {
        return Ok(None);
    }
    let mut dets = Vec::new();
    let mut times = Default::default();
    let mut ids = HashSet::new();
    for &i in &split.val {
        let input = &variants[i]
            .first()
            .context("internal: validation features missing")?
            .input;
        let item = &dataset.items[i];
        let (sx, sy) = (
            item.width as f32 / scaled[i].width as f32,
            item.height as f32 / scaled[i].height as f32,
        );
        ids.insert(item.image_id);
        for d in detect_input(head, anchors, &input.expand(), params, &mut times)? {
            let cat = dataset.classes[d.class].id;
            dets.push(CocoDetection::from_bbox(
                item.image_id,
                cat,
                &d.bbox.scale(sx, sy),
                d.score,
            ));
        }
    }
    let gt = CocoGt {
        info: None,
        images: dataset
            .gt
            .images
            .iter()
            .filter(|im| ids.contains(&im.id))
            .cloned()
            .collect(),
        annotations: dataset
            .gt
            .annotations
            .iter()
            .filter(|a| ids.contains(&a.image_id))
            .cloned()
            .collect(),
        categories: dataset.gt.categories.clone(),
    };
    if gt.annotations.is_empty() {
        return Ok(None);
    }
    let s = crate::eval::evaluate(&gt, &dets, &crate::eval::Params::default())?.summary;
    Ok(Some((s.map50.max(0.0) as f32, s.map.max(0.0) as f32)))
}
