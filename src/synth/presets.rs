//! Demonstration presets, mirroring the paper's interaction types, and the planner that lays out
//! a scene and scripts the demonstrator for one of them.

use anyhow::{Result, bail, ensure};
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::clip::{Clip, FrameFormat};
use super::design::{DesignKind, DesignSpec};
use super::gt::{Role, SceneKind};
use super::hand::{Appearance, HandPose, Side};
use super::render::{Actors, Effects};
use super::rng;
use super::scene::{Family, Layout, MAX_OBJECTS, ObjPose, Scene, ViewKey, random_spec};
use super::script::{self, Edge, Episode, MIN_EPISODE_FRAMES, Rig};
use super::texture::table_background;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// One hand puts every object into one of two trays.
    Sort,
    /// Objects are picked, turned and put back anywhere on the table.
    Freeform,
    /// Only some of the novel objects are touched.
    Partial,
    /// Two hands at once, each holding an object at the same time.
    Bimanual,
    /// Both hands, taking turns: never two objects held at once.
    Sequential,
    /// Like `sort` with three objects among many distractors.
    Distractors,
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Sort => "sort",
            Preset::Freeform => "freeform",
            Preset::Partial => "partial",
            Preset::Bimanual => "bimanual",
            Preset::Sequential => "sequential",
            Preset::Distractors => "distractors",
        }
    }

    pub fn default_objects(self) -> usize {
        match self {
            Preset::Partial => 5,
            Preset::Distractors => 3,
            _ => 4,
        }
    }

    fn distractors(self) -> usize {
        match self {
            Preset::Distractors => 7,
            _ => 1,
        }
    }

    fn trays(self) -> usize {
        match self {
            Preset::Freeform => 0,
            _ => 2,
        }
    }
}

/// What to synthesise.
#[derive(Clone, Debug)]
pub struct DemoConfig {
    pub seed: u64,
    pub preset: Preset,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub seconds: f64,
    /// Novel objects (manipulated + untouched); `None` = the preset's default.
    pub objects: Option<usize>,
    pub format: FrameFormat,
    /// Camera jitter, motion blur, lighting drift and noise (off only for pixel-exact tests).
    pub effects: bool,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            preset: Preset::Sort,
            width: 640,
            height: 480,
            fps: 10.0,
            seconds: 15.0,
            objects: None,
            format: FrameFormat::Mp4,
            effects: true,
        }
    }
}

impl DemoConfig {
    pub fn frames(&self) -> usize {
        (self.seconds * self.fps).round() as usize
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            (64..=3840).contains(&self.width) && (64..=2160).contains(&self.height),
            "--width/--height must be within 64..=3840 × 64..=2160, got {}x{}",
            self.width,
            self.height
        );
        if self.format == FrameFormat::Mp4 {
            ensure!(
                self.width.is_multiple_of(2) && self.height.is_multiple_of(2),
                "--format mp4 needs an even --width and --height (H.264 4:2:0), got {}x{}",
                self.width,
                self.height
            );
        }
        ensure!(
            self.fps.is_finite() && (1.0..=120.0).contains(&self.fps),
            "--fps must be within 1..=120, got {}",
            self.fps
        );
        ensure!(
            self.seconds.is_finite() && self.seconds > 0.0 && self.frames() <= 100_000,
            "--seconds must be positive and give at most 100000 frames, got {} s at {} fps",
            self.seconds,
            self.fps
        );
        if let Some(n) = self.objects {
            ensure!(
                (1..=8).contains(&n),
                "--objects must be within 1..=8, got {n}"
            );
            match self.preset {
                Preset::Partial => ensure!(
                    n >= 2,
                    "--preset partial needs --objects ≥ 2 (some touched, some not), got {n}"
                ),
                Preset::Bimanual | Preset::Sequential => ensure!(
                    n >= 2,
                    "--preset {} needs --objects ≥ 2 (one per hand), got {n}",
                    self.preset.name()
                ),
                _ => {}
            }
        }
        Ok(())
    }
}

/// Lay out and script a demonstration.
pub fn plan(cfg: &DemoConfig) -> Result<Clip> {
    cfg.validate()?;
    let (w, h) = (cfg.width, cfg.height);
    let (wf, hf) = (w as f32, h as f32);
    let frames = cfg.frames();
    let margin = 24u32;
    let mut r_bg = rng::rng(cfg.seed, "background", 0);
    let (bg, table) = table_background(w + 2 * margin, h + 2 * margin, &mut r_bg);
    let mut r = rng::rng(cfg.seed, "scene", 0);
    let mut scene = Scene::new(w, h, margin, bg, table, &mut r);
    let m = margin as f32;
    let top = table.horizon.max(m) + 0.05 * hf;
    let bottom = m + 0.9 * hf;

    // Who does what.
    let n_novel = cfg.objects.unwrap_or(cfg.preset.default_objects());
    let n_manip = match cfg.preset {
        Preset::Partial => ((n_novel as f32 * 0.6).round() as usize).clamp(1, n_novel - 1),
        _ => n_novel,
    };
    let n_trays = cfg.preset.trays();
    let n_distract = cfg.preset.distractors();
    // Crowded tables get smaller objects (and hands), so that up to 8 fit at 640×480.
    let crowd = n_novel + n_distract / 2;
    if crowd > 5 {
        scene.unit *= (5.0 / crowd as f32).powf(0.4);
    }
    ensure!(
        n_novel + n_distract + n_trays <= MAX_OBJECTS,
        "too many objects for one scene"
    );
    let hands: Vec<Side> = match cfg.preset {
        Preset::Bimanual | Preset::Sequential => {
            if r.random_bool(0.5) {
                vec![Side::Right, Side::Left]
            } else {
                vec![Side::Left, Side::Right]
            }
        }
        _ => vec![if r.random_bool(0.7) {
            Side::Right
        } else {
            Side::Left
        }],
    };
    let slots = match cfg.preset {
        Preset::Bimanual => n_manip.div_ceil(2),
        _ => n_manip,
    };
    let lead = (0.4 * cfg.fps).round() as usize;
    let tail = (0.4 * cfg.fps).round() as usize;
    let ep_len = frames.saturating_sub(lead + tail) / slots.max(1);
    // Bimanual episodes start two frames apart so that first grasps have an order.
    let stagger = if cfg.preset == Preset::Bimanual { 2 } else { 0 };
    if ep_len < MIN_EPISODE_FRAMES + stagger {
        bail!(
            "--preset {} with {n_manip} manipulated objects needs at least {} frames ({} per object plus lead-in/out); \
             got {frames} ({} s at {} fps): raise --seconds or --fps, or lower --objects",
            cfg.preset.name(),
            slots * (MIN_EPISODE_FRAMES + stagger) + lead + tail,
            MIN_EPISODE_FRAMES + stagger,
            cfg.seconds,
            cfg.fps
        );
    }

    // Designs: novel assemblies, with deliberately similar pairs.
    let mut rd = rng::rng(cfg.seed, "designs", 0);
    let mut novel: Vec<DesignSpec> = (0..n_novel)
        .map(|_| random_spec(&mut rd, DesignKind::Assembly))
        .collect();
    if n_novel >= 3 {
        // Same parts, other colours.
        let (a, b) = two_distinct(&mut rd, n_novel);
        novel[b].seed = novel[a].seed;
    }
    if n_novel >= 4 {
        // Same colours, other layout.
        let mut idx: Vec<usize> = (0..n_novel).collect();
        idx.shuffle(&mut rd);
        let (a, b) = (idx[0], idx[1]);
        if novel[a].seed != novel[b].seed {
            novel[b].color_seed = novel[a].color_seed;
        } else {
            novel[idx[2]].color_seed = novel[a].color_seed;
        }
    }

    // Layout: trays far left and right, novel objects in the near half, distractors anywhere.
    let mut layout = Layout::new();
    let mut tray_pos = Vec::new();
    let mut rl = rng::rng(cfg.seed, "layout", 0);
    for k in 0..n_trays {
        let y = top + (bottom - top) * rl.random_range(0.2..0.34);
        let x = m + wf
            * if k == 0 {
                rl.random_range(0.17..0.22)
            } else {
                rl.random_range(0.78..0.83)
            };
        let rad = scene.unit * 2.0 * scene.depth_scale(y) * 0.85;
        layout.reserve([x, y], rad);
        tray_pos.push([x, y]);
    }
    let unit = scene.unit;
    let ds = scene.depth_fn();
    let mut novel_pos = Vec::new();
    // Novel objects in the near half (more of the table when there are many), fully in view
    // and clear of the arms' entry.
    let near_top = if n_novel > 4 { 0.3 } else { 0.5 };
    let near = [
        m + 0.1 * wf,
        top + (bottom - top) * near_top,
        m + 0.9 * wf,
        m + 0.85 * hf,
    ];
    for _ in 0..n_novel {
        let p = layout
            .place(&mut rl, near, |y| unit * 1.05 * ds(y), 6.0)
            .ok_or_else(|| too_crowded(cfg, n_novel, n_distract))?;
        novel_pos.push(p);
    }
    let mut dist = Vec::new();
    let mut rk = rng::rng(cfg.seed, "distractors", 0);
    for k in 0..n_distract {
        let kind = match k % 3 {
            0 => DesignKind::Mug,
            1 => DesignKind::Box,
            _ => DesignKind::Assembly,
        };
        let spec = random_spec(&mut rk, kind);
        let region = [m + 0.05 * wf, top, m + 0.95 * wf, bottom];
        let p = layout
            .place(&mut rl, region, |y| unit * 1.1 * ds(y), 4.0)
            .ok_or_else(|| too_crowded(cfg, n_novel, n_distract))?;
        dist.push((spec, p));
    }

    // Scene objects in id order: manipulated by planned grasp order, untouched, distractors,
    // trays.
    let mut order: Vec<usize> = (0..n_novel).collect();
    order.shuffle(&mut rl);
    let rest_pose = |scene: &Scene, p: [f32; 2], rl: &mut ChaCha8Rng| ObjPose {
        pos: p,
        scale: scene.depth_scale(p[1]),
        angle: rl.random_range(-0.5..0.5),
        view: ViewKey {
            family: Family::Table,
            yaw: rl.random_range(0..Family::Table.yaws()),
        },
        lift: 0.0,
    };
    for (k, &i) in order.iter().enumerate() {
        let (role, name) = if k < n_manip {
            (Role::Manipulated, format!("object_{k}"))
        } else {
            (Role::Untouched, format!("untouched_{}", k - n_manip))
        };
        let pose = rest_pose(&scene, novel_pos[i], &mut rl);
        scene.add(k as u32, name, role, novel[i], pose);
    }
    for (k, (spec, p)) in dist.iter().enumerate() {
        let pose = rest_pose(&scene, *p, &mut rl);
        let id = scene.objects.len() as u32;
        let kind = match spec.kind {
            DesignKind::Mug => "mug",
            DesignKind::Box => "box",
            _ => "assembly",
        };
        scene.add(
            id,
            format!("distractor_{kind}_{k}"),
            Role::Distractor,
            *spec,
            pose,
        );
    }
    let mut tray_idx = Vec::new();
    for (k, p) in tray_pos.iter().enumerate() {
        let spec = random_spec(&mut rl, DesignKind::Tray);
        let pose = ObjPose {
            pos: *p,
            scale: scene.depth_scale(p[1]),
            angle: rl.random_range(-0.08..0.08),
            view: ViewKey {
                family: Family::Table,
                yaw: 0,
            },
            lift: 0.0,
        };
        let id = scene.objects.len() as u32;
        tray_idx.push(scene.add(id, format!("tray_{k}"), Role::Tray, spec, pose));
    }
    for i in n_manip..scene.objects.len() {
        scene.bake(i);
    }

    // Hands.
    // Hand length (wrist to middle fingertip) about 2.1 object radii.
    let l0 = scene.unit * 2.1;
    let center = [m + 0.5 * wf, m + 0.5 * hf];
    let mut rh = rng::rng(cfg.seed, "hands", 0);
    let rig = |side: Side, rh: &mut ChaCha8Rng| -> Rig {
        let s = if side == Side::Right { 1.0 } else { -1.0 };
        let (shoulder, edge) = if rh.random_bool(0.7) {
            (
                [
                    center[0] + s * wf * rh.random_range(0.2..0.34),
                    m + hf + 0.9 * l0,
                ],
                Edge::Bottom,
            )
        } else {
            let edge = if side == Side::Right {
                Edge::Right
            } else {
                Edge::Left
            };
            (
                [
                    center[0] + s * (0.5 * wf + 0.9 * l0),
                    m + hf * rh.random_range(0.62..0.85),
                ],
                edge,
            )
        };
        let d = [shoulder[0] - center[0], shoulder[1] - center[1]];
        let dl = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1.0);
        let rest = HandPose {
            wrist: [
                shoulder[0] + d[0] / dl * 0.4 * l0,
                shoulder[1] + d[1] / dl * 0.4 * l0,
            ],
            dir: (-d[1]).atan2(-d[0]),
            grip: 0.0,
            length: l0,
            lift: 0.4,
        };
        Rig {
            shoulder,
            edge,
            rest,
            length: l0,
        }
    };
    let rigs = [rig(Side::Left, &mut rh), rig(Side::Right, &mut rh)];
    let look = Appearance::random(&mut rh);
    let actors = Actors {
        look: [look, look],
        rigs,
    };

    // Episodes.
    let mut re = rng::rng(cfg.seed, "episodes", 0);
    let present_y = m + hf * 0.38;
    let present = |side: Side, two: bool, re: &mut ChaCha8Rng| -> [f32; 2] {
        let s = if side == Side::Right { 1.0 } else { -1.0 };
        let dx = if two {
            0.14 * s
        } else {
            re.random_range(-0.06..0.06)
        };
        [
            m + wf * (0.5 + dx),
            present_y + re.random_range(-0.04..0.04) * hf,
        ]
    };
    let table_view = |re: &mut ChaCha8Rng| ViewKey {
        family: Family::Table,
        yaw: re.random_range(0..Family::Table.yaws()),
    };
    let mut episodes = Vec::new();
    let tray_of = |side: Side, k: usize, first: usize| -> usize {
        match cfg.preset {
            Preset::Bimanual | Preset::Sequential => usize::from(side == Side::Right),
            _ => (k + first) % 2,
        }
    };
    let first_tray = re.random_range(0..2usize);
    let mut per_tray = [0usize; 2];
    let mut slot_of = Vec::new();
    for k in 0..n_manip {
        let side = match cfg.preset {
            Preset::Bimanual => {
                if k % 2 == 0 {
                    hands[0]
                } else {
                    hands[1]
                }
            }
            Preset::Sequential => hands[k % 2],
            _ => hands[0],
        };
        let t = if n_trays > 0 {
            tray_of(side, k, first_tray)
        } else {
            0
        };
        slot_of.push((side, t, per_tray[t]));
        per_tray[t] += 1;
    }
    // Free spots for freeform: away from every rest position.
    for (k, &(side, t, slot)) in slot_of.iter().enumerate() {
        let (start, two) = match cfg.preset {
            Preset::Bimanual => (
                lead + (k / 2) * ep_len + if k % 2 == 0 { 0 } else { stagger },
                k / 2 * 2 + 1 < n_manip,
            ),
            _ => (lead + k * ep_len, false),
        };
        let len = ep_len - stagger;
        let dest = if n_trays == 0 {
            let region = [
                m + 0.1 * wf,
                top + (bottom - top) * 0.3,
                m + 0.9 * wf,
                m + 0.85 * hf,
            ];
            let d = layout
                .place(&mut rl, region, |y| unit * 1.05 * ds(y), 4.0)
                .ok_or_else(|| too_crowded(cfg, n_novel, n_distract))?;
            // The spot this object leaves is free for the ones moved after it.
            layout.release(novel_pos[order[k]]);
            d
        } else {
            let tp = scene.objects[tray_idx[t]].rest;
            let n_in = per_tray[t].max(1);
            let cols = n_in.min(2);
            let rows = n_in.div_ceil(2);
            let (cx, cy) = (slot % 2, slot / 2);
            let tr = scene.unit * 2.0 * tp.scale;
            let dx = if cols == 1 {
                0.0
            } else {
                (cx as f32 - 0.5) * 0.85 * tr
            };
            let dy = if rows == 1 {
                0.0
            } else {
                (cy as f32 - (rows as f32 - 1.0) / 2.0) * 0.42 * tr
            };
            [
                tp.pos[0] + dx + re.random_range(-3.0..3.0),
                tp.pos[1] + dy + re.random_range(-2.0..2.0),
            ]
        };
        episodes.push(Episode {
            obj: k,
            side,
            start,
            len,
            present: present(side, two, &mut re),
            present_scale: re.random_range(1.4..1.6),
            dest,
            dest_view: table_view(&mut re),
            turn: if re.random_bool(0.5) { 1.0 } else { -1.0 },
        });
    }
    let timeline = script::build(&scene, &rigs, &episodes, frames, cfg.fps);

    let mut rf = rng::rng(cfg.seed, "effects", 0);
    let effects = if cfg.effects {
        Effects::random(&mut rf)
    } else {
        Effects::none()
    };
    let jitter = if cfg.effects {
        rf.random_range(1.0..3.0f32)
    } else {
        0.0
    };
    let js: u32 = rf.random();
    let cams = (0..frames)
        .map(|t| {
            let x = t as f32 * 0.3;
            let j = |k: f32| (super::noise::value(x, k, js) - 0.5) * 2.0 * jitter;
            [(m + j(0.5)).round(), (m + j(7.5)).round()]
        })
        .collect();
    let clip = Clip::new(
        scene,
        timeline,
        Some(actors),
        effects,
        cams,
        cfg.fps,
        cfg.seed,
        cfg.preset.name().to_string(),
        SceneKind::Demonstration,
        None,
        rng::sub_seed(cfg.seed, "noise", 0),
    );
    let (_, grasp_order) = clip.grasps();
    let expected: Vec<u32> = (0..n_manip as u32).collect();
    ensure!(
        grasp_order == expected,
        "internal error: scripted grasp order {grasp_order:?} differs from the planned ids {expected:?}"
    );
    Ok(clip)
}

fn two_distinct(r: &mut ChaCha8Rng, n: usize) -> (usize, usize) {
    let a = r.random_range(0..n);
    let b = (a + r.random_range(1..n)) % n;
    (a, b)
}

fn too_crowded(cfg: &DemoConfig, novel: usize, distract: usize) -> anyhow::Error {
    anyhow::anyhow!(
        "cannot place {novel} objects and {distract} distractors without overlap in {}x{}: \
         lower --objects or use a larger --width/--height",
        cfg.width,
        cfg.height
    )
}
