//! Properties of synthetic demonstrations: determinism, masks that match the id buffer and the
//! painted pixels, occlusion by fingers, holding intervals that explain all motion, first-grasp
//! numbering, a valid COCO file, and what each preset promises.

use showtell::primitives::Mask;
use showtell::synth::gt::{CocoGt, GroundTruth, HeldBy, Role, Side};
use showtell::synth::presets::plan;
use showtell::synth::{Clip, DemoConfig, FrameFormat, Preset, write_demo};

fn cfg(preset: Preset, objects: usize, seconds: f64, seed: u64) -> DemoConfig {
    DemoConfig {
        seed,
        preset,
        width: 192,
        height: 144,
        fps: 10.0,
        seconds,
        objects: Some(objects),
        format: FrameFormat::Mp4,
        effects: true,
    }
}

fn render_all(clip: &mut Clip) -> Vec<showtell::synth::gt::FrameGt> {
    (0..clip.frame_count()).map(|t| clip.render(t).1).collect()
}

#[test]
fn same_seed_gives_identical_files_and_other_seeds_differ() {
    let dir = tempfile::tempdir().unwrap();
    let c = cfg(Preset::Sort, 2, 5.0, 42);
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    write_demo(&c, &a, None).unwrap();
    write_demo(&c, &b, None).unwrap();
    for f in ["gt.json", "coco_gt.json", "video.mp4"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs with the same seed");
    }
    let gt = GroundTruth::load(&a.join("gt.json")).unwrap();
    assert!(gt.synthetic);
    assert_eq!(
        gt.video.sha256,
        showtell::util::sha256_file(&a.join("video.mp4")).unwrap()
    );
    assert_eq!((gt.frame_count, gt.width, gt.height), (50, 192, 144));

    let other = dir.path().join("c");
    write_demo(
        &DemoConfig {
            seed: 43,
            ..c.clone()
        },
        &other,
        None,
    )
    .unwrap();
    assert_ne!(
        std::fs::read(a.join("video.mp4")).unwrap(),
        std::fs::read(other.join("video.mp4")).unwrap()
    );

    // Frame folders are deterministic too, and hashed in the ground truth.
    let p1 = dir.path().join("p1");
    let p2 = dir.path().join("p2");
    let png = DemoConfig {
        format: FrameFormat::Png,
        seconds: 5.0,
        ..c
    };
    write_demo(&png, &p1, None).unwrap();
    write_demo(&png, &p2, None).unwrap();
    for t in [0usize, 17, 49] {
        let n = format!("frames/{t:05}.png");
        assert_eq!(
            std::fs::read(p1.join(&n)).unwrap(),
            std::fs::read(p2.join(&n)).unwrap()
        );
    }
    assert_eq!(
        std::fs::read(p1.join("gt.json")).unwrap(),
        std::fs::read(p2.join("gt.json")).unwrap()
    );
}

#[test]
fn masks_are_the_id_buffer_and_cover_painted_pixels() {
    let mut clip = plan(&DemoConfig {
        effects: false,
        ..cfg(Preset::Sort, 3, 7.0, 5)
    })
    .unwrap();
    let (w, h) = (clip.width(), clip.height());
    let mut checked_objects = 0;
    let mut checked_hands = 0;
    for t in (0..clip.frame_count()).step_by(3) {
        let (img, f) = clip.render(t);
        let ids = clip.ids().to_vec();
        let cam = clip.cams[t];
        for (i, o) in f.objects.iter().enumerate() {
            let m = Mask::from_coco(&o.mask).unwrap();
            let want = Mask::from_fn(w, h, |x, y| ids[(y * w + x) as usize] == (i + 1) as u8);
            assert_eq!(m, want, "frame {t} object {i}: mask is not the id buffer");
            assert_eq!(m.area(), o.area);
            assert_eq!(m.bbox(), o.bbox);
            if clip.scene.objects[i].baked || o.area == 0 {
                continue;
            }
            // The painted object differs from the table plate under it.
            let bg = &clip.scene.bg;
            let mut differ = 0u64;
            for y in 0..h {
                for x in 0..w {
                    if m.get(x, y) {
                        let p = img.get_pixel(x, y).0;
                        let q = bg.rgb[((y + cam[1] as u32) * bg.w + x + cam[0] as u32) as usize];
                        let d: f32 = (0..3).map(|c| (p[c] as f32 - q[c]).abs()).sum();
                        differ += (d > 6.0) as u64;
                    }
                }
            }
            assert!(
                differ as f64 >= 0.9 * o.area as f64,
                "frame {t} object {i}: {differ} of {} pixels painted",
                o.area
            );
            checked_objects += 1;
        }
        for hf in &f.hands {
            let (hid, aid) = hf.side.ids();
            let hm = Mask::from_coco(&hf.mask).unwrap();
            let am = Mask::from_coco(&hf.arm_mask).unwrap();
            assert_eq!(
                hm,
                Mask::from_fn(w, h, |x, y| ids[(y * w + x) as usize] == hid)
            );
            assert_eq!(
                am,
                Mask::from_fn(w, h, |x, y| ids[(y * w + x) as usize] == aid)
            );
            assert_eq!(hm.bbox(), hf.bbox);
            assert_eq!(hf.keypoints.len(), 21);
            checked_hands += 1;
        }
    }
    assert!(
        checked_objects > 20 && checked_hands > 5,
        "{checked_objects} objects, {checked_hands} hands checked"
    );
}

#[test]
fn holding_explains_all_motion_and_fingers_occlude() {
    let mut clip = plan(&cfg(Preset::Sort, 3, 7.0, 11)).unwrap();
    let frames = render_all(&mut clip);
    let tl = &clip.timeline;
    let (grasps, order) = clip.grasps();
    assert_eq!(order, vec![0, 1, 2], "ids follow the order of first grasp");
    assert_eq!(grasps.len(), 3);
    for w in grasps.windows(2) {
        assert!(w[0].first_frame < w[1].first_frame);
    }
    for o in 0..clip.scene.objects.len() {
        for t in 0..tl.frames - 1 {
            if tl.poses[t][o] != tl.poses[t + 1][o] {
                assert!(
                    tl.held[t][o].is_some() && tl.held[t + 1][o].is_some(),
                    "object {o} moves between frames {t} and {} without being held",
                    t + 1
                );
            }
        }
        let held: Vec<bool> = frames
            .iter()
            .map(|f| f.objects[o].held_by != HeldBy::None)
            .collect();
        let from_grasps: Vec<bool> = (0..tl.frames)
            .map(|t| {
                grasps
                    .iter()
                    .any(|g| g.object == o as u32 && (g.first_frame..=g.last_frame).contains(&t))
            })
            .collect();
        assert_eq!(
            held, from_grasps,
            "object {o}: held_by disagrees with the grasp intervals"
        );
    }
    for g in &grasps {
        let o = g.object as usize;
        // Nothing touches the object in the first frame (the hand waits out of view)...
        assert!(
            frames[0].objects[o].visible_fraction > 0.999,
            "{:?}",
            frames[0].objects[o]
        );
        // ...and while it is held the fingers cover part of it.
        let min = (g.first_frame..=g.last_frame)
            .map(|t| frames[t].objects[o].visible_fraction)
            .fold(1.0f32, f32::min);
        assert!(
            min < 0.9,
            "object {o} never occluded while held (min visible {min})"
        );
        let mean: f32 = (g.first_frame..=g.last_frame)
            .map(|t| frames[t].objects[o].visible_fraction)
            .sum::<f32>()
            / (g.last_frame - g.first_frame + 1) as f32;
        assert!(
            mean > 0.3,
            "object {o} mostly hidden while held (mean visible {mean})"
        );
        // The holding hand says so, and is in view.
        let f = &frames[g.first_frame + 2];
        let hand = f
            .hands
            .iter()
            .find(|h| h.side == g.hand)
            .expect("holding hand in view");
        assert_eq!(hand.holding, Some(g.object));
    }
    // Lifting brings the object closer: it looks bigger while turned than on the table.
    let g = &grasps[0];
    let area_table = frames[0].objects[0].area as f32;
    let mid = (g.first_frame + g.last_frame) / 2;
    let unocc =
        frames[mid].objects[0].area as f32 / frames[mid].objects[0].visible_fraction.max(1e-3);
    assert!(
        unocc > 1.3 * area_table,
        "held {unocc} vs table {area_table}"
    );
}

#[test]
fn coco_ground_truth_is_consistent() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let gt = write_demo(&cfg(Preset::Partial, 3, 5.0, 3), &out, None).unwrap();
    let coco: CocoGt = showtell::util::read_json(&out.join("coco_gt.json")).unwrap();
    assert_eq!(coco.images.len(), gt.frame_count);
    let manip: Vec<u32> = gt.manipulated().map(|o| o.id).collect();
    assert_eq!(coco.categories.len(), manip.len());
    for (k, c) in coco.categories.iter().enumerate() {
        assert_eq!(c.id, k as i64 + 1);
        assert_eq!(c.name, format!("object_{k}"));
    }
    assert!(!coco.annotations.is_empty());
    for (k, a) in coco.annotations.iter().enumerate() {
        assert_eq!(a.id, k as i64 + 1);
        assert_eq!(a.iscrowd, 0);
        assert!(
            manip.contains(&(a.category_id as u32 - 1)),
            "annotation of a non-manipulated object"
        );
        let m = Mask::from_coco(&a.rle().unwrap()).unwrap();
        assert_eq!(m.area() as f64, a.area);
        assert!(a.area >= showtell::synth::gt::COCO_MIN_VISIBLE_PIXELS as f64);
        let b = m.bbox().unwrap();
        assert_eq!(a.bbox(), b);
        let img = &coco.images[a.image_id as usize];
        assert_eq!((img.width, img.height), (Some(gt.width), Some(gt.height)));
        let frame = img.frame_index.unwrap();
        assert_eq!(img.file_name, Some(format!("video.mp4#{frame:05}")));
    }
    // Every visible-enough manipulated object of every frame is annotated.
    let expected: usize = gt
        .frames
        .iter()
        .map(|f| {
            f.objects
                .iter()
                .filter(|o| manip.contains(&o.id) && o.area >= 100)
                .count()
        })
        .sum();
    assert_eq!(coco.annotations.len(), expected);
}

fn held_sets(clip: &Clip) -> Vec<Vec<(usize, Side)>> {
    clip.timeline
        .held
        .iter()
        .map(|h| {
            h.iter()
                .enumerate()
                .filter_map(|(o, s)| s.map(|s| (o, s)))
                .collect()
        })
        .collect()
}

#[test]
fn presets_do_what_they_promise() {
    // partial: some novel objects are never held.
    let clip = plan(&cfg(Preset::Partial, 4, 8.0, 1)).unwrap();
    let roles: Vec<Role> = clip.scene.objects.iter().map(|o| o.info.role).collect();
    let held = held_sets(&clip);
    let untouched: Vec<usize> = (0..roles.len())
        .filter(|&i| roles[i] == Role::Untouched)
        .collect();
    assert!(!untouched.is_empty());
    for i in &untouched {
        assert!(
            held.iter().all(|h| h.iter().all(|(o, _)| o != i)),
            "untouched object {i} was held"
        );
    }
    assert!(roles.iter().filter(|r| **r == Role::Manipulated).count() >= 2);

    // bimanual: two objects held at the same time, by different hands.
    let clip = plan(&cfg(Preset::Bimanual, 4, 6.0, 2)).unwrap();
    let both = held_sets(&clip)
        .iter()
        .filter(|h| h.len() == 2 && h[0].1 != h[1].1)
        .count();
    assert!(both > 10, "frames with two objects held at once: {both}");

    // sequential: both hands used, never two objects at once.
    let clip = plan(&cfg(Preset::Sequential, 4, 10.0, 3)).unwrap();
    let held = held_sets(&clip);
    assert!(
        held.iter().all(|h| h.len() <= 1),
        "two objects held at once"
    );
    let (grasps, _) = clip.grasps();
    assert!(
        grasps.iter().any(|g| g.hand == Side::Left) && grasps.iter().any(|g| g.hand == Side::Right)
    );
    for w in grasps.windows(2) {
        assert!(w[0].last_frame < w[1].first_frame, "{w:?} overlap");
    }

    // distractors: many, never held.
    let clip = plan(&cfg(Preset::Distractors, 3, 7.0, 4)).unwrap();
    let distract: Vec<usize> = (0..clip.scene.objects.len())
        .filter(|&i| clip.scene.objects[i].info.role == Role::Distractor)
        .collect();
    assert!(distract.len() >= 5, "{} distractors", distract.len());
    for h in held_sets(&clip) {
        assert!(h.iter().all(|(o, _)| !distract.contains(o)));
    }

    // sort: every object ends up inside one of the two trays.
    let clip = plan(&cfg(Preset::Sort, 4, 10.0, 6)).unwrap();
    let trays: Vec<usize> = (0..clip.scene.objects.len())
        .filter(|&i| clip.scene.objects[i].info.role == Role::Tray)
        .collect();
    assert_eq!(trays.len(), 2);
    let last = clip.timeline.poses.last().unwrap();
    for (o, pose) in last.iter().enumerate().take(4) {
        let p = pose.pos;
        let inside = trays.iter().any(|&t| {
            let c = clip.scene.objects[t].rest.pos;
            let r = clip.scene.radius(t, clip.scene.objects[t].rest.scale);
            (p[0] - c[0]).abs() < r && (p[1] - c[1]).abs() < r * 0.7
        });
        assert!(inside, "object {o} ends at {p:?}, not in a tray");
    }

    // freeform: objects end somewhere else on the table, no trays.
    let clip = plan(&cfg(Preset::Freeform, 3, 7.0, 7)).unwrap();
    assert!(clip.scene.objects.iter().all(|o| o.info.role != Role::Tray));
    let first = &clip.timeline.poses[0];
    let last = clip.timeline.poses.last().unwrap();
    for o in 0..3 {
        let d = ((first[o].pos[0] - last[o].pos[0]).powi(2)
            + (first[o].pos[1] - last[o].pos[1]).powi(2))
        .sqrt();
        assert!(d > 5.0, "object {o} was put back where it was");
    }
}

#[test]
fn bad_configurations_say_what_is_wrong() {
    let e = plan(&DemoConfig {
        width: 641,
        ..cfg(Preset::Sort, 2, 5.0, 0)
    })
    .err()
    .unwrap();
    assert!(format!("{e:#}").contains("even"), "{e:#}");
    let e = plan(&cfg(Preset::Sort, 9, 5.0, 0)).err().unwrap();
    assert!(format!("{e:#}").contains("--objects"), "{e:#}");
    let e = plan(&cfg(Preset::Sort, 4, 2.0, 0)).err().unwrap();
    assert!(format!("{e:#}").contains("--seconds"), "{e:#}");
    let e = plan(&cfg(Preset::Partial, 1, 5.0, 0)).err().unwrap();
    assert!(format!("{e:#}").contains("partial"), "{e:#}");
}
