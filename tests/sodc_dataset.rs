//! The SODC dataset directory and its review: written from a real synthetic video, checked as a
//! user would check it, then edited with review operations.

use std::path::Path;

use showtell::coco::CocoGt;
use showtell::primitives::{Frame, Mask};
use showtell::sodc::assemble::{AssembleParams, assemble};
use showtell::sodc::cluster::{ClusterParams, cluster};
use showtell::sodc::dataset::{Manifest, WriteOptions, write_dataset};
use showtell::sodc::oracle::{OracleConfig, oracle_seeds, oracle_tracks};
use showtell::sodc::review::{ReviewOp, review};
use showtell::synth::{DemoConfig, FrameFormat, Preset};

fn png_frames(dir: &Path, n: usize, fps: f64) -> impl Iterator<Item = anyhow::Result<Frame>> + '_ {
    (0..n).map(move |i| {
        let img = image::open(dir.join(format!("frames/{i:05}.png")))?.to_rgb8();
        Ok(Frame::new(i, i as f64 / fps, img))
    })
}

fn read_manifest(dir: &Path) -> Manifest {
    showtell::util::read_json(&dir.join("manifest.json")).unwrap()
}

#[test]
fn dataset_is_complete_consistent_and_reviewable() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    let cfg = DemoConfig {
        seed: 4,
        preset: Preset::Sort,
        seconds: 8.0,
        objects: Some(3),
        format: FrameFormat::Png,
        ..DemoConfig::default()
    };
    let gt = showtell::synth::write_demo(&cfg, &demo, None).unwrap();
    let ocfg = OracleConfig::default();
    let (seeds, truth) = oracle_seeds(&gt, &ocfg).unwrap();
    let tracks = oracle_tracks(&gt, &seeds, &truth, &ocfg).unwrap();
    let c = cluster(&tracks, &ClusterParams::default()).unwrap();
    let asm = assemble(&tracks, &c, &AssembleParams::default()).unwrap();
    assert_eq!(c.objects.len(), 3);

    let ds = tmp.path().join("ds");
    let opts = WriteOptions {
        yolo: true,
        ..Default::default()
    };
    let frames = png_frames(&demo, gt.frame_count, gt.fps);
    let m = write_dataset(&ds, frames, &tracks, &c, &asm, &opts).unwrap();
    assert_eq!(m.items, asm.items.len());
    assert_eq!(m.objects.len(), 3);
    // Objects numbered by first grasp.
    assert!(
        m.objects
            .windows(2)
            .all(|w| w[0].first_grasp_frame <= w[1].first_grasp_frame)
    );

    // Every frame saved; COCO valid, masks agree with boxes and areas.
    for f in 0..gt.frame_count {
        assert!(ds.join(format!("images/{f:06}.jpg")).exists());
        assert!(ds.join(format!("labels/{f:06}.txt")).exists());
    }
    let coco = CocoGt::load(&ds.join("annotations.json")).unwrap();
    assert_eq!(coco.images.len(), gt.frame_count);
    assert_eq!(coco.annotations.len(), asm.items.len());
    let names: Vec<&str> = coco.categories.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["object_0", "object_1", "object_2"]);
    for a in &coco.annotations {
        let mask = Mask::from_coco(&a.rle().unwrap()).unwrap();
        assert_eq!(mask.area() as f64, a.area);
        assert_eq!(mask.bbox().unwrap(), a.bbox());
    }
    let yolo =
        std::fs::read_to_string(ds.join(format!("labels/{:06}.txt", asm.items[0].frame))).unwrap();
    assert!(yolo.lines().next().unwrap().split(' ').count() == 5);
    for k in 0..3 {
        assert!(ds.join(format!("review/object_{k}.png")).exists());
    }
    let html = std::fs::read_to_string(ds.join("report.html")).unwrap();
    assert!(html.contains("ORACLE") && html.contains("review/timeline.png"));
    assert!(
        !tmp.path().read_dir().unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .contains("staging"))
    );

    // Review: merge 0 and 2, then split the merged object at a later frame, then drop object 1.
    let before: Vec<usize> = m.objects.iter().map(|o| o.items).collect();
    let split_at = m.objects[2].first_grasp_frame;
    review(&ds, &[ReviewOp::Merge(0, 2)]).unwrap();
    let m2 = read_manifest(&ds);
    assert_eq!(m2.objects.len(), 2);
    assert_eq!(m2.objects[0].groups, vec![0, 2]);
    // Objects 0 and 2 are different things, so they rarely share a frame: items add up.
    assert!(m2.objects[0].items <= before[0] + before[2]);
    assert!(m2.objects[0].items >= before[0].max(before[2]));
    assert_eq!(m2.objects[1].items, before[1]);

    review(
        &ds,
        &[ReviewOp::Split {
            object: 0,
            at: split_at,
        }],
    )
    .unwrap();
    let m3 = read_manifest(&ds);
    assert_eq!(m3.objects.len(), 3);
    assert!(
        m3.objects
            .windows(2)
            .all(|w| w[0].first_grasp_frame <= w[1].first_grasp_frame)
    );

    review(
        &ds,
        &[
            ReviewOp::Drop(1),
            ReviewOp::DropFrames {
                object: None,
                first: 0,
                last: 9,
            },
        ],
    )
    .unwrap();
    let m4 = read_manifest(&ds);
    assert_eq!(m4.objects.len(), 2);
    let coco = CocoGt::load(&ds.join("annotations.json")).unwrap();
    assert!(coco.annotations.iter().all(|a| a.image_id >= 10));
    assert_eq!(coco.categories.len(), 2);
    assert_eq!(
        m4.review.len(),
        3 + 4,
        "each op plus a renumbering line per review"
    );
    assert!(
        ds.join("images/000000.jpg").exists(),
        "images survive a rewrite"
    );

    // Bad review operations are refused and leave the dataset as it was.
    let e = review(&ds, &[ReviewOp::Drop(7)]).unwrap_err();
    assert!(format!("{e:#}").contains("no object 7"), "{e:#}");
    assert_eq!(read_manifest(&ds), m4);
}

#[test]
fn frames_that_do_not_match_the_tracks_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    let cfg = DemoConfig {
        seed: 5,
        seconds: 6.0,
        objects: Some(2),
        format: FrameFormat::Png,
        ..DemoConfig::default()
    };
    let gt = showtell::synth::write_demo(&cfg, &demo, None).unwrap();
    let ocfg = OracleConfig::default();
    let (seeds, truth) = oracle_seeds(&gt, &ocfg).unwrap();
    let tracks = oracle_tracks(&gt, &seeds, &truth, &ocfg).unwrap();
    let c = cluster(&tracks, &ClusterParams::default()).unwrap();
    let asm = assemble(&tracks, &c, &AssembleParams::default()).unwrap();
    let ds = tmp.path().join("ds");
    // Too few frames.
    let e = write_dataset(
        &ds,
        png_frames(&demo, gt.frame_count - 3, gt.fps),
        &tracks,
        &c,
        &asm,
        &WriteOptions::default(),
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("frames"), "{e:#}");
    assert!(!ds.exists(), "no partial dataset");
    // Wrong size.
    let small = (0..gt.frame_count).map(|i| Ok(Frame::new(i, 0.0, image::RgbImage::new(32, 32))));
    let e = write_dataset(&ds, small, &tracks, &c, &asm, &WriteOptions::default()).unwrap_err();
    assert!(format!("{e:#}").contains("32x32"), "{e:#}");
    assert!(!ds.exists());
}
