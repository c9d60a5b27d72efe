//! Training end to end on small generated scenes: the head learns, the model directory round-trips
//! and is verified on load, runs are reproducible, and an interrupt keeps the last good epoch.
//!
//! Uses `PooledColorFeatures` (a fixed, non-learned extractor) so the test needs no model file;
//! `detector_backbone.rs` covers the real EfficientNet when its ONNX is present.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use showtell::coco::CocoDetection;
use showtell::detector::backbone::{
    BackboneInfo, FeatureExtractor, FeatureMaps, PooledColorFeatures,
};
use showtell::detector::store::{self, Manifest};
use showtell::detector::{Dataset, Detector, TrainOptions, TrainReport, train::train};
use showtell::primitives::{BBox, Frame};

/// Two objects (a red square, a blue disc) moving over a noisy green-grey table; every fifth
/// frame is empty. Writes PNGs and annotations.json into `dir`.
fn make_scenes(dir: &Path, n: usize, seed: u64) {
    std::fs::create_dir_all(dir).unwrap();
    let (w, h) = (160u32, 128u32);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut images = Vec::new();
    let mut anns = Vec::new();
    for f in 0..n {
        let mut img = RgbImage::from_fn(w, h, |_, _| {
            let v = rng.random_range(90..130u8);
            Rgb([v, v.saturating_add(20), v])
        });
        if f % 5 != 4 {
            for (k, color) in [(0usize, [220u8, 30, 30]), (1, [30, 60, 220])] {
                if k == 1 && f % 3 == 0 {
                    continue;
                }
                let s = rng.random_range(26..44) as f32;
                let x0 = rng.random_range(0.0..(w as f32 - s));
                let y0 = rng.random_range(0.0..(h as f32 - s));
                for y in y0 as u32..(y0 + s) as u32 {
                    for x in x0 as u32..(x0 + s) as u32 {
                        let (dx, dy) =
                            (x as f32 + 0.5 - x0 - s / 2.0, y as f32 + 0.5 - y0 - s / 2.0);
                        if k == 0 || dx * dx + dy * dy <= s * s / 4.0 {
                            img.put_pixel(x, y, Rgb(color));
                        }
                    }
                }
                let b = if k == 0 {
                    BBox::new(x0.floor(), y0.floor(), (x0 + s).floor(), (y0 + s).floor())
                } else {
                    BBox::new(x0, y0, x0 + s, y0 + s)
                };
                anns.push(serde_json::json!({
                    "id": anns.len() + 1, "image_id": f, "category_id": k,
                    "bbox": b.to_xywh(), "area": b.area(), "iscrowd": 0
                }));
            }
        }
        let name = format!("{f:05}.png");
        img.save(dir.join(&name)).unwrap();
        images.push(serde_json::json!({
            "id": f, "file_name": name, "width": w, "height": h, "frame_index": f
        }));
    }
    let coco = serde_json::json!({
        "images": images, "annotations": anns,
        "categories": [{"id": 0, "name": "object_0"}, {"id": 1, "name": "object_1"}]
    });
    std::fs::write(
        dir.join("annotations.json"),
        serde_json::to_vec(&coco).unwrap(),
    )
    .unwrap();
}

fn quick_options(epochs: usize) -> TrainOptions {
    TrainOptions {
        epochs,
        batch_size: 4,
        lr: 1e-3,
        seed: 7,
        augment: None,
        val_fraction: 0.2,
        val_segments: 2,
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

/// [`quick_options`] for 8 epochs, run to the end.
fn train_8_epochs(data: &Dataset, backbone: &dyn FeatureExtractor, out: &Path) -> TrainReport {
    train(
        data,
        backbone,
        &quick_options(8),
        out,
        &AtomicBool::new(false),
    )
    .unwrap()
}

/// pycocotools mAP@.5 and mAP@[.5:.95] of `det` on `data` (through `showtell::eval`).
fn test_map(det: &Detector, data: &Dataset) -> (f32, f32) {
    let images = data.load_images().unwrap();
    let mut dets = Vec::new();
    for (it, img) in data.items.iter().zip(images) {
        for d in det.detect(&Frame::new(0, 0.0, img)).unwrap() {
            dets.push(CocoDetection::from_bbox(
                it.image_id,
                d.category_id,
                &d.bbox,
                d.score,
            ));
        }
    }
    let r = showtell::eval::evaluate(&data.gt, &dets, &Default::default()).unwrap();
    (r.summary.map50 as f32, r.summary.map as f32)
}

#[test]
fn learns_coloured_objects_and_round_trips_the_model() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 40, 1);
    make_scenes(&root.path().join("test"), 15, 2);
    let data = Dataset::load(&root.path().join("train")).unwrap();
    let test = Dataset::load(&root.path().join("test")).unwrap();
    let backbone = Arc::new(PooledColorFeatures::new());
    let out = root.path().join("model");
    let report = train_8_epochs(&data, backbone.as_ref(), &out);
    assert!(!report.interrupted);
    let m = &report.best;
    assert_eq!(m.training.status, "complete");
    assert_eq!(m.training.log.len(), 8);
    assert_eq!(
        m.classes
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>(),
        ["object_0", "object_1"]
    );
    assert_eq!(m.dataset.annotations_sha256, data.annotations_sha256);
    assert_eq!(m.backbone, *backbone.info());
    let first = m.training.log[0].loss;
    let last = m.training.log[7].loss;
    assert!(last < 0.6 * first, "loss did not fall: {first} → {last}");

    let det = Detector::load(&out, backbone.clone()).unwrap();
    let (ap50, ap) = test_map(&det, &test);
    eprintln!("held-out mAP@.5 {ap50:.3}, mAP@[.5:.95] {ap:.3}");
    assert!(ap50 >= 0.6, "held-out mAP@.5 {ap50}");

    // last.json holds the final epoch and is loadable too.
    let last_m: Manifest = showtell::util::read_json(&out.join(store::LAST_JSON)).unwrap();
    assert_eq!(last_m.training.epoch, 8);
    store::load(&out.join(store::LAST_JSON), Some(backbone.info())).unwrap();
    // Only the weights the two manifests name remain.
    let files: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    assert!(
        files.len() <= 2 && files.contains(&m.weights.file),
        "{files:?}"
    );
}

/// Frames of the same table with one look-alike on it (a square of a redder pink than the red
/// object) and none of the objects: PNG files in `dir`.
fn make_lookalikes(dir: &Path, n: usize, seed: u64) {
    std::fs::create_dir_all(dir).unwrap();
    let (w, h) = (160u32, 128u32);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for f in 0..n {
        let mut img = RgbImage::from_fn(w, h, |_, _| {
            let v = rng.random_range(90..130u8);
            Rgb([v, v.saturating_add(20), v])
        });
        let s = rng.random_range(26..44u32);
        let (x0, y0) = (rng.random_range(0..w - s), rng.random_range(0..h - s));
        for y in y0..y0 + s {
            for x in x0..x0 + s {
                img.put_pixel(x, y, Rgb([190, 30, 80]));
            }
        }
        img.save(dir.join(format!("{f:05}.png"))).unwrap();
    }
}

/// `--negatives`: frames showing a look-alike and none of the objects teach the detector that
/// the look-alike is background, while the objects are still found.
#[test]
fn negatives_teach_that_a_look_alike_is_background() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 40, 1);
    make_scenes(&root.path().join("test"), 15, 2);
    make_lookalikes(&root.path().join("negatives"), 20, 3);
    make_lookalikes(&root.path().join("lookalikes"), 10, 4);
    let backbone = Arc::new(PooledColorFeatures::new());
    let test = Dataset::load(&root.path().join("test")).unwrap();
    let lookalikes: Vec<RgbImage> = (0..10)
        .map(|f| {
            image::open(root.path().join(format!("lookalikes/{f:05}.png")))
                .unwrap()
                .to_rgb8()
        })
        .collect();
    let mut runs = Vec::new();
    for with in [false, true] {
        let mut data = Dataset::load(&root.path().join("train")).unwrap();
        if with {
            assert_eq!(
                data.add_negatives(&root.path().join("negatives"), 1)
                    .unwrap(),
                20
            );
        }
        let out = root.path().join(format!("model_{with}"));
        let report = train_8_epochs(&data, backbone.as_ref(), &out);
        let m = &report.best.dataset;
        assert_eq!(m.negatives.len(), with as usize, "{m:?}");
        // Negatives train and never validate: the validation part is the same in both runs.
        assert_eq!(m.val_images, 8, "{m:?}");
        assert_eq!(m.train_images, 32 + 20 * with as usize, "{m:?}");
        let det = Detector::load(&out, backbone.clone()).unwrap();
        let worst = lookalikes
            .iter()
            .flat_map(|img| det.detect(&Frame::new(0, 0.0, img.clone())).unwrap())
            .map(|d| d.score)
            .fold(0f32, f32::max);
        let (ap50, _) = test_map(&det, &test);
        eprintln!(
            "negatives {with}: best score on a look-alike {worst:.3}, held-out mAP@.5 {ap50:.3}"
        );
        runs.push((worst, ap50));
    }
    let ((fooled, _), (kept, ap50)) = (runs[0], runs[1]);
    assert!(
        fooled >= 0.5,
        "without negatives the look-alike scores only {fooled}"
    );
    // Measured: 0.694 without, 0.380 with (held-out mAP@.5 0.653 → 0.748).
    assert!(
        kept < 0.5 && kept < fooled - 0.2,
        "with negatives the look-alike still scores {kept} (without: {fooled})"
    );
    assert!(ap50 >= 0.6, "with negatives, held-out mAP@.5 {ap50}");
}

#[test]
fn loading_rejects_corruption_and_other_backbones() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 12, 3);
    let data = Dataset::load(&root.path().join("train")).unwrap();
    let backbone = Arc::new(PooledColorFeatures::new());
    let out = root.path().join("model");
    let report = train(
        &data,
        backbone.as_ref(),
        &quick_options(1),
        &out,
        &AtomicBool::new(false),
    )
    .unwrap();
    let err = |r: anyhow::Result<Detector>| format!("{:#}", r.err().expect("load should fail"));

    // Another backbone (different hash).
    struct Other(BackboneInfo, PooledColorFeatures);
    impl FeatureExtractor for Other {
        fn info(&self) -> &BackboneInfo {
            &self.0
        }
        fn extract(&self, img: &RgbImage, c5: bool) -> anyhow::Result<FeatureMaps> {
            self.1.extract(img, c5)
        }
    }
    let mut info = backbone.info().clone();
    info.sha256 = "0123".into();
    let e = err(Detector::load(
        &out,
        Arc::new(Other(info, PooledColorFeatures::new())),
    ));
    assert!(e.contains("trained on backbone"), "{e}");

    // Flipped byte in the weights.
    let wpath = out.join(&report.best.weights.file);
    let good = std::fs::read(&wpath).unwrap();
    let mut bad = good.clone();
    let k = bad.len() - 5;
    bad[k] ^= 0x40;
    std::fs::write(&wpath, &bad).unwrap();
    let e = err(Detector::load(&out, backbone.clone()));
    assert!(
        e.contains("SHA-256") && e.contains(&report.best.weights.file),
        "{e}"
    );
    std::fs::write(&wpath, &good).unwrap();
    Detector::load(&out, backbone.clone()).unwrap();

    // A manifest whose config disagrees with the weights.
    let mpath = out.join(store::MODEL_JSON);
    let text = std::fs::read_to_string(&mpath).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["config"]["fc_dim"] = serde_json::json!(64);
    std::fs::write(&mpath, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = err(Detector::load(&out, backbone.clone()));
    assert!(e.contains("roi.fc6.weight") && e.contains("shape"), "{e}");

    // Another format version.
    v["config"]["fc_dim"] = serde_json::json!(256);
    v["format_version"] = serde_json::json!(99);
    std::fs::write(&mpath, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = err(Detector::load(&out, backbone.clone()));
    assert!(e.contains("format_version"), "{e}");

    let e = err(Detector::load(
        &root.path().join("nowhere"),
        backbone.clone(),
    ));
    assert!(e.contains("nowhere") && e.contains("not found"), "{e}");
    std::fs::create_dir_all(root.path().join("empty")).unwrap();
    let e = err(Detector::load(
        &root.path().join("empty"),
        Arc::new(PooledColorFeatures::new()),
    ));
    assert!(e.contains("model.json") && e.contains("not found"), "{e}");
}

#[test]
fn same_seed_same_weights() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 10, 4);
    let data = Dataset::load(&root.path().join("train")).unwrap();
    let backbone = PooledColorFeatures::new();
    let mut opts = quick_options(2);
    opts.augment = Some(Default::default());
    let run = |name: &str, seed: u64| {
        let mut o = opts.clone();
        o.seed = seed;
        train(
            &data,
            &backbone,
            &o,
            &root.path().join(name),
            &AtomicBool::new(false),
        )
        .unwrap()
        .best
        .weights
        .sha256
    };
    let a = run("a", 7);
    let b = run("b", 7);
    let c = run("c", 8);
    assert_eq!(a, b, "same seed gave different weights");
    assert_ne!(a, c, "different seeds gave identical weights");
}

/// Weights depend on the thread count (candle's summation order), so `model.json` records it.
#[test]
fn the_model_records_its_thread_count() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 6, 5);
    let data = Dataset::load(&root.path().join("train")).unwrap();
    let backbone = PooledColorFeatures::new();
    for n in [1, 2] {
        let out = root.path().join(format!("t{n}"));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        let report = pool
            .install(|| {
                train(
                    &data,
                    &backbone,
                    &quick_options(1),
                    &out,
                    &AtomicBool::new(false),
                )
            })
            .unwrap();
        assert_eq!(report.best.training.threads, Some(n));
        let m: Manifest = showtell::util::read_json(&out.join(store::MODEL_JSON)).unwrap();
        assert_eq!(m.training.threads, Some(n));
    }
}

/// Counts feature extractions and raises the stop flag after a given number.
struct StopAfter {
    inner: PooledColorFeatures,
    calls: AtomicUsize,
    after: usize,
    stop: Arc<AtomicBool>,
}

impl FeatureExtractor for StopAfter {
    fn info(&self) -> &BackboneInfo {
        self.inner.info()
    }
    fn extract(&self, img: &RgbImage, c5: bool) -> anyhow::Result<FeatureMaps> {
        if self.calls.fetch_add(1, Ordering::SeqCst) + 1 == self.after {
            self.stop.store(true, Ordering::SeqCst);
        }
        self.inner.extract(img, c5)
    }
}

#[test]
fn interrupt_keeps_the_last_complete_epoch() {
    let root = tempfile::tempdir().unwrap();
    make_scenes(&root.path().join("train"), 20, 5);
    let data = Dataset::load(&root.path().join("train")).unwrap();
    let mut opts = quick_options(50);
    opts.augment = Some(Default::default());
    // Raise the flag as soon as the first epoch's model is on disk; training must stop within
    // the epoch it is in and keep the last complete one.
    let out = root.path().join("model");
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (stop, json) = (stop.clone(), out.join(store::MODEL_JSON));
        std::thread::spawn(move || {
            while !json.exists() {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            stop.store(true, Ordering::SeqCst);
        })
    };
    let report = train(&data, &PooledColorFeatures::new(), &opts, &out, &stop).unwrap();
    watcher.join().unwrap();
    assert!(report.interrupted);
    let m: Manifest = showtell::util::read_json(&out.join(store::MODEL_JSON)).unwrap();
    assert_eq!(m.training.status, "interrupted");
    assert!(
        m.training.epoch >= 1 && m.training.epoch < 50,
        "{}",
        m.training.epoch
    );
    assert_eq!(m.training.log.len(), m.training.epoch);
    Detector::load(&out, Arc::new(PooledColorFeatures::new())).unwrap();

    // Stopped while features are being cached: an error, and no model.
    let stop = Arc::new(AtomicBool::new(false));
    let bb = StopAfter {
        inner: PooledColorFeatures::new(),
        calls: AtomicUsize::new(0),
        after: 3,
        stop: stop.clone(),
    };
    let e = train(&data, &bb, &opts, &root.path().join("none"), &stop)
        .err()
        .unwrap();
    assert!(format!("{e:#}").contains("before the first epoch"), "{e:#}");
    assert!(!root.path().join("none").join(store::MODEL_JSON).exists());
}
