//! `showtell demo`: the whole job on a built-in synthetic demonstration, ending in an HTML report.
//!
//! Stages so far: synthesise the default demonstration and its hand-free test scenes, score an
//! *oracle* detector (the test scenes' own ground truth as detections) with `eval` — it must
//! reach mAP 1.0, a self-check of the metric plumbing, not a result — then build the SODC
//! dataset (oracle seeds, real tracker, clustering) and score it against the ground truth; then
//! train the detector (MOD) on that dataset — and, as the reference the paper compares with, on
//! the demonstration's exact ground truth ("supervised MOD") — and score both on the test scenes.
//! Both detectors also train on frames of synthesised workspace scenes (the test scenes' kind of
//! tables and clutter, none of the objects) as negatives, unless `--workspace-scenes 0`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use serde::Serialize;

use crate::coco::{CocoDetection, CocoGt};
use crate::detector::cli::draw_detections;
use crate::detector::data::{ImageRef, load_images};
use crate::detector::train::{TrainOptions, train};
use crate::detector::{Dataset, Detector, EffNetBackbone, FeatureExtractor};
use crate::eval::{self, CocoEvalResult};
use crate::primitives::draw::contact_sheet;
use crate::report::{Page, row};
use crate::sodc::metrics::{self, MetricParams};
use crate::sodc::oracle::gt_boxes;
use crate::sodc::pipeline::{self, PipelineConfig, SeedSource};
use crate::synth::{self, DemoConfig, FrameFormat, Preset, TestConfig};
use crate::util;

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output directory; the report is `<out>/index.html`, data under `<out>/data/`.
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// Seed of the synthetic demonstration (and everything derived from it).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Interaction type of the demonstration.
    #[arg(long, value_enum, default_value_t = Preset::Sort)]
    pub preset: Preset,
    /// Number of hand-free test scenes.
    #[arg(long, default_value_t = 3)]
    pub test_scenes: usize,
    /// Workspace scenes (test-scene-like views of tables and clutter without the objects, 3
    /// frames each) whose frames both detectors train on as negatives; 0 trains on the
    /// demonstration alone, the paper's protocol.
    #[arg(long, default_value_t = 16)]
    pub workspace_scenes: usize,
    /// Skip the SODC stage (tracking takes a minute or two); also skips training on its dataset.
    #[arg(long)]
    pub skip_sodc: bool,
    /// Skip detector training and detection on the test scenes.
    #[arg(long)]
    pub skip_train: bool,
    /// Do not train the supervised reference (the detector trained on the exact ground truth).
    #[arg(long)]
    pub skip_supervised: bool,
    /// Training epochs of each detector (default: `showtell train`'s, 20).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Train each detector this many times, with training seeds `seed`, `seed + 1`, …, and
    /// report every run and the means. The training seed alone moves one detector's mAP@.5 by
    /// up to 0.2, so a single training cannot settle the SODC/supervised ratio.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=20))]
    pub train_repeats: u64,
}

/// What the demo measured, also written as `<out>/summary.json`.
#[derive(Debug, Serialize)]
pub struct DemoSummary {
    pub showtell_version: String,
    /// [`util::SOURCE_SHA256`] of the build that ran.
    pub showtell_source_sha256: String,
    pub seed: u64,
    pub preset: String,
    pub demo_video_sha256: String,
    pub demo_frames: usize,
    pub manipulated_objects: usize,
    pub test_scenes: usize,
    pub test_images: usize,
    /// Workspace scenes whose frames the detectors trained on as negatives (0: none).
    pub workspace_scenes: usize,
    pub workspace_frames: usize,
    pub test_annotations: usize,
    pub oracle: EvalScores,
    pub sodc: Option<SodcScores>,
    /// The detector trained on the SODC dataset, scored on the test scenes.
    pub mod_sodc: Option<DetectorScores>,
    /// The detector trained on the demonstration's ground truth (the paper's "supervised MOD").
    pub mod_supervised: Option<DetectorScores>,
    /// `mod_sodc.map50 / mod_supervised.map50` (the goal is ≥ 0.9).
    pub sodc_vs_supervised_map50: Option<f64>,
    /// Every training seed's scores, with `--train-repeats` above 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub repeats: Option<TrainingRepeats>,
    pub stage_seconds: Vec<(String, f64)>,
}

/// The detectors trained once per training seed (`--train-repeats`), the first being
/// `mod_supervised` / `mod_sodc` themselves.
#[derive(Debug, Serialize)]
pub struct TrainingRepeats {
    pub train_seeds: Vec<u64>,
    /// mAP@.5 on the test scenes, one per training seed (empty where that detector was skipped).
    pub supervised_map50: Vec<f64>,
    pub sodc_map50: Vec<f64>,
    pub supervised_mean: Option<f64>,
    pub sodc_mean: Option<f64>,
    /// `sodc_mean / supervised_mean`.
    pub ratio_of_means: Option<f64>,
    /// `sodc_map50[k] / supervised_map50[k]` per training seed.
    pub ratios: Vec<f64>,
}

impl TrainingRepeats {
    fn new(train_seeds: Vec<u64>, supervised_map50: Vec<f64>, sodc_map50: Vec<f64>) -> Self {
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let (supervised_mean, sodc_mean) = (mean(&supervised_map50), mean(&sodc_map50));
        let ratio_of_means = match (sodc_mean, supervised_mean) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        let ratios = sodc_map50
            .iter()
            .zip(&supervised_map50)
            .filter(|(_, b)| **b > 0.0)
            .map(|(a, b)| a / b)
            .collect();
        Self {
            train_seeds,
            supervised_map50,
            sodc_map50,
            supervised_mean,
            sodc_mean,
            ratio_of_means,
            ratios,
        }
    }
}

/// A detector trained in the demo and scored with `eval` on the test scenes.
#[derive(Debug, Serialize)]
pub struct DetectorScores {
    pub trained_on: String,
    pub model_dir: String,
    /// Images trained on (validation excluded), negatives included.
    pub train_images: usize,
    pub negative_images: usize,
    pub epochs: usize,
    pub best_epoch: Option<usize>,
    pub feature_seconds: f64,
    pub train_seconds: f64,
    /// Detector classes scored as the test scenes' object of the same identity (SODC classes
    /// through the dataset-to-ground-truth match); detections of unmatched classes are dropped.
    pub classes_matched: usize,
    pub classes: usize,
    pub dropped_detections: usize,
    pub detections: usize,
    #[serde(flatten)]
    pub eval: EvalScores,
    /// Median wall time of one `detect` call on a test image (backbone included).
    pub median_ms_per_frame: f64,
}

/// The `eval` figures the demo reports for a detector.
#[derive(Debug, Serialize)]
pub struct EvalScores {
    pub map: f64,
    pub map50: f64,
    pub mar1: f64,
    pub mar100: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

impl From<&CocoEvalResult> for EvalScores {
    fn from(r: &CocoEvalResult) -> Self {
        Self {
            map: r.summary.map,
            map50: r.summary.map50,
            mar1: r.summary.mar1,
            mar100: r.summary.mar100,
            precision: r.prf.precision,
            recall: r.prf.recall,
            f1: r.prf.f1,
        }
    }
}

/// SODC on the demonstration (oracle seeds, real tracker, consolidation) against the GT.
#[derive(Debug, Serialize)]
pub struct SodcScores {
    pub seeds: usize,
    pub tracks: usize,
    pub objects: usize,
    pub items: usize,
    pub precision: f64,
    pub recall: f64,
    pub purity: f64,
    pub found_once: usize,
    pub meets_bar: bool,
    pub seconds: f64,
}

pub fn run(a: DemoArgs) -> Result<()> {
    let summary = run_demo(&a)?;
    println!(
        "demo: {} frames, {} objects; oracle on {} test images: mAP {:.3}, mAP@.5 {:.3}, F1 {:.3}",
        summary.demo_frames,
        summary.manipulated_objects,
        summary.test_images,
        summary.oracle.map,
        summary.oracle.map50,
        summary.oracle.f1
    );
    for d in [&summary.mod_supervised, &summary.mod_sodc]
        .into_iter()
        .flatten()
    {
        println!(
            "detector trained on {} ({} images, {} of them negatives, {} epochs, {:.0} s): on {} \
             test images mAP {:.3}, mAP@.5 {:.3}, mAR@100 {:.3}, F1 {:.3}; {:.1} ms per frame",
            d.trained_on,
            d.train_images,
            d.negative_images,
            d.epochs,
            d.feature_seconds + d.train_seconds,
            summary.test_images,
            d.eval.map,
            d.eval.map50,
            d.eval.mar100,
            d.eval.f1,
            d.median_ms_per_frame
        );
    }
    if let Some(r) = summary.sodc_vs_supervised_map50 {
        println!("SODC-trained / supervised mAP@.5: {r:.3} (goal ≥ 0.9)");
    }
    if let Some(r) = &summary.repeats {
        let list = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.3}"))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        // Only the detectors that were trained (`--skip-supervised`, `--skip-sodc`).
        let mut parts = Vec::new();
        for (name, v, mean) in [
            ("supervised", &r.supervised_map50, r.supervised_mean),
            ("SODC", &r.sodc_map50, r.sodc_mean),
        ] {
            if !v.is_empty() {
                parts.push(format!(
                    "{name} mAP@.5 {} (mean {})",
                    list(v),
                    fmt_opt(mean)
                ));
            }
        }
        let ratio = r
            .ratio_of_means
            .map(|x| format!("; ratio of means {x:.3}"))
            .unwrap_or_default();
        println!(
            "training seeds {}: {}{ratio}",
            r.train_seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(" / "),
            parts.join(", "),
        );
    }
    if let Some(s) = &summary.sodc {
        println!(
            "sodc (oracle seeds, real tracker): {} seeds, {} tracks → {} objects, {} items; box \
             precision {:.3}, recall {:.3}, purity {:.3}, found once {}/{} ({:.0} s)",
            s.seeds,
            s.tracks,
            s.objects,
            s.items,
            s.precision,
            s.recall,
            s.purity,
            s.found_once,
            summary.manipulated_objects,
            s.seconds
        );
    }
    println!("report: {}", a.out.join("index.html").display());
    Ok(())
}

/// Frames per workspace scene: its camera pans slowly, so more scenes of fewer frames show more
/// tables and clutter for the same training cost.
const WORKSPACE_FRAMES: usize = 3;

pub fn run_demo(a: &DemoArgs) -> Result<DemoSummary> {
    let out = &a.out;
    let data = out.join("data");
    std::fs::create_dir_all(&data).with_context(|| format!("creating {}", data.display()))?;
    let mut stages: Vec<(String, f64)> = Vec::new();
    let mut timed =
        |name: &str, t: Instant| stages.push((name.to_string(), t.elapsed().as_secs_f64()));

    // 1. The demonstration.
    let t = Instant::now();
    let demo_dir = data.join("demo");
    let cfg = DemoConfig {
        seed: a.seed,
        preset: a.preset,
        ..DemoConfig::default()
    };
    let demo_sheet = out.join("demo_sheet.png");
    let gt = synth::write_demo(&cfg, &demo_dir, Some(&demo_sheet))?;
    timed("synthesise demonstration", t);

    // 2. Test scenes of the same objects, without hands.
    let t = Instant::now();
    let test_dir = data.join("test");
    let sheets = out.join("test_sheets");
    let tcfg = TestConfig {
        demo: demo_dir.clone(),
        count: a.test_scenes,
        seed: None,
        frames: 24,
        format: FrameFormat::Mp4,
        width: None,
        height: None,
        fps: None,
        sheets: Some(sheets.clone()),
        workspace: false,
    };
    let set = synth::write_test_set(&tcfg, &test_dir)?;
    timed("synthesise test scenes", t);

    // 2b. The workspace the detector will work in, without the objects: negatives for training.
    // Its seeds are its own, so it never shows a test scene.
    let workspace_dir = data.join("workspace");
    let workspace = if a.workspace_scenes > 0 {
        let t = Instant::now();
        let wcfg = TestConfig {
            count: a.workspace_scenes,
            frames: WORKSPACE_FRAMES,
            sheets: Some(out.join("workspace_sheets")),
            workspace: true,
            ..tcfg.clone()
        };
        synth::write_test_set(&wcfg, &workspace_dir)?;
        timed("synthesise workspace scenes", t);
        Some(workspace_dir.as_path())
    } else {
        None
    };

    // 3. Oracle detector → eval: must be perfect.
    let t = Instant::now();
    let test_gt_path = test_dir.join("coco_gt.json");
    let test_gt = CocoGt::load(&test_gt_path)?;
    let oracle = oracle_detections(&test_gt);
    let results_path = data.join("oracle_results.json");
    util::write_json(&results_path, &oracle)?;
    let res = eval::evaluate(&test_gt, &oracle, &eval::Params::default())?;
    ensure!(
        (res.summary.map - 1.0).abs() < 1e-9 && (res.prf.f1 - 1.0).abs() < 1e-9,
        "self-check failed: the oracle detector scored mAP {} / F1 {} instead of 1.0 on {}; the \
         metric plumbing is broken",
        res.summary.map,
        res.prf.f1,
        test_gt_path.display()
    );
    timed("oracle detector + eval", t);

    // 4. SODC steps 2–4 on the demonstration. Step 1 here is the oracle seeder (corrupted GT):
    // the hands seeder is measured on real clips; this measures tracking and consolidation.
    // SODC class (COCO id) → test-scene category of the object it was matched to.
    let mut sodc_labels: Vec<(i64, i64)> = Vec::new();
    let sodc = if a.skip_sodc {
        None
    } else {
        let t = Instant::now();
        let cfg = PipelineConfig::new(SeedSource::Oracle {
            gt: demo_dir.join("gt.json"),
            seed: a.seed,
        });
        let ds = data.join("sodc");
        let (_, r) = pipeline::run_pipeline(&demo_dir.join("video.mp4"), &ds, &cfg)?;
        let items = crate::sodc::cli::dataset_items(&ds)?;
        let m = metrics::evaluate(&items, &gt_boxes(&gt), &MetricParams::default());
        timed("SODC: oracle seeds, tracking, consolidation, dataset", t);
        sodc_labels = m
            .labels
            .iter()
            .filter(|l| l.manipulated)
            .filter_map(|l| Some((l.label as i64 + 1, l.object? as i64 + 1)))
            .collect();
        Some(SodcScores {
            seeds: r.seeds,
            tracks: r.tracks,
            objects: r.objects,
            items: r.items,
            precision: m.precision,
            recall: m.recall,
            purity: m.purity,
            found_once: m.found_once,
            meets_bar: m.meets_bar(),
            seconds: t.elapsed().as_secs_f64(),
        })
    };

    // 5. The detector: trained on the demonstration's ground truth (reference) and on the SODC
    // dataset, each scored on the test scenes.
    let (mut mod_supervised, mut mod_sodc, mut repeats) = (None, None, None);
    let mut sheets_mod: Vec<(String, String)> = Vec::new();
    if !a.skip_train {
        let t = Instant::now();
        EffNetBackbone::set_threads(std::thread::available_parallelism().map_or(1, |n| n.get()));
        let backbone = Arc::new(EffNetBackbone::load(None)?);
        let test = TestImages::load(&test_gt_path, &test_gt)?;
        let opts = TrainOptions {
            epochs: a.epochs.unwrap_or(TrainOptions::default().epochs),
            seed: a.seed,
            ..TrainOptions::default()
        };
        // Training `k` (0-based) uses training seed `seed + k`; the first run is the one the
        // report shows in full, the others keep their model, results and sheet in their model
        // directory.
        let mut run = |what: &str, dataset: &Path, name: &str, classes: &[(i64, i64)], k: u64| {
            let opts = TrainOptions {
                seed: a.seed + k,
                ..opts.clone()
            };
            let (model_dir, sheet) = if k == 0 {
                let sheet = out.join(format!("mod_{name}_sheet.png"));
                (data.join(format!("mod_{name}")), sheet)
            } else {
                let dir = data.join(format!("mod_{name}_train_seed_{}", opts.seed));
                (dir.clone(), dir.join("sheet.png"))
            };
            let (scores, file) = train_and_score(
                what, dataset, workspace, &model_dir, &backbone, &opts, &test, &test_gt, classes,
                &sheet,
            )?;
            if k == 0 {
                sheets_mod.push((file, format!("detector trained on {what}")));
            }
            anyhow::Ok(scores)
        };
        let same: Vec<(i64, i64)> = test_gt.categories.iter().map(|c| (c.id, c.id)).collect();
        // The two detectors, each trained once per repeat (supervised first, as before).
        let (sup_data, sodc_data) = (demo_dir.join("coco_gt.json"), data.join("sodc"));
        let jobs = [
            (!a.skip_supervised).then_some((
                "the ground truth (supervised MOD)",
                &sup_data,
                "supervised",
                same.as_slice(),
            )),
            sodc.is_some().then_some((
                "the SODC dataset",
                &sodc_data,
                "sodc",
                sodc_labels.as_slice(),
            )),
        ];
        let mut runs: [Vec<DetectorScores>; 2] = Default::default();
        for k in 0..a.train_repeats {
            for (job, done) in jobs.iter().zip(&mut runs) {
                if let Some((what, dataset, name, classes)) = job {
                    done.push(run(what, dataset, name, classes, k)?);
                }
            }
        }
        let map50 = |v: &[DetectorScores]| v.iter().map(|s| s.eval.map50).collect::<Vec<_>>();
        if a.train_repeats > 1 {
            repeats = Some(TrainingRepeats::new(
                (0..a.train_repeats).map(|k| a.seed + k).collect(),
                map50(&runs[0]),
                map50(&runs[1]),
            ));
        }
        let [sup_runs, sodc_runs] = runs;
        mod_supervised = sup_runs.into_iter().next();
        mod_sodc = sodc_runs.into_iter().next();
        timed("detector: train and detect on the test scenes", t);
    }
    let sodc_vs_supervised_map50 = match (&mod_sodc, &mod_supervised) {
        (Some(a), Some(b)) if b.eval.map50 > 0.0 => Some(a.eval.map50 / b.eval.map50),
        _ => None,
    };

    let summary = DemoSummary {
        showtell_version: env!("CARGO_PKG_VERSION").to_string(),
        showtell_source_sha256: util::SOURCE_SHA256.to_string(),
        seed: a.seed,
        preset: gt.preset.clone(),
        demo_video_sha256: gt.video.sha256.clone(),
        demo_frames: gt.frame_count,
        manipulated_objects: gt.manipulated().count(),
        test_scenes: set.scenes.len(),
        test_images: test_gt.images.len(),
        test_annotations: test_gt.annotations.len(),
        workspace_scenes: a.workspace_scenes,
        workspace_frames: if workspace.is_some() {
            a.workspace_scenes * WORKSPACE_FRAMES
        } else {
            0
        },
        oracle: EvalScores::from(&res),
        sodc,
        mod_sodc,
        mod_supervised,
        sodc_vs_supervised_map50,
        repeats,
        stage_seconds: stages,
    };
    util::write_json(&out.join("summary.json"), &summary)?;
    write_report(out, &summary, &gt, &res, &set.scenes, &sheets, &sheets_mod)?;
    Ok(summary)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"))
}

/// Ground truth as detections with score 1: a perfect detector.
fn oracle_detections(gt: &CocoGt) -> Vec<CocoDetection> {
    gt.annotations
        .iter()
        .filter(|a| a.iscrowd == 0)
        .map(|a| CocoDetection {
            image_id: a.image_id,
            category_id: a.category_id,
            bbox: a.bbox,
            score: 1.0,
        })
        .collect()
}

/// The test scenes' images, decoded once for every detector the demo scores.
struct TestImages {
    ids: Vec<i64>,
    images: Vec<image::RgbImage>,
}

impl TestImages {
    fn load(path: &Path, gt: &CocoGt) -> Result<Self> {
        let root = path.parent().unwrap_or(Path::new("."));
        let mut refs = Vec::with_capacity(gt.images.len());
        for im in &gt.images {
            let name = im.file_name.as_deref().with_context(|| {
                format!("{}: image id {} has no file_name", path.display(), im.id)
            })?;
            refs.push(ImageRef::parse(root, name)?);
        }
        Ok(Self {
            ids: gt.images.iter().map(|im| im.id).collect(),
            images: load_images(&refs)?,
        })
    }
}

/// Train a detector on `dataset`, run it on the test images and score it. `classes` maps the
/// detector's COCO category ids to the test scenes' ones. Returns the scores and the file name
/// (in the report directory) of a contact sheet of detections.
#[allow(clippy::too_many_arguments)]
fn train_and_score(
    what: &str,
    dataset: &Path,
    negatives: Option<&Path>,
    model_dir: &Path,
    backbone: &Arc<EffNetBackbone>,
    opts: &TrainOptions,
    test: &TestImages,
    test_gt: &CocoGt,
    classes: &[(i64, i64)],
    sheet: &Path,
) -> Result<(DetectorScores, String)> {
    let mut ds =
        Dataset::load(dataset).with_context(|| format!("loading {}", dataset.display()))?;
    if let Some(n) = negatives {
        ds.add_negatives(n, 1)?;
    }
    tracing::info!(
        "training the detector on {what} ({} images, {} of them negatives)",
        ds.items.len(),
        ds.negatives
    );
    let stop = AtomicBool::new(false);
    let report = train(&ds, backbone.as_ref(), opts, model_dir, &stop)?;
    let det = Detector::load(model_dir, backbone.clone() as Arc<dyn FeatureExtractor>)?;
    let classes_matched = det
        .classes()
        .iter()
        .filter(|c| classes.iter().any(|(k, _)| *k == c.id))
        .count();
    let pb = util::progress(test.images.len() as u64, "detect on the test scenes");
    let (mut dets, mut dropped, mut ms) = (Vec::new(), 0usize, Vec::new());
    let mut tiles = Vec::new();
    let every = test.images.len().div_ceil(12).max(1);
    for (k, (id, img)) in test.ids.iter().zip(&test.images).enumerate() {
        let t = Instant::now();
        let (found, _) = det.detect_timed(img)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        if k % every == 0 {
            // The sheet shows what a user would act on: detections at the P/R/F1 threshold.
            let shown: Vec<_> = found.iter().filter(|d| d.score >= 0.5).cloned().collect();
            let mut canvas = img.clone();
            draw_detections(&mut canvas, &shown);
            tiles.push((canvas, format!("image {id}: {} det. >= 0.5", shown.len())));
        }
        for d in found {
            let Some(&(_, category_id)) = classes.iter().find(|(k, _)| *k == d.category_id) else {
                dropped += 1;
                continue;
            };
            dets.push(CocoDetection {
                image_id: *id,
                category_id,
                bbox: d.bbox.to_xywh().map(f64::from),
                score: d.score as f64,
            });
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    util::write_json(&model_dir.join("test_results.json"), &dets)?;
    util::save_image(sheet, &contact_sheet(&tiles, 4, 320))?;
    let r = eval::evaluate(test_gt, &dets, &eval::Params::default())?;
    ms.sort_by(f64::total_cmp);
    let m = &report.best.training;
    let scores = DetectorScores {
        trained_on: what.to_string(),
        model_dir: model_dir.display().to_string(),
        train_images: report.best.dataset.train_images,
        negative_images: ds.negatives,
        epochs: opts.epochs,
        best_epoch: m.best_epoch,
        feature_seconds: report.feature_seconds,
        train_seconds: report.train_seconds,
        classes_matched,
        classes: det.classes().len(),
        dropped_detections: dropped,
        detections: dets.len(),
        eval: EvalScores::from(&r),
        median_ms_per_frame: ms.get(ms.len() / 2).copied().unwrap_or(f64::NAN),
    };
    let name = sheet
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok((scores, name))
}

fn write_report(
    out: &Path,
    s: &DemoSummary,
    gt: &synth::GroundTruth,
    res: &CocoEvalResult,
    scenes: &[String],
    sheets: &Path,
    mod_sheets: &[(String, String)],
) -> Result<()> {
    let mut p = Page::new("showtell demo");
    p.note(
        "All video here is SYNTHETIC (procedurally rendered by `showtell synth`), with exact ground \
         truth. Numbers on it measure the pipeline, not real-world accuracy.",
    );
    p.h2("Demonstration");
    p.table(&[
        row([
            "seed",
            "preset",
            "frames",
            "size",
            "fps",
            "manipulated objects",
            "video SHA-256",
        ]),
        vec![
            s.seed.to_string(),
            s.preset.clone(),
            s.demo_frames.to_string(),
            format!("{}x{}", gt.width, gt.height),
            gt.fps.to_string(),
            s.manipulated_objects.to_string(),
            s.demo_video_sha256.clone(),
        ],
    ]);
    p.img(
        "demo_sheet.png",
        "demonstration frames with ground-truth masks and boxes",
    );
    let mut grasps = vec![row(["object", "hand", "first frame", "last frame"])];
    for g in &gt.grasps {
        grasps.push(vec![
            format!("object_{}", g.object),
            format!("{:?}", g.hand).to_lowercase(),
            g.first_frame.to_string(),
            g.last_frame.to_string(),
        ]);
    }
    p.h3("Grasps (objects are numbered in the order they are first grasped)");
    p.table(&grasps);

    p.h2("Test scenes (no hand; new arrangements, views, distractors)");
    for (i, _) in scenes.iter().enumerate() {
        let name = format!("scene_{i:03}.png");
        if sheets.join(&name).exists() {
            p.img(&format!("test_sheets/{name}"), &format!("test scene {i}"));
        }
    }

    if s.workspace_scenes > 0 {
        p.h2("Workspace scenes (negatives for training: tables and clutter, none of the objects)");
        for i in 0..s.workspace_scenes.min(2) {
            let name = format!("scene_{i:03}.png");
            if out.join("workspace_sheets").join(&name).exists() {
                p.img(
                    &format!("workspace_sheets/{name}"),
                    &format!("workspace scene {i} (of {})", s.workspace_scenes),
                );
            }
        }
    }

    p.h2("Oracle detector (self-check of the metric plumbing: must be 1.0)");
    let o = &s.oracle;
    p.table(&[
        row(["mAP@[.5:.95]", "mAP@.5", "mAR@1", "mAR@100", "P", "R", "F1"]),
        row([
            o.map,
            o.map50,
            o.mar1,
            o.mar100,
            o.precision,
            o.recall,
            o.f1,
        ]
        .map(|v| format!("{v:.3}"))),
    ]);
    p.pre(&eval::format_table(res));

    if let Some(z) = &s.sodc {
        p.h2("SODC dataset from the demonstration (oracle seeds → real tracker → clustering)");
        p.note(
            "Step 1 uses the oracle seeder (ground truth corrupted like a real in-hand detector): \
             these numbers measure tracking and consolidation, not seeding.",
        );
        p.table(&[
            row([
                "seeds",
                "tracks",
                "objects",
                "items",
                "box precision",
                "recall",
                "purity",
                "found once",
                "meets bar (P≥.95, R≥.90)",
            ]),
            vec![
                z.seeds.to_string(),
                z.tracks.to_string(),
                z.objects.to_string(),
                z.items.to_string(),
                format!("{:.3}", z.precision),
                format!("{:.3}", z.recall),
                format!("{:.3}", z.purity),
                format!("{}/{}", z.found_once, s.manipulated_objects),
                z.meets_bar.to_string(),
            ],
        ]);
        p.img(
            "data/sodc/review/timeline.png",
            "tracks over time, coloured by object",
        );
        for k in 0..z.objects {
            p.img(
                &format!("data/sodc/review/object_{k}.png"),
                &format!("dataset crops of object_{k}"),
            );
        }
        p.p("Full review (clusters, discarded tracks and why): data/sodc/report.html");
    }

    if s.mod_supervised.is_some() || s.mod_sodc.is_some() {
        p.h2("Detector (MOD) on the test scenes");
        let trained_on = if s.workspace_frames > 0 {
            format!(
                "Each detector is trained on the demonstration plus {} frames of {} workspace \
                 scenes as negatives (below; `--workspace-scenes 0` trains on the demonstration \
                 alone, the paper's protocol), and scored",
                s.workspace_frames, s.workspace_scenes
            )
        } else {
            "Each detector is trained on the demonstration only (the paper's protocol) and scored"
                .to_string()
        };
        p.note(&format!(
            "{trained_on} with `showtell eval` on the hand-free test scenes. The SODC-trained \
             detector's classes are scored as the test object they were matched to in the \
             dataset evaluation above; detections of unmatched classes are dropped (counted in \
             the table)."
        ));
        let mut rows = vec![row([
            "trained on",
            "train images (negatives)",
            "epochs (best)",
            "train s",
            "classes matched",
            "mAP@[.5:.95]",
            "mAP@.5",
            "mAR@1",
            "mAR@100",
            "P",
            "R",
            "F1",
            "dropped det.",
            "ms/frame",
        ])];
        for d in [&s.mod_supervised, &s.mod_sodc].into_iter().flatten() {
            rows.push(vec![
                d.trained_on.clone(),
                format!("{} ({})", d.train_images, d.negative_images),
                format!(
                    "{} ({})",
                    d.epochs,
                    d.best_epoch.map_or("-".into(), |e| e.to_string())
                ),
                format!("{:.0}", d.feature_seconds + d.train_seconds),
                format!("{}/{}", d.classes_matched, d.classes),
                format!("{:.3}", d.eval.map),
                format!("{:.3}", d.eval.map50),
                format!("{:.3}", d.eval.mar1),
                format!("{:.3}", d.eval.mar100),
                format!("{:.3}", d.eval.precision),
                format!("{:.3}", d.eval.recall),
                format!("{:.3}", d.eval.f1),
                d.dropped_detections.to_string(),
                format!("{:.1}", d.median_ms_per_frame),
            ]);
        }
        p.table(&rows);
        if let Some(r) = s.sodc_vs_supervised_map50 {
            p.p(&format!(
                "SODC-trained / supervised mAP@.5 = {r:.3} (the paper's goal: ≥ 0.9)."
            ));
        }
        if let Some(r) = &s.repeats {
            p.h3("Every training seed (`--train-repeats`)");
            p.note(
                "The same data trained again with other training seeds: one training's mAP@.5 \
                 moves with the seed alone, so the ratio to trust is the ratio of the means.",
            );
            let at = |v: &[f64], k: usize| v.get(k).map_or("-".to_string(), |x| format!("{x:.3}"));
            let mut rows = vec![row([
                "training seed",
                "supervised mAP@.5",
                "SODC mAP@.5",
                "SODC / supervised",
            ])];
            for (k, seed) in r.train_seeds.iter().enumerate() {
                rows.push(vec![
                    seed.to_string(),
                    at(&r.supervised_map50, k),
                    at(&r.sodc_map50, k),
                    at(&r.ratios, k),
                ]);
            }
            rows.push(vec![
                "mean".to_string(),
                fmt_opt(r.supervised_mean),
                fmt_opt(r.sodc_mean),
                format!("{} (ratio of the means)", fmt_opt(r.ratio_of_means)),
            ]);
            p.table(&rows);
        }
        for (file, caption) in mod_sheets {
            p.img(
                file,
                &format!("{caption}: detections scoring ≥ 0.5 on test images"),
            );
        }
    }

    p.h2("Stages");
    let mut rows = vec![row(["stage", "seconds"])];
    for (name, secs) in &s.stage_seconds {
        rows.push(vec![name.clone(), format!("{secs:.1}")]);
    }
    p.table(&rows);
    p.p(&format!(
        "showtell {} (sources SHA-256 {})",
        s.showtell_version, s.showtell_source_sha256
    ));
    p.write(&out.join("index.html"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeats_report_means_and_the_ratio_of_the_means() {
        let r = TrainingRepeats::new(vec![2, 3, 4], vec![0.8, 0.6, 0.7], vec![0.6, 0.6, 0.6]);
        assert!((r.supervised_mean.unwrap() - 0.7).abs() < 1e-12);
        assert!((r.sodc_mean.unwrap() - 0.6).abs() < 1e-12);
        // The ratio of the means, not the mean of the ratios (0.869…).
        assert!((r.ratio_of_means.unwrap() - 0.6 / 0.7).abs() < 1e-12);
        assert_eq!(r.ratios.len(), 3);
        assert!((r.ratios[1] - 1.0).abs() < 1e-12);
        // A detector that was skipped: no mean, no ratio.
        let r = TrainingRepeats::new(vec![0, 1], vec![0.5, 0.7], vec![]);
        assert!(r.sodc_mean.is_none() && r.ratio_of_means.is_none() && r.ratios.is_empty());
        // A supervised mAP of 0 gives no ratio rather than infinity.
        let r = TrainingRepeats::new(vec![0], vec![0.0], vec![0.3]);
        assert!(r.ratio_of_means.is_none() && r.ratios.is_empty());
    }
}
