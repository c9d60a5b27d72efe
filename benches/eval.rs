//! `cargo bench --bench eval`: COCO evaluation against pycocotools on 450 images × 5 GT ×
//! 100 detections (generated deterministically), and DAVIS J&F speed.
//!
//! pycocotools runs when a Python with it is found: `SHOWTELL_DEV_PYTHON`, else
//! `/work/.devpy/bin/python` if present; otherwise its rows are skipped with a note.

mod common;

use common::time;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use showtell::eval::vos;
use showtell::eval::{CocoGt, Params, evaluate, load_results};

const IMAGES: usize = 450;
const GT_PER_IMAGE: usize = 5;
const DETS_PER_IMAGE: usize = 100;
const CATEGORIES: i64 = 5;
const OURS_RUNS: usize = 21;
const PEER_RUNS: usize = 5;

fn r2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

/// GT boxes of mixed sizes; per GT a few jittered detections (hits, near misses, wrong class),
/// the rest random false positives.
fn write_case(dir: &Path) -> (PathBuf, PathBuf) {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut images = Vec::new();
    let mut anns = Vec::new();
    let mut dets = Vec::new();
    for img in 1..=IMAGES as i64 {
        images.push(json!({"id": img, "width": 640, "height": 480}));
        let mut gts = Vec::new();
        for _ in 0..GT_PER_IMAGE {
            let w: f64 = rng.random_range(8.0..300.0);
            let h: f64 = (w * rng.random_range(0.5..2.0)).min(470.0);
            let x: f64 = rng.random_range(0.0..(640.0 - w).max(1.0));
            let y: f64 = rng.random_range(0.0..(480.0 - h).max(1.0));
            let cat = rng.random_range(1..=CATEGORIES);
            let b = [r2(x), r2(y), r2(w), r2(h)];
            anns.push(json!({
                "id": anns.len() + 1, "image_id": img, "category_id": cat, "bbox": b,
                "area": r2(b[2] * b[3] * rng.random_range(0.6..1.0)), "iscrowd": 0,
            }));
            gts.push((cat, b));
        }
        for k in 0..DETS_PER_IMAGE {
            let (cat, b) = if k < 3 * GT_PER_IMAGE {
                let (c, g) = gts[k % GT_PER_IMAGE];
                let j = rng.random_range(0.02..0.25);
                let c = if rng.random_bool(0.1) {
                    rng.random_range(1..=CATEGORIES)
                } else {
                    c
                };
                let b = [
                    g[0] + g[2] * rng.random_range(-j..j),
                    g[1] + g[3] * rng.random_range(-j..j),
                    g[2] * rng.random_range(1.0 - j..1.0 + j),
                    g[3] * rng.random_range(1.0 - j..1.0 + j),
                ];
                (c, b)
            } else {
                let w: f64 = rng.random_range(5.0..250.0);
                let h: f64 = rng.random_range(5.0..250.0);
                let b = [
                    rng.random_range(0.0..600.0),
                    rng.random_range(0.0..440.0),
                    w,
                    h,
                ];
                (rng.random_range(1..=CATEGORIES), b)
            };
            let score: f64 = rng.random_range(0.0..1.0);
            dets.push(json!({
                "image_id": img, "category_id": cat,
                "bbox": [r2(b[0]), r2(b[1]), r2(b[2]), r2(b[3])], "score": (score * 1e4).round() / 1e4,
            }));
        }
    }
    let cats: Vec<_> = (1..=CATEGORIES)
        .map(|c| json!({"id": c, "name": format!("c{c}")}))
        .collect();
    let gt = json!({"images": images, "annotations": anns, "categories": cats});
    let (gp, dp) = (dir.join("gt.json"), dir.join("dt.json"));
    std::fs::write(&gp, serde_json::to_vec(&gt).unwrap()).unwrap();
    std::fs::write(&dp, serde_json::to_vec(&dets).unwrap()).unwrap();
    (gp, dp)
}

fn dev_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("SHOWTELL_DEV_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let p = PathBuf::from("/work/.devpy/bin/python");
    p.exists().then_some(p)
}

struct Row {
    what: String,
    ours: Duration,
    peer: Option<Duration>,
}

fn ms(d: Duration) -> String {
    format!("{:.2} ms", d.as_secs_f64() * 1e3)
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let (gp, dp) = write_case(dir.path());
    let gt = CocoGt::load(&gp).unwrap();
    let dets = load_results(&dp, &gt).unwrap();
    let params = Params::default();
    let ours_full = time(OURS_RUNS, || {
        let gt = CocoGt::load(&gp).unwrap();
        let dets = load_results(&dp, &gt).unwrap();
        evaluate(&gt, &dets, &params).unwrap()
    });
    let ours_eval = time(OURS_RUNS, || evaluate(&gt, &dets, &params).unwrap());
    let ours_stats = evaluate(&gt, &dets, &params).unwrap().summary.stats();

    let mut peer_full = None;
    let mut peer_eval = None;
    let mut notes = Vec::new();
    match dev_python() {
        Some(py) => {
            let script =
                Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/eval_bench_pycocotools.py");
            let out = Command::new(&py)
                .arg(&script)
                .arg(&gp)
                .arg(&dp)
                .arg(PEER_RUNS.to_string())
                .output();
            match out {
                Ok(o) if o.status.success() => {
                    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
                    let secs = |k: &str| Duration::from_secs_f64(v[k].as_f64().unwrap());
                    peer_full = Some(secs("load_eval_median_s"));
                    peer_eval = Some(secs("eval_median_s"));
                    let theirs: Vec<f64> = v["stats"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap())
                        .collect();
                    let diff = ours_stats
                        .iter()
                        .zip(&theirs)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    notes.push(format!(
                        "pycocotools ({}) stats vs ours: max |diff| over the 12 = {diff:.1e} (AP {:.4}, AR100 {:.4})",
                        py.display(), theirs[0], theirs[8]
                    ));
                }
                Ok(o) => notes.push(format!(
                    "pycocotools skipped: {} failed: {}",
                    py.display(),
                    String::from_utf8_lossy(&o.stderr)
                        .lines()
                        .last()
                        .unwrap_or("")
                )),
                Err(e) => notes.push(format!(
                    "pycocotools skipped: cannot run {}: {e}",
                    py.display()
                )),
            }
        }
        None => notes.push(
            "pycocotools skipped: set SHOWTELL_DEV_PYTHON to a Python with pycocotools".into(),
        ),
    }

    let case = format!("{IMAGES} img x {GT_PER_IMAGE} GT x {DETS_PER_IMAGE} det");
    let mut rows = vec![
        Row {
            what: format!("coco {case}: load + evaluate"),
            ours: ours_full,
            peer: peer_full,
        },
        Row {
            what: format!("coco {case}: evaluate only"),
            ours: ours_eval,
            peer: peer_eval,
        },
    ];

    let davis = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/davis2016");
    if davis.join("Annotations/dog").is_dir() {
        let g = vos::load_mask_png(&davis.join("Annotations/dog/00030.png")).unwrap();
        let p = vos::load_mask_png(&davis.join("osvos/dog/00030.png")).unwrap();
        rows.push(Row {
            what: "davis J, one 854x480 frame".into(),
            ours: time(201, || vos::j_measure(&p, &g).unwrap()),
            peer: None,
        });
        rows.push(Row {
            what: "davis F, one 854x480 frame".into(),
            ours: time(201, || vos::f_measure(&p, &g).unwrap()),
            peer: None,
        });
        rows.push(Row {
            what: "davis load 2 PNGs, one frame".into(),
            ours: time(51, || {
                (
                    vos::load_mask_png(&davis.join("Annotations/dog/00030.png")).unwrap(),
                    vos::load_mask_png(&davis.join("osvos/dog/00030.png")).unwrap(),
                )
            }),
            peer: None,
        });
        let seqs = vos::list_sequences(&davis.join("Annotations")).unwrap();
        rows.push(Row {
            what: format!("davis eval-vos, {} sequences (159 frames)", seqs.len()),
            ours: time(5, || {
                vos::evaluate_dirs(
                    &davis.join("Annotations"),
                    &davis.join("osvos"),
                    &seqs,
                    || {},
                )
                .unwrap()
            }),
            peer: None,
        });
    } else {
        notes.push(format!("DAVIS rows skipped: {} not found", davis.display()));
    }

    println!(
        "\n{:<52} {:>14} {:>18} {:>9}",
        "benchmark (median)", "showtell", "pycocotools", "ratio"
    );
    for r in &rows {
        let (peer, ratio) = match r.peer {
            Some(p) => (
                ms(p),
                format!("{:.1}x", p.as_secs_f64() / r.ours.as_secs_f64()),
            ),
            None => ("-".into(), "-".into()),
        };
        println!(
            "{:<52} {:>14} {:>18} {:>9}",
            r.what,
            ms(r.ours),
            peer,
            ratio
        );
    }
    for n in notes {
        println!("{n}");
    }
}
