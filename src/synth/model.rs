//! A tiny 3-D parts model (extruded 2-D profiles with holes) and a z-buffered, supersampled
//! orthographic renderer that turns it into view sprites.
//!
//! Views are rendered once per (object, view) and cached; frames only composite sprites. The
//! renderer is exact enough for what detectors see (faces, holes, shading, silhouettes) and
//! needs no GPU or mesh library.

use super::raster::{ShadowSprite, Sprite, box_blur};

pub type V3 = [f32; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn mul(a: V3, k: f32) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}
fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn normalize(a: V3) -> V3 {
    let l = dot(a, a).sqrt().max(1e-12);
    mul(a, 1.0 / l)
}

/// Surface finish; sets the specular response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    Plastic,
    Metal,
    Rubber,
    Ceramic,
    Card,
}

impl Material {
    /// (specular strength, shininess)
    fn spec(self) -> (f32, f32) {
        match self {
            Material::Plastic => (0.28, 24.0),
            Material::Metal => (0.65, 40.0),
            Material::Rubber => (0.06, 8.0),
            Material::Ceramic => (0.40, 50.0),
            Material::Card => (0.04, 6.0),
        }
    }
}

/// A flat profile (outer contour plus holes, in the part's `u, v` plane) extruded by `depth`
/// along `n = u × v`, placed at `origin` in object space (x right, y away, z up; units ≈ one
/// construction-kit hole pitch).
#[derive(Clone, Debug)]
pub struct Part {
    pub contours: Vec<Vec<[f32; 2]>>,
    pub depth: f32,
    pub origin: V3,
    pub u: V3,
    pub v: V3,
    pub color: [f32; 3],
    pub material: Material,
}

impl Part {
    /// Orient contours so walls face outwards: the outer contour counter-clockwise, holes
    /// clockwise (the first contour is the outer one).
    pub fn new(
        mut contours: Vec<Vec<[f32; 2]>>,
        depth: f32,
        origin: V3,
        u: V3,
        v: V3,
        color: [f32; 3],
        material: Material,
    ) -> Self {
        for (k, c) in contours.iter_mut().enumerate() {
            let area = signed_area(c);
            if (k == 0 && area < 0.0) || (k > 0 && area > 0.0) {
                c.reverse();
            }
        }
        Self {
            contours,
            depth,
            origin,
            u: normalize(u),
            v: normalize(v),
            color,
            material,
        }
    }

    fn n(&self) -> V3 {
        normalize(cross(self.u, self.v))
    }

    fn point(&self, p: [f32; 2], w: f32) -> V3 {
        add(
            add(self.origin, add(mul(self.u, p[0]), mul(self.v, p[1]))),
            mul(self.n(), w),
        )
    }
}

pub fn signed_area(c: &[[f32; 2]]) -> f32 {
    let mut a = 0.0;
    for i in 0..c.len() {
        let (p, q) = (c[i], c[(i + 1) % c.len()]);
        a += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * a
}

#[derive(Clone, Debug, Default)]
pub struct Model {
    pub parts: Vec<Part>,
}

impl Model {
    /// Centre of the bounding box and the radius of the bounding sphere around it.
    pub fn center_radius(&self) -> (V3, f32) {
        let mut lo = [f32::MAX; 3];
        let mut hi = [f32::MIN; 3];
        for p in &self.parts {
            for c in &p.contours {
                for q in c {
                    for w in [0.0, p.depth] {
                        let x = p.point(*q, w);
                        for k in 0..3 {
                            lo[k] = lo[k].min(x[k]);
                            hi[k] = hi[k].max(x[k]);
                        }
                    }
                }
            }
        }
        if lo[0] > hi[0] {
            return ([0.0; 3], 1.0);
        }
        let c = mul(add(lo, hi), 0.5);
        let mut r2 = 0.0f32;
        for p in &self.parts {
            for cc in &p.contours {
                for q in cc {
                    for w in [0.0, p.depth] {
                        let x = p.point(*q, w);
                        let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
                        r2 = r2.max(dot(d, d));
                    }
                }
            }
        }
        (c, r2.sqrt().max(1e-3))
    }
}

/// Camera for one view: the object turned by `yaw` about `axis` (object space; `[0, 0, 1]` is
/// its up axis), seen from `elevation` (radians above the table plane), orthographic,
/// `px_per_unit` sprite pixels per model unit.
#[derive(Clone, Copy, Debug)]
pub struct ViewParams {
    pub yaw: f32,
    pub axis: V3,
    pub elevation: f32,
    pub px_per_unit: f32,
    pub supersample: u32,
}

/// Light direction in world space (towards the light): above, a little left and in front.
const LIGHT: V3 = [-0.42, -0.38, 0.82];

struct Face {
    pts: Vec<Vec<[f32; 3]>>,
    color: [f32; 3],
}

/// Render `model` into a sprite (anchor = the model centre) and its blurred shadow silhouette.
pub fn render(model: &Model, vp: &ViewParams) -> (Sprite, ShadowSprite) {
    let (center, radius) = model.center_radius();
    let ss = vp.supersample.max(1);
    let side = (2.0 * radius * vp.px_per_unit).ceil() as u32 + 4;
    let big = (side * ss) as usize;
    let scale = vp.px_per_unit * ss as f32;
    let (sy, cy) = vp.yaw.sin_cos();
    let (se, ce) = vp.elevation.sin_cos();
    // Camera basis in world space: right, screen-up, view direction (into the scene).
    let up = [0.0, se, ce];
    let view_dir = [0.0, ce, -se];
    let to_cam = mul(view_dir, -1.0);
    let light = normalize(LIGHT);
    let half = normalize(add(light, to_cam));
    // Rodrigues' rotation about the turn axis.
    let k = normalize(vp.axis);
    let rot = |p: V3| -> V3 {
        let kxp = cross(k, p);
        let kdp = dot(k, p) * (1.0 - cy);
        [
            p[0] * cy + kxp[0] * sy + k[0] * kdp,
            p[1] * cy + kxp[1] * sy + k[1] * kdp,
            p[2] * cy + kxp[2] * sy + k[2] * kdp,
        ]
    };
    let project = |p: V3| -> [f32; 3] {
        let q = rot([p[0] - center[0], p[1] - center[1], p[2] - center[2]]);
        let x = q[0];
        let y = -(q[1] * up[1] + q[2] * up[2]);
        let z = q[1] * view_dir[1] + q[2] * view_dir[2];
        [
            x * scale + big as f32 * 0.5,
            y * scale + big as f32 * 0.5,
            z,
        ]
    };
    let shade = |n_obj: V3, part: &Part| -> Option<[f32; 3]> {
        let n = rot(n_obj);
        if dot(n, to_cam) <= 1e-4 {
            return None;
        }
        let lambert = dot(n, light).max(0.0);
        let (ks, sh) = part.material.spec();
        let spec = ks * dot(n, half).max(0.0).powf(sh) * 255.0;
        let k = 0.36 + 0.64 * lambert;
        Some([
            (part.color[0] * k + spec).min(255.0),
            (part.color[1] * k + spec).min(255.0),
            (part.color[2] * k + spec).min(255.0),
        ])
    };

    let mut faces: Vec<Face> = Vec::new();
    for part in &model.parts {
        let n = part.n();
        // Caps: front (w = depth, normal +n) and back (w = 0, normal -n).
        for (w, nn) in [(part.depth, n), (0.0, mul(n, -1.0))] {
            if let Some(color) = shade(nn, part) {
                let pts = part
                    .contours
                    .iter()
                    .map(|c| c.iter().map(|q| project(part.point(*q, w))).collect())
                    .collect();
                faces.push(Face { pts, color });
            }
        }
        // Walls: one quad per contour edge, normal to the right of the edge.
        for c in &part.contours {
            for i in 0..c.len() {
                let (p, q) = (c[i], c[(i + 1) % c.len()]);
                let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
                let l = (dx * dx + dy * dy).sqrt();
                if l < 1e-6 {
                    continue;
                }
                let n2 = add(mul(part.u, dy / l), mul(part.v, -dx / l));
                if let Some(color) = shade(n2, part) {
                    let quad = vec![
                        project(part.point(p, 0.0)),
                        project(part.point(q, 0.0)),
                        project(part.point(q, part.depth)),
                        project(part.point(p, part.depth)),
                    ];
                    faces.push(Face {
                        pts: vec![quad],
                        color,
                    });
                }
            }
        }
    }

    let mut color = vec![[0.0f32; 3]; big * big];
    let mut zbuf = vec![f32::INFINITY; big * big];
    for f in &faces {
        fill_face(f, big, &mut color, &mut zbuf);
    }

    // Downsample: premultiplied average colour, coverage as alpha.
    let n = side as usize;
    let mut rgba = vec![[0u8; 4]; n * n];
    let mut sil = vec![0.0f32; n * n];
    let inv = 1.0 / (ss * ss) as f32;
    for y in 0..n {
        for x in 0..n {
            let (mut c, mut a) = ([0.0f32; 3], 0.0f32);
            for j in 0..ss as usize {
                for i in 0..ss as usize {
                    let k = (y * ss as usize + j) * big + x * ss as usize + i;
                    if zbuf[k].is_finite() {
                        a += 1.0;
                        for ch in 0..3 {
                            c[ch] += color[k][ch];
                        }
                    }
                }
            }
            rgba[y * n + x] = [
                (c[0] * inv).round().min(255.0) as u8,
                (c[1] * inv).round().min(255.0) as u8,
                (c[2] * inv).round().min(255.0) as u8,
                (a * inv * 255.0).round() as u8,
            ];
            sil[y * n + x] = a * inv;
        }
    }
    // Shadow: the silhouette, blurred by about a twentieth of the object.
    let blur = ((side as f32) * 0.05).round().max(1.0) as usize;
    box_blur(&mut sil, n, n, blur, 3);
    let alpha = sil
        .iter()
        .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect();
    let anchor = [side as f32 * 0.5, side as f32 * 0.5];
    (
        Sprite::new(side, side, rgba, anchor),
        ShadowSprite::new(side, side, alpha, anchor),
    )
}

/// Scanline fill of a planar polygon with holes (even-odd), depth-tested.
fn fill_face(f: &Face, size: usize, color: &mut [[f32; 3]], zbuf: &mut [f32]) {
    // Plane depth z = z0 + gx (x - x0) + gy (y - y0) from Newell's normal of the outer contour.
    let outer = &f.pts[0];
    if outer.len() < 3 {
        return;
    }
    let mut nrm = [0.0f32; 3];
    for i in 0..outer.len() {
        let (p, q) = (outer[i], outer[(i + 1) % outer.len()]);
        nrm[0] += (p[1] - q[1]) * (p[2] + q[2]);
        nrm[1] += (p[2] - q[2]) * (p[0] + q[0]);
        nrm[2] += (p[0] - q[0]) * (p[1] + q[1]);
    }
    if nrm[2].abs() < 1e-6 {
        return; // edge-on
    }
    let p0 = outer[0];
    let gx = -nrm[0] / nrm[2];
    let gy = -nrm[1] / nrm[2];
    let (mut ymin, mut ymax) = (f32::MAX, f32::MIN);
    for c in &f.pts {
        for p in c {
            ymin = ymin.min(p[1]);
            ymax = ymax.max(p[1]);
        }
    }
    let y0 = (ymin - 0.5).ceil().max(0.0) as usize;
    let y1 = ((ymax - 0.5).floor() as i64).min(size as i64 - 1);
    if y1 < y0 as i64 {
        return;
    }
    let mut xs: Vec<f32> = Vec::with_capacity(16);
    for y in y0..=y1 as usize {
        let yc = y as f32 + 0.5;
        xs.clear();
        for c in &f.pts {
            for i in 0..c.len() {
                let (a, b) = (c[i], c[(i + 1) % c.len()]);
                if (a[1] <= yc && yc < b[1]) || (b[1] <= yc && yc < a[1]) {
                    xs.push(a[0] + (yc - a[1]) * (b[0] - a[0]) / (b[1] - a[1]));
                }
            }
        }
        xs.sort_by(|a, b| a.total_cmp(b));
        for pair in xs.chunks_exact(2) {
            let xa = (pair[0] - 0.5).ceil().max(0.0) as usize;
            let xb = ((pair[1] - 0.5).floor() as i64).min(size as i64 - 1);
            if xb < xa as i64 {
                continue;
            }
            for x in xa..=xb as usize {
                let z = p0[2] + gx * (x as f32 + 0.5 - p0[0]) + gy * (yc - p0[1]);
                let k = y * size + x;
                // A small bias lets caps win over the walls they share an edge with.
                if z < zbuf[k] - 1e-5 {
                    zbuf[k] = z;
                    color[k] = f.color;
                }
            }
        }
    }
}

/// Polygon approximating a circle (counter-clockwise).
pub fn circle(cx: f32, cy: f32, r: f32, n: usize) -> Vec<[f32; 2]> {
    (0..n)
        .map(|i| {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            [cx + r * a.cos(), cy + r * a.sin()]
        })
        .collect()
}

/// Rectangle with rounded corners (counter-clockwise), centred at the origin.
pub fn rounded_rect(w: f32, h: f32, r: f32) -> Vec<[f32; 2]> {
    let r = r.min(w * 0.5).min(h * 0.5);
    let (hx, hy) = (w * 0.5 - r, h * 0.5 - r);
    let mut pts = Vec::new();
    let corners = [
        (hx, hy, 0.0f32),
        (-hx, hy, 90.0),
        (-hx, -hy, 180.0),
        (hx, -hy, 270.0),
    ];
    for (cx, cy, a0) in corners {
        for k in 0..=5 {
            let a = (a0 + k as f32 * 18.0).to_radians();
            pts.push([cx + r * a.cos(), cy + r * a.sin()]);
        }
    }
    pts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> Model {
        Model {
            parts: vec![Part::new(
                vec![vec![[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]],
                2.0,
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [200.0, 50.0, 50.0],
                Material::Plastic,
            )],
        }
    }

    #[test]
    fn top_down_cube_is_a_square() {
        let vp = ViewParams {
            yaw: 0.0,
            axis: [0.0, 0.0, 1.0],
            elevation: std::f32::consts::FRAC_PI_2,
            px_per_unit: 10.0,
            supersample: 2,
        };
        let (s, sh) = render(&cube(), &vp);
        let covered = s.rgba.iter().filter(|p| p[3] >= 128).count();
        assert!((covered as i32 - 400).abs() <= 44, "covered {covered}");
        assert_eq!((s.w, s.h), (sh.w, sh.h));
        // The top cap faces the light: brighter than ambient only.
        let c = s.rgba[(s.h / 2 * s.w + s.w / 2) as usize];
        assert!(c[0] as f32 > 200.0 * 0.6, "{c:?}");
    }

    #[test]
    fn oblique_view_shows_two_faces_and_holes_show_through() {
        let vp = ViewParams {
            yaw: 0.5,
            axis: [0.0, 0.0, 1.0],
            elevation: 0.6,
            px_per_unit: 10.0,
            supersample: 2,
        };
        let (s, _) = render(&cube(), &vp);
        let mut shades: Vec<u8> = s
            .rgba
            .iter()
            .filter(|p| p[3] == 255)
            .map(|p| p[0])
            .collect();
        shades.sort();
        shades.dedup();
        assert!(
            shades.len() >= 2,
            "faces should be shaded differently: {shades:?}"
        );

        let plate = Model {
            parts: vec![Part::new(
                vec![rounded_rect(4.0, 4.0, 0.3), circle(0.0, 0.0, 1.0, 24)],
                0.3,
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [50.0, 50.0, 200.0],
                Material::Plastic,
            )],
        };
        let top = ViewParams {
            yaw: 0.0,
            axis: [0.0, 0.0, 1.0],
            elevation: std::f32::consts::FRAC_PI_2,
            px_per_unit: 10.0,
            supersample: 2,
        };
        let (s, _) = render(&plate, &top);
        let mid = s.rgba[(s.h / 2 * s.w + s.w / 2) as usize];
        assert_eq!(mid[3], 0, "the hole is see-through");
        let off = s.rgba[(s.h / 2 * s.w + s.w / 2 + 15) as usize];
        assert_eq!(off[3], 255);
    }
}
