//! `showtell sodc cluster` as a user runs it: real processes on a small synthetic video.

use std::path::Path;
use std::process::{Command, Output};

fn showtell(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(args)
        .current_dir(dir)
        .env("SHOWTELL_NO_PROGRESS", "1")
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap()
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = showtell(args, dir);
    assert!(
        out.status.success(),
        "showtell {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A 6 s, 320×240 `sort` demonstration of 2 objects (60 frames) in `dir/demo`.
fn synth_small(dir: &Path, seed: &str) {
    ok(
        &[
            "synth",
            "--preset",
            "sort",
            "--seed",
            seed,
            "--objects",
            "2",
            "--seconds",
            "6",
            "--width",
            "320",
            "--height",
            "240",
            "--out",
            "demo",
        ],
        dir,
    );
}

/// `sodc cluster` of `tracks` on the frames `frames` into `out` (paths relative to the run's
/// folder).
fn cluster<'a>(tracks: &'a str, frames: &'a str, out: &'a str) -> [&'a str; 8] {
    [
        "sodc", "cluster", "--tracks", tracks, "--frames", frames, "--out", out,
    ]
}

/// Steps 4b–4 read the frames by number, so frames other than the tracks' are refused up front
/// (a folder sampled at another rate here), with both sides named, and nothing is written.
#[test]
fn cluster_builds_a_dataset_and_refuses_frames_the_tracks_were_not_made_on() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_small(d, "0");
    ok(
        &[
            "sodc",
            "oracle",
            "--gt",
            "demo/gt.json",
            "--out",
            "t.json.gz",
        ],
        d,
    );
    let said = ok(&cluster("t.json.gz", "demo/video.mp4", "ds"), d);
    assert!(
        said.contains("2 objects, 120 items over 60 frames"),
        "{said}"
    );
    assert!(d.join("ds/annotations.json").is_file());

    ok(
        &[
            "video",
            "frames",
            "demo/video.mp4",
            "--fps",
            "5",
            "--out",
            "half",
        ],
        d,
    );
    let out = showtell(&cluster("t.json.gz", "half", "ds2"), d);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("half: 30 frames of 320x240")
            && err.contains("were made on 60 frames of 320x240 at 10 fps")
            && err.contains("--fps 10"),
        "{err}"
    );
    assert!(!d.join("ds2").exists(), "a refused run left {}", "ds2");
}

/// Stage by stage (`sodc oracle` seeds, `sodc track`, `sodc cluster`), the dataset still names
/// the tracker's backbone: the tracks carry it from `sodc track` to `sodc cluster`.
#[test]
fn a_dataset_clustered_from_tracked_seeds_names_the_trackers_backbone() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_small(d, "1");
    ok(
        &[
            "sodc",
            "oracle",
            "--gt",
            "demo/gt.json",
            "--out",
            "oracle_tracks.json.gz",
            "--seeds-out",
            "seeds.json",
        ],
        d,
    );
    ok(
        &[
            "sodc",
            "track",
            "--video",
            "demo/video.mp4",
            "--seeds",
            "seeds.json",
            "--out",
            "t.json.gz",
            "--no-cache",
        ],
        d,
    );
    ok(&cluster("t.json.gz", "demo/video.mp4", "ds"), d);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ds/manifest.json")).unwrap()).unwrap();
    let models = manifest["models"].as_array().expect("manifest models");
    let backbone = models
        .iter()
        .find(|m| m["id"] == "efficientnet_lite0")
        .unwrap_or_else(|| panic!("no backbone in {models:?}"));
    for key in ["source_sha256", "onnx_sha256"] {
        let h = backbone[key].as_str().unwrap();
        assert!(
            h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()),
            "{key}: {h}"
        );
    }
}

/// Step 3d on the case it was made for: in partial/0 the hand lifts object 1 fast past an
/// untouched object with the same red wheels and later swings it into the tray, and every
/// tracker of its 29 seeds is half on the look-alike or the table, so step 3c keeps nothing of
/// it. Its seeds, voted on only near themselves, and step 4c's lift and put-down places find it
/// in nearly every frame. Real processes: the oracle's seeds, the real tracker, `sodc eval`.
#[test]
fn an_object_whose_trackers_all_go_wrong_away_from_its_seeds_is_found_from_its_grasp() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(
        &[
            "synth", "--preset", "partial", "--seed", "0", "--out", "scene",
        ],
        d,
    );
    ok(
        &[
            "sodc",
            "oracle",
            "--gt",
            "scene/gt.json",
            "--out",
            "oracle.json.gz",
            "--seeds-out",
            "seeds.json",
            "--seed",
            "0",
        ],
        d,
    );
    ok(
        &[
            "sodc",
            "track",
            "--video",
            "scene/video.mp4",
            "--seeds",
            "seeds.json",
            "--out",
            "t.json.gz",
            "--threads",
            "1",
            "--no-cache",
        ],
        d,
    );
    std::fs::write(d.join("off.json"), r#"{"cluster":{"unclaimed_gap":0}}"#).unwrap();
    let eval = |ds: &str, params: Option<&str>| -> serde_json::Value {
        let mut args = cluster("t.json.gz", "scene/video.mp4", ds).to_vec();
        if let Some(p) = params {
            args.extend(["--params", p]);
        }
        ok(&args, d);
        let out = ok(
            &[
                "sodc",
                "eval",
                "--dataset",
                ds,
                "--gt",
                "scene/gt.json",
                "--json",
            ],
            d,
        );
        serde_json::from_str(&out).unwrap()
    };
    let on = eval("ds", None);
    assert_eq!(on["found_once"], 3, "{on}");
    assert!(on["missed"].as_array().unwrap().is_empty(), "{on}");
    let (p, r) = (
        on["precision"].as_f64().unwrap(),
        on["recall"].as_f64().unwrap(),
    );
    assert!(p >= 0.95 && r >= 0.95, "precision {p}, recall {r}");
    let off = eval("ds_off", Some("off.json"));
    assert_eq!(off["missed"], serde_json::json!([1]), "{off}");
    assert!(off["recall"].as_f64().unwrap() < 0.7, "{off}");
}
