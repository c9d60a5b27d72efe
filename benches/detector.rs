//! Detector speed: inference per stage at 640×480, one training step, and full training runs
//! (10 epochs over 150 frames, feature extraction included), with peak RSS.
//!
//! `cargo bench --bench detector` — needs the EfficientNet-Lite0 ONNX (`$SHOWTELL_BACKBONE` or
//! the model cache); without it the backbone rows are skipped and the head runs on a cheap
//! stand-in extractor with the real channel counts' shapes. `DETECTOR_BENCH_QUICK=1` skips the
//! full training runs.

mod common;

use common::median;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use showtell::detector::augment::{AugmentParams, augment};
use showtell::detector::backbone::{
    BackboneInfo, EffNetBackbone, FeatureExtractor, FeatureMap, FeatureMaps, padded_size,
};
use showtell::detector::infer::{AnchorCache, InferParams, StageTimes, detect_input};
use showtell::detector::model::{Head, HeadConfig, NeckInput};
use showtell::detector::targets::{TrainSample, batch_losses};
use showtell::detector::{Dataset, TrainOptions, train::train};
use showtell::primitives::BBox;

/// The allocator the `showtell` binary runs with, so the peak RSS rows are the product's.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn ms(d: Duration) -> String {
    format!("{:9.1} ms", d.as_secs_f64() * 1e3)
}

fn vm_hwm_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Stand-in with EfficientNet-Lite0's channel counts (constant-time "features"), so head timings
/// are representative when the ONNX is absent.
struct ShapedStandIn(BackboneInfo);

impl FeatureExtractor for ShapedStandIn {
    fn info(&self) -> &BackboneInfo {
        &self.0
    }
    fn extract(&self, img: &RgbImage, with_c5: bool) -> anyhow::Result<FeatureMaps> {
        let (pw, ph) = padded_size(img.width(), img.height());
        let map = |c: usize, s: u32| {
            let (h, w) = ((ph / s) as usize, (pw / s) as usize);
            let data = (0..c * h * w)
                .map(|i| ((i * 2654435761) % 1000) as f32 / 500.0)
                .collect();
            FeatureMap::new(c, h, w, data)
        };
        Ok(FeatureMaps {
            c3: map(40, 8)?,
            c4: map(112, 16)?,
            c5: if with_c5 { Some(map(1280, 32)?) } else { None },
            image_size: (img.width(), img.height()),
            padded_size: (pw, ph),
        })
    }
}

/// Textured 640×480 scenes with three coloured objects moving about; every sixth frame empty.
fn make_dataset(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let (w, h) = (640u32, 480u32);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut images = Vec::new();
    let mut anns = Vec::new();
    let colors = [[210u8, 40, 40], [40, 80, 210], [230, 200, 30]];
    for f in 0..n {
        let mut img = RgbImage::from_fn(w, h, |x, y| {
            let v = 100 + ((x / 8 + y / 8) % 5) as u8 * 6 + rng.random_range(0..12u8);
            Rgb([v, v + 10, v - 10])
        });
        if f % 6 != 5 {
            for (k, c) in colors.iter().enumerate() {
                let s = rng.random_range(50..140) as f32;
                let x0 = rng.random_range(0.0..(w as f32 - s));
                let y0 = rng.random_range(0.0..(h as f32 - s));
                for y in y0 as u32..(y0 + s) as u32 {
                    for x in x0 as u32..(x0 + s * 0.8) as u32 {
                        img.put_pixel(x, y, Rgb(*c));
                    }
                }
                let b = BBox::new(
                    x0.floor(),
                    y0.floor(),
                    (x0 + s * 0.8).floor(),
                    (y0 + s).floor(),
                );
                anns.push(
                    serde_json::json!({"id": anns.len() + 1, "image_id": f, "category_id": k,
                    "bbox": b.to_xywh(), "area": b.area(), "iscrowd": 0}),
                );
            }
        }
        let name = format!("{f:05}.jpg");
        img.save(dir.join(&name)).unwrap();
        images.push(
            serde_json::json!({"id": f, "file_name": name, "width": w, "height": h,
            "frame_index": f}),
        );
    }
    let cats: Vec<_> = (0..3)
        .map(|k| serde_json::json!({"id": k, "name": format!("object_{k}")}))
        .collect();
    let coco = serde_json::json!({"images": images, "annotations": anns, "categories": cats});
    std::fs::write(
        dir.join("annotations.json"),
        serde_json::to_vec(&coco).unwrap(),
    )
    .unwrap();
}

fn main() -> anyhow::Result<()> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    EffNetBackbone::set_threads(threads);
    // Only an installed model: a benchmark must not start a download.
    let real: Option<Arc<EffNetBackbone>> = showtell::models::cache_root()
        .ok()
        .map(|r| {
            r.join("efficientnet_lite0")
                .join(showtell::models::MODEL_FILE)
        })
        .filter(|p| p.is_file())
        .and_then(|p| EffNetBackbone::from_file(&p).ok())
        .map(Arc::new);
    let backbone: Arc<dyn FeatureExtractor> = match &real {
        Some(b) => b.clone(),
        None => {
            eprintln!("EfficientNet-Lite0 ONNX not found: backbone rows use a stand-in");
            Arc::new(ShapedStandIn(BackboneInfo {
                name: "stand-in".into(),
                sha256: "none".into(),
                c3_channels: 40,
                c4_channels: 112,
                c5_channels: 1280,
            }))
        }
    };
    println!(
        "detector bench: {threads} threads, backbone {}",
        if real.is_some() {
            "EfficientNet-Lite0 (c3/c4 native, c5 tract)"
        } else {
            "stand-in"
        }
    );
    let root = tempfile::tempdir()?;
    let ds_dir = root.path().join("ds");
    make_dataset(&ds_dir, 150);
    let data = Dataset::load(&ds_dir)?;
    let info = backbone.info().clone();
    let config = HeadConfig::new(info.c3_channels, info.c4_channels, info.c5_channels, 3);
    println!("head parameters: {}", config.num_params());

    // Inference, per stage, on 640×480 frames.
    let head = Head::init(&config, 1)?;
    let anchors = AnchorCache::default();
    let params = InferParams::from_head(&head);
    let all_images = data.load_images()?;
    let frames: Vec<RgbImage> = all_images[..5].to_vec();
    let mut rows: Vec<StageTimes> = Vec::new();
    let mut totals = Vec::new();
    if real.is_some() {
        // The cost the default head (no c5) avoids by cutting the backbone at c4.
        let mut full = Vec::new();
        for r in 0..13 {
            let t0 = Instant::now();
            backbone.extract(&frames[r % frames.len()], true)?;
            if r >= 3 {
                full.push(t0.elapsed());
            }
        }
        println!(
            "\nbackbone to c5 (not used by the default head), median of {}: {}",
            full.len(),
            ms(median(full))
        );
    }
    for r in 0..23 {
        let img = &frames[r % frames.len()];
        let t0 = Instant::now();
        let f = backbone.extract(img, config.use_c5)?;
        let input = NeckInput::from_features(&f)?;
        let mut t = StageTimes {
            backbone: t0.elapsed(),
            ..Default::default()
        };
        detect_input(&head, &anchors, &input, &params, &mut t)?;
        if r >= 3 {
            rows.push(t);
            totals.push(t0.elapsed());
        }
    }
    // The same cut run by tract, the runner the native path replaced, on the same frames.
    let tract_c4 = match &real {
        Some(b) => {
            let mut v = Vec::new();
            for r in 0..13 {
                let t0 = Instant::now();
                b.runner().features_c4_tract(&frames[r % frames.len()])?;
                if r >= 3 {
                    v.push(t0.elapsed());
                }
            }
            Some(median(v))
        }
        None => None,
    };
    println!("\ninference, 640×480, median of {}:", rows.len());
    let col = |f: fn(&StageTimes) -> Duration| median(rows.iter().map(f).collect());
    if real.is_some() {
        println!(
            "  backbone (EfficientNet-Lite0) {}",
            ms(col(|t| t.backbone))
        );
    }
    if let Some(t) = tract_c4 {
        println!(
            "    same cut run by tract       {}   (peer runner, not used)",
            ms(t)
        );
    }
    println!("  neck + RPN head               {}", ms(col(|t| t.rpn)));
    println!(
        "  proposals (decode, top-k, NMS){}",
        ms(col(|t| t.proposals))
    );
    println!(
        "  RoIAlign + box head           {}",
        ms(col(|t| t.roi_head))
    );
    println!(
        "  detection NMS                 {}",
        ms(col(|t| t.postprocess))
    );
    if real.is_some() {
        println!("  total                         {}", ms(median(totals)));
    }

    // One training step, batch 10, with and without augmentation.
    let (head_t, vars) = Head::init(&config, 2)?.into_vars()?;
    use candle_nn::Optimizer;
    let mut opt = candle_nn::AdamW::new(
        vars,
        candle_nn::ParamsAdamW {
            lr: 3e-4,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let inputs: Vec<NeckInput> = all_images[..10]
        .iter()
        .map(|img| {
            NeckInput::from_features(&backbone.extract(img, config.use_c5).unwrap()).unwrap()
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut fwd, mut bwd, mut step) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..7 {
        let batch: Vec<TrainSample<'_>> = inputs
            .iter()
            .zip(&data.items)
            .map(|(i, it)| TrainSample {
                input: i,
                boxes: &it.boxes,
                labels: &it.labels,
            })
            .collect();
        let t0 = Instant::now();
        let l = batch_losses(&head_t, &anchors, &batch, &mut rng)?;
        let t1 = Instant::now();
        let grads = l.total.backward()?;
        let t2 = Instant::now();
        opt.step(&grads)?;
        if r >= 2 {
            fwd.push(t1 - t0);
            bwd.push(t2 - t1);
            step.push(t2.elapsed());
        }
    }
    let mut aug_prep = Vec::new();
    let mut arng = ChaCha8Rng::seed_from_u64(4);
    let ap = AugmentParams::default();
    for (it, img) in data.items[..10].iter().zip(&all_images) {
        let t0 = Instant::now();
        let masks: Vec<_> = it.masks.iter().map(Option::as_ref).collect();
        let (a, _, _) = augment(img, &it.boxes, &it.labels, &masks, &[], &ap, &mut arng);
        let _ = NeckInput::from_features(&backbone.extract(&a, config.use_c5)?)?;
        aug_prep.push(t0.elapsed());
    }
    println!(
        "\ntraining step, batch 10 at 640×480, median of {}:",
        fwd.len()
    );
    println!(
        "  forward + targets + losses    {}",
        ms(median(fwd.clone()))
    );
    println!(
        "  backward                      {}",
        ms(median(bwd.clone()))
    );
    println!(
        "  Adam update                   {}",
        ms(median(step.clone()))
    );
    println!(
        "  step total (cached features)  {}",
        ms(median(fwd) + median(bwd) + median(step))
    );
    println!(
        "  augment + backbone, per image {}{}",
        ms(median(aug_prep)),
        if real.is_some() {
            ""
        } else {
            " (stand-in backbone)"
        }
    );
    drop(inputs);
    drop(all_images);
    println!("peak RSS so far: {:.0} MB", vm_hwm_mb());

    if std::env::var_os("DETECTOR_BENCH_QUICK").is_some() {
        return Ok(());
    }
    println!(
        "\nfull training, 150 frames 640×480, 10 epochs, batch 10 (incl. feature extraction):"
    );
    for (name, augment) in [
        ("evaluation protocol", None),
        ("with augmentation", Some(AugmentParams::default())),
    ] {
        let opts = TrainOptions {
            // Issue 6's speed target is for the paper's 10 epochs (the default is 20).
            epochs: 10,
            augment,
            ..TrainOptions::default()
        };
        let t0 = Instant::now();
        let out = root.path().join(name.replace(' ', "_"));
        let r = train(
            &data,
            backbone.as_ref(),
            &opts,
            &out,
            &AtomicBool::new(false),
        )?;
        let total = t0.elapsed();
        let best = r
            .best
            .training
            .log
            .iter()
            .filter_map(|l| l.val_map50)
            .fold(f32::NAN, f32::max);
        println!(
            "  {name:<20} total {:7.1} s (features {:5.1} s, training {:6.1} s), best val mAP@.5 {best:.3}, peak RSS {:.0} MB",
            total.as_secs_f64(),
            r.feature_seconds,
            r.train_seconds,
            vm_hwm_mb()
        );
    }
    Ok(())
}
