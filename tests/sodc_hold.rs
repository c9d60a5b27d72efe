//! Step 4c on a real synthetic demonstration (H.264 video, its exact ground truth): items of one
//! object are kept only where a tracker would still have had it, and step 4c must bring back the
//! frames where the object lies in view, and only those.

use showtell::primitives::Mask;
use showtell::sodc::assemble::DatasetItem;
use showtell::sodc::hold::{GraspEnd, Grasps, HoldParams, HoldStats, hold_from_frames};
use showtell::synth::gt::HeldBy;
use showtell::synth::{DemoConfig, GroundTruth, Preset};
use showtell::video::SourceOptions;

fn demo(seed: u64, dir: &std::path::Path) -> GroundTruth {
    demo_of(Preset::Sort, seed, dir)
}

fn demo_of(preset: Preset, seed: u64, dir: &std::path::Path) -> GroundTruth {
    let cfg = DemoConfig {
        seed,
        preset,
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
    hold_with(gt, dir, items, &Grasps::default()).held
}

fn hold_with(
    gt: &GroundTruth,
    dir: &std::path::Path,
    items: &mut Vec<DatasetItem>,
    grasps: &Grasps,
) -> HoldStats {
    let video = dir.join(&gt.video.path);
    hold_from_frames(
        items,
        grasps,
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
    // Nothing is added in the hand's frames, nor after them: with no grasp seeds, the place it
    // was put down is not searched (the last item, the hand letting go, shows only part of it).
    assert_eq!(
        it.iter().filter(|i| i.frame as usize >= first).count(),
        moved.len()
    );
}

/// A grasp seed on object `id` at frame `f`: its exact ground-truth box and visible mask.
fn seed_at(gt: &GroundTruth, id: u32, f: usize) -> GraspEnd {
    let o = &gt.frames[f].objects[id as usize];
    GraspEnd {
        label: 0,
        frame: f as u32,
        bbox: o.bbox.unwrap(),
        mask: o.mask.clone(),
    }
}

/// Of the frames of `out` where the object lies in full view and no hand holds it: how many,
/// and how many have an item with box IoU ≥ `min_iou` with the ground truth.
fn in_view_and_found(out: &[(usize, f32, bool, Option<f32>)], min_iou: f32) -> (usize, usize) {
    let in_view: Vec<_> = out.iter().filter(|o| o.1 >= 0.95 && !o.2).collect();
    let good = in_view
        .iter()
        .filter(|o| o.3.is_some_and(|v| v >= min_iou))
        .count();
    (in_view.len(), good)
}

#[test]
fn the_last_seed_of_a_grasp_gives_the_place_an_object_was_put_down() {
    // Sort seed 1: the left hand carries object 2 to (540, 108) and lets go at frame 104; it
    // lies there to the end. Its items are the carried frames up to 101, 110 px short of the
    // place (trackers lose it at the put-down); the hand's last seed, at frame 103, is on it.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    let gt = demo(1, &dir);
    let carried = items(&gt, 2, 86..=101);
    let n = gt.frame_count;
    let mut it = carried.clone();
    let st = hold_with(&gt, &dir, &mut it, &Grasps::default());
    assert_eq!(st.put_down_footprints, 0);
    assert!(it.iter().all(|i| i.frame <= 101), "{} items", it.len());
    let grasps = Grasps {
        starts: Vec::new(),
        ends: vec![seed_at(&gt, 2, 103)],
    };
    let mut it = carried.clone();
    let st = hold_with(&gt, &dir, &mut it, &grasps);
    let out = outcome(&gt, 2, &it, 104..n);
    assert_eq!(st.put_down_footprints, 1);
    let (in_view, good) = in_view_and_found(&out, 0.8);
    eprintln!("{st:?}: {good} of {in_view} frames in view found");
    assert!(in_view >= 35, "{in_view} {good} {out:?}");
    assert!(good * 10 >= in_view * 9, "{good} of {in_view}: {out:?}");
}

#[test]
fn the_first_seed_of_a_grasp_gives_the_place_an_object_was_lifted_from() {
    // Bimanual seed 1: object 2 rests at (370, 384) until the left hand lifts it at frame 89.
    // Its items start at frame 98, 200 px away (the in-hand views before it joined no group);
    // the hand's first seed, at frame 89, is on the place.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    let gt = demo_of(Preset::Bimanual, 1, &dir);
    let grasp = gt.grasps.iter().find(|g| g.object == 2).unwrap();
    let carried = items(&gt, 2, 98..=grasp.last_frame);
    let mut it = carried.clone();
    let st = hold_with(&gt, &dir, &mut it, &Grasps::default());
    assert_eq!(st.lift_footprints, 0);
    assert_eq!(it.len(), carried.len());
    let grasps = Grasps {
        starts: vec![seed_at(&gt, 2, grasp.first_frame)],
        ends: Vec::new(),
    };
    let mut it = carried.clone();
    let st = hold_with(&gt, &dir, &mut it, &grasps);
    let out = outcome(&gt, 2, &it, 0..grasp.first_frame);
    assert_eq!(st.lift_footprints, 1);
    let (in_view, good) = in_view_and_found(&out, 0.8);
    eprintln!("{st:?}: {good} of {in_view} frames in view found");
    assert!(in_view >= 40, "{in_view} {good} {out:?}");
    assert!(good * 10 >= in_view * 9, "{good} of {in_view}: {out:?}");
}
