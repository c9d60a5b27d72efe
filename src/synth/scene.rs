//! A scene: the table canvas, the objects with their designs and rest poses, and the cache of
//! rendered views.

use std::collections::HashMap;
use std::rc::Rc;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::design::{Design, DesignKind, DesignSpec};
use super::gt::{ObjectInfo, Role};
use super::model::{ViewParams, render};
use super::raster::{Canvas, Placement, ShadowSprite, Sprite, draw_shadow, draw_sprite};
use super::texture::{Table, depth_scale};

/// Two families of views: lying on the table (seen from above at an angle, turned about the
/// object's up axis), and held up in front of the camera (tumbling about a tilted axis).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Family {
    Table,
    Held,
}

impl Family {
    pub fn yaws(self) -> u16 {
        match self {
            Family::Table => 12,
            Family::Held => 16,
        }
    }

    fn elevation(self) -> f32 {
        match self {
            Family::Table => 50f32.to_radians(),
            Family::Held => 32f32.to_radians(),
        }
    }

    /// Turn axis in object space. Held objects tumble about a tilted axis, so a turn shows
    /// the top, the sides and the underside, as a person turning a thing in their hand does.
    fn axis(self) -> [f32; 3] {
        match self {
            Family::Table => [0.0, 0.0, 1.0],
            Family::Held => [0.75, 0.25, 1.0],
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ViewKey {
    pub family: Family,
    pub yaw: u16,
}

impl ViewKey {
    /// The view of `family` nearest to the turn angle `theta` (radians).
    pub fn nearest(family: Family, theta: f32) -> Self {
        let n = family.yaws() as f32;
        let k = (theta / std::f32::consts::TAU * n).round().rem_euclid(n) as u16;
        Self {
            family,
            yaw: k % family.yaws(),
        }
    }

    pub fn angle(&self) -> f32 {
        self.yaw as f32 / self.family.yaws() as f32 * std::f32::consts::TAU
    }
}

/// Where an object is in one frame (canvas pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjPose {
    pub pos: [f32; 2],
    /// Size relative to the object's nominal size (perspective × closeness to the camera).
    pub scale: f32,
    /// In-plane rotation (radians).
    pub angle: f32,
    pub view: ViewKey,
    /// 0 resting on the table … 1 held up to the camera.
    pub lift: f32,
}

pub struct SceneObject {
    pub info: ObjectInfo,
    pub design: Design,
    /// Drawn once into the background (never moves, never behind a moving object).
    pub baked: bool,
    /// Listed in the ground truth (to keep ids) but not in this scene.
    pub hidden: bool,
    pub rest: ObjPose,
}

/// Sprites are rendered this much larger than nominal so that close-ups are not upsampled.
const OVERSCALE: f32 = 1.7;

pub struct View {
    pub sprite: Sprite,
    pub shadow: ShadowSprite,
}

pub struct Scene {
    pub frame_w: u32,
    pub frame_h: u32,
    /// Canvas pixels around the frame for camera motion.
    pub margin: u32,
    /// The table with trays and baked objects (their pixels carry their ids).
    pub bg: Canvas,
    pub table: Table,
    /// Screen radius (px) of a size-1 object at depth scale 1.
    pub unit: f32,
    pub objects: Vec<SceneObject>,
    /// Shadow displacement per unit of object radius (light from upper left).
    pub light_offset: [f32; 2],
    views: HashMap<(usize, ViewKey), Rc<View>>,
    /// Per object: box and pixel count of its id in `bg` (computed on first use after baking).
    baked_stats: Option<Vec<([u32; 4], u64)>>,
}

/// Buffer id of object `index` (0 is "nothing").
pub fn buffer_id(index: usize) -> u8 {
    (index + 1) as u8
}

/// Objects a scene can hold: ids 1..=249 of the buffer; 250.. are hands.
pub const MAX_OBJECTS: usize = 249;

impl Scene {
    pub fn new(
        frame_w: u32,
        frame_h: u32,
        margin: u32,
        bg: Canvas,
        table: Table,
        r: &mut ChaCha8Rng,
    ) -> Self {
        let ang: f32 = r.random_range(0.5..1.1);
        Self {
            frame_w,
            frame_h,
            margin,
            bg,
            table,
            unit: frame_h as f32 * 0.115,
            objects: Vec::new(),
            light_offset: [0.22 * ang.cos(), 0.22 * ang.sin() + 0.1],
            views: HashMap::new(),
            baked_stats: None,
        }
    }

    /// Frame origin on the canvas when the camera is at rest.
    pub fn origin(&self) -> [f32; 2] {
        [self.margin as f32, self.margin as f32]
    }

    pub fn depth_scale(&self, y: f32) -> f32 {
        depth_scale(y, self.table.horizon, (self.margin + self.frame_h) as f32)
    }

    /// [`Scene::depth_scale`] as a function that does not borrow the scene.
    pub fn depth_fn(&self) -> impl Fn(f32) -> f32 + Copy + 'static {
        let (hz, hh) = (self.table.horizon, (self.margin + self.frame_h) as f32);
        move |y| depth_scale(y, hz, hh)
    }

    /// Radius (px) of the object's bounding circle at `scale`.
    pub fn radius(&self, obj: usize, scale: f32) -> f32 {
        self.unit * self.objects[obj].design.size * scale
    }

    pub fn add(
        &mut self,
        id: u32,
        name: String,
        role: Role,
        spec: DesignSpec,
        rest: ObjPose,
    ) -> usize {
        let design = super::design::build(&spec);
        self.objects.push(SceneObject {
            info: ObjectInfo {
                id,
                name,
                role,
                design: spec,
            },
            design,
            baked: false,
            hidden: false,
            rest,
        });
        self.objects.len() - 1
    }

    pub fn view(&mut self, obj: usize, key: ViewKey) -> Rc<View> {
        if let Some(v) = self.views.get(&(obj, key)) {
            return v.clone();
        }
        let d = &self.objects[obj].design;
        let (_, radius) = d.model.center_radius();
        let vp = ViewParams {
            yaw: key.angle(),
            axis: key.family.axis(),
            elevation: key.family.elevation(),
            px_per_unit: self.unit * d.size * OVERSCALE / radius,
            supersample: 3,
        };
        let (sprite, shadow) = render(&d.model, &vp);
        let v = Rc::new(View { sprite, shadow });
        self.views.insert((obj, key), v.clone());
        v
    }

    /// Number of distinct views rendered so far.
    pub fn views_rendered(&self) -> usize {
        self.views.len()
    }

    pub fn placement(&self, pose: &ObjPose, cam: [f32; 2]) -> Placement {
        Placement {
            cx: pose.pos[0] - cam[0],
            cy: pose.pos[1] - cam[1],
            scale: pose.scale / OVERSCALE,
            angle: pose.angle,
        }
    }

    /// Shadow placement: displaced away from the light, more so when lifted.
    fn shadow_placement(&self, obj: usize, pose: &ObjPose, cam: [f32; 2]) -> (Placement, f32) {
        let r = self.radius(obj, pose.scale);
        let h = 0.12 + 1.1 * pose.lift;
        let mut p = self.placement(pose, cam);
        p.cx += self.light_offset[0] * r * h * 2.0;
        p.cy += self.light_offset[1] * r * h * 2.0 + 0.08 * r;
        p.scale *= 1.0 + 0.15 * pose.lift;
        (p, 0.5 - 0.28 * pose.lift)
    }

    pub fn draw_shadow(&mut self, cv: &mut Canvas, obj: usize, pose: &ObjPose, cam: [f32; 2]) {
        let v = self.view(obj, pose.view);
        let (p, strength) = self.shadow_placement(obj, pose, cam);
        draw_shadow(cv, &v.shadow, &p, strength);
    }

    /// Draw the object; returns its unoccluded in-frame area.
    pub fn draw(&mut self, cv: &mut Canvas, obj: usize, pose: &ObjPose, cam: [f32; 2]) -> u64 {
        let v = self.view(obj, pose.view);
        let p = self.placement(pose, cam);
        draw_sprite(cv, &v.sprite, &p, [1.0; 3], Some(buffer_id(obj)))
    }

    /// Draw an object at rest into the background canvas, for good.
    pub fn bake(&mut self, obj: usize) {
        let pose = self.objects[obj].rest;
        let mut bg = std::mem::replace(&mut self.bg, Canvas::new(1, 1, [0.0; 3]));
        self.draw_shadow(&mut bg, obj, &pose, [0.0, 0.0]);
        self.draw(&mut bg, obj, &pose, [0.0, 0.0]);
        self.bg = bg;
        self.objects[obj].baked = true;
        self.baked_stats = None;
    }

    /// Pixels of baked object `obj` inside the frame window at `cam` (its unoccluded area: only
    /// later, per-frame drawing can cover it).
    pub fn baked_area(&mut self, obj: usize, cam: [f32; 2]) -> u64 {
        let n = self.objects.len();
        let bg = &self.bg;
        let stats = self.baked_stats.get_or_insert_with(|| {
            let mut st = vec![([u32::MAX, u32::MAX, 0u32, 0u32], 0u64); n];
            for (i, &id) in bg.ids.iter().enumerate() {
                let k = id as usize;
                if id == 0 || k > n {
                    continue;
                }
                let (x, y) = ((i % bg.w as usize) as u32, (i / bg.w as usize) as u32);
                let (b, c) = &mut st[k - 1];
                *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
                *c += 1;
            }
            st
        });
        let (b, total) = stats[obj];
        if total == 0 {
            return 0;
        }
        let (wx0, wy0) = (cam[0].max(0.0) as u32, cam[1].max(0.0) as u32);
        let (wx1, wy1) = (wx0 + self.frame_w - 1, wy0 + self.frame_h - 1);
        if b[0] >= wx0 && b[1] >= wy0 && b[2] <= wx1 && b[3] <= wy1 {
            return total;
        }
        let id = buffer_id(obj);
        let mut c = 0;
        for y in b[1].max(wy0)..=b[3].min(wy1) {
            for x in b[0].max(wx0)..=b[2].min(wx1) {
                c += (bg.ids[(y * bg.w + x) as usize] == id) as u64;
            }
        }
        c
    }
}

/// Rejection sampling of non-overlapping positions.
pub struct Layout {
    pub taken: Vec<([f32; 2], f32)>,
}

impl Layout {
    pub fn new() -> Self {
        Self { taken: Vec::new() }
    }

    /// A free spot in the box `[x0, y0, x1, y1]` for a disc whose radius is `radius(y)`.
    pub fn place(
        &mut self,
        r: &mut ChaCha8Rng,
        region: [f32; 4],
        radius: impl Fn(f32) -> f32,
        gap: f32,
    ) -> Option<[f32; 2]> {
        for _ in 0..600 {
            let p = [
                r.random_range(region[0]..region[2].max(region[0] + 1.0)),
                r.random_range(region[1]..region[3].max(region[1] + 1.0)),
            ];
            let rad = radius(p[1]);
            let free = self.taken.iter().all(|(q, rq)| {
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                d > (rad + rq) * 0.88 + gap
            });
            if free {
                self.taken.push((p, rad));
                return Some(p);
            }
        }
        None
    }

    pub fn reserve(&mut self, p: [f32; 2], rad: f32) {
        self.taken.push((p, rad));
    }

    /// Free the spot reserved at `p`.
    pub fn release(&mut self, p: [f32; 2]) {
        self.taken.retain(|(q, _)| *q != p);
    }
}

impl Default for Layout {
    fn default() -> Self {
        Self::new()
    }
}

/// A random design of `kind` from the scene seed.
pub fn random_spec(r: &mut ChaCha8Rng, kind: DesignKind) -> DesignSpec {
    DesignSpec {
        kind,
        seed: r.random(),
        color_seed: r.random(),
    }
}
