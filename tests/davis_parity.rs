//! DAVIS J&F against the official toolkit's numbers for OSVOS on DAVIS-2016 val
//! (`../shared/data/davis2016/reference_osvos_vs_gt_*.csv`), per frame and per sequence.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use showtell::eval::vos::{
    evaluate_dirs, evaluate_sequence, list_frames, list_sequences, load_mask_png,
};

const TOL: f64 = 1e-4;

fn data() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/davis2016");
    assert!(
        d.join("Annotations").is_dir(),
        "DAVIS test data not found at {} (see ../shared/data/README)",
        d.display()
    );
    d
}

fn read_csv(path: &Path) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

fn num(row: &HashMap<String, String>, key: &str) -> f64 {
    row[key].parse().unwrap_or_else(|e| panic!("{key}: {e}"))
}

#[test]
fn osvos_matches_official_per_frame_and_per_sequence() {
    let d = data();
    let seqs = list_sequences(&d.join("Annotations")).unwrap();
    assert_eq!(seqs, ["blackswan", "dog", "libby"]);
    let reports = evaluate_dirs(&d.join("Annotations"), &d.join("osvos"), &seqs, || {}).unwrap();

    let per_frame = read_csv(&d.join("reference_osvos_vs_gt_per_frame.csv"));
    let mut ours: HashMap<(String, String), (f64, f64)> = HashMap::new();
    for r in &reports {
        for (name, s) in r.frame_names.iter().zip(&r.eval.frames) {
            ours.insert((r.sequence.clone(), name.clone()), (s.j, s.f));
        }
    }
    assert_eq!(ours.len(), per_frame.len(), "frame count");
    let (mut max_j, mut max_f) = (0.0f64, 0.0f64);
    for row in &per_frame {
        let key = (row["sequence"].clone(), row["frame"].clone());
        let (j, f) = ours[&key];
        max_j = max_j.max((j - num(row, "J")).abs());
        max_f = max_f.max((f - num(row, "F")).abs());
        assert!(
            (j - num(row, "J")).abs() < TOL,
            "{key:?}: J {j} vs {}",
            row["J"]
        );
        assert!(
            (f - num(row, "F")).abs() < TOL,
            "{key:?}: F {f} vs {}",
            row["F"]
        );
    }
    println!(
        "per frame: {} frames, max |ΔJ| {max_j:.2e}, max |ΔF| {max_f:.2e}",
        per_frame.len()
    );

    let summary = read_csv(&d.join("reference_osvos_vs_gt_summary.csv"));
    assert_eq!(summary.len(), reports.len());
    for (row, r) in summary.iter().zip(&reports) {
        assert_eq!(row["sequence"], r.sequence);
        let s = &r.eval.stats;
        assert_eq!(s.n_frames, num(row, "n_frames") as usize);
        for (key, v) in [
            ("J_mean", s.j_mean),
            ("J_recall", s.j_recall),
            ("J_decay", s.j_decay),
            ("F_mean", s.f_mean),
            ("F_recall", s.f_recall),
            ("F_decay", s.f_decay),
            ("JF_mean", s.jf_mean),
        ] {
            assert!(
                (v - num(row, key)).abs() < TOL,
                "{}: {key} ours {v} official {}",
                r.sequence,
                row[key]
            );
        }
        println!(
            "{:<10} J {:.6} (ref {}) F {:.6} (ref {}) J&F {:.6} (ref {})",
            r.sequence, s.j_mean, row["J_mean"], s.f_mean, row["F_mean"], s.jf_mean, row["JF_mean"]
        );
    }
}

#[test]
fn in_memory_sequence_api_agrees_with_directories() {
    let d = data();
    let names = list_frames(&d.join("Annotations/libby")).unwrap();
    let load = |dir: &str| -> Vec<_> {
        names
            .iter()
            .map(|n| load_mask_png(&d.join(dir).join("libby").join(n)).unwrap())
            .collect()
    };
    let (gt, pred) = (load("Annotations"), load("osvos"));
    let e = evaluate_sequence(&gt, &pred).unwrap();
    // Reference libby: J_mean 0.623027, F_mean 0.751232, J_recall 0.617021 (29 of 47 inner frames).
    assert!((e.stats.j_mean - 0.623027).abs() < TOL);
    assert!((e.stats.f_mean - 0.751232).abs() < TOL);
    assert!((e.stats.j_recall - 29.0 / 47.0).abs() < 1e-12);
    assert!(evaluate_sequence(&gt, &pred[1..]).is_err());
}

#[test]
fn cli_json_and_per_frame_csv() {
    let d = data();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("frames.csv");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(["eval-vos", "--json", "--sequences", "dog,blackswan", "--gt"])
        .arg(d.join("Annotations"))
        .arg("--pred")
        .arg(d.join("osvos"))
        .arg("--per-frame")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let summary = read_csv(&d.join("reference_osvos_vs_gt_summary.csv"));
    for row in summary.iter().filter(|r| r["sequence"] != "libby") {
        for key in [
            "J_mean", "J_recall", "J_decay", "F_mean", "F_recall", "F_decay", "JF_mean",
        ] {
            let got = v[&row["sequence"]][key].as_f64().unwrap();
            assert!(
                (got - num(row, key)).abs() < TOL,
                "{} {key}",
                row["sequence"]
            );
        }
    }
    assert!(v.get("libby").is_none());
    // The per-frame CSV reproduces the reference rows digit for digit (both print 6 decimals).
    let ours = std::fs::read_to_string(&csv).unwrap();
    let reference = std::fs::read_to_string(d.join("reference_osvos_vs_gt_per_frame.csv")).unwrap();
    let keep = |l: &&str| l.starts_with("dog,") || l.starts_with("blackswan,");
    let mut ref_rows: Vec<&str> = reference
        .lines()
        .map(|l| l.trim_end_matches('\r'))
        .filter(keep)
        .collect();
    let mut our_rows: Vec<&str> = ours.lines().filter(keep).collect();
    ref_rows.sort();
    our_rows.sort();
    assert_eq!(our_rows.len(), 110);
    assert_eq!(our_rows, ref_rows);
}
