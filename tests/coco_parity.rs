//! showtell's COCO evaluator against pycocotools' numbers, committed by `scripts/coco_parity.py`.
//! No Python needed: the expected values are in `tests/fixtures/coco/<case>/expected.json`.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use showtell::eval::{CocoGt, Params, evaluate, load_results};

#[derive(Deserialize)]
struct Expected {
    stats: Vec<f64>,
    per_class: Vec<ExpectedClass>,
    prf: Vec<ExpectedPrf>,
}

#[derive(Deserialize)]
struct ExpectedClass {
    category_id: i64,
    ap: f64,
    ap50: f64,
    ar100: f64,
}

#[derive(Deserialize)]
struct ExpectedPrf {
    score_threshold: f64,
    precision: f64,
    recall: f64,
    f1: f64,
}

const TOL: f64 = 1e-6;
const STAT_NAMES: [&str; 12] = [
    "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl",
];

fn cases() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/coco");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("reading {}: {e}", root.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("expected.json").exists())
        .collect();
    v.sort();
    v
}

#[test]
fn every_case_matches_pycocotools() {
    let cases = cases();
    let names: Vec<String> = cases
        .iter()
        .map(|c| c.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for required in [
        "random",
        "crowd",
        "empty_classes",
        "no_detections",
        "duplicates",
        "ties",
        "tiny",
        "images_without_gt",
        "many_detections",
    ] {
        assert!(
            names.iter().any(|n| n == required),
            "fixture case {required} missing"
        );
    }
    let mut failures = Vec::new();
    println!(
        "{:<18} {:>10} {:>10} {:>10} {:>10}",
        "case", "AP", "AP50", "AR100", "max |Δ|"
    );
    for (case, name) in cases.iter().zip(&names) {
        let exp: Expected =
            serde_json::from_slice(&std::fs::read(case.join("expected.json")).unwrap()).unwrap();
        let gt = CocoGt::load(&case.join("gt.json")).unwrap();
        let dets = load_results(&case.join("dt.json"), &gt).unwrap();
        let mut max_diff = 0.0f64;
        for p in &exp.prf {
            let params = Params {
                score_threshold: p.score_threshold,
                ..Params::default()
            };
            let r = evaluate(&gt, &dets, &params).unwrap();
            for (i, (ours, theirs)) in r.summary.stats().iter().zip(&exp.stats).enumerate() {
                max_diff = max_diff.max((ours - theirs).abs());
                if (ours - theirs).abs() > TOL {
                    failures.push(format!(
                        "{name}: {} ours {ours} pycocotools {theirs}",
                        STAT_NAMES[i]
                    ));
                }
            }
            assert_eq!(
                r.per_class.len(),
                exp.per_class.len(),
                "{name}: class count"
            );
            for (c, e) in r.per_class.iter().zip(&exp.per_class) {
                assert_eq!(c.category_id, e.category_id, "{name}: class order");
                for (what, ours, theirs) in [
                    ("ap", c.ap, e.ap),
                    ("ap50", c.ap50, e.ap50),
                    ("ar100", c.ar100, e.ar100),
                ] {
                    max_diff = max_diff.max((ours - theirs).abs());
                    if (ours - theirs).abs() > TOL {
                        failures.push(format!(
                            "{name}: class {} {what} ours {ours} pycocotools {theirs}",
                            c.category_id
                        ));
                    }
                }
            }
            for (what, ours, theirs) in [
                ("precision", r.prf.precision, p.precision),
                ("recall", r.prf.recall, p.recall),
                ("f1", r.prf.f1, p.f1),
            ] {
                max_diff = max_diff.max((ours - theirs).abs());
                if (ours - theirs).abs() > 1e-12 {
                    failures.push(format!(
                        "{name}: {what} at score {} ours {ours} reference {theirs}",
                        p.score_threshold
                    ));
                }
            }
            if p.score_threshold == 0.5 {
                println!(
                    "{name:<18} {:>10.6} {:>10.6} {:>10.6} {:>10.2e}",
                    r.summary.map, r.summary.map50, r.summary.mar100, max_diff
                );
            }
        }
    }
    assert!(
        failures.is_empty(),
        "parity failures:\n{}",
        failures.join("\n")
    );
}

#[test]
fn cli_json_has_the_documented_keys_and_values() {
    let case = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/coco/random");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(["eval", "--json", "--score-threshold", "0.25", "--gt"])
        .arg(case.join("gt.json"))
        .arg("--results")
        .arg(case.join("dt.json"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let exp: Expected =
        serde_json::from_slice(&std::fs::read(case.join("expected.json")).unwrap()).unwrap();
    for (key, i) in [
        ("map", 0),
        ("map50", 1),
        ("map75", 2),
        ("mar1", 6),
        ("mar10", 7),
        ("mar100", 8),
    ] {
        let got = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("key {key} missing"));
        assert!(
            (got - exp.stats[i]).abs() < TOL,
            "{key}: {got} vs {}",
            exp.stats[i]
        );
    }
    let prf = exp.prf.iter().find(|p| p.score_threshold == 0.25).unwrap();
    for (key, want) in [
        ("precision", prf.precision),
        ("recall", prf.recall),
        ("f1", prf.f1),
    ] {
        assert!((v[key].as_f64().unwrap() - want).abs() < 1e-12, "{key}");
    }
    assert_eq!(v["score_threshold"].as_f64(), Some(0.25));
    assert_eq!(v["per_class"].as_array().unwrap().len(), 4);
    assert_eq!(v["inputs"]["gt"]["sha256"].as_str().unwrap().len(), 64);
}
