//! Object designs: construction-kit assemblies (plates with holes, struts, wheels, bolts,
//! brackets, blocks), plus everyday distractors (mugs, boxes) and trays.
//!
//! A design is a pure function of its [`DesignSpec`], which the ground truth records, so test
//! scenes rebuild exactly the demonstrated objects. Layout and colours come from separate seeds:
//! two objects sharing `seed` but not `color_seed` have the same shape in other colours, and the
//! reverse gives the same colours in another layout — the "similar-looking objects" case.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::model::{Material, Model, Part, V3, circle, rounded_rect};
use super::rng;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DesignKind {
    Assembly,
    Mug,
    Box,
    Tray,
}

/// Everything needed to rebuild an object's 3-D model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct DesignSpec {
    pub kind: DesignKind,
    /// Shape and layout.
    pub seed: u64,
    /// Colours.
    pub color_seed: u64,
}

/// A built design: the model and how large it appears relative to the scene's unit size.
#[derive(Clone, Debug)]
pub struct Design {
    pub spec: DesignSpec,
    pub model: Model,
    /// Screen radius at scale 1, as a multiple of the scene's object radius.
    pub size: f32,
}

const RED: [f32; 3] = [196.0, 32.0, 36.0];
const BLUE: [f32; 3] = [28.0, 72.0, 186.0];
const YELLOW: [f32; 3] = [238.0, 188.0, 24.0];
const GREEN: [f32; 3] = [36.0, 146.0, 62.0];
const ORANGE: [f32; 3] = [236.0, 116.0, 24.0];
const WHITE: [f32; 3] = [226.0, 226.0, 218.0];
const BLACK: [f32; 3] = [40.0, 40.0, 44.0];
const PURPLE: [f32; 3] = [116.0, 52.0, 150.0];
const TEAL: [f32; 3] = [18.0, 146.0, 146.0];
const LIME: [f32; 3] = [150.0, 198.0, 40.0];
const PINK: [f32; 3] = [224.0, 96.0, 150.0];
const METAL: [f32; 3] = [168.0, 170.0, 176.0];
const RUBBER: [f32; 3] = [34.0, 34.0, 36.0];

const KIT: [[f32; 3]; 11] = [
    RED, BLUE, YELLOW, GREEN, ORANGE, WHITE, BLACK, PURPLE, TEAL, LIME, PINK,
];

const FLAT_U: V3 = [1.0, 0.0, 0.0];
const FLAT_V: V3 = [0.0, 1.0, 0.0];

fn rot_z(a: f32, p: V3) -> V3 {
    let (s, c) = a.sin_cos();
    [p[0] * c - p[1] * s, p[0] * s + p[1] * c, p[2]]
}

/// Three distinct kit colours from `color_seed`.
fn kit_colors(color_seed: u64) -> [[f32; 3]; 3] {
    let mut r = rng::rng(color_seed, "kit-colors", 0);
    let mut idx: Vec<usize> = (0..KIT.len()).collect();
    let mut out = [[0.0; 3]; 3];
    for o in out.iter_mut() {
        let k = r.random_range(0..idx.len());
        *o = KIT[idx.remove(k)];
    }
    out
}

pub fn build(spec: &DesignSpec) -> Design {
    match spec.kind {
        DesignKind::Assembly => assembly(spec),
        DesignKind::Mug => mug(spec),
        DesignKind::Box => boxy(spec),
        DesignKind::Tray => tray(spec),
    }
}

/// Plate of `nx × ny` hole pitches with a hole at each grid point.
fn plate_contours(nx: u32, ny: u32, hole_r: f32) -> Vec<Vec<[f32; 2]>> {
    let (w, h) = (nx as f32, ny as f32);
    let mut c = vec![rounded_rect(w, h, 0.3)];
    for i in 0..nx {
        for j in 0..ny {
            c.push(circle(
                i as f32 + 0.5 - w * 0.5,
                j as f32 + 0.5 - h * 0.5,
                hole_r,
                14,
            ));
        }
    }
    c
}

/// Strut: a stadium `n` pitches long, one wide, with `n` holes.
fn strut_contours(n: u32) -> Vec<Vec<[f32; 2]>> {
    let l = n as f32;
    let mut c = vec![rounded_rect(l, 0.9, 0.45)];
    for i in 0..n {
        c.push(circle(i as f32 + 0.5 - l * 0.5, 0.0, 0.2, 12));
    }
    c
}

fn hexagon(r: f32) -> Vec<[f32; 2]> {
    (0..6)
        .map(|i| {
            let a = (i as f32 * 60.0 + 30.0).to_radians();
            [r * a.cos(), r * a.sin()]
        })
        .collect()
}

struct Builder {
    parts: Vec<Part>,
}

// Part placement reads best with every coordinate spelled out at the call site.
#[allow(clippy::too_many_arguments)]
impl Builder {
    fn add(
        &mut self,
        contours: Vec<Vec<[f32; 2]>>,
        depth: f32,
        origin: V3,
        u: V3,
        v: V3,
        color: [f32; 3],
        m: Material,
    ) {
        self.parts
            .push(Part::new(contours, depth, origin, u, v, color, m));
    }

    /// Flat part lying at height `z`, rotated by `a` about the vertical axis at `(x, y)`.
    fn flat(
        &mut self,
        contours: Vec<Vec<[f32; 2]>>,
        depth: f32,
        x: f32,
        y: f32,
        z: f32,
        a: f32,
        color: [f32; 3],
        m: Material,
    ) {
        self.add(
            contours,
            depth,
            [x, y, z],
            rot_z(a, FLAT_U),
            rot_z(a, FLAT_V),
            color,
            m,
        );
    }

    /// Part standing upright: profile `u` along the direction `a` in the table plane, `v` up;
    /// extruded horizontally.
    fn upright(
        &mut self,
        contours: Vec<Vec<[f32; 2]>>,
        depth: f32,
        origin: V3,
        a: f32,
        color: [f32; 3],
        m: Material,
    ) {
        self.add(
            contours,
            depth,
            origin,
            rot_z(a, FLAT_U),
            [0.0, 0.0, 1.0],
            color,
            m,
        );
    }

    fn bolt(&mut self, x: f32, y: f32, z: f32) {
        self.flat(
            vec![hexagon(0.32)],
            0.22,
            x,
            y,
            z,
            0.0,
            METAL,
            Material::Metal,
        );
        self.flat(
            vec![circle(0.0, 0.0, 0.12, 10)],
            0.08,
            x,
            y,
            z + 0.22,
            0.0,
            [120.0, 122.0, 128.0],
            Material::Metal,
        );
    }

    /// Wheel standing upright at `(x, y)`, axle along `a + 90°`.
    fn wheel(&mut self, x: f32, y: f32, r: f32, hub: [f32; 3], outward: f32) {
        let a = outward; // the wheel's plane contains this direction and the vertical
        let mut tire = vec![circle(0.0, 0.0, r, 32), circle(0.0, 0.0, r * 0.62, 24)];
        tire[1].reverse();
        self.upright(tire, 0.5, [x, y, r * 0.55], a, RUBBER, Material::Rubber);
        let mut hubc = vec![circle(0.0, 0.0, r * 0.64, 24)];
        for k in 0..5 {
            let t = k as f32 / 5.0 * std::f32::consts::TAU;
            hubc.push(circle(r * 0.36 * t.cos(), r * 0.36 * t.sin(), r * 0.09, 10));
        }
        self.upright(hubc, 0.42, [x, y, r * 0.55], a, hub, Material::Plastic);
        self.upright(
            vec![hexagon(0.2)],
            0.62,
            [x, y, r * 0.55],
            a,
            METAL,
            Material::Metal,
        );
    }
}

fn assembly(spec: &DesignSpec) -> Design {
    let mut r = rng::rng(spec.seed, "assembly", 0);
    let [c0, c1, c2] = kit_colors(spec.color_seed);
    let mut b = Builder { parts: Vec::new() };
    let t = 0.3;
    // Base.
    let base = r.random_range(0..3u32);
    let (bw, bh) = match base {
        0 => {
            let (nx, ny) = (r.random_range(4..=7u32), r.random_range(2..=4u32));
            b.flat(
                plate_contours(nx, ny, 0.2),
                t,
                0.0,
                0.0,
                0.0,
                0.0,
                c0,
                Material::Plastic,
            );
            (nx as f32, ny as f32)
        }
        1 => {
            // Two parallel struts joined by a cross strut.
            let n = r.random_range(5..=8u32);
            let gap = r.random_range(2..=3u32) as f32;
            b.flat(
                strut_contours(n),
                t,
                0.0,
                -gap * 0.5,
                0.0,
                0.0,
                c0,
                Material::Plastic,
            );
            b.flat(
                strut_contours(n),
                t,
                0.0,
                gap * 0.5,
                0.0,
                0.0,
                c0,
                Material::Plastic,
            );
            let m = gap as u32 + 2;
            b.flat(
                strut_contours(m),
                t,
                -(n as f32) * 0.5 + 1.0,
                0.0,
                t,
                std::f32::consts::FRAC_PI_2,
                c1,
                Material::Plastic,
            );
            (n as f32, gap + 1.0)
        }
        _ => {
            let rr = r.random_range(2.0..3.0f32);
            let mut c = vec![circle(0.0, 0.0, rr, 40)];
            let holes = r.random_range(5..=8);
            for k in 0..holes {
                let a = k as f32 / holes as f32 * std::f32::consts::TAU;
                c.push(circle(
                    (rr - 0.55) * a.cos(),
                    (rr - 0.55) * a.sin(),
                    0.2,
                    12,
                ));
            }
            c.push(circle(0.0, 0.0, 0.35, 16));
            b.flat(c, t, 0.0, 0.0, 0.0, 0.0, c0, Material::Plastic);
            (2.0 * rr, 2.0 * rr)
        }
    };
    let top = if base == 1 { 2.0 * t } else { t };
    let (hx, hy) = (bw * 0.5, bh * 0.5);
    let grid = |r: &mut rand_chacha::ChaCha8Rng| -> (f32, f32) {
        let nx = (bw as i32).max(1);
        let ny = (bh as i32).max(1);
        (
            r.random_range(0..nx) as f32 + 0.5 - hx,
            r.random_range(0..ny) as f32 + 0.5 - hy,
        )
    };
    // Attachments: at least one large feature (wheels, upright strut, bracket) and small ones.
    let n_att = r.random_range(2..=4);
    let mut has_wheels = false;
    for k in 0..n_att {
        let kind = if k == 0 {
            r.random_range(0..3u32)
        } else {
            r.random_range(0..6u32)
        };
        match kind {
            0 if !has_wheels => {
                has_wheels = true;
                let wr = r.random_range(0.9..1.4f32);
                let wx = hx - wr * 0.9;
                for s in [-1.0f32, 1.0] {
                    b.wheel(wx, s * (hy + 0.3), wr, c2, 0.0);
                    if bw > 4.5 && r.random_bool(0.6) {
                        b.wheel(-wx, s * (hy + 0.3), wr, c2, 0.0);
                    }
                }
            }
            1 | 0 => {
                // Upright strut, like a mast.
                let n = r.random_range(3..=5u32);
                let (x, y) = grid(&mut r);
                let a = if r.random_bool(0.5) {
                    0.0
                } else {
                    std::f32::consts::FRAC_PI_2
                };
                let mut c = strut_contours(n);
                // Stand it on its end: shift so the first hole sits on the base.
                for cc in c.iter_mut() {
                    for p in cc.iter_mut() {
                        *p = [p[1], p[0] + n as f32 * 0.5 - 0.5];
                    }
                }
                b.upright(c, 0.3, [x, y, top], a, c1, Material::Plastic);
            }
            2 => {
                // L bracket standing on the base.
                let (x, y) = grid(&mut r);
                let (l, hgt) = (
                    r.random_range(2..=3u32) as f32,
                    r.random_range(2..=3u32) as f32,
                );
                let mut c = vec![vec![
                    [0.0, 0.0],
                    [l, 0.0],
                    [l, 0.8],
                    [0.8, 0.8],
                    [0.8, hgt],
                    [0.0, hgt],
                ]];
                c.push(circle(0.4, hgt - 0.5, 0.18, 10));
                c.push(circle(l - 0.5, 0.4, 0.18, 10));
                let a = r.random_range(0..4u32) as f32 * std::f32::consts::FRAC_PI_2;
                b.upright(c, 0.25, [x - 0.4, y, top], a, c2, Material::Plastic);
            }
            3 => {
                // A strut lying diagonally on top.
                let n = r.random_range(3..=5u32);
                let (x, y) = grid(&mut r);
                let a = r.random_range(0.4..1.2f32) * if r.random_bool(0.5) { 1.0 } else { -1.0 };
                b.flat(strut_contours(n), 0.25, x, y, top, a, c1, Material::Plastic);
            }
            4 => {
                // Small block.
                let (x, y) = grid(&mut r);
                let s = r.random_range(0.8..1.2f32);
                b.flat(
                    vec![rounded_rect(s, s, 0.08)],
                    s,
                    x,
                    y,
                    top,
                    0.0,
                    c2,
                    Material::Plastic,
                );
            }
            _ => {
                // Small square plate on top.
                let (x, y) = grid(&mut r);
                b.flat(
                    plate_contours(2, 2, 0.18),
                    0.25,
                    x,
                    y,
                    top,
                    0.0,
                    c1,
                    Material::Plastic,
                );
            }
        }
    }
    for _ in 0..r.random_range(2..=4) {
        let (x, y) = grid(&mut r);
        b.bolt(x, y, top);
    }
    Design {
        spec: *spec,
        model: Model { parts: b.parts },
        size: r.random_range(0.9..1.12),
    }
}

fn mug(spec: &DesignSpec) -> Design {
    let mut r = rng::rng(spec.seed, "mug", 0);
    let mut rc = rng::rng(spec.color_seed, "mug-color", 0);
    let colors = [
        WHITE,
        RED,
        BLUE,
        YELLOW,
        [60.0, 60.0, 64.0],
        GREEN,
        [230.0, 200.0, 160.0],
    ];
    let body = colors[rc.random_range(0..colors.len())];
    let band = KIT[rc.random_range(0..KIT.len())];
    let (rad, h) = (r.random_range(1.3..1.7f32), r.random_range(2.8..3.6f32));
    let mut b = Builder { parts: Vec::new() };
    let mut tube = vec![circle(0.0, 0.0, rad, 36), circle(0.0, 0.0, rad - 0.14, 36)];
    tube[1].reverse();
    b.flat(tube, h, 0.0, 0.0, 0.0, 0.0, body, Material::Ceramic);
    b.flat(
        vec![circle(0.0, 0.0, rad - 0.1, 32)],
        0.2,
        0.0,
        0.0,
        0.3,
        0.0,
        [90.0, 60.0, 40.0],
        Material::Ceramic,
    );
    if r.random_bool(0.6) {
        let mut ring = vec![
            circle(0.0, 0.0, rad + 0.02, 36),
            circle(0.0, 0.0, rad - 0.1, 36),
        ];
        ring[1].reverse();
        b.flat(
            ring,
            0.45,
            0.0,
            0.0,
            h * r.random_range(0.45..0.7),
            0.0,
            band,
            Material::Ceramic,
        );
    }
    // Handle: a C shape in a vertical plane on the +x side.
    let (ri, ro) = (0.55f32, 0.85f32);
    let mut c = Vec::new();
    for k in 0..=12 {
        let a = (-90.0 + k as f32 * 15.0).to_radians();
        c.push([ro * a.cos(), ro * a.sin()]);
    }
    for k in (0..=12).rev() {
        let a = (-90.0 + k as f32 * 15.0).to_radians();
        c.push([ri * a.cos(), ri * a.sin()]);
    }
    let side = r.random_range(0.0..std::f32::consts::TAU);
    let (s, co) = side.sin_cos();
    b.add(
        vec![c],
        0.3,
        [
            (rad - 0.1) * co - 0.15 * -s,
            (rad - 0.1) * s - 0.15 * co,
            h * 0.52,
        ],
        [co, s, 0.0],
        [0.0, 0.0, 1.0],
        body,
        Material::Ceramic,
    );
    Design {
        spec: *spec,
        model: Model { parts: b.parts },
        size: r.random_range(0.8..0.95),
    }
}

fn boxy(spec: &DesignSpec) -> Design {
    let mut r = rng::rng(spec.seed, "box", 0);
    let mut rc = rng::rng(spec.color_seed, "box-color", 0);
    let cards = [
        [190.0, 150.0, 100.0],
        WHITE,
        RED,
        BLUE,
        [40.0, 90.0, 60.0],
        YELLOW,
        [70.0, 70.0, 90.0],
    ];
    let body = cards[rc.random_range(0..cards.len())];
    let label = KIT[rc.random_range(0..KIT.len())];
    let (w, d, h) = (
        r.random_range(2.5..4.5f32),
        r.random_range(1.8..3.0f32),
        r.random_range(1.0..3.0f32),
    );
    let mut b = Builder { parts: Vec::new() };
    b.flat(
        vec![rounded_rect(w, d, 0.05)],
        h,
        0.0,
        0.0,
        0.0,
        0.0,
        body,
        Material::Card,
    );
    // Printed label on top and a band round the sides.
    b.flat(
        vec![rounded_rect(w * 0.6, d * 0.5, 0.1)],
        0.02,
        0.0,
        r.random_range(-0.2..0.2) * d,
        h,
        0.0,
        label,
        Material::Card,
    );
    for k in 0..r.random_range(1..=3) {
        b.flat(
            vec![rounded_rect(w * 0.5, 0.12, 0.02)],
            0.02,
            0.0,
            -d * 0.35 + k as f32 * 0.25,
            h + 0.02,
            0.0,
            [30.0, 30.0, 30.0],
            Material::Card,
        );
    }
    b.flat(
        vec![rounded_rect(w + 0.04, d + 0.04, 0.05)],
        h * 0.25,
        0.0,
        0.0,
        h * 0.3,
        0.0,
        label,
        Material::Card,
    );
    Design {
        spec: *spec,
        model: Model { parts: b.parts },
        size: r.random_range(0.95..1.2),
    }
}

fn tray(spec: &DesignSpec) -> Design {
    let mut r = rng::rng(spec.seed, "tray", 0);
    let mut rc = rng::rng(spec.color_seed, "tray-color", 0);
    let colors = [
        [70.0, 80.0, 96.0],
        [40.0, 40.0, 44.0],
        [150.0, 110.0, 70.0],
        [200.0, 200.0, 196.0],
        [40.0, 90.0, 150.0],
        [150.0, 40.0, 40.0],
    ];
    let c = colors[rc.random_range(0..colors.len())];
    let floor = [c[0] * 0.8, c[1] * 0.8, c[2] * 0.8];
    let (w, d) = (r.random_range(7.0..9.0f32), r.random_range(5.0..6.5f32));
    let (wall, hgt) = (0.25f32, r.random_range(0.8..1.3f32));
    let mut b = Builder { parts: Vec::new() };
    b.flat(
        vec![rounded_rect(w, d, 0.4)],
        0.2,
        0.0,
        0.0,
        0.0,
        0.0,
        floor,
        Material::Plastic,
    );
    let mut ring = vec![
        rounded_rect(w, d, 0.4),
        rounded_rect(w - 2.0 * wall, d - 2.0 * wall, 0.3),
    ];
    ring[1].reverse();
    b.flat(ring, hgt, 0.0, 0.0, 0.0, 0.0, c, Material::Plastic);
    Design {
        spec: *spec,
        model: Model { parts: b.parts },
        size: 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn designs_are_deterministic_and_seed_dependent() {
        let s = DesignSpec {
            kind: DesignKind::Assembly,
            seed: 5,
            color_seed: 9,
        };
        let a = build(&s);
        let b = build(&s);
        assert_eq!(a.model.parts.len(), b.model.parts.len());
        assert_eq!(a.model.parts[0].contours, b.model.parts[0].contours);
        let recolored = build(&DesignSpec {
            color_seed: 10,
            ..s
        });
        assert_eq!(
            recolored.model.parts.len(),
            a.model.parts.len(),
            "same layout"
        );
        assert_eq!(recolored.model.parts[0].contours, a.model.parts[0].contours);
        let differing = (0..20u64)
            .filter(|k| {
                build(&DesignSpec { seed: 100 + k, ..s }).model.parts.len() != a.model.parts.len()
            })
            .count();
        assert!(differing > 5, "layouts should vary with the seed");
        for kind in [DesignKind::Mug, DesignKind::Box, DesignKind::Tray] {
            let d = build(&DesignSpec {
                kind,
                seed: 1,
                color_seed: 2,
            });
            assert!(!d.model.parts.is_empty());
        }
    }
}
