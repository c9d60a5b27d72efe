//! `showtell demo`: the whole job on a built-in synthetic demonstration, ending in an HTML report.
//!
//! Stages so far: synthesise the default demonstration and its hand-free test scenes, score an
//! *oracle* detector (the test scenes' own ground truth as detections) with `eval` — it must
//! reach mAP 1.0, a self-check of the metric plumbing, not a result — then build the SODC
//! dataset (oracle seeds, real tracker, clustering) and score it against the ground truth.
//! Detector training on that dataset and detection on the test scenes slot in next.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use serde::Serialize;

use crate::coco::{CocoDetection, CocoGt};
use crate::eval::{self, CocoEvalResult};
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
    /// Skip the SODC stage (tracking takes a minute or two).
    #[arg(long)]
    pub skip_sodc: bool,
}

/// What the demo measured, also written as `<out>/summary.json`.
#[derive(Debug, Serialize)]
pub struct DemoSummary {
    pub showtell_version: String,
    pub seed: u64,
    pub preset: String,
    pub demo_video_sha256: String,
    pub demo_frames: usize,
    pub manipulated_objects: usize,
    pub test_scenes: usize,
    pub test_images: usize,
    pub test_annotations: usize,
    pub oracle: OracleScores,
    pub sodc: Option<SodcScores>,
    pub stage_seconds: Vec<(String, f64)>,
}

#[derive(Debug, Serialize)]
pub struct OracleScores {
    pub map: f64,
    pub map50: f64,
    pub mar1: f64,
    pub mar100: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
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
    };
    let set = synth::write_test_set(&tcfg, &test_dir)?;
    timed("synthesise test scenes", t);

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

    let summary = DemoSummary {
        showtell_version: env!("CARGO_PKG_VERSION").to_string(),
        seed: a.seed,
        preset: gt.preset.clone(),
        demo_video_sha256: gt.video.sha256.clone(),
        demo_frames: gt.frame_count,
        manipulated_objects: gt.manipulated().count(),
        test_scenes: set.scenes.len(),
        test_images: test_gt.images.len(),
        test_annotations: test_gt.annotations.len(),
        oracle: OracleScores {
            map: res.summary.map,
            map50: res.summary.map50,
            mar1: res.summary.mar1,
            mar100: res.summary.mar100,
            precision: res.prf.precision,
            recall: res.prf.recall,
            f1: res.prf.f1,
        },
        sodc,
        stage_seconds: stages,
    };
    util::write_json(&out.join("summary.json"), &summary)?;
    write_report(out, &summary, &gt, &res, &set.scenes, &sheets)?;
    Ok(summary)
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

fn write_report(
    out: &Path,
    s: &DemoSummary,
    gt: &synth::GroundTruth,
    res: &CocoEvalResult,
    scenes: &[String],
    sheets: &Path,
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

    p.h2("Stages");
    let mut rows = vec![row(["stage", "seconds"])];
    for (name, secs) in &s.stage_seconds {
        rows.push(vec![name.clone(), format!("{secs:.1}")]);
    }
    p.table(&rows);
    p.p(&format!("showtell {}", s.showtell_version));
    p.write(&out.join("index.html"))
}
