//! Oracle seeds and tracks from synthetic ground truth, corrupted the way real stages fail.
//!
//! For measuring consolidation (and later the detector) on synthetic videos without the
//! uncertainty of the real seeder and tracker. Never shown as real accuracy: the producer string
//! says `oracle`, and reports label it.
//!
//! Seeds fail like an in-hand segmenter: grasps missed in some frames, masks that include the
//! fingers or cover only part of the object, duplicate seeds, and false seeds on the hand itself.
//! Tracks fail like a mask tracker: per-frame jitter, slow drift, lost frames, lost while the
//! object is hidden, and jumps to a neighbouring object for a while.

use anyhow::{Context, Result, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::seed::{Seed, SeedSet};
use super::track::{Direction, HandBox, SeedRef, Track, TrackPoint, TrackSet, VideoRef};
use crate::primitives::{BBox, Mask, Side};
use crate::synth::GroundTruth;
use crate::synth::gt::{HeldBy, Role};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OracleConfig {
    pub seed: u64,
    /// Share of held-object frames the seeder misses.
    pub miss_rate: f64,
    /// Share of seeds whose mask also covers the fingers on the object.
    pub finger_rate: f64,
    /// Share of seeds covering only part of the object (a half cut away).
    pub partial_rate: f64,
    /// Share of seeds reported twice (a second, slightly different mask).
    pub duplicate_rate: f64,
    /// Per frame with a hand in view: chance of a false seed on the hand itself.
    pub hand_false_positive_rate: f64,
    /// Objects less visible than this are not seeded (hidden by the grasp).
    pub min_seed_visible: f32,
    /// Per-frame box jitter (pixels, standard deviation).
    pub jitter_px: f32,
    /// Drift: a random walk of the mask offset with this step (pixels), decaying by 0.9.
    pub drift_px: f32,
    /// Per-frame chance that the tracker reports nothing.
    pub lost_rate: f64,
    /// The tracker loses the object while less than this share of it is visible.
    pub lost_below_visible: f32,
    /// Per-frame chance of jumping to the nearest other object.
    pub jump_rate: f64,
    /// Length of a jump in frames (inclusive range).
    pub jump_frames: (u32, u32),
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            miss_rate: 0.2,
            finger_rate: 0.3,
            partial_rate: 0.15,
            duplicate_rate: 0.1,
            hand_false_positive_rate: 0.05,
            min_seed_visible: 0.2,
            jitter_px: 2.0,
            drift_px: 1.5,
            lost_rate: 0.05,
            lost_below_visible: 0.1,
            jump_rate: 0.01,
            jump_frames: (5, 20),
        }
    }
}

/// What an oracle seed really is (kept beside the seeds; a real seeder has no such thing).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeedTruth {
    Object(u32),
    Hand(Side),
}

/// Decoded ground truth: per frame, per object, the visible mask (and the hands').
struct GtMasks {
    objects: Vec<Vec<Option<Mask>>>,
    hands: Vec<Vec<(Side, Mask)>>,
    visible: Vec<Vec<f32>>,
    trackable: Vec<bool>,
}

fn decode(gt: &GroundTruth) -> Result<GtMasks> {
    let frames: Vec<_> = gt
        .frames
        .par_iter()
        .map(|f| -> Result<_> {
            let objects = f
                .objects
                .iter()
                .map(|o| {
                    Ok(if o.area == 0 {
                        None
                    } else {
                        Some(Mask::from_coco(&o.mask).with_context(|| {
                            format!("ground truth frame {} object {}", f.index, o.id)
                        })?)
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let hands = f
                .hands
                .iter()
                .map(|h| Ok((h.side, Mask::from_coco(&h.mask)?)))
                .collect::<Result<Vec<_>>>()?;
            let visible = f.objects.iter().map(|o| o.visible_fraction).collect();
            Ok((objects, hands, visible))
        })
        .collect::<Result<_>>()?;
    let mut out = GtMasks {
        objects: Vec::new(),
        hands: Vec::new(),
        visible: Vec::new(),
        trackable: gt.objects.iter().map(|o| o.role != Role::Tray).collect(),
    };
    for (o, h, v) in frames {
        out.objects.push(o);
        out.hands.push(h);
        out.visible.push(v);
    }
    Ok(out)
}

fn video_ref(gt: &GroundTruth) -> VideoRef {
    VideoRef {
        num_frames: gt.frame_count as u32,
        width: gt.width,
        height: gt.height,
        fps: gt.fps,
        sha256: Some(gt.video.sha256.clone()),
        path: Some(gt.video.path.clone()),
    }
}

/// The oracle seeder on a synthetic video: its `gt.json` (checked to describe `video`, whose
/// SHA-256 the caller has computed), corrupted with `seed`; both inputs recorded in the set.
pub fn oracle_seeds_for_video(
    video: &std::path::Path,
    video_sha256: &str,
    gt_path: &std::path::Path,
    seed: u64,
) -> Result<SeedSet> {
    let gt = GroundTruth::load(gt_path).with_context(|| {
        format!(
            "the oracle seeder needs the synthetic ground truth ({}; give --gt)",
            gt_path.display()
        )
    })?;
    ensure!(
        video_sha256 == gt.video.sha256,
        "{} is not the video of {} (SHA-256 {video_sha256}, the ground truth records {})",
        video.display(),
        gt_path.display(),
        gt.video.sha256
    );
    let (mut set, _) = oracle_seeds(
        &gt,
        &OracleConfig {
            seed,
            ..OracleConfig::default()
        },
    )?;
    set.video.path = Some(video.display().to_string());
    set.inputs.insert(
        format!("gt:{}", gt_path.display()),
        crate::util::sha256_file(gt_path)?,
    );
    Ok(set)
}

/// Step 1 as an imperfect in-hand segmenter would do it, from the ground truth.
pub fn oracle_seeds(gt: &GroundTruth, cfg: &OracleConfig) -> Result<(SeedSet, Vec<SeedTruth>)> {
    let masks = decode(gt)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    let mut seeds = Vec::new();
    let mut truth = Vec::new();
    for f in &gt.frames {
        let t = f.index;
        for o in &f.objects {
            let side = match o.held_by {
                HeldBy::None => continue,
                HeldBy::Left => Side::Left,
                HeldBy::Right => Side::Right,
            };
            let Some(mask) = &masks.objects[t][o.id as usize] else {
                continue;
            };
            if o.visible_fraction < cfg.min_seed_visible || rng.random_bool(cfg.miss_rate) {
                continue;
            }
            let copies = if rng.random_bool(cfg.duplicate_rate) {
                2
            } else {
                1
            };
            for _ in 0..copies {
                let hand = masks.hands[t]
                    .iter()
                    .find(|(s, _)| *s == side)
                    .map(|(_, m)| m);
                let m = corrupt_seed_mask(mask, hand, cfg, &mut rng)?;
                if let Some(bbox) = m.bbox() {
                    seeds.push(Seed {
                        frame: t as u32,
                        hand: Some(side),
                        score: rng.random_range(0.6..1.0),
                        bbox,
                        mask: Some(m.to_coco()),
                    });
                    truth.push(SeedTruth::Object(o.id));
                }
            }
        }
        for (side, hm) in &masks.hands[t] {
            if hm.area() > 0 && rng.random_bool(cfg.hand_false_positive_rate) {
                let bbox = hm.bbox().context("hand mask without box")?;
                seeds.push(Seed {
                    frame: t as u32,
                    hand: Some(*side),
                    score: rng.random_range(0.3..0.8),
                    bbox,
                    mask: Some(hm.to_coco()),
                });
                truth.push(SeedTruth::Hand(*side));
            }
        }
    }
    let mut set = SeedSet::new(
        video_ref(gt),
        "oracle (synthetic ground truth, corrupted)",
        seeds,
    );
    // The hands a hand detector would report: every visible palm-and-fingers box, jittered.
    let jitter = Normal::new(0.0f32, cfg.jitter_px.max(1e-6)).context("jitter")?;
    for f in &gt.frames {
        for h in &f.hands {
            if let Some(b) = h.bbox {
                let mut j = || jitter.sample(&mut rng);
                set.hands.push(HandBox {
                    frame: f.index as u32,
                    side: Some(h.side),
                    bbox: BBox::new(b.x0 + j(), b.y0 + j(), b.x1 + j(), b.y1 + j()),
                });
            }
        }
    }
    set.validate()?;
    Ok((set, truth))
}

fn corrupt_seed_mask(
    mask: &Mask,
    hand: Option<&Mask>,
    cfg: &OracleConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Mask> {
    let mut m = mask.clone();
    if let Some(h) = hand
        && rng.random_bool(cfg.finger_rate)
        && let Some(b) = mask.bbox()
    {
        // The fingers over the object: hand pixels inside the object's box.
        let near = Mask::from_box(m.width(), m.height(), &b.expand(4.0));
        m = m.or(&h.and(&near)?)?;
    }
    if rng.random_bool(cfg.partial_rate)
        && let Some(b) = m.bbox()
    {
        // Cut away one side, keeping 50–80 % of the box.
        let keep = rng.random_range(0.5..0.8f32);
        let cut = match rng.random_range(0..4) {
            0 => BBox::new(b.x0, b.y0, b.x0 + keep * b.width(), b.y1),
            1 => BBox::new(b.x1 - keep * b.width(), b.y0, b.x1, b.y1),
            2 => BBox::new(b.x0, b.y0, b.x1, b.y0 + keep * b.height()),
            _ => BBox::new(b.x0, b.y1 - keep * b.height(), b.x1, b.y1),
        };
        m = m.and(&Mask::from_box(m.width(), m.height(), &cut))?;
    }
    Ok(m)
}

/// Step 2 as an imperfect mask tracker would do it: every seed tracked forwards and backwards
/// through the whole video, following the ground truth of what it was seeded on.
pub fn oracle_tracks(
    gt: &GroundTruth,
    seeds: &SeedSet,
    truth: &[SeedTruth],
    cfg: &OracleConfig,
) -> Result<TrackSet> {
    ensure!(
        seeds.seeds.len() == truth.len(),
        "{} seeds but {} truths",
        seeds.seeds.len(),
        truth.len()
    );
    let masks = decode(gt)?;
    let jobs: Vec<(usize, Direction)> = (0..seeds.seeds.len())
        .flat_map(|i| [(i, Direction::Forward), (i, Direction::Backward)])
        .collect();
    let tracks: Vec<Track> = jobs
        .par_iter()
        .map(|&(i, dir)| {
            let mut rng = ChaCha8Rng::seed_from_u64(
                cfg.seed
                    .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                    .wrapping_add((2 * i + (dir == Direction::Backward) as usize) as u64),
            );
            track_one(gt, &masks, &seeds.seeds[i], truth[i], dir, cfg, &mut rng).map(|points| {
                Track {
                    id: (2 * i + (dir == Direction::Backward) as usize) as u32,
                    seed: SeedRef {
                        frame: seeds.seeds[i].frame,
                        index: i as u32,
                        hand: seeds.seeds[i].hand,
                        score: seeds.seeds[i].score,
                    },
                    direction: dir,
                    points,
                }
            })
        })
        .collect::<Result<_>>()?;
    let mut set = TrackSet::new(
        video_ref(gt),
        "oracle (synthetic ground truth, corrupted)",
        tracks,
    );
    set.hands = seeds.hands.clone();
    set.validate()?;
    Ok(set)
}

#[allow(clippy::too_many_arguments)]
fn track_one(
    gt: &GroundTruth,
    masks: &GtMasks,
    seed: &Seed,
    truth: SeedTruth,
    dir: Direction,
    cfg: &OracleConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<TrackPoint>> {
    let n = gt.frame_count as i64;
    let s = seed.frame as i64;
    let step: i64 = if dir == Direction::Forward { 1 } else { -1 };
    let jitter = Normal::new(0.0f32, cfg.jitter_px.max(1e-6)).context("jitter")?;
    let drift = Normal::new(0.0f32, cfg.drift_px.max(1e-6)).context("drift")?;
    let mut points = Vec::new();
    // The seed frame itself: the seed mask.
    if let Some(m) = &seed.mask {
        points.push(TrackPoint {
            frame: seed.frame,
            bbox: seed.bbox,
            mask: Some(m.clone()),
            confidence: seed.score,
        });
    }
    let (mut ox, mut oy) = (0.0f32, 0.0f32);
    let mut jump: Option<(u32, i64)> = None; // (object, frames left)
    let mut t = s + step;
    while (0..n).contains(&t) {
        let f = t as usize;
        t += step;
        ox = 0.9 * ox + drift.sample(rng);
        oy = 0.9 * oy + drift.sample(rng);
        // Which GT region the tracker is on now.
        if let Some((_, left)) = &mut jump {
            *left -= 1;
            if *left <= 0 {
                jump = None;
            }
        }
        if jump.is_none() && rng.random_bool(cfg.jump_rate) {
            let here = current_box(masks, truth, f);
            if let Some(other) = here.and_then(|b| nearest_other(masks, truth, f, &b)) {
                let len = rng.random_range(cfg.jump_frames.0..=cfg.jump_frames.1) as i64;
                jump = Some((other, len));
            }
        }
        let target: Option<&Mask> = match (jump, truth) {
            (Some((o, _)), _) => masks.objects[f][o as usize].as_ref(),
            (None, SeedTruth::Object(o)) => {
                if masks.visible[f][o as usize] < cfg.lost_below_visible {
                    None
                } else {
                    masks.objects[f][o as usize].as_ref()
                }
            }
            (None, SeedTruth::Hand(side)) => masks.hands[f]
                .iter()
                .find(|(sd, _)| *sd == side)
                .map(|(_, m)| m),
        };
        let Some(target) = target else { continue };
        if rng.random_bool(cfg.lost_rate) {
            continue;
        }
        let dx = (ox + jitter.sample(rng)).round() as i32;
        let dy = (oy + jitter.sample(rng)).round() as i32;
        let m = target.translate(dx, dy);
        if let Some(p) = TrackPoint::from_mask(f as u32, &m, rng.random_range(0.5..1.0)) {
            points.push(p);
        }
    }
    points.sort_by_key(|p| p.frame);
    Ok(points)
}

fn current_box(masks: &GtMasks, truth: SeedTruth, f: usize) -> Option<BBox> {
    match truth {
        SeedTruth::Object(o) => masks.objects[f][o as usize].as_ref()?.bbox(),
        SeedTruth::Hand(side) => masks.hands[f].iter().find(|(s, _)| *s == side)?.1.bbox(),
    }
}

/// The visible object whose box centre is nearest, within twice the current box's size.
fn nearest_other(masks: &GtMasks, truth: SeedTruth, f: usize, b: &BBox) -> Option<u32> {
    let (cx, cy) = b.center();
    let reach = 2.0 * b.width().max(b.height());
    masks.objects[f]
        .iter()
        .enumerate()
        .filter(|(o, m)| {
            m.is_some() && masks.trackable[*o] && truth != SeedTruth::Object(*o as u32)
        })
        .filter_map(|(o, m)| {
            let (x, y) = m.as_ref()?.bbox()?.center();
            let d = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            (d < reach).then_some((o as u32, d))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(o, _)| o)
}

/// Ground-truth boxes for [`super::metrics::evaluate`]: every object with visible pixels in
/// every frame; trays are not objects.
pub fn gt_boxes(gt: &GroundTruth) -> Vec<super::metrics::GtBox> {
    let roles: Vec<Role> = gt.objects.iter().map(|o| o.role).collect();
    gt.frames
        .iter()
        .flat_map(|f| {
            let roles = &roles;
            f.objects.iter().filter_map(move |o| {
                let role = roles[o.id as usize];
                (role != Role::Tray).then_some(())?;
                Some(super::metrics::GtBox {
                    frame: f.index as u32,
                    object: o.id,
                    bbox: o.bbox?,
                    visible_fraction: o.visible_fraction,
                    manipulated: role == Role::Manipulated,
                })
            })
        })
        .collect()
}
