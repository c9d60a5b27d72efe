//! `showtell video info` / `showtell video frames` as a user runs them.

mod video_support;

use std::path::Path;
use std::process::Command;

use video_support::gallery;

fn showtell(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_showtell"))
        .args(args)
        .env("SHOWTELL_NO_PROGRESS", "1")
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = showtell(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn info_table_and_json() {
    let clip = gallery("04_coffee.mp4");
    let clip = clip.to_str().unwrap();
    let table = ok(&["video", "info", clip]);
    assert!(
        table.contains("codec       H.264 High L3.1 (avc1)\n"),
        "{table}"
    );
    assert!(table.contains("frames      287\n"), "{table}");
    assert!(table.contains("fps         29.970\n"), "{table}");
    assert!(table.contains("size        1280x720\n"), "{table}");

    let json: serde_json::Value =
        serde_json::from_str(&ok(&["video", "info", clip, "--json", "--fps", "10"])).unwrap();
    assert_eq!(json["frame_count"], 287);
    assert_eq!(json["timestamps"].as_array().unwrap().len(), 287);
    assert_eq!(json["selected"].as_array().unwrap().len(), 96);
    assert_eq!(json["rotation"], 0);
    assert_eq!(
        json["sha256"].as_str().unwrap(),
        showtell::util::sha256_file(Path::new(clip)).unwrap()
    );
}

#[test]
fn frames_are_extracted_atomically_and_read_back_as_a_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("frames");
    let clip = gallery("04_coffee.mp4");
    let clip = clip.to_str().unwrap();
    let o = out.to_str().unwrap();
    ok(&[
        "video",
        "frames",
        clip,
        "--out",
        o,
        "--range",
        "0..10",
        "--fps",
        "10",
        "--max-side",
        "320",
    ]);
    let mut files: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(
        files,
        [
            "00000.jpg",
            "00003.jpg",
            "00006.jpg",
            "00009.jpg",
            "frames.json"
        ]
    );
    // Only the finished folder is left beside it, no staging directory.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
    let img = image::open(out.join("00003.jpg")).unwrap();
    assert_eq!((img.width(), img.height()), (320, 180));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("frames.json")).unwrap()).unwrap();
    assert_eq!(manifest["fps"], 10.0);
    assert_eq!(manifest["frames"][1]["index"], 3);
    assert_eq!(manifest["frames"][1]["timestamp"], 3.0 * 1001.0 / 30000.0);
    assert_eq!(manifest["source_info"]["frame_count"], 287);
    assert_eq!(
        manifest["source_sha256"].as_str().unwrap(),
        showtell::util::sha256_file(Path::new(clip)).unwrap()
    );

    // The folder reads back with the video's timing.
    let json: serde_json::Value =
        serde_json::from_str(&ok(&["video", "info", o, "--json"])).unwrap();
    assert_eq!(json["container"], "folder");
    assert_eq!(json["frame_count"], 4);
    assert_eq!(json["fps"], 10.0);
    let ts: Vec<f64> = json["timestamps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    assert_eq!(ts, [0.0, 3.0, 6.0, 9.0].map(|k| k * 1001.0 / 30000.0));
}

#[test]
fn errors_reach_the_user() {
    let tmp = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(gallery("04_coffee.mp4")).unwrap();
    let stsd = video_support::find_box(&bytes, b"stsd", 0).unwrap();
    bytes[stsd + 20..stsd + 24].copy_from_slice(b"hvc1");
    let hevc = tmp.path().join("phone.mov");
    std::fs::write(&hevc, &bytes).unwrap();
    let out = showtell(&["video", "info", hevc.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("phone.mov: HEVC video: re-record as H.264 or pass a folder of frames"),
        "{err}"
    );
    // A failed extraction leaves nothing behind.
    let dest = tmp.path().join("never");
    let out = showtell(&[
        "video",
        "frames",
        hevc.to_str().unwrap(),
        "--out",
        dest.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(!dest.exists());
}
