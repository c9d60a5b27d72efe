//! Step 4c on a real synthetic demonstration (H.264 video, its exact ground truth): items of one
//! object are kept only where a tracker would still have had it, and step 4c must bring back the
//! frames where the object lies in view, and only those.

use showtell::primitives::Mask;
use showtell::sodc::assemble::DatasetItem;
use showtell::sodc::hold::{HoldParams, hold_from_frames};
use showtell::synth::gt::HeldBy;
use showtell::synth::{DemoConfig, GroundTruth, Preset};
use showtell::video::SourceOptions;

fn demo(seed: u64, dir: &std::path::Path) -> GroundTruth {
    let cfg = DemoConfig {
        seed,
        preset: Preset::Sort,
        ..DemoConfig::default()
    };
    showtell::synth::write_demo(&cfg, dir, None).unwrap()
}

/// Object `id`'s exact ground-truth items on `frames`.
fn items(gt: &GroundTruth, id: u32, frames: std::ops::RangeInclusive<usize>) -> Vec<DatasetItem> {
    frames
        .filter_map(|f| {
            let o = &gt.frames[f].objects[id as usize];
            Some(DatasetItem {
                frame: f as u32,
                label: 0,
                bbox: o.bbox?,
                mask: o.mask.clone(),
                support: 5,
                score: 1.0,
            })
        })
        .collect()
}

fn hold(gt: &GroundTruth, dir: &std::path::Path, items: &mut Vec<DatasetItem>) -> usize {
    let video = dir.join(&gt.video.path);
    hold_from_frames(
        items,
        None,
        gt.frame_count as u32,
        (gt.width, gt.height),
        0.02,
        0.7,
        |_| {
            Ok(
                showtell::video::open(&video, &SourceOptions::default())?.map(|f| {
                    f.map(|f| (f.index as u32, f.image))
                        .map_err(anyhow::Error::from)
                }),
            )
        },
        &HoldParams::default(),
    )
    .unwrap()
    .held
}

/// Per frame of `range`: (visible fraction, held by a hand, IoU of the item's box with the
/// ground truth's, if there is an item).
fn outcome(
    gt: &GroundTruth,
    id: u32,
    items: &[DatasetItem],
    range: std::ops::Range<usize>,
) -> Vec<(usize, f32, bool, Option<f32>)> {
    range
        .map(|f| {
            let o = &gt.frames[f].objects[id as usize];
            let iou = items
                .iter()
                .find(|i| i.frame as usize == f)
                .map(|i| o.bbox.map_or(0.0, |b| b.iou(&i.bbox)));
            (f, o.visible_fraction, o.held_by != HeldBy::None, iou)
        })
        .collect()
}

#[test]
fn a_resting_object_is_kept_through_a_hand_working_beside_it() {
    // Sort seed 2: object 0 rests from frame ~40 on, and the hand repeatedly covers it while it
    // works next to it (visible fraction down to 0.06 at frames 86–89 and 95–97).
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    let gt = demo(2, &dir);
    let mut it = items(&gt, 0, 70..=85);
    let held = hold(&gt, &dir, &mut it);
    let out = outcome(&gt, 0, &it, 86..150);
    let in_view: Vec<_> = out.iter().filter(|o| o.1 >= 0.95 && !o.2).collect();
    let covered: Vec<_> = out.iter().filter(|o| o.1 < 0.3).collect();
    assert!(in_view.len() >= 20 && covered.len() >= 5, "{out:?}");
    let good = in_view
        .iter()
        .filter(|o| o.3.is_some_and(|v| v >= 0.8))
        .count();
    assert!(good * 10 >= in_view.len() * 9, "in view: {in_view:?}");
    assert!(
        covered.iter().all(|o| o.3.is_none_or(|v| v >= 0.5)),
        "covered: {covered:?}"
    );
    assert!(held >= good, "{held} held");
}

#[test]
fn the_place_an_object_was_lifted_from_gives_the_frames_before_its_grasp() {
    // Sort seed 1: object 2 rests at (370, 382) until the hand takes it at frame 81. Its items
    // are the frames in the hand only (a tracker going backwards loses it at the lift).
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    let gt = demo(1, &dir);
    let grasp = gt.grasps.iter().find(|g| g.object == 2).unwrap();
    let (g0, g1) = (grasp.first_frame, grasp.last_frame);
    let mut it = items(&gt, 2, g0..=g1);
    let first = it[0].frame as usize;
    let moved = it.iter().map(|i| i.bbox).collect::<Vec<_>>();
    let held = hold(&gt, &dir, &mut it);
    let out = outcome(&gt, 2, &it, 0..first);
    let in_view: Vec<_> = out.iter().filter(|o| o.1 >= 0.95).collect();
    assert!(in_view.len() >= 40, "{out:?}");
    let good = in_view
        .iter()
        .filter(|o| o.3.is_some_and(|v| v >= 0.8))
        .count();
    assert!(
        good * 10 >= in_view.len() * 9,
        "{held} held; in view: {in_view:?}"
    );
    // The footprint is the resting object: its box is the ground truth's. Its mask misses the
    // object's pixels that look like the table (measured: IoU 0.70 with the true mask).
    let f0 = it.iter().find(|i| i.frame == 0).expect("frame 0 anchored");
    let b0 = gt.frames[0].objects[2].bbox.unwrap();
    assert!(f0.bbox.iou(&b0) >= 0.9, "{:?} vs {b0:?}", f0.bbox);
    let m = Mask::from_coco(&f0.mask).unwrap();
    let truth = Mask::from_coco(&gt.frames[0].objects[2].mask).unwrap();
    let iou = m.iou(&truth).unwrap();
    assert!(iou >= 0.6, "mask IoU {iou}");
    // Nothing is added in the hand's frames.
    assert_eq!(
        it.iter().filter(|i| i.frame as usize >= first).count(),
        moved.len()
    );
}
