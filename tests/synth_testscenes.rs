//! Test scenes rebuild the demonstration's objects from its ground truth, keep their ids, have
//! no hands, move the camera and include occlusion and distractors.

use showtell::primitives::Mask;
use showtell::synth::gt::{CocoGt, GroundTruth, Role, SceneKind, TestSet};
use showtell::synth::{DemoConfig, FrameFormat, Preset, TestConfig, write_demo, write_test_set};

#[test]
fn test_scenes_reuse_designs_and_ids() {
    let dir = tempfile::tempdir().unwrap();
    let demo_dir = dir.path().join("demo");
    let cfg = DemoConfig {
        seed: 9,
        preset: Preset::Partial,
        width: 192,
        height: 144,
        fps: 10.0,
        seconds: 6.0,
        objects: Some(3),
        format: FrameFormat::Mp4,
        effects: true,
    };
    let demo = write_demo(&cfg, &demo_dir, None).unwrap();
    let out = dir.path().join("test");
    let tc = TestConfig {
        demo: demo_dir.clone(),
        count: 4,
        seed: None,
        frames: 12,
        format: FrameFormat::Png,
        width: None,
        height: None,
        fps: None,
        sheets: None,
        workspace: false,
    };
    let set: TestSet = write_test_set(&tc, &out).unwrap();
    assert_eq!(set.scenes.len(), 4);
    assert_eq!(
        set.source_demo.gt_sha256,
        showtell::util::sha256_file(&demo_dir.join("gt.json")).unwrap()
    );
    let manip: Vec<_> = demo.manipulated().cloned().collect();
    let mut occluded = 0;
    let mut present_total = 0;
    let mut camera_moves = 0;
    let mut n_images = 0;
    for (i, s) in set.scenes.iter().enumerate() {
        let gt = GroundTruth::load(&out.join(s).join("gt.json")).unwrap();
        assert_eq!(gt.kind, SceneKind::TestScene);
        assert_eq!(gt.frame_count, 12);
        assert!(gt.grasps.is_empty());
        // Same ids, names and designs for the manipulated objects.
        for m in &manip {
            let o = &gt.objects[m.id as usize];
            assert_eq!(
                (o.id, o.role, o.design),
                (m.id, Role::Manipulated, m.design)
            );
        }
        assert!(gt.objects.iter().any(|o| o.role == Role::Distractor));
        for f in &gt.frames {
            assert!(f.hands.is_empty(), "no hands in test scenes");
            for o in &f.objects {
                if o.area > 0 && gt.objects[o.id as usize].role == Role::Manipulated {
                    present_total += 1;
                    occluded += (o.visible_fraction < 0.95) as usize;
                }
            }
        }
        // Objects stand still while the camera pans: boxes shift between first and last frame.
        let (a, b) = (&gt.frames[0], &gt.frames[11]);
        for (oa, ob) in a.objects.iter().zip(&b.objects) {
            if let (Some(x), Some(y)) = (oa.bbox, ob.bbox)
                && (x.x0 - y.x0).abs() + (x.y0 - y.y0).abs() >= 2.0
            {
                camera_moves += 1;
            }
        }
        let img = image::open(out.join(s).join("frames/00005.png"))
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), (192, 144));
        let m = Mask::from_coco(&gt.frames[5].objects[0].mask).unwrap();
        assert_eq!(m.area(), gt.frames[5].objects[0].area);
        n_images += gt.frame_count;
        let _ = i;
    }
    assert!(present_total > 0);
    assert!(occluded > 0, "no partial occlusion in any test scene");
    assert!(camera_moves > 0, "the camera never moved");
    let coco: CocoGt = showtell::util::read_json(&out.join("coco_gt.json")).unwrap();
    assert_eq!(coco.images.len(), n_images);
    assert_eq!(coco.categories.len(), manip.len());
    assert!(
        coco.images
            .iter()
            .any(|im| im.id == (3 * set.image_id_stride + 11) as i64)
    );
    assert!(coco.images.iter().all(|im| {
        im.file_name
            .as_deref()
            .is_some_and(|f| f.starts_with("scene_0"))
    }));

    // Same inputs, same test set.
    let again = dir.path().join("again");
    write_test_set(&tc, &again).unwrap();
    assert_eq!(
        std::fs::read(out.join("coco_gt.json")).unwrap(),
        std::fs::read(again.join("coco_gt.json")).unwrap()
    );
}

/// Workspace scenes: test-scene-like (a panning camera, distractors, no hands) but without any
/// of the demonstration's objects, so their COCO file annotates nothing; and from their own seed
/// stream, so even with the test set's seed they show other tables.
#[test]
fn workspace_scenes_show_clutter_but_none_of_the_objects() {
    let dir = tempfile::tempdir().unwrap();
    let demo_dir = dir.path().join("demo");
    let cfg = DemoConfig {
        seed: 4,
        preset: Preset::Sort,
        width: 192,
        height: 144,
        fps: 10.0,
        seconds: 7.0,
        objects: Some(3),
        format: FrameFormat::Mp4,
        effects: true,
    };
    write_demo(&cfg, &demo_dir, None).unwrap();
    let tc = TestConfig {
        demo: demo_dir.clone(),
        count: 6,
        seed: Some(11),
        frames: 3,
        format: FrameFormat::Png,
        width: None,
        height: None,
        fps: None,
        sheets: None,
        workspace: true,
    };
    let (ws, test) = (dir.path().join("ws"), dir.path().join("test"));
    let set = write_test_set(&tc, &ws).unwrap();
    write_test_set(
        &TestConfig {
            workspace: false,
            ..tc.clone()
        },
        &test,
    )
    .unwrap();
    let coco: CocoGt = showtell::util::read_json(&ws.join("coco_gt.json")).unwrap();
    assert_eq!(coco.images.len(), 18);
    assert!(coco.annotations.is_empty(), "{:?}", coco.annotations);
    let mut distractors = 0;
    for s in &set.scenes {
        let gt = GroundTruth::load(&ws.join(s).join("gt.json")).unwrap();
        assert_eq!(gt.kind, SceneKind::Workspace);
        for f in &gt.frames {
            assert!(f.hands.is_empty());
            for o in &f.objects {
                let role = gt.objects[o.id as usize].role;
                assert!(
                    role != Role::Manipulated || o.area == 0,
                    "{s}: object {} shows {} px",
                    o.id,
                    o.area
                );
                assert_ne!(role, Role::Untouched, "{s}");
            }
        }
        distractors += gt
            .objects
            .iter()
            .filter(|o| o.role == Role::Distractor)
            .count();
        let frame = |root: &std::path::Path| std::fs::read(root.join(s).join("frames/00000.png"));
        assert_ne!(frame(&ws).unwrap(), frame(&test).unwrap(), "{s}");
    }
    // 1–4 free distractors per scene plus the would-be occluders of 3 objects.
    assert!(
        distractors >= 6 * 2,
        "{distractors} distractors in 6 scenes"
    );
}

#[test]
fn test_of_needs_a_demonstration() {
    let dir = tempfile::tempdir().unwrap();
    let tc = TestConfig {
        demo: dir.path().join("missing"),
        count: 1,
        seed: None,
        frames: 4,
        format: FrameFormat::Mp4,
        width: None,
        height: None,
        fps: None,
        sheets: None,
        workspace: false,
    };
    let e = write_test_set(&tc, &dir.path().join("out")).err().unwrap();
    assert!(format!("{e:#}").contains("gt.json"), "{e:#}");
    assert!(!dir.path().join("out").exists());
    std::fs::create_dir_all(dir.path().join("missing")).unwrap();
    std::fs::write(
        dir.path().join("missing/gt.json"),
        br#"{"format": "something-else/9"}"#,
    )
    .unwrap();
    let e = write_test_set(&tc, &dir.path().join("out")).err().unwrap();
    assert!(format!("{e:#}").contains("gt.json"), "{e:#}");
}

#[test]
fn renderer_versions_are_read_from_the_generator_string() {
    use showtell::synth::clip::{RENDERER_VERSION, generator, renderer_version};
    assert_eq!(renderer_version(&generator()), Some(RENDERER_VERSION));
    assert_eq!(renderer_version("showtell 9.9.9 synth/7"), Some(7));
    assert_eq!(renderer_version("something else"), None);
}
