//! Test scenes for a demonstration: the same object designs, no hand, new tables, arrangements,
//! scales, in-plane rotations and views, with distractors, objects overlapping each other and a
//! slowly panning camera — the analogue of the paper's robot-camera test videos.
//!
//! Each scene is a short clip (default 24 frames at the demonstration's frame rate) in which
//! the objects stay put and the camera moves.
//!
//! A workspace set ([`TestConfig::workspace`]) is the same kind of scene with none of the
//! demonstration's objects: what a robot's camera sees of its workspace before the objects
//! arrive. Training takes its frames as negatives (`showtell train --negatives`), so tables,
//! mugs, boxes and other assemblies of the kit are seen as background at least once.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use rand::Rng;

use crate::util::{self, StagedDir};

use super::clip::{Clip, FrameFormat, RENDERER_VERSION, generator, renderer_version};
use super::design::DesignKind;
use super::gt::{
    GT_FORMAT, GroundTruth, Role, SceneKind, SourceDemo, TEST_IMAGE_ID_STRIDE, TestSet,
};
use super::render::Effects;
use super::rng;
use super::scene::{Family, Layout, ObjPose, Scene, ViewKey, random_spec};
use super::script::Timeline;
use super::texture::table_background;

#[derive(Clone, Debug)]
pub struct TestConfig {
    /// Directory of the demonstration (its `gt.json` is read).
    pub demo: PathBuf,
    pub count: usize,
    /// Defaults to a seed derived from the demonstration's.
    pub seed: Option<u64>,
    pub frames: usize,
    pub format: FrameFormat,
    /// Defaults to the demonstration's size and frame rate.
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub fps: Option<f64>,
    /// Write a contact sheet per scene (`scene_NNN.png`) into this directory.
    pub sheets: Option<PathBuf>,
    /// Scenes of the workspace without the demonstration's objects (negatives for training),
    /// from their own seed stream, so they never repeat a test scene.
    pub workspace: bool,
}

/// Frame size, rate and length of a test clip.
#[derive(Clone, Copy, Debug)]
pub struct ClipShape {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frames: usize,
}

/// Plan test scene `index` of the set seeded by `seed`; with `workspace`, one without any of
/// the demonstration's objects (the rest is drawn as for a test scene).
pub fn plan_scene(
    demo: &GroundTruth,
    source: &SourceDemo,
    seed: u64,
    index: usize,
    shape: ClipShape,
    workspace: bool,
) -> Result<Clip> {
    let ClipShape {
        width: w,
        height: h,
        fps,
        frames,
    } = shape;
    // Workspace scenes have their own stream: with the same `seed` they still differ from the
    // test scenes (else they would show the test scenes' tables and distractors).
    let stream = if workspace {
        "workspace-scene"
    } else {
        "test-scene"
    };
    let s = rng::sub_seed(seed, stream, index as u64);
    let margin = (0.1 * w.min(h) as f32).round() as u32;
    let mut rb = rng::rng(s, "background", 0);
    let (bg, table) = table_background(w + 2 * margin, h + 2 * margin, &mut rb);
    let mut r = rng::rng(s, "scene", 0);
    let mut scene = Scene::new(w, h, margin, bg, table, &mut r);
    let (wf, hf, m) = (w as f32, h as f32, margin as f32);
    let top = table.horizon.max(m * 0.5) + 0.04 * hf;
    let bottom = m + 0.95 * hf;
    let region = [m + 0.08 * wf, top + 0.03 * hf, m + 0.92 * wf, bottom];

    // Ids as in the demonstration: every manipulated object is listed; some are absent here.
    let manipulated: Vec<_> = demo.manipulated().cloned().collect();
    let mut present: Vec<bool> = manipulated.iter().map(|_| r.random_bool(0.85)).collect();
    if workspace {
        present.fill(false);
    } else if !present.iter().any(|p| *p) {
        let k = r.random_range(0..present.len());
        present[k] = true;
    }
    // Overlap is wanted here: discs may intrude up to 45 % into each other.
    let mut layout = Layout::new();
    let unit = scene.unit;
    let ds = scene.depth_fn();
    let mut place = |r: &mut rand_chacha::ChaCha8Rng, rad: f32| -> [f32; 2] {
        layout
            .place(r, region, |y| unit * rad * ds(y) * 0.55, 0.0)
            .unwrap_or([
                r.random_range(region[0]..region[2]),
                r.random_range(region[1]..region[3]),
            ])
    };
    let random_pose = |scene: &Scene, p: [f32; 2], r: &mut rand_chacha::ChaCha8Rng| {
        let family = if r.random_bool(0.25) {
            Family::Held
        } else {
            Family::Table
        };
        ObjPose {
            pos: p,
            scale: scene.depth_scale(p[1]) * r.random_range(0.8..1.3),
            angle: r.random_range(0.0..std::f32::consts::TAU),
            view: ViewKey {
                family,
                yaw: r.random_range(0..family.yaws()),
            },
            lift: 0.0,
        }
    };
    for (k, o) in manipulated.iter().enumerate() {
        let p = if present[k] {
            place(&mut r, 1.0)
        } else {
            [-10_000.0, -10_000.0]
        };
        let pose = random_pose(&scene, p, &mut r);
        let i = scene.add(o.id, o.name.clone(), Role::Manipulated, o.design, pose);
        scene.objects[i].hidden = !present[k];
    }
    // The demonstration's untouched objects may show up too (same look, not a target).
    for o in demo.objects.iter().filter(|o| o.role == Role::Untouched) {
        if r.random_bool(0.5) && !workspace {
            let p = place(&mut r, 1.0);
            let pose = random_pose(&scene, p, &mut r);
            let id = scene.objects.len() as u32;
            scene.add(id, o.name.clone(), Role::Untouched, o.design, pose);
        }
    }
    // Occluders: things standing just in front of (below, on screen) some of the objects.
    let targets: Vec<usize> = (0..manipulated.len()).filter(|&k| present[k]).collect();
    let mut k_dist = 0;
    let kinds = [DesignKind::Mug, DesignKind::Box, DesignKind::Assembly];
    for k in targets {
        if !r.random_bool(0.5) {
            continue;
        }
        let o = scene.objects[k].rest;
        let rad = scene.radius(k, o.scale);
        let a: f32 = r.random_range(0.0..std::f32::consts::PI);
        let p = [
            o.pos[0] + a.cos() * 0.8 * rad,
            o.pos[1] + (0.35 + 0.45 * a.sin()) * rad,
        ];
        let kind = kinds[r.random_range(0..3)];
        let spec = random_spec(&mut r, kind);
        let pose = random_pose(&scene, p, &mut r);
        let id = scene.objects.len() as u32;
        scene.add(
            id,
            format!("distractor_{k_dist}"),
            Role::Distractor,
            spec,
            pose,
        );
        k_dist += 1;
    }
    // A workspace scene has no objects to stand in front of: its would-be occluders (one per
    // object with the test scenes' odds, 0.85 × 0.5) stand anywhere, so it is as cluttered as a
    // test scene.
    let free = if workspace {
        (0..manipulated.len())
            .filter(|_| r.random_bool(0.85 * 0.5))
            .count()
    } else {
        0
    };
    for _ in 0..free + r.random_range(1..=4usize) {
        let kind = kinds[r.random_range(0..3)];
        let spec = random_spec(&mut r, kind);
        let p = place(&mut r, 1.0);
        let pose = random_pose(&scene, p, &mut r);
        let id = scene.objects.len() as u32;
        scene.add(
            id,
            format!("distractor_{k_dist}"),
            Role::Distractor,
            spec,
            pose,
        );
        k_dist += 1;
    }
    if r.random_bool(0.4) {
        let spec = random_spec(&mut r, DesignKind::Tray);
        let p = [m + wf * r.random_range(0.2..0.8), top + 0.15 * hf];
        let pose = ObjPose {
            pos: p,
            scale: scene.depth_scale(p[1]),
            angle: r.random_range(-0.3..0.3),
            view: ViewKey {
                family: Family::Table,
                yaw: 0,
            },
            lift: 0.0,
        };
        let id = scene.objects.len() as u32;
        let i = scene.add(id, "tray_0".into(), Role::Tray, spec, pose);
        scene.bake(i);
    }

    // A slow pan across the margin, with a little shake.
    let a = [r.random_range(0.0..2.0 * m), r.random_range(0.0..2.0 * m)];
    let b = [r.random_range(0.0..2.0 * m), r.random_range(0.0..2.0 * m)];
    let shake: u32 = r.random();
    let cams = (0..frames)
        .map(|t| {
            let u = if frames > 1 {
                t as f32 / (frames - 1) as f32
            } else {
                0.0
            };
            let j = |k: f32| (super::noise::value(t as f32 * 0.4, k, shake) - 0.5) * 2.0;
            [
                (a[0] + (b[0] - a[0]) * u + j(0.5)).round(),
                (a[1] + (b[1] - a[1]) * u + j(3.5)).round(),
            ]
        })
        .collect();
    let timeline = Timeline::still(&scene, frames);
    let mut rf = rng::rng(s, "effects", 0);
    let mut effects = Effects::random(&mut rf);
    effects.motion_blur = false;
    Ok(Clip::new(
        scene,
        timeline,
        None,
        effects,
        cams,
        fps,
        s,
        if workspace { "workspace" } else { "test" }.into(),
        if workspace {
            SceneKind::Workspace
        } else {
            SceneKind::TestScene
        },
        Some(source.clone()),
        rng::sub_seed(s, "noise", 0),
    ))
}

/// Write `count` test scenes (or, with `cfg.workspace`, workspace scenes) for the
/// demonstration in `cfg.demo` into `out`.
pub fn write_test_set(cfg: &TestConfig, out: &Path) -> Result<TestSet> {
    let gt_path = cfg.demo.join("gt.json");
    let demo = GroundTruth::load(&gt_path)
        .with_context(|| format!("reading the demonstration {}", cfg.demo.display()))?;
    ensure!(
        renderer_version(&demo.generator) == Some(RENDERER_VERSION),
        "{}: field `generator` is {:?}, but this is {:?}; designs are rebuilt only by the same \
         renderer version (synth/{RENDERER_VERSION}): regenerate the demonstration",
        gt_path.display(),
        demo.generator,
        generator()
    );
    for (k, o) in demo.manipulated().enumerate() {
        ensure!(
            o.id as usize == k,
            "{}: manipulated objects must have ids 0..{} in order of first grasp, found id {} at position {k}",
            gt_path.display(),
            demo.manipulated().count(),
            o.id
        );
    }
    ensure!(
        demo.kind == SceneKind::Demonstration,
        "{} is not a demonstration (kind {:?})",
        gt_path.display(),
        demo.kind
    );
    ensure!(
        demo.manipulated().count() > 0,
        "{} has no manipulated objects to test on",
        gt_path.display()
    );
    ensure!(
        (1..=1000).contains(&cfg.count),
        "--count must be within 1..=1000, got {}",
        cfg.count
    );
    ensure!(
        (1..=10_000).contains(&cfg.frames),
        "--frames must be within 1..=10000, got {}",
        cfg.frames
    );
    let (w, h) = (
        cfg.width.unwrap_or(demo.width),
        cfg.height.unwrap_or(demo.height),
    );
    let fps = cfg.fps.unwrap_or(demo.fps);
    if cfg.format == FrameFormat::Mp4 {
        ensure!(
            w % 2 == 0 && h % 2 == 0,
            "--format mp4 needs an even size, got {w}x{h}"
        );
    }
    ensure!(
        (64..=3840).contains(&w) && (64..=2160).contains(&h),
        "size must be within 64..=3840 × 64..=2160, got {w}x{h}"
    );
    let stream = if cfg.workspace {
        "workspace-set"
    } else {
        "test-set"
    };
    let seed = cfg
        .seed
        .unwrap_or_else(|| rng::sub_seed(demo.seed, stream, 0));
    let source = SourceDemo {
        gt_sha256: util::sha256_file(&gt_path)?,
        seed: demo.seed,
        preset: demo.preset.clone(),
    };

    let staged = StagedDir::new(out)?;
    let mut coco = super::gt::empty_coco(demo.coco_categories());
    let mut scenes = Vec::new();
    for i in 0..cfg.count {
        let name = format!("scene_{i:03}");
        let dir = staged.path().join(&name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let shape = ClipShape {
            width: w,
            height: h,
            fps,
            frames: cfg.frames,
        };
        let mut clip = plan_scene(&demo, &source, seed, i, shape, cfg.workspace)?;
        let sheet = cfg.sheets.as_ref().map(|d| d.join(format!("{name}.png")));
        let gt = clip.write(&dir, cfg.format, &name, sheet.as_deref())?;
        gt.append_coco(
            &mut coco,
            i as u64 * TEST_IMAGE_ID_STRIDE,
            &format!("{name}/"),
        );
        scenes.push(name);
    }
    let set = TestSet {
        format: GT_FORMAT.into(),
        generator: generator(),
        synthetic: true,
        source_demo: source,
        seed,
        scenes,
        image_id_stride: TEST_IMAGE_ID_STRIDE,
    };
    util::write_json(&staged.path().join("test_set.json"), &set)?;
    util::write_json(&staged.path().join("coco_gt.json"), &coco)?;
    staged.commit()?;
    Ok(set)
}
