//! SODC step 3 on hand-built track sets: the paper's Figure 3 and the min-samples readings.

use showtell::primitives::{BBox, Mask};
use showtell::sodc::assemble::{AssembleParams, assemble};
use showtell::sodc::cluster::{ClusterParams, Discard, MinSamples, TrackSimilarity, cluster};
use showtell::sodc::track::{Direction, SeedRef, Track, TrackPoint, TrackSet, VideoRef};

const T: u32 = 60;

fn track(id: u32, seed_frame: u32, frames: std::ops::Range<u32>, f: impl Fn(u32) -> BBox) -> Track {
    Track {
        id,
        seed: SeedRef {
            frame: seed_frame,
            index: id,
            hand: None,
            score: 1.0,
        },
        direction: Direction::Forward,
        points: frames
            .map(|t| TrackPoint {
                frame: t,
                bbox: f(t),
                mask: None,
                confidence: 1.0,
            })
            .collect(),
    }
}

fn video() -> VideoRef {
    VideoRef {
        num_frames: T,
        width: 640,
        height: 480,
        fps: 10.0,
        sha256: None,
        path: None,
    }
}

/// A track over `frames` on a `w`×`h` video whose mask in each frame is the box `f` gives (its
/// box then is the mask's).
fn masked_track(
    id: u32,
    seed_frame: u32,
    frames: std::ops::Range<u32>,
    (w, h): (u32, u32),
    f: impl Fn(u32) -> BBox,
) -> Track {
    let mut t = track(id, seed_frame, frames, |_| BBox::default());
    for p in &mut t.points {
        let m = Mask::from_box(w, h, &f(p.frame));
        p.bbox = m.bbox().unwrap();
        p.mask = Some(m.to_coco());
    }
    t
}

/// A `w`×`h` video of `num_frames` frames at 10 fps.
fn small_video(num_frames: u32, w: u32, h: u32) -> VideoRef {
    VideoRef {
        num_frames,
        width: w,
        height: h,
        fps: 10.0,
        sha256: None,
        path: None,
    }
}

/// Figure 3: red/yellow/blue travel together along one path, green/purple along another, all
/// five overlap at t = 30, and a short magenta track is noise.
fn figure3() -> TrackSet {
    let path_a = |t: u32, j: f32| {
        if t == 30 {
            BBox::new(300.0 + j, 200.0, 360.0 + j, 260.0)
        } else {
            let x = 50.0 + 3.0 * t as f32;
            BBox::new(x + j, 100.0, x + 60.0 + j, 160.0)
        }
    };
    let path_b = |t: u32, j: f32| {
        if t == 30 {
            BBox::new(301.0 + j, 201.0, 361.0 + j, 261.0)
        } else {
            let x = 500.0 - 3.0 * t as f32;
            BBox::new(x + j, 350.0, x + 60.0 + j, 410.0)
        }
    };
    let tracks = vec![
        track(0, 5, 0..T, move |t| path_a(t, 0.0)),   // red
        track(1, 12, 0..T, move |t| path_a(t, 2.0)),  // yellow
        track(2, 20, 0..T, move |t| path_a(t, -2.0)), // blue
        track(3, 8, 0..T, move |t| path_b(t, 0.0)),   // green
        track(4, 25, 0..T, move |t| path_b(t, 3.0)),  // purple
        track(5, 42, 40..47, |t| {
            // magenta: a short track on its own
            let y = 20.0 + t as f32;
            BBox::new(560.0, y, 600.0, y + 30.0)
        }),
    ];
    TrackSet::new(video(), "figure3", tracks)
}

#[test]
fn figure3_yields_two_objects_and_drops_magenta() {
    let set = figure3();
    let c = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 2, "objects: {:?}", c.objects);
    // All five overlap at t=30: step 3a puts them in one cluster there.
    let l30: Vec<i32> = (0..5).map(|t| c.label_of(30, t).unwrap()).collect();
    assert!(l30.iter().all(|l| *l == l30[0]), "t=30 labels {l30:?}");
    // Objects in first-grasp order: red (seed 5) group first, then green (seed 8).
    let members = |o: usize| -> Vec<u32> {
        let mut m: Vec<u32> = c.objects[o]
            .units
            .iter()
            .flat_map(|&u| c.units[u as usize].tracks.clone())
            .collect();
        m.sort_unstable();
        m
    };
    assert_eq!(members(0), vec![0, 1, 2]);
    assert_eq!(members(1), vec![3, 4]);
    assert_eq!(c.objects[0].first_seed_frame, 5);
    assert_eq!(c.objects[1].first_seed_frame, 8);
    let magenta = c.units.iter().find(|u| u.tracks == vec![5]).unwrap();
    assert!(
        matches!(magenta.discard, Some(Discard::Noise { .. })),
        "{:?}",
        magenta.discard
    );
}

#[test]
fn only_the_per_frame_reading_of_min_samples_reproduces_figure3() {
    let set = figure3();
    let per_frame = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(per_frame.objects.len(), 2);
    assert_eq!(per_frame.frame_min_samples[30], 1);

    let params = ClusterParams {
        min_samples: MinSamples::PaperPerVideo,
        ..Default::default()
    };
    let per_video = cluster(&set, &params).unwrap();
    // 5 × 60 + 7 boxes over 2 × 6 seed frames: min_samples 25 > 6 boxes in any frame.
    assert_eq!(per_video.frame_min_samples[0], (5 * 60 + 7) / 12);
    assert!(
        per_video
            .frame_labels
            .iter()
            .flatten()
            .all(|(_, l)| *l == -1)
    );
    assert_eq!(per_video.objects.len(), 0);
}

#[test]
fn noise_boxes_do_not_make_unrelated_tracks_alike() {
    // Two unrelated tracks whose boxes are step-3a noise in every frame (min_samples 3, one box
    // each): as distinct elements they share nothing, so no object forms.
    let set = TrackSet::new(
        video(),
        "noise",
        vec![
            track(0, 1, 0..T, |t| {
                BBox::new(t as f32, 0.0, t as f32 + 20.0, 20.0)
            }),
            track(1, 2, 0..T, |t| {
                BBox::new(300.0, t as f32, 320.0, t as f32 + 20.0)
            }),
        ],
    );
    let params = ClusterParams {
        min_samples: MinSamples::Fixed(3),
        ..Default::default()
    };
    let c = cluster(&set, &params).unwrap();
    assert!(c.objects.is_empty());
    // If noise were one shared label per frame, the two would look identical (Jaccard 1).
    assert!(c.units.iter().all(|u| u.size == T as usize));
}

#[test]
fn forward_and_backward_halves_join_into_one_object() {
    // One object grasped over frames 20..26; each seed has a backward track to 0 and a forward
    // track to the end. Joined (default) → one object; unjoined → the halves split apart.
    let obj = |t: u32| BBox::new(100.0 + t as f32, 100.0, 160.0 + t as f32, 160.0);
    let mut tracks = Vec::new();
    for (k, s) in (20..26).enumerate() {
        let mut fwd = track(2 * k as u32, s, s..T, obj);
        fwd.seed.index = k as u32;
        let mut bwd = track(2 * k as u32 + 1, s, 0..s + 1, obj);
        bwd.seed.index = k as u32;
        bwd.direction = Direction::Backward;
        tracks.push(fwd);
        tracks.push(bwd);
    }
    let set = TrackSet::new(video(), "halves", tracks);
    let joined = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(joined.objects.len(), 1);
    assert_eq!(joined.objects[0].units.len(), 6);
    let split = cluster(
        &set,
        &ClusterParams {
            join_directions: false,
            duplicate_share: 1.1,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(split.objects.len(), 2, "forward and backward halves apart");
    // Unjoined, the halves still share the grasp frames, where the duplicate merge finds them.
    let merged = cluster(
        &set,
        &ClusterParams {
            join_directions: false,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(merged.objects.len(), 1);
    assert_eq!(merged.objects[0].parts.len(), 2);
}

#[test]
fn bad_parameters_and_sets_are_errors() {
    let set = figure3();
    let e = cluster(
        &set,
        &ClusterParams {
            frame_eps: 1.5,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(format!("{e}").contains("eps"));
    let mut empty = figure3();
    empty.tracks.clear();
    let e = cluster(&empty, &ClusterParams::default()).unwrap_err();
    assert!(format!("{e:#}").contains("no tracks"));
    // A NaN or out-of-range fraction is named, never silently read as "always" or "never".
    for (name, p) in [
        (
            "duplicate_share",
            ClusterParams {
                duplicate_share: f64::NAN,
                ..Default::default()
            },
        ),
        (
            "max_hand_follow",
            ClusterParams {
                max_hand_follow: 1.5,
                ..Default::default()
            },
        ),
        (
            "min_group_fraction",
            ClusterParams {
                min_group_fraction: -0.1,
                ..Default::default()
            },
        ),
        (
            "nested_min_same",
            ClusterParams {
                nested_min_same: 1.2,
                ..Default::default()
            },
        ),
    ] {
        let e = cluster(&set, &p).unwrap_err();
        assert!(format!("{e}").contains(name), "{name}: {e}");
    }
    let c = cluster(&set, &ClusterParams::default()).unwrap();
    for (name, p) in [
        (
            "piece_gap",
            AssembleParams {
                piece_gap: 1.0,
                ..Default::default()
            },
        ),
        (
            "min_piece_fraction",
            AssembleParams {
                min_piece_fraction: f64::NAN,
                ..Default::default()
            },
        ),
        (
            "vote_fraction",
            AssembleParams {
                vote_fraction: 2.0,
                ..Default::default()
            },
        ),
    ] {
        let e = assemble(&set, &c, &p).unwrap_err();
        assert!(format!("{e}").contains(name), "{name}: {e}");
    }
}

#[test]
fn assembly_votes_masks_and_ignores_a_track_that_jumped() {
    let (w, h) = (320u32, 240u32);
    let a = |dx: f32| BBox::new(40.0 + dx, 40.0, 100.0 + dx, 100.0);
    let b = BBox::new(200.0, 120.0, 260.0, 200.0);
    let with_mask =
        |id: u32, seed: u32, f: &dyn Fn(u32) -> BBox| masked_track(id, seed, 0..30, (w, h), f);
    let tracks = vec![
        with_mask(0, 2, &|_| a(0.0)),
        with_mask(1, 3, &|_| a(2.0)),
        with_mask(2, 4, &|_| a(-2.0)),
        // Follows A except frames 10..15, where it jumped to B.
        with_mask(3, 5, &|f| if (10..15).contains(&f) { b } else { a(4.0) }),
        with_mask(4, 9, &|_| b),
        with_mask(5, 11, &|_| b),
        with_mask(6, 12, &|_| b),
    ];
    let mut set = TrackSet::new(small_video(30, w, h), "vote", tracks);
    set.validate().unwrap();
    let c = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 2);
    let asm = assemble(&set, &c, &AssembleParams::default()).unwrap();
    assert_eq!(asm.items.len(), 60, "both objects in every frame");
    for it in &asm.items {
        let expect = if it.label == 0 {
            // Vote over 4 (or 3 while track 3 is on B) masks shifted by 0, 2, -2, 4 px.
            if (10..15).contains(&it.frame) {
                BBox::new(40.0, 40.0, 100.0, 100.0)
            } else {
                BBox::new(40.0, 40.0, 102.0, 100.0)
            }
        } else {
            b
        };
        assert_eq!(it.bbox, expect, "frame {} label {}", it.frame, it.label);
    }
    // A track set whose mask size disagrees with the video is refused before clustering.
    set.tracks[0].points[0].mask = Some(Mask::new(10, 10).to_coco());
    assert!(cluster(&set, &ClusterParams::default()).is_err());
}

#[test]
fn overlap_similarity_groups_short_pieces_of_one_track_but_not_two_objects() {
    // One object along path A: a whole-video track and two short pieces of it (a weak
    // tracker's); a second object along path B with one whole track and one piece.
    let a = |t: u32| BBox::new(50.0 + 3.0 * t as f32, 100.0, 110.0 + 3.0 * t as f32, 160.0);
    let b = |t: u32| BBox::new(500.0 - 3.0 * t as f32, 350.0, 560.0 - 3.0 * t as f32, 410.0);
    let tracks = vec![
        track(0, 5, 0..T, a),
        track(1, 20, 14..26, a),
        track(2, 40, 36..44, a),
        track(3, 8, 0..T, b),
        track(4, 30, 25..35, b),
    ];
    let set = TrackSet::new(video(), "pieces", tracks);
    // Jaccard (the paper's): a 12-frame piece against a 60-frame track is 0.2 → all noise.
    let jac = cluster(&set, &ClusterParams::default()).unwrap();
    assert!(jac.objects.is_empty(), "{:?}", jac.objects);
    let ov = cluster(
        &set,
        &ClusterParams {
            track_similarity: TrackSimilarity::Overlap { min_shared: 3 },
            ..Default::default()
        },
    )
    .unwrap();
    let mut groups: Vec<Vec<u32>> = ov
        .objects
        .iter()
        .map(|o| {
            let mut t: Vec<u32> = o
                .units
                .iter()
                .flat_map(|&u| ov.units[u as usize].tracks.clone())
                .collect();
            t.sort_unstable();
            t
        })
        .collect();
    groups.sort();
    assert_eq!(groups, vec![vec![0, 1, 2], vec![3, 4]]);
}

#[test]
fn a_group_of_trackers_lost_early_joins_its_object_and_keeps_its_frames() {
    let (w, h) = (320u32, 240u32);
    let a = BBox::new(40.0, 40.0, 100.0, 100.0);
    let b = BBox::new(200.0, 120.0, 260.0, 200.0);
    let with_mask = |id: u32, seed: u32, frames: std::ops::Range<u32>, bb: BBox| {
        masked_track(id, seed, frames, (w, h), move |_| bb)
    };
    // Object A: three trackers over the whole video, and eight seeded late that only hold it
    // from frame 20 (Jaccard 10/30 to the others: a group of their own). Object B: three.
    let mut tracks: Vec<Track> = (0..3).map(|i| with_mask(i, 2 + i, 0..30, a)).collect();
    tracks.extend((3..11).map(|i| with_mask(i, 20 + i % 8, 20..30, a)));
    tracks.extend((11..14).map(|i| with_mask(i, 5 + i, 0..30, b)));
    let set = TrackSet::new(small_video(30, w, h), "late group", tracks);
    let apart = cluster(
        &set,
        &ClusterParams {
            duplicate_share: 1.1,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(apart.objects.len(), 3, "{:?}", apart.objects);

    let c = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 2, "{:?}", c.objects);
    let o = &c.objects[0];
    assert_eq!(o.units.len(), 11);
    assert_eq!(o.parts.len(), 2);
    assert_eq!(o.first_seed_frame, 2);
    assert!(c.objects[1].parts.is_empty());
    // Frames 0..20 have 3 of A's 11 trackers: below 0.3 of all of them, but all of the part
    // that is there, so A keeps every frame.
    let asm = assemble(&set, &c, &AssembleParams::default()).unwrap();
    let frames_of = |l: u32| asm.items.iter().filter(|i| i.label == l).count();
    assert_eq!(frames_of(0), 30);
    assert_eq!(frames_of(1), 30);
    assert!(
        asm.items
            .iter()
            .all(|i| i.bbox == if i.label == 0 { a } else { b })
    );
}

#[test]
fn one_object_tracked_at_two_extents_is_one_object_but_a_spread_tracker_is_not_merged() {
    // Object A's outline, and the same object with the fingers that hold it: every 4th frame
    // the two agree (IoU > 0.6, one step-3a cluster), otherwise the wide box holds the tight one
    // at IoU 0.5.
    let tight: fn(u32) -> BBox = |_| BBox::new(40.0, 40.0, 100.0, 100.0);
    let wide: fn(u32) -> BBox = |t| {
        if t % 4 == 0 {
            BBox::new(40.0, 40.0, 110.0, 100.0)
        } else {
            BBox::new(40.0, 40.0, 160.0, 100.0)
        }
    };
    // Object B, and a tracker spread from B over its neighbour C: it holds B's box in every
    // frame but never matches it.
    let b: fn(u32) -> BBox = |_| BBox::new(200.0, 120.0, 240.0, 180.0);
    let c: fn(u32) -> BBox = |_| BBox::new(240.0, 120.0, 280.0, 180.0);
    let spread: fn(u32) -> BBox = |_| BBox::new(200.0, 120.0, 280.0, 180.0);
    let set = three_trackers_each(&[tight, wide, b, c, spread], "two extents");
    let apart = cluster(
        &set,
        &ClusterParams {
            nested_share: 1.1,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(apart.objects.len(), 5, "{:?}", apart.objects);
    let c = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 4, "{:?}", c.objects);
    let a = &c.objects[0];
    assert_eq!((a.units.len(), a.parts.len()), (6, 2));
    assert!(c.objects[1..].iter().all(|o| o.parts.is_empty()));
    // Both parts are unanimous; the tie goes to the cluster with the smaller label, and in the
    // frames where the extents differ every item is one of the two boxes, never a blend.
    let asm = assemble(&set, &c, &AssembleParams::default()).unwrap();
    let items: Vec<_> = asm.items.iter().filter(|i| i.label == 0).collect();
    assert_eq!(items.len(), 40);
    assert!(
        items
            .iter()
            .all(|i| i.bbox == tight(i.frame) || i.bbox == wide(i.frame))
    );
}

/// A 40-frame 320×240 set with three trackers (seeds at consecutive frames from 2) on each of
/// `boxes`, whose masks fill the boxes over the whole video.
fn three_trackers_each(boxes: &[fn(u32) -> BBox], name: &str) -> TrackSet {
    let (w, h) = (320u32, 240u32);
    let mut tracks: Vec<Track> = Vec::new();
    for (k, &f) in boxes.iter().enumerate() {
        let k = k as u32;
        tracks.extend((0..3).map(|i| masked_track(3 * k + i, 2 + 3 * k + i, 0..40, (w, h), f)));
    }
    TrackSet::new(small_video(40, w, h), name, tracks)
}

/// `set`'s two groups are one object of two parts (six units) with the defaults, and two objects
/// with `other`.
fn one_object_of_two_parts_but_two_at(set: &TrackSet, other: ClusterParams) {
    let c = cluster(set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 1, "{:?}", c.objects);
    assert_eq!((c.objects[0].units.len(), c.objects[0].parts.len()), (6, 2));
    let apart = cluster(set, &other).unwrap();
    assert_eq!(apart.objects.len(), 2, "{:?}", apart.objects);
}

/// The nesting bar is half the shared frames: sort/1's wheel assembly at two extents nested
/// in 55 % of its 29 shared frames and shared a step-3a cluster in 21 %, so at 60 % its second
/// group stayed an object of its own (split).
#[test]
fn two_extents_that_nest_in_just_over_half_their_frames_are_one_object() {
    let tight: fn(u32) -> BBox = |_| BBox::new(40.0, 40.0, 100.0, 100.0);
    // Agrees with the tight box in 10 of 40 frames, holds it in 12 more, and elsewhere has
    // drifted right so that only a sixth of the tight box is inside: nested in 22 of 40 (55 %).
    let wide: fn(u32) -> BBox = |t| match t % 4 {
        0 => BBox::new(40.0, 40.0, 110.0, 100.0),
        1 => BBox::new(40.0, 40.0, 160.0, 100.0),
        2 if t < 8 => BBox::new(40.0, 40.0, 160.0, 100.0),
        _ => BBox::new(90.0, 40.0, 190.0, 100.0),
    };
    one_object_of_two_parts_but_two_at(
        &three_trackers_each(&[tight, wide], "two extents, 55 % nested"),
        ClusterParams {
            nested_share: 0.6,
            ..Default::default()
        },
    );
}

/// The shared-cluster bar of the nested merge is 5 % of the shared frames: distractors/0's and
/// distractors/1's objects at two extents matched in only 10 % and 17 % of theirs, and at 20 %
/// each stayed split. A spread tracker, which never matches, stays apart (test above).
#[test]
fn two_extents_that_agree_in_a_tenth_of_their_frames_are_one_object() {
    let tight: fn(u32) -> BBox = |_| BBox::new(40.0, 40.0, 100.0, 100.0);
    // Agrees with the tight box in frames 0, 13, 26 and 39, and holds it at IoU 0.5 elsewhere.
    let wide: fn(u32) -> BBox = |t| {
        if t % 13 == 0 {
            BBox::new(40.0, 40.0, 110.0, 100.0)
        } else {
            BBox::new(40.0, 40.0, 160.0, 100.0)
        }
    };
    one_object_of_two_parts_but_two_at(
        &three_trackers_each(&[tight, wide], "two extents, 10 % alike"),
        ClusterParams {
            nested_min_same: 0.2,
            ..Default::default()
        },
    );
}

#[test]
fn a_run_of_one_hands_seeds_that_no_group_claims_is_an_object_voted_on_near_its_seeds() {
    use showtell::primitives::Side;
    let (w, h) = (320u32, 240u32);
    let a = BBox::new(40.0, 40.0, 100.0, 100.0);
    // Object B, carried right by 4 px a frame while the left hand holds it.
    let b = |t: u32| {
        let x = 120.0 + 4.0 * t as f32 - 80.0;
        BBox::new(x, 120.0, x + 40.0, 160.0)
    };
    // A look-alike place of its own for each wrong tracker: no two wrong trackers agree.
    let wrong = |k: u32| {
        let (x, y) = (5.0 + 35.0 * (k % 9) as f32, 165.0 + 35.0 * (k / 9) as f32);
        BBox::new(x, y, x + 30.0, y + 30.0)
    };
    let with_hand = |mut t: Track, hand: Side| {
        t.seed.hand = Some(hand);
        t
    };
    // A: 20 right-hand seeds (frames 0–19) whose trackers agree over all 40 frames, so a group
    // needs ⌈0.2 × 20⌉ = 4 trackers.
    let mut tracks: Vec<Track> = (0..20)
        .map(|i| with_hand(masked_track(i, i, 0..40, (w, h), move |_| a), Side::Right))
        .collect();
    // Seeds whose trackers hold their object only within 3 frames of the seed.
    let near_seed = |id: u32, seed: u32, k: u32, hand: Side, obj: &dyn Fn(u32) -> BBox| {
        let obj: Vec<BBox> = (0..40).map(obj).collect();
        let t = masked_track(id, seed, 0..40, (w, h), move |t| {
            if t.abs_diff(seed) <= 3 {
                obj[t as usize]
            } else {
                wrong(k)
            }
        });
        with_hand(t, hand)
    };
    // B: left-hand seeds at frames 20–28 (9 seed frames), none of which 3c keeps.
    tracks.extend((0..9).map(|k| near_seed(20 + k, 20 + k, k, Side::Left, &b)));
    // Too short a run: three left-hand seeds at 34–36.
    let c_box = |_| BBox::new(250.0, 20.0, 290.0, 60.0);
    tracks.extend((0..3).map(|k| near_seed(29 + k, 34 + k, 9 + k, Side::Left, &c_box)));
    // Right after A's seeds, five right-hand ones that join nothing: A's, missed by its group.
    tracks.extend((0..5).map(|k| near_seed(32 + k, 20 + k, 12 + k, Side::Right, &c_box)));
    let set = TrackSet::new(small_video(40, w, h), "unclaimed run", tracks);

    let c = cluster(&set, &ClusterParams::default()).unwrap();
    assert_eq!(c.objects.len(), 2, "{:?}", c.objects);
    assert_eq!(c.objects[0].units.len(), 20);
    assert_eq!(c.objects[0].vote_radius, None);
    let o = &c.objects[1];
    assert_eq!(o.units, (20..29).collect::<Vec<u32>>());
    assert_eq!((o.first_seed_frame, o.num_seed_frames), (20, 9));
    assert_eq!(o.vote_radius, Some(3));
    assert!(
        o.units
            .iter()
            .all(|&u| c.units[u as usize].discard.is_none())
    );
    // The short run and the right hand's seeds stay noise.
    for u in 29..37 {
        assert!(
            matches!(c.units[u].discard, Some(Discard::Noise { .. })),
            "unit {u}: {:?}",
            c.units[u].discard
        );
    }
    // B has an item in every frame within 3 of one of its seeds, on its box; its trackers'
    // wrong places never vote.
    let asm = assemble(&set, &c, &AssembleParams::default()).unwrap();
    let items_b: Vec<_> = asm.items.iter().filter(|i| i.label == 1).collect();
    assert_eq!(
        items_b.iter().map(|i| i.frame).collect::<Vec<_>>(),
        (17..=31).collect::<Vec<u32>>()
    );
    assert!(items_b.iter().all(|i| i.bbox == b(i.frame)), "{items_b:?}");
    assert_eq!(asm.items.iter().filter(|i| i.label == 0).count(), 40);

    // Off: B's seeds are noise and nothing of it is kept.
    let off = cluster(
        &set,
        &ClusterParams {
            unclaimed_gap: 0,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(off.objects.len(), 1);
    assert!(matches!(off.units[20].discard, Some(Discard::Noise { .. })));
}

#[test]
fn a_group_on_the_fingers_while_they_hold_something_follows_the_hand() {
    use showtell::sodc::track::HandBox;
    let (w, h) = (320u32, 240u32);
    // The hand comes down, carries object A right 6 px a frame in frames 10–19 and leaves up.
    let hand = |t: u32| {
        let x = 6.0 * t.clamp(10, 19) as f32;
        let y = 150.0 - 8.0 * (10u32.saturating_sub(t) + t.saturating_sub(19)) as f32;
        BBox::new(x, y, x + 40.0, y + 40.0)
    };
    // A lies below the fingers (IoU with the hand box under 0.5) and rests before and after.
    let a = |t: u32| {
        let b = hand(t.clamp(10, 19));
        BBox::new(b.x0, b.y0 + 30.0, b.x1, b.y1 + 30.0)
    };
    let mut tracks: Vec<Track> = (0..10)
        .map(|i| masked_track(i, 10 + i, 0..40, (w, h), a))
        .collect();
    // Four false seeds on the fingers (frames 11–17): their trackers stay with the hand while
    // it holds A, and on the table where it let go once it leaves.
    let fingers = |t: u32| hand(t.clamp(10, 19));
    tracks.extend((0..4).map(|k| masked_track(10 + k, 11 + 2 * k, 0..40, (w, h), fingers)));
    let mut set = TrackSet::new(small_video(40, w, h), "fingers", tracks);
    set.hands = (0..40)
        .map(|t| HandBox {
            frame: t,
            side: None,
            bbox: hand(t),
        })
        .collect();
    let follows = |p: &ClusterParams| -> Vec<bool> {
        let c = cluster(&set, p).unwrap();
        (10..14)
            .map(|u| matches!(c.units[u].discard, Some(Discard::FollowsHand { .. })))
            .collect()
    };
    // On the hand in all of their seed frames' span (11–17), in under half of the 40 overall.
    assert_eq!(follows(&ClusterParams::default()), vec![true; 4]);
    let all_frames = ClusterParams {
        hand_follow_seeds: false,
        ..Default::default()
    };
    assert_eq!(follows(&all_frames), vec![false; 4]);
    // A itself, under the hand but never on it, is kept either way.
    for p in [ClusterParams::default(), all_frames] {
        let c = cluster(&set, &p).unwrap();
        assert!(
            c.objects
                .iter()
                .any(|o| o.units == (0..10).collect::<Vec<u32>>())
        );
    }
}
