//! The demonstrator's arm and hand, seen from the back of the hand: a palm, a thumb and four
//! three-bone fingers with nails and knuckle creases, a forearm and upper arm reaching in from a
//! shoulder outside the image, skin tone and sleeve chosen by seed.
//!
//! Proportions follow adult hands (palm ≈ 45 % of hand length, middle finger longest); the
//! joints are exported in MediaPipe's 21-landmark order so the hand-landmark stage can be scored.

use rand::Rng;

use super::raster::{Canvas, Shade, Shape, draw_shape, draw_shape_shadow};

pub use crate::primitives::Side;

impl Side {
    /// Id-buffer values of the hand (palm, fingers, thumb) and of the arm (incl. sleeve).
    pub fn ids(self) -> (u8, u8) {
        match self {
            Side::Left => (250, 251),
            Side::Right => (252, 253),
        }
    }
}

/// Per-frame pose of one hand, in canvas pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandPose {
    pub wrist: [f32; 2],
    /// Direction from wrist to fingertips (radians, screen coordinates).
    pub dir: f32,
    /// 0 = open and spread, 1 = closed around an object.
    pub grip: f32,
    /// Hand length (wrist to middle fingertip) in pixels.
    pub length: f32,
    /// 0 on the table .. 1 held up to the camera; moves the shadow away.
    pub lift: f32,
}

/// How this person looks; fixed per video.
#[derive(Clone, Copy, Debug)]
pub struct Appearance {
    pub skin: [f32; 3],
    pub sleeve: [f32; 3],
    /// Fraction of the forearm (from the elbow) the sleeve covers; 0 = short sleeves.
    pub sleeve_cover: f32,
    pub grain_seed: u32,
}

impl Appearance {
    pub fn random(r: &mut impl Rng) -> Self {
        // Skin tones spanning light to dark (sRGB), jittered a little.
        const SKIN: [[f32; 3]; 7] = [
            [236.0, 200.0, 172.0],
            [226.0, 180.0, 146.0],
            [210.0, 160.0, 120.0],
            [186.0, 134.0, 98.0],
            [150.0, 100.0, 70.0],
            [112.0, 74.0, 52.0],
            [84.0, 56.0, 42.0],
        ];
        const SLEEVE: [[f32; 3]; 8] = [
            [40.0, 52.0, 90.0],
            [150.0, 40.0, 40.0],
            [60.0, 60.0, 64.0],
            [200.0, 200.0, 205.0],
            [40.0, 110.0, 70.0],
            [190.0, 150.0, 60.0],
            [90.0, 60.0, 120.0],
            [30.0, 30.0, 34.0],
        ];
        let base = SKIN[r.random_range(0..SKIN.len())];
        let j = r.random_range(-8.0..8.0f32);
        Self {
            skin: [base[0] + j, base[1] + j * 0.8, base[2] + j * 0.6],
            sleeve: SLEEVE[r.random_range(0..SLEEVE.len())],
            sleeve_cover: if r.random_bool(0.6) {
                r.random_range(0.45..0.85)
            } else {
                0.0
            },
            grain_seed: r.random(),
        }
    }
}

/// Finger layout for a right hand seen from the back, thumb towards −v. Units: hand lengths.
/// (u, v) of the knuckle, bone lengths, base radius, spread angle open / closed (degrees).
struct FingerSpec {
    root: [f32; 2],
    bones: [f32; 3],
    radius: f32,
    spread: [f32; 2],
}

const FINGERS: [FingerSpec; 4] = [
    FingerSpec {
        root: [0.45, -0.155],
        bones: [0.23, 0.14, 0.105],
        radius: 0.052,
        spread: [-11.0, -3.0],
    },
    FingerSpec {
        root: [0.47, -0.05],
        bones: [0.25, 0.16, 0.11],
        radius: 0.055,
        spread: [-2.0, 0.0],
    },
    FingerSpec {
        root: [0.455, 0.055],
        bones: [0.235, 0.15, 0.105],
        radius: 0.051,
        spread: [7.0, 2.5],
    },
    FingerSpec {
        root: [0.42, 0.15],
        bones: [0.18, 0.11, 0.095],
        radius: 0.044,
        spread: [16.0, 6.0],
    },
];

/// A hand posed in the image: every drawable piece and the 21 landmarks.
pub struct PosedHand {
    pub side: Side,
    pub arm: Vec<(Shape, [f32; 3])>,
    /// Palm, knuckles (drawn behind a held object with the thumb).
    pub back: Vec<(Shape, [f32; 3])>,
    /// Thumb (behind a held object).
    pub thumb: Vec<(Shape, [f32; 3])>,
    /// Fingers, nails, creases (in front of a held object).
    pub fingers: Vec<(Shape, [f32; 3])>,
    pub keypoints: [[f32; 2]; 21],
    pub pose: HandPose,
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Pose the hand: `shoulder` is where the arm comes from (outside the image).
pub fn pose_hand(side: Side, pose: &HandPose, shoulder: [f32; 2], look: &Appearance) -> PosedHand {
    let l = pose.length;
    let g = pose.grip.clamp(0.0, 1.0);
    let (s, c) = pose.dir.sin_cos();
    let u = [c, s];
    let vs = if side == Side::Right { 1.0 } else { -1.0 };
    let v = [-s * vs, c * vs];
    let at = |p: [f32; 2]| -> [f32; 2] {
        [
            pose.wrist[0] + (u[0] * p[0] + v[0] * p[1]) * l,
            pose.wrist[1] + (u[1] * p[0] + v[1] * p[1]) * l,
        ]
    };
    let skin = look.skin;
    let darker = |k: f32| [skin[0] * k, skin[1] * k, skin[2] * k];
    let nail = [
        (skin[0] * 0.55 + 235.0 * 0.45).min(255.0),
        (skin[1] * 0.55 + 200.0 * 0.45).min(255.0),
        (skin[2] * 0.55 + 195.0 * 0.45).min(255.0),
    ];
    let mut kp = [[0.0f32; 2]; 21];
    kp[0] = pose.wrist;

    // Arm: elbow behind the wrist along the hand direction (a straight wrist), upper arm to the
    // shoulder. Radii in hand lengths.
    let fore = 1.45 * l;
    let elbow = [pose.wrist[0] - u[0] * fore, pose.wrist[1] - u[1] * fore];
    let mut arm = Vec::new();
    let wrist_r = 0.15 * l;
    let elbow_r = 0.2 * l;
    if look.sleeve_cover > 0.0 {
        let cut = 1.0 - look.sleeve_cover;
        let m = [
            lerp(pose.wrist[0], elbow[0], cut),
            lerp(pose.wrist[1], elbow[1], cut),
        ];
        arm.push((
            Shape::Capsule {
                a: pose.wrist,
                b: m,
                ra: wrist_r,
                rb: lerp(wrist_r, elbow_r, cut),
            },
            skin,
        ));
        arm.push((
            Shape::Capsule {
                a: m,
                b: elbow,
                ra: lerp(wrist_r, elbow_r, cut) * 1.18,
                rb: elbow_r * 1.2,
            },
            look.sleeve,
        ));
        arm.push((
            Shape::Capsule {
                a: elbow,
                b: shoulder,
                ra: elbow_r * 1.2,
                rb: 0.32 * l,
            },
            look.sleeve,
        ));
    } else {
        arm.push((
            Shape::Capsule {
                a: pose.wrist,
                b: elbow,
                ra: wrist_r,
                rb: elbow_r,
            },
            skin,
        ));
        let m = [
            lerp(elbow[0], shoulder[0], 0.35),
            lerp(elbow[1], shoulder[1], 0.35),
        ];
        arm.push((
            Shape::Capsule {
                a: elbow,
                b: m,
                ra: elbow_r,
                rb: 0.24 * l,
            },
            skin,
        ));
        arm.push((
            Shape::Capsule {
                a: m,
                b: shoulder,
                ra: 0.25 * l * 1.15,
                rb: 0.32 * l,
            },
            look.sleeve,
        ));
    }

    // Palm: a rounded trapezoid from the wrist to the knuckles.
    let palm_pts = vec![
        at([0.0, -0.15]),
        at([0.08, -0.2]),
        at([0.44, -0.19]),
        at([0.48, -0.02]),
        at([0.44, 0.17]),
        at([0.02, 0.14]),
    ];
    let back = vec![
        (
            Shape::Poly {
                pts: palm_pts,
                round: 0.03 * l,
            },
            skin,
        ),
        // Knuckle highlights.
        (
            Shape::Ellipse {
                c: at([0.43, -0.12]),
                r: [0.035 * l, 0.03 * l],
                angle: pose.dir,
            },
            darker(1.05),
        ),
        (
            Shape::Ellipse {
                c: at([0.45, -0.02]),
                r: [0.035 * l, 0.03 * l],
                angle: pose.dir,
            },
            darker(1.05),
        ),
        (
            Shape::Ellipse {
                c: at([0.43, 0.08]),
                r: [0.032 * l, 0.028 * l],
                angle: pose.dir,
            },
            darker(1.05),
        ),
    ];

    // Thumb: metacarpal from the wrist side, two bones; it swings towards the fingers as the
    // hand closes.
    let mut thumb = Vec::new();
    let t_root = [0.1, -0.15];
    let ang0 = lerp(-52.0, -18.0, g).to_radians();
    let bones = [0.2, 0.16, 0.12];
    let mut p = t_root;
    let mut a = ang0;
    kp[1] = at(p);
    for (k, bl) in bones.iter().enumerate() {
        let fs = 1.0 - 0.35 * g * (k as f32 / 2.0);
        let q = [p[0] + a.cos() * bl * fs, p[1] + a.sin() * bl * fs];
        let r0 = [0.075, 0.06, 0.052][k];
        let r1 = [0.06, 0.052, 0.046][k];
        thumb.push((
            Shape::Capsule {
                a: at(p),
                b: at(q),
                ra: r0 * l,
                rb: r1 * l,
            },
            skin,
        ));
        kp[2 + k] = at(q);
        p = q;
        a += lerp(12.0, 28.0, g).to_radians();
    }
    if let Some((Shape::Capsule { a: ta, b: tb, .. }, _)) = thumb.last() {
        let (ta, tb) = (*ta, *tb);
        let nc = [lerp(ta[0], tb[0], 0.6), lerp(ta[1], tb[1], 0.6)];
        thumb.push((
            Shape::Ellipse {
                c: nc,
                r: [0.045 * l, 0.03 * l],
                angle: (tb[1] - ta[1]).atan2(tb[0] - ta[0]),
            },
            nail,
        ));
    }

    // Fingers: curl shortens the visible bones (seen from the back) and pulls them together.
    let mut fingers = Vec::new();
    let curl = [lerp(5.0, 32.0, g), lerp(8.0, 68.0, g), lerp(6.0, 82.0, g)];
    for (fi, f) in FINGERS.iter().enumerate() {
        let spread = lerp(f.spread[0], f.spread[1], g).to_radians();
        let mut p = f.root;
        kp[5 + fi * 4] = at(p);
        let mut bend = 0.0f32;
        let mut radius = f.radius;
        for (k, bl) in f.bones.iter().enumerate() {
            bend += curl[k].to_radians();
            let vis = bend.cos().max(0.12);
            let q = [
                p[0] + spread.cos() * bl * vis,
                p[1] + spread.sin() * bl * vis,
            ];
            let r1 = radius * 0.9;
            fingers.push((
                Shape::Capsule {
                    a: at(p),
                    b: at(q),
                    ra: radius * l,
                    rb: r1 * l,
                },
                skin,
            ));
            // Crease at the joint.
            if k > 0 {
                fingers.push((
                    Shape::Ellipse {
                        c: at(p),
                        r: [0.008 * l, radius * 0.7 * l],
                        angle: pose.dir + spread,
                    },
                    darker(0.82),
                ));
            }
            kp[5 + fi * 4 + k + 1] = at(q);
            if k == 2 {
                let nc = [lerp(p[0], q[0], 0.62), lerp(p[1], q[1], 0.62)];
                let len = (bl * vis * 0.55 * 0.5).max(0.012);
                fingers.push((
                    Shape::Ellipse {
                        c: at(nc),
                        r: [len * l, r1 * 0.72 * l],
                        angle: pose.dir + spread,
                    },
                    nail,
                ));
            }
            p = q;
            radius = r1;
        }
    }
    PosedHand {
        side,
        arm,
        back,
        thumb,
        fingers,
        keypoints: kp,
        pose: *pose,
    }
}

impl PosedHand {
    fn shade(&self, look: &Appearance, l: f32) -> Shade {
        Shade {
            rim: 0.06 * l,
            rim_dark: 0.42,
            grain: 0.06,
            grain_seed: look.grain_seed,
            light: [-0.5, -0.85],
        }
    }

    /// Soft shadow cast on the table, offset further the higher the hand is.
    pub fn draw_shadow(&self, cv: &mut Canvas, light_offset: [f32; 2]) {
        let l = self.pose.length;
        let h = 0.25 + 0.9 * self.pose.lift;
        let off = [light_offset[0] * h * l, light_offset[1] * h * l];
        let soft = (0.05 + 0.12 * self.pose.lift) * l;
        let strength = 0.34 - 0.12 * self.pose.lift;
        for (s, _) in self.arm.iter().chain(&self.back).chain(&self.thumb) {
            draw_shape_shadow(cv, s, off, soft, strength);
        }
        for (s, _) in self.fingers.iter().step_by(2) {
            draw_shape_shadow(cv, s, off, soft, strength * 0.8);
        }
    }

    fn draw_list(&self, cv: &mut Canvas, list: &[(Shape, [f32; 3])], look: &Appearance, id: u8) {
        let sh = self.shade(look, self.pose.length);
        for (s, c) in list {
            // Small details (creases, nails, knuckles) get no rim darkening of their own.
            let small = matches!(s, Shape::Ellipse { .. });
            let shade = if small {
                Shade {
                    rim: 1.0,
                    rim_dark: 0.1,
                    ..sh
                }
            } else {
                sh
            };
            draw_shape(cv, s, *c, &shade, Some(id));
        }
    }

    /// Arm, palm and thumb: everything behind a held object.
    pub fn draw_behind(&self, cv: &mut Canvas, look: &Appearance) {
        let (hand, arm) = self.side.ids();
        self.draw_list(cv, &self.arm, look, arm);
        self.draw_list(cv, &self.back, look, hand);
        self.draw_list(cv, &self.thumb, look, hand);
    }

    /// The four fingers: in front of a held object.
    pub fn draw_front(&self, cv: &mut Canvas, look: &Appearance) {
        let (hand, _) = self.side.ids();
        self.draw_list(cv, &self.fingers, look, hand);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn hand_draws_palm_fingers_and_arm_with_ids() {
        let mut cv = Canvas::new(320, 240, [120.0; 3]);
        let look = Appearance::random(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let pose = HandPose {
            wrist: [160.0, 170.0],
            dir: -std::f32::consts::FRAC_PI_2,
            grip: 0.0,
            length: 90.0,
            lift: 0.0,
        };
        let h = pose_hand(Side::Right, &pose, [200.0, 400.0], &look);
        h.draw_shadow(&mut cv, [0.3, 0.4]);
        h.draw_behind(&mut cv, &look);
        h.draw_front(&mut cv, &look);
        let (hid, aid) = Side::Right.ids();
        let hand = cv.ids.iter().filter(|i| **i == hid).count();
        let arm = cv.ids.iter().filter(|i| **i == aid).count();
        assert!(hand > 2500 && hand < 6000, "hand pixels {hand}");
        assert!(arm > 2000, "arm pixels {arm}");
        // Fingers point up: the middle fingertip is about one hand length above the wrist.
        let tip = h.keypoints[12];
        assert!((tip[1] - (170.0 - 90.0)).abs() < 12.0, "{tip:?}");
        // Right hand seen from the back with fingers up: thumb on the image's left.
        assert!(h.keypoints[4][0] < 160.0);
        let lh = pose_hand(Side::Left, &pose, [200.0, 400.0], &look);
        assert!(lh.keypoints[4][0] > 160.0);
        // Closing the hand shortens the fingers.
        let closed = pose_hand(
            Side::Right,
            &HandPose { grip: 1.0, ..pose },
            [200.0, 400.0],
            &look,
        );
        assert!(closed.keypoints[12][1] > tip[1] + 15.0);
    }
}
