//! `showtell demo` as a user runs it: a real process, real files.

use std::path::Path;
use std::process::Command;

/// Run `showtell demo ARGS --out OUT` to success and return its `summary.json`.
fn demo(args: &[&str], out: &Path) -> serde_json::Value {
    let status = Command::new(env!("CARGO_BIN_EXE_showtell"))
        .arg("demo")
        .args(args)
        .arg("--out")
        .arg(out)
        .env("SHOWTELL_NO_PROGRESS", "1")
        .status()
        .unwrap();
    assert!(status.success(), "showtell demo {args:?}");
    json(&out.join("summary.json"))
}

fn json(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn demo_runs_end_to_end_and_the_oracle_is_perfect() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let summary = demo(&["--test-scenes", "2"], &out);
    assert_eq!(summary["demo_frames"], 150);
    assert_eq!(summary["manipulated_objects"], 4);
    assert_eq!(summary["test_scenes"], 2);
    assert_eq!(summary["oracle"]["map"], 1.0);
    assert_eq!(summary["oracle"]["f1"], 1.0);
    assert!(summary["test_annotations"].as_u64().unwrap() > 50);
    // SODC with oracle seeds and the real tracker: measured P 0.968, R 0.978, purity 0.983 with
    // all 4 objects found exactly once (seed 0, with step 4b's miniSAM refinement; without it
    // 0.905, 0.914, 0.985; stop 12: P 0.723, R 0.732; stop 11: 0.806, 0.474, 3 of 4).
    // The bar below catches regressions, not the goal.
    let sodc = &summary["sodc"];
    let objects = sodc["objects"].as_u64().unwrap();
    assert!((3..=8).contains(&objects), "{sodc}");
    assert!(sodc["precision"].as_f64().unwrap() >= 0.85, "{sodc}");
    assert!(sodc["recall"].as_f64().unwrap() >= 0.85, "{sodc}");
    assert!(sodc["purity"].as_f64().unwrap() >= 0.9, "{sodc}");
    assert!(sodc["found_once"].as_u64().unwrap() >= 4, "{sodc}");
    // Every object's items are tight, not only matched at IoU ≥ 0.5: object_0 lies on a black
    // tray for most of the video, and step 4b's miniSAM answer with the tray's corner in it
    // (accepted before stop 29) gave its items a mean box IoU of 0.575; now 0.809.
    let ev = Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(["sodc", "eval", "--json", "--dataset"])
        .arg(out.join("data/sodc"))
        .arg("--gt")
        .arg(out.join("data/demo/gt.json"))
        .output()
        .unwrap();
    assert!(
        ev.status.success(),
        "{}",
        String::from_utf8_lossy(&ev.stderr)
    );
    let ev: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
    let ious = ev["label_box_iou"].as_array().expect("label_box_iou");
    assert_eq!(ious.len(), 4, "{ious:?}");
    for l in ious {
        assert!(l["mean_box_iou"].as_f64().unwrap() >= 0.7, "{l}");
    }
    // The dataset names the models behind it: the tracker's backbone, and miniSAM (step 4b
    // refines resting objects on this demonstration), each by its ONNX file's SHA-256.
    let manifest = json(&out.join("data/sodc/manifest.json"));
    let models = manifest["models"]
        .as_array()
        .expect("manifest lists its models");
    let ids: Vec<&str> = models.iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(
        ids,
        ["efficientnet_lite0", "sam_decoder", "sam_encoder"],
        "{models:?}"
    );
    for m in models {
        for k in ["source_sha256", "onnx_sha256"] {
            let h = m[k].as_str().unwrap();
            assert!(
                h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()),
                "{m}"
            );
        }
    }
    // The detector, trained on the ground truth (reference) and on the SODC dataset, scored on
    // the test scenes. Measured (seed 0, these 2 test scenes): supervised mAP@.5 0.879,
    // SODC-trained 0.798, ratio 0.908 (stop 29, with workspace negatives; stop 28 without:
    // 0.812, 0.777; stop 12: 0.750, 0.621; stop 11: ratio 0.158). These bars catch
    // regressions; they are not the goal.
    let sup = &summary["mod_supervised"];
    assert_eq!(sup["classes_matched"], 4, "{sup}");
    assert_eq!(sup["dropped_detections"], 0, "{sup}");
    assert!(sup["map50"].as_f64().unwrap() >= 0.65, "{sup}");
    assert!(sup["mar100"].as_f64().unwrap() >= 0.45, "{sup}");
    // Both detectors trained on the default 16 workspace scenes' 48 frames as negatives, and
    // their models say so: the frames, and the SHA-256 of the workspace's COCO file.
    assert_eq!(summary["workspace_scenes"], 16);
    assert_eq!(summary["workspace_frames"], 48);
    let ws_sha = showtell::util::sha256_file(&out.join("data/workspace/coco_gt.json")).unwrap();
    for name in ["mod_supervised", "mod_sodc"] {
        assert_eq!(summary[name]["negative_images"], 48, "{name}");
        let m = json(&out.join("data").join(name).join("model.json"));
        let neg = &m["dataset"]["negatives"];
        assert_eq!(neg.as_array().map(Vec::len), Some(1), "{name}: {neg}");
        assert_eq!(neg[0]["frames"], 48, "{name}: {neg}");
        assert_eq!(neg[0]["sha256"], ws_sha.as_str(), "{name}: {neg}");
    }
    let mod_sodc = &summary["mod_sodc"];
    assert!(
        mod_sodc["classes_matched"].as_u64().unwrap() >= 3,
        "{mod_sodc}"
    );
    assert!(mod_sodc["map50"].as_f64().unwrap() >= 0.55, "{mod_sodc}");
    let ratio = summary["sodc_vs_supervised_map50"].as_f64().unwrap();
    assert!(ratio >= 0.75, "{ratio}");
    let expect = mod_sodc["map50"].as_f64().unwrap() / sup["map50"].as_f64().unwrap();
    assert!((ratio - expect).abs() < 1e-9, "{ratio} vs {expect}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("Detector (MOD) on the test scenes"));
    assert!(html.contains("SYNTHETIC"));
    // Every image the report shows exists and is a PNG.
    for src in html.split("<img src=\"").skip(1) {
        let name = &src[..src.find('"').unwrap()];
        let bytes = std::fs::read(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{name}");
    }
    assert!(html.matches("<img").count() >= 5);
}

/// `--train-repeats`: each detector trained once per training seed, all of them reported.
#[test]
fn demo_train_repeats_trains_once_per_seed_and_reports_the_means() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let summary = demo(
        &[
            "--skip-sodc",
            "--test-scenes",
            "1",
            "--epochs",
            "2",
            "--seed",
            "3",
            "--train-repeats",
            "2",
            "--workspace-scenes",
            "0",
        ],
        &out,
    );
    let r = &summary["repeats"];
    assert_eq!(r["train_seeds"], serde_json::json!([3, 4]), "{r}");
    let maps: Vec<f64> = r["supervised_map50"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(maps.len(), 2, "{r}");
    // The first training is the one reported in full.
    assert_eq!(
        maps[0],
        summary["mod_supervised"]["map50"].as_f64().unwrap()
    );
    let mean = r["supervised_mean"].as_f64().unwrap();
    assert!((mean - (maps[0] + maps[1]) / 2.0).abs() < 1e-12, "{r}");
    // No SODC stage: no SODC runs and no ratio.
    assert_eq!(r["sodc_map50"], serde_json::json!([]), "{r}");
    assert!(r["ratio_of_means"].is_null(), "{r}");
    // The second training's model was written where the report says, and it is a different
    // training (its own seed in model.json).
    let model = out.join("data/mod_supervised_train_seed_4/model.json");
    let m = json(&model);
    assert_eq!(m["training"]["seed"], 4, "{}", model.display());
    // `--workspace-scenes 0`: the paper's protocol, the demonstration alone.
    assert_eq!(summary["workspace_frames"], 0);
    assert_eq!(summary["mod_supervised"]["negative_images"], 0);
    assert!(m["dataset"].get("negatives").is_none(), "{}", m["dataset"]);
    assert!(!out.join("data/workspace").exists());
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(
        html.contains("Every training seed"),
        "report lacks the repeats table"
    );
}

#[test]
fn demo_rejects_bad_arguments_clearly() {
    let out = Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(["demo", "--preset", "juggling"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("juggling") && err.contains("sort"), "{err}");

    let out = Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(["demo", "--train-repeats", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--train-repeats") && err.contains("0"),
        "{err}"
    );
}
