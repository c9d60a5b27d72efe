//! Grasp geometry from MediaPipe's 21 hand landmarks, and the rules that accept or reject a
//! segmented grasp mask.
//!
//! Pure functions of landmarks, pixels and masks, so each decision can be tested on made-up
//! hands. Distances are in palm lengths (wrist → middle-finger MCP, in 3-D with MediaPipe's z),
//! which keeps every threshold independent of how large the hand appears.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::primitives::{BBox, Mask};

/// MediaPipe landmark indices.
pub mod lm {
    pub const WRIST: usize = 0;
    pub const THUMB_CMC: usize = 1;
    pub const THUMB_MCP: usize = 2;
    pub const THUMB_IP: usize = 3;
    pub const THUMB_TIP: usize = 4;
    pub const INDEX_MCP: usize = 5;
    pub const INDEX_PIP: usize = 6;
    pub const INDEX_DIP: usize = 7;
    pub const INDEX_TIP: usize = 8;
    pub const MIDDLE_MCP: usize = 9;
    pub const MIDDLE_PIP: usize = 10;
    pub const MIDDLE_TIP: usize = 12;
    pub const RING_MCP: usize = 13;
    pub const RING_TIP: usize = 16;
    pub const PINKY_MCP: usize = 17;
    pub const PINKY_TIP: usize = 20;
    /// MCP, PIP, DIP, tip of index, middle, ring, pinky.
    pub const FINGERS: [[usize; 4]; 4] = [
        [5, 6, 7, 8],
        [9, 10, 11, 12],
        [13, 14, 15, 16],
        [17, 18, 19, 20],
    ];
    /// Bones drawn as capsules for the hand region.
    pub const BONES: [(usize, usize); 15] = [
        (1, 2),
        (2, 3),
        (3, 4),
        (5, 6),
        (6, 7),
        (7, 8),
        (9, 10),
        (10, 11),
        (11, 12),
        (13, 14),
        (14, 15),
        (15, 16),
        (17, 18),
        (18, 19),
        (19, 20),
    ];
    /// The palm polygon (convex hull of these).
    pub const PALM: [usize; 7] = [0, 1, 2, 5, 9, 13, 17];
}

pub const NUM_LANDMARKS: usize = 21;

/// Thresholds of the grasp decision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GraspRules {
    /// Mean finger flexion (degrees, MCP + PIP + DIP) where curl starts to count, and where it
    /// counts fully.
    pub curl_from_deg: f32,
    pub curl_full_deg: f32,
    /// Thumb tip to index/middle finger gap (palm lengths) below which thumb and fingers oppose
    /// fully, and above which not at all.
    pub pinch_full: f32,
    pub pinch_none: f32,
    /// A pinch needs the index finger bent at least this much (degrees): a flat hand with the
    /// thumb alongside the index finger is not a pinch.
    pub pinch_min_index_deg: f32,
    /// Hands scoring at least this are grasp candidates (SAM is run for them).
    pub min_score: f32,
}

impl Default for GraspRules {
    fn default() -> Self {
        Self {
            curl_from_deg: 40.0,
            curl_full_deg: 130.0,
            pinch_full: 0.6,
            pinch_none: 1.0,
            pinch_min_index_deg: 25.0,
            min_score: 0.35,
        }
    }
}

/// What the landmarks say about a grasp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspGeometry {
    /// Palm length in pixels: the unit of every other distance.
    pub scale: f32,
    /// Flexion (degrees, MCP + PIP + DIP) of index, middle, ring, pinky.
    pub flexion: [f32; 4],
    /// Thumb tip to the nearest of index tip, index DIP, middle tip, in palm lengths.
    pub thumb_gap: f32,
    /// 0..1: fingers closed around something.
    pub curl: f32,
    /// 0..1: thumb opposing the index/middle finger.
    pub pinch: f32,
    /// max(curl, pinch): how much the hand looks like it holds something.
    pub score: f32,
    /// Where a held object would be: between thumb and fingertips (image pixels).
    pub grip: [f32; 2],
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    norm(sub(a, b))
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Bending angle (degrees) at `j` between the bones `p → j` and `j → n`; 0 = straight.
fn bend(p: [f32; 3], j: [f32; 3], n: [f32; 3]) -> f32 {
    let (u, v) = (sub(j, p), sub(n, j));
    let d = norm(u) * norm(v);
    if d <= f32::EPSILON {
        return 0.0;
    }
    let c = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / d;
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// 0 below `a`, 1 above `b`, smooth in between.
fn smoothstep(x: f32, a: f32, b: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn xy(p: [f32; 3]) -> [f32; 2] {
    [p[0], p[1]]
}

fn mean2(points: &[[f32; 2]]) -> [f32; 2] {
    let n = points.len().max(1) as f32;
    let s = points
        .iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
    [s[0] / n, s[1] / n]
}

/// The grasp geometry of one hand; `None` unless there are 21 finite landmarks spanning a
/// palm of at least 2 pixels.
pub fn analyze(landmarks: &[[f32; 3]], rules: &GraspRules) -> Option<GraspGeometry> {
    if landmarks.len() != NUM_LANDMARKS || landmarks.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    let l = |i: usize| landmarks[i];
    let scale = dist(l(lm::WRIST), l(lm::MIDDLE_MCP));
    if scale < 2.0 {
        return None;
    }
    let mut flexion = [0f32; 4];
    for (k, f) in lm::FINGERS.iter().enumerate() {
        flexion[k] = bend(l(lm::WRIST), l(f[0]), l(f[1]))
            + bend(l(f[0]), l(f[1]), l(f[2]))
            + bend(l(f[1]), l(f[2]), l(f[3]));
    }
    let mean_flex = flexion.iter().sum::<f32>() / 4.0;
    let curl = smoothstep(mean_flex, rules.curl_from_deg, rules.curl_full_deg);
    let thumb = l(lm::THUMB_TIP);
    let thumb_gap = [lm::INDEX_TIP, lm::INDEX_DIP, lm::MIDDLE_TIP]
        .iter()
        .map(|&i| dist(thumb, l(i)))
        .fold(f32::INFINITY, f32::min)
        / scale;
    let opposed = 1.0 - smoothstep(thumb_gap, rules.pinch_full, rules.pinch_none);
    let index_bent = smoothstep(
        flexion[0],
        0.5 * rules.pinch_min_index_deg,
        rules.pinch_min_index_deg,
    );
    let pinch = opposed * index_bent;
    let score = curl.max(pinch);
    // Pinch: the object is between thumb and index tips. Power grasp: among the closed
    // fingertips and the thumb. Blend by which dominates.
    let pinch_pt = mean2(&[xy(thumb), xy(l(lm::INDEX_TIP))]);
    let power_pt = mean2(&[
        xy(thumb),
        xy(l(lm::INDEX_TIP)),
        xy(l(lm::MIDDLE_TIP)),
        xy(l(lm::RING_TIP)),
        xy(l(lm::INDEX_PIP)),
        xy(l(lm::MIDDLE_PIP)),
    ]);
    let w = if pinch + curl > 0.0 {
        pinch / (pinch + curl)
    } else {
        0.5
    };
    let grip = [
        w * pinch_pt[0] + (1.0 - w) * power_pt[0],
        w * pinch_pt[1] + (1.0 - w) * power_pt[1],
    ];
    Some(GraspGeometry {
        scale,
        flexion,
        thumb_gap,
        curl,
        pinch,
        score,
        grip,
    })
}

/// Palm and finger widths in palm lengths (adult hands: a finger is ~⅕ of the palm length wide).
const FINGER_RADIUS: f32 = 0.11;
const THUMB_RADIUS: f32 = 0.13;

/// Pixels of the hand (palm polygon and finger capsules) as drawn from the landmarks, optionally
/// grown by `grow` palm lengths. Approximate by nature: used to tell a hand-shaped mask from an
/// object, and to keep prompts off the fingers.
pub fn hand_region(landmarks: &[[f32; 3]], scale: f32, w: u32, h: u32, grow: f32) -> Mask {
    let mut m = Mask::new(w, h);
    if landmarks.len() != NUM_LANDMARKS || w == 0 || h == 0 {
        return m;
    }
    let p: Vec<[f32; 2]> = landmarks.iter().map(|l| xy(*l)).collect();
    let hull = convex_hull(&lm::PALM.iter().map(|&i| p[i]).collect::<Vec<_>>());
    let pad = (THUMB_RADIUS + grow) * scale + 1.0;
    let bb = p
        .iter()
        .fold(BBox::new(f32::MAX, f32::MAX, f32::MIN, f32::MIN), |b, q| {
            BBox::new(
                b.x0.min(q[0]),
                b.y0.min(q[1]),
                b.x1.max(q[0]),
                b.y1.max(q[1]),
            )
        });
    let bb = bb.expand(pad).clamp(w as f32, h as f32);
    if bb.is_empty() {
        return m;
    }
    let bones: Vec<([f32; 2], [f32; 2], f32)> = lm::BONES
        .iter()
        .map(|&(a, b)| {
            let r = if a <= lm::THUMB_TIP {
                THUMB_RADIUS
            } else {
                FINGER_RADIUS
            };
            (p[a], p[b], (r + grow) * scale)
        })
        .collect();
    let grow_px = grow * scale;
    for y in bb.y0 as u32..(bb.y1.ceil() as u32).min(h) {
        for x in bb.x0 as u32..(bb.x1.ceil() as u32).min(w) {
            let q = [x as f32 + 0.5, y as f32 + 0.5];
            let inside = polygon_distance(&hull, q) <= grow_px
                || bones
                    .iter()
                    .any(|(a, b, r)| segment_distance(*a, *b, q) <= *r);
            if inside {
                m.set(x, y, true);
            }
        }
    }
    m
}

fn segment_distance(a: [f32; 2], b: [f32; 2], q: [f32; 2]) -> f32 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist2(q, [a[0] + t * dx, a[1] + t * dy])
}

/// Andrew's monotone chain; counter-clockwise in a y-up frame.
fn convex_hull(points: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let mut pts: Vec<[f32; 2]> = points.to_vec();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f32; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f32; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// 0 inside the convex polygon, else the distance to its boundary.
fn polygon_distance(hull: &[[f32; 2]], q: [f32; 2]) -> f32 {
    match hull.len() {
        0 => f32::INFINITY,
        1 => dist2(hull[0], q),
        n => {
            let mut inside = n >= 3;
            let mut best = f32::INFINITY;
            for i in 0..n {
                let (a, b) = (hull[i], hull[(i + 1) % n]);
                let c = (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]);
                if c < 0.0 {
                    inside = false;
                }
                best = best.min(segment_distance(a, b, q));
            }
            if inside { 0.0 } else { best }
        }
    }
}

/// Median colour of the hand's skin: small patches on the palm and the proximal phalanges that
/// fall inside the image. `None` when none does.
pub fn skin_colour(img: &RgbImage, landmarks: &[[f32; 3]]) -> Option<[f32; 3]> {
    if landmarks.len() != NUM_LANDMARKS {
        return None;
    }
    let p = |i: usize| xy(landmarks[i]);
    let mid = |a: usize, b: usize| mean2(&[p(a), p(b)]);
    let palm = mean2(&[p(0), p(5), p(9), p(13), p(17)]);
    let spots = [
        palm,
        mid(0, 9),
        mid(0, 5),
        mid(0, 17),
        mid(5, 6),
        mid(9, 10),
        mid(13, 14),
        mid(2, 3),
    ];
    let mut samples: Vec<[f32; 3]> = spots
        .iter()
        .filter_map(|s| patch_mean(img, *s, 1))
        .collect();
    if samples.is_empty() {
        return None;
    }
    let mut out = [0f32; 3];
    for (c, o) in out.iter_mut().enumerate() {
        samples.sort_by(|a, b| a[c].total_cmp(&b[c]));
        *o = samples[samples.len() / 2][c];
    }
    Some(out)
}

/// Mean colour of the `(2r+1)²` patch around `p`, `None` when `p` is outside the image.
pub fn patch_mean(img: &RgbImage, p: [f32; 2], r: i64) -> Option<[f32; 3]> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (cx, cy) = (p[0].floor() as i64, p[1].floor() as i64);
    if !(0..w).contains(&cx) || !(0..h).contains(&cy) {
        return None;
    }
    let mut s = [0f32; 3];
    let mut n = 0.0;
    for y in (cy - r).max(0)..=(cy + r).min(h - 1) {
        for x in (cx - r).max(0)..=(cx + r).min(w - 1) {
            let px = img.get_pixel(x as u32, y as u32).0;
            for c in 0..3 {
                s[c] += px[c] as f32;
            }
            n += 1.0;
        }
    }
    Some(s.map(|v| v / n))
}

/// Euclidean RGB distance scaled to 0..1.
pub fn colour_distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f32>().sqrt();
    d / (255.0 * 3f32.sqrt())
}

/// A positive prompt candidate: where the held object should show between the fingers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GripPoint {
    pub xy: [f32; 2],
    /// Colour distance from the hand's skin (0..1); larger = more likely the object.
    pub contrast: f32,
}

/// Positive prompts for the held object: points around the grip (between thumb and fingers,
/// beyond the fingertips, in the thumb–index web), those on the hand dropped, ranked by how
/// unlike the skin they look, at most `n`, at least a third of a palm length apart.
pub fn grip_points(
    img: &RgbImage,
    landmarks: &[[f32; 3]],
    g: &GraspGeometry,
    hand: &Mask,
    n: usize,
) -> Vec<GripPoint> {
    if landmarks.len() != NUM_LANDMARKS {
        return Vec::new();
    }
    let p = |i: usize| xy(landmarks[i]);
    let s = g.scale;
    let wrist = p(lm::WRIST);
    let mcp = p(lm::MIDDLE_MCP);
    let len = dist2(wrist, mcp).max(1e-3);
    let u = [(mcp[0] - wrist[0]) / len, (mcp[1] - wrist[1]) / len];
    let tips = mean2(&[p(lm::INDEX_TIP), p(lm::MIDDLE_TIP)]);
    let web = mean2(&[p(lm::INDEX_MCP), p(lm::THUMB_TIP)]);
    let mut cands = vec![
        g.grip,
        mean2(&[p(lm::THUMB_TIP), p(lm::INDEX_TIP)]),
        mean2(&[p(lm::THUMB_TIP), p(lm::MIDDLE_TIP)]),
        mean2(&[
            p(lm::THUMB_TIP),
            p(lm::INDEX_TIP),
            p(lm::MIDDLE_TIP),
            p(lm::RING_TIP),
        ]),
        [tips[0] + 0.35 * s * u[0], tips[1] + 0.35 * s * u[1]],
        [tips[0] + 0.7 * s * u[0], tips[1] + 0.7 * s * u[1]],
        web,
        mean2(&[web, p(lm::THUMB_IP)]),
    ];
    // Around the grip centre too, when the centre itself is under a finger.
    for k in 0..8 {
        let a = k as f32 * std::f32::consts::FRAC_PI_4;
        cands.push([
            g.grip[0] + 0.45 * s * a.cos(),
            g.grip[1] + 0.45 * s * a.sin(),
        ]);
    }
    let skin = skin_colour(img, landmarks);
    let (w, h) = (img.width() as f32, img.height() as f32);
    let mut scored: Vec<GripPoint> = cands
        .into_iter()
        .filter(|q| q[0] >= 0.0 && q[1] >= 0.0 && q[0] < w && q[1] < h)
        .filter(|q| !hand.get(q[0] as u32, q[1] as u32))
        .filter_map(|q| {
            let c = patch_mean(img, q, 2)?;
            Some(GripPoint {
                xy: q,
                contrast: skin.map_or(0.5, |sk| colour_distance(c, sk)),
            })
        })
        .collect();
    scored.sort_by(|a, b| b.contrast.total_cmp(&a.contrast));
    let mut out: Vec<GripPoint> = Vec::new();
    for c in scored {
        if out.len() >= n {
            break;
        }
        if out.iter().all(|o| dist2(o.xy, c.xy) >= s / 3.0) {
            out.push(c);
        }
    }
    out
}

/// Negative prompts on the hand: wrist, palm centre, index and pinky knuckles — the parts that
/// are never on the object. Fingers are left out: they lie on the object's outline.
pub fn hand_negatives(landmarks: &[[f32; 3]], w: u32, h: u32) -> Vec<[f32; 2]> {
    if landmarks.len() != NUM_LANDMARKS {
        return Vec::new();
    }
    let p = |i: usize| xy(landmarks[i]);
    let palm = mean2(&[p(0), p(5), p(9), p(13), p(17)]);
    [p(lm::WRIST), palm, p(lm::INDEX_MCP), p(lm::PINKY_MCP)]
        .into_iter()
        .filter(|q| q[0] >= 0.0 && q[1] >= 0.0 && q[0] < w as f32 && q[1] < h as f32)
        .collect()
}

/// Where a held object touches the hand: thumb tip and IP, and every finger's PIP, DIP and tip
/// (a power grasp seen from the back folds the tips under; the knuckles then touch the object).
pub fn contact_points(landmarks: &[[f32; 3]]) -> Vec<[f32; 2]> {
    if landmarks.len() != NUM_LANDMARKS {
        return Vec::new();
    }
    let mut idx = vec![lm::THUMB_TIP, lm::THUMB_IP];
    for f in lm::FINGERS {
        idx.extend_from_slice(&f[1..]);
    }
    idx.iter().map(|&i| xy(landmarks[i])).collect()
}

/// Thresholds of the mask rules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MaskRules {
    /// Smaller masks are noise: pixels, and palm lengths squared.
    pub min_area_px: u64,
    pub min_area_palms: f32,
    /// Larger masks are background (table, wall, body): palm lengths squared, and share of the
    /// SAM input region.
    pub max_area_palms: f32,
    pub max_region_frac: f32,
    /// A mask with more than this share of its pixels on the hand region is the hand.
    pub max_on_hand: f32,
    /// A mask covering more than this share of the hand region took the hand with the object.
    pub max_hand_covered: f32,
    /// Masks the decoder itself doubts.
    pub min_predicted_iou: f32,
    /// A held object comes within this many palm lengths of a fingertip.
    pub grip_reach: f32,
    /// A mask running along more than this share of the SAM input's inner border (the border
    /// that is not the frame's edge) is background spilling past the crop.
    pub max_border_frac: f32,
}

impl Default for MaskRules {
    fn default() -> Self {
        Self {
            min_area_px: 64,
            min_area_palms: 0.05,
            max_area_palms: 30.0,
            max_region_frac: 0.35,
            max_on_hand: 0.5,
            max_hand_covered: 0.6,
            min_predicted_iou: 0.6,
            grip_reach: 0.35,
            max_border_frac: 0.25,
        }
    }
}

/// Why a mask was not kept as a seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum Rejection {
    #[error("mask is empty")]
    Empty,
    #[error("mask of {area} px is too small")]
    TooSmall { area: u64 },
    #[error("{:.0} % of the mask is on the hand", 100.0 * on_hand)]
    MostlyHand { on_hand: f32 },
    #[error("mask covers {:.0} % of the hand", 100.0 * covered)]
    CoversHand { covered: f32 },
    #[error("mask of {area} px ({palms:.1} palm²) is background-sized")]
    TooLarge { area: u64, palms: f32 },
    #[error("decoder's predicted IoU {iou:.2} is too low")]
    LowPredictedIou { iou: f32 },
    #[error("mask is {distance:.2} palm lengths from the fingertips")]
    NotAtGrip { distance: f32 },
    #[error("{:.0} % of the SAM input's inner border is in the mask", 100.0 * frac)]
    AlongBorder { frac: f32 },
}

impl Rejection {
    /// A stable short name for counting.
    pub fn name(&self) -> &'static str {
        match self {
            Rejection::Empty => "empty",
            Rejection::TooSmall { .. } => "too_small",
            Rejection::MostlyHand { .. } => "mostly_hand",
            Rejection::CoversHand { .. } => "covers_hand",
            Rejection::TooLarge { .. } => "too_large",
            Rejection::LowPredictedIou { .. } => "low_predicted_iou",
            Rejection::NotAtGrip { .. } => "not_at_grip",
            Rejection::AlongBorder { .. } => "along_border",
        }
    }
}

/// Everything the rules need to know about the hand and where SAM looked.
pub struct GripContext<'a> {
    /// [`hand_region`] at the frame size.
    pub hand: &'a Mask,
    /// Palm length in pixels.
    pub scale: f32,
    /// [`contact_points`].
    pub contacts: &'a [[f32; 2]],
    /// The region of the frame SAM saw (the crop, or the whole frame).
    pub region: BBox,
}

/// Measurements of an accepted mask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskStats {
    pub area: u64,
    pub on_hand: f32,
    pub hand_covered: f32,
    /// Nearest contact point to the mask, palm lengths.
    pub grip_distance: f32,
    pub border_frac: f32,
}

/// Accept or reject a grasp mask (frame-sized, like `ctx.hand`).
pub fn judge(
    mask: &Mask,
    ctx: &GripContext,
    predicted_iou: f32,
    rules: &MaskRules,
) -> Result<MaskStats, Rejection> {
    let area = mask.area();
    if area == 0 {
        return Err(Rejection::Empty);
    }
    let s2 = ctx.scale * ctx.scale;
    if area < rules.min_area_px || (area as f32) < rules.min_area_palms * s2 {
        return Err(Rejection::TooSmall { area });
    }
    let palms = area as f32 / s2.max(1.0);
    if palms > rules.max_area_palms || area as f32 > rules.max_region_frac * ctx.region.area() {
        return Err(Rejection::TooLarge { area, palms });
    }
    let on = mask.intersection_area(ctx.hand).unwrap_or(0);
    let on_hand = on as f32 / area as f32;
    if on_hand > rules.max_on_hand {
        return Err(Rejection::MostlyHand { on_hand });
    }
    let hand_area = ctx.hand.area();
    let hand_covered = if hand_area > 0 {
        on as f32 / hand_area as f32
    } else {
        0.0
    };
    if hand_covered > rules.max_hand_covered {
        return Err(Rejection::CoversHand {
            covered: hand_covered,
        });
    }
    if predicted_iou < rules.min_predicted_iou {
        return Err(Rejection::LowPredictedIou { iou: predicted_iou });
    }
    let reach_px = rules.grip_reach * ctx.scale;
    let grip_distance = ctx
        .contacts
        .iter()
        .map(|c| nearest_set_pixel(mask, *c, reach_px.max(1.0)))
        .fold(f32::INFINITY, f32::min)
        / ctx.scale;
    if grip_distance > rules.grip_reach {
        return Err(Rejection::NotAtGrip {
            distance: grip_distance,
        });
    }
    let border_frac = inner_border_fraction(mask, &ctx.region);
    if border_frac > rules.max_border_frac {
        return Err(Rejection::AlongBorder { frac: border_frac });
    }
    Ok(MaskStats {
        area,
        on_hand,
        hand_covered,
        grip_distance,
        border_frac,
    })
}

/// Distance from `p` to the nearest set pixel's centre within `radius`, else infinity.
fn nearest_set_pixel(mask: &Mask, p: [f32; 2], radius: f32) -> f32 {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let r = radius.ceil() as i64;
    let (cx, cy) = (p[0].floor() as i64, p[1].floor() as i64);
    let mut best = f32::INFINITY;
    for y in (cy - r).max(0)..=(cy + r).min(h - 1) {
        for x in (cx - r).max(0)..=(cx + r).min(w - 1) {
            if mask.get(x as u32, y as u32) {
                let d = dist2(p, [x as f32 + 0.5, y as f32 + 0.5]);
                if d <= radius {
                    best = best.min(d);
                }
            }
        }
    }
    best
}

/// Share of the region's border pixels that are set, counting only the sides that are not the
/// frame's own edges (an object may leave the frame; it does not leave a crop of it unless the
/// mask is spilling into the background).
fn inner_border_fraction(mask: &Mask, region: &BBox) -> f32 {
    let (w, h) = (mask.width(), mask.height());
    let r = region.clamp(w as f32, h as f32);
    if r.is_empty() {
        return 0.0;
    }
    let (x0, y0) = (r.x0 as u32, r.y0 as u32);
    let (x1, y1) = (
        (r.x1.ceil() as u32).min(w) - 1,
        (r.y1.ceil() as u32).min(h) - 1,
    );
    let (mut set, mut total) = (0u32, 0u32);
    let mut count = |x: u32, y: u32| {
        total += 1;
        if mask.get(x, y) {
            set += 1;
        }
    };
    if y0 > 0 {
        (x0..=x1).for_each(|x| count(x, y0));
    }
    if y1 + 1 < h {
        (x0..=x1).for_each(|x| count(x, y1));
    }
    if x0 > 0 {
        (y0..=y1).for_each(|y| count(x0, y));
    }
    if x1 + 1 < w {
        (y0..=y1).for_each(|y| count(x1, y));
    }
    if total == 0 {
        0.0
    } else {
        set as f32 / total as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A right hand seen from the back, wrist at the bottom, fingers pointing up (y down), palm
    /// length 100 px. `flex` bends every finger joint by that many degrees towards the camera
    /// (−z), `thumb_to` moves the thumb tip to a point.
    fn hand(flex: f32, thumb_tip: Option<[f32; 3]>) -> Vec<[f32; 3]> {
        let mut l = vec![[0f32; 3]; NUM_LANDMARKS];
        l[lm::WRIST] = [290.0, 403.0, 0.0];
        let mcp_x = [255.0, 290.0, 322.0, 350.0];
        let bones = [
            [40.0, 25.0, 22.0],
            [45.0, 28.0, 24.0],
            [42.0, 26.0, 22.0],
            [32.0, 20.0, 18.0],
        ];
        for (k, f) in lm::FINGERS.iter().enumerate() {
            let mut p = [mcp_x[k], 300.0 + (k as f32 - 1.5).abs() * 6.0, 0.0];
            l[f[0]] = p;
            // An open finger continues its metacarpal (wrist → MCP) in the image plane; each
            // joint turns it towards −z by `flex`.
            let (dx, dy) = (p[0] - l[lm::WRIST][0], p[1] - l[lm::WRIST][1]);
            let n = (dx * dx + dy * dy).sqrt();
            let (ux, uy) = (dx / n, dy / n);
            let mut ang = 0f32;
            for j in 0..3 {
                ang += flex.to_radians();
                p = [
                    p[0] + bones[k][j] * ang.cos() * ux,
                    p[1] + bones[k][j] * ang.cos() * uy,
                    p[2] - bones[k][j] * ang.sin(),
                ];
                l[f[j + 1]] = p;
            }
        }
        l[lm::THUMB_CMC] = [265.0, 385.0, 0.0];
        l[lm::THUMB_MCP] = [235.0, 360.0, 0.0];
        l[lm::THUMB_IP] = [210.0, 335.0, 0.0];
        l[lm::THUMB_TIP] = thumb_tip.unwrap_or([190.0, 312.0, 0.0]);
        l
    }

    #[test]
    fn open_hand_is_not_a_grasp() {
        let g = analyze(&hand(0.0, None), &GraspRules::default()).unwrap();
        assert!((g.scale - 100.0).abs() < 1.0, "scale {}", g.scale);
        assert!(g.flexion.iter().all(|f| *f < 10.0), "{:?}", g.flexion);
        assert!(g.score < 0.1, "open hand scored {g:?}");
    }

    #[test]
    fn closed_fingers_are_a_power_grasp() {
        let g = analyze(&hand(60.0, None), &GraspRules::default()).unwrap();
        assert!(g.flexion.iter().all(|f| *f > 150.0), "{:?}", g.flexion);
        assert!(g.curl > 0.95 && g.score > 0.95, "{g:?}");
        // half-closed: partial score
        let g = analyze(&hand(28.0, None), &GraspRules::default()).unwrap();
        assert!(g.curl > 0.3 && g.curl < 0.9, "{g:?}");
    }

    #[test]
    fn thumb_opposing_a_bent_index_is_a_pinch() {
        let open = hand(0.0, None);
        // thumb tip 40 px from the index tip of a slightly bent hand
        let bent = hand(15.0, None);
        let tip = bent[lm::INDEX_TIP];
        let l = hand(15.0, Some([tip[0] - 40.0, tip[1] + 5.0, tip[2]]));
        let g = analyze(&l, &GraspRules::default()).unwrap();
        assert!(g.thumb_gap < 0.45, "{g:?}");
        assert!(g.pinch > 0.9 && g.score > 0.9, "{g:?}");
        // the grip lies between thumb and index tips
        assert!(g.grip[0] < tip[0] && g.grip[0] > tip[0] - 40.0, "{g:?}");
        // the same thumb position on a flat hand is not a pinch (index not bent)
        let itip = open[lm::INDEX_TIP];
        let l = hand(0.0, Some([itip[0] - 40.0, itip[1] + 5.0, 0.0]));
        let g = analyze(&l, &GraspRules::default()).unwrap();
        assert!(g.pinch < 0.05, "{g:?}");
    }

    #[test]
    fn degenerate_landmarks_are_refused() {
        assert!(analyze(&hand(0.0, None)[..20], &GraspRules::default()).is_none());
        let mut l = hand(0.0, None);
        l[3][0] = f32::NAN;
        assert!(analyze(&l, &GraspRules::default()).is_none());
        assert!(analyze(&[[1.0, 1.0, 0.0]; 21], &GraspRules::default()).is_none());
    }

    #[test]
    fn hand_region_covers_palm_and_fingers_only() {
        let l = hand(0.0, None);
        let m = hand_region(&l, 100.0, 640, 480, 0.0);
        assert!(m.get(300, 350), "palm centre");
        assert!(m.get(290, 215), "middle finger");
        assert!(m.get(200, 325), "thumb");
        assert!(!m.get(300, 150), "above the fingertips");
        assert!(!m.get(450, 350), "beside the pinky");
        // finger gaps stay open at the tips (fingers ~22 px wide, 32 px apart)
        assert!(!m.get(306, 215), "between middle and ring fingertips");
        let grown = hand_region(&l, 100.0, 640, 480, 0.2);
        assert!(grown.area() > m.area() + 5000);
        assert!(grown.get(306, 215));
    }

    fn context<'a>(hand: &'a Mask, contacts: &'a [[f32; 2]]) -> GripContext<'a> {
        GripContext {
            hand,
            scale: 100.0,
            contacts,
            region: BBox::new(100.0, 50.0, 500.0, 450.0),
        }
    }

    #[test]
    fn mask_rules_accept_an_object_at_the_fingertips() {
        let l = hand(60.0, None);
        let hm = hand_region(&l, 100.0, 640, 480, 0.0);
        let contacts = contact_points(&l);
        let ctx = context(&hm, &contacts);
        // an object box just above the curled fingers' knuckles (PIPs at y ≈ 283..289)
        let obj = Mask::from_box(640, 480, &BBox::new(240.0, 190.0, 360.0, 282.0));
        let s = judge(&obj, &ctx, 0.9, &MaskRules::default()).unwrap();
        assert!(s.on_hand < 0.2 && s.grip_distance < 0.05, "{s:?}");
        // the same mask with a poor decoder score
        assert!(matches!(
            judge(&obj, &ctx, 0.3, &MaskRules::default()),
            Err(Rejection::LowPredictedIou { .. })
        ));
    }

    #[test]
    fn mask_rules_reject_hand_background_and_distant_masks() {
        let l = hand(60.0, None);
        let hm = hand_region(&l, 100.0, 640, 480, 0.0);
        let contacts = contact_points(&l);
        let ctx = context(&hm, &contacts);
        let rules = MaskRules::default();
        let r = |m: &Mask| judge(m, &ctx, 0.95, &rules).unwrap_err().name();
        assert_eq!(r(&Mask::new(640, 480)), "empty");
        assert_eq!(
            r(&Mask::from_box(
                640,
                480,
                &BBox::new(300.0, 300.0, 304.0, 304.0)
            )),
            "too_small"
        );
        // the hand itself
        assert_eq!(r(&hm), "mostly_hand");
        // hand plus an object of the same size: covers the hand
        let obj = Mask::from_box(640, 480, &BBox::new(100.0, 150.0, 230.0, 420.0));
        assert_eq!(r(&hm.or(&obj).unwrap()), "covers_hand");
        // the table: most of the SAM region
        assert_eq!(
            r(&Mask::from_box(
                640,
                480,
                &BBox::new(0.0, 0.0, 640.0, 480.0)
            )),
            "too_large"
        );
        // an object a palm length away from every fingertip
        let far = Mask::from_box(640, 480, &BBox::new(480.0, 60.0, 520.0, 100.0));
        assert_eq!(r(&far), "not_at_grip");
        // background spilling over the crop's inner border (left and top sides)
        let spill = Mask::from_box(640, 480, &BBox::new(100.0, 50.0, 260.0, 330.0));
        let spill = spill.and_not(&hm).unwrap();
        let e = judge(&spill, &ctx, 0.95, &rules).unwrap_err();
        assert_eq!(e.name(), "along_border", "{e}");
    }

    #[test]
    fn border_fraction_ignores_frame_edges() {
        // A mask along the top edge of a region that is the top of the frame: not counted.
        let m = Mask::from_box(100, 100, &BBox::new(0.0, 0.0, 100.0, 10.0));
        assert_eq!(
            inner_border_fraction(&m, &BBox::new(0.0, 0.0, 100.0, 50.0)),
            // only the bottom side (y = 49) is inner; the mask does not reach it
            0.0
        );
        let f = inner_border_fraction(&m, &BBox::new(0.0, 5.0, 100.0, 50.0));
        assert!((f - 0.5).abs() < 0.01, "{f}");
    }

    #[test]
    fn grip_points_avoid_the_hand_and_prefer_non_skin() {
        let l = hand(60.0, None);
        let g = analyze(&l, &GraspRules::default()).unwrap();
        let hm = hand_region(&l, 100.0, 640, 480, 0.05);
        // skin-coloured image with a blue object just above the fingertips
        let mut img = RgbImage::from_pixel(640, 480, image::Rgb([200, 160, 130]));
        let obj = BBox::new(230.0, 150.0, 370.0, 260.0);
        for y in 150..260 {
            for x in 230..370 {
                img.put_pixel(x, y, image::Rgb([30, 80, 200]));
            }
        }
        let pts = grip_points(&img, &l, &g, &hm, 2);
        assert!(!pts.is_empty());
        for p in &pts {
            assert!(!hm.get(p.xy[0] as u32, p.xy[1] as u32), "{p:?} on the hand");
        }
        let best = pts[0];
        assert!(
            obj.x0 <= best.xy[0]
                && best.xy[0] < obj.x1
                && obj.y0 <= best.xy[1]
                && best.xy[1] < obj.y1,
            "best grip point {best:?} not on the object"
        );
        assert!(best.contrast > 0.3);
        let neg = hand_negatives(&l, 640, 480);
        assert_eq!(neg.len(), 4);
        assert!(neg.iter().all(|q| hm.get(q[0] as u32, q[1] as u32)));
    }
}
