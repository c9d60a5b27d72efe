//! A planned clip (demonstration or test scene): renders its frames and writes the video, the
//! ground truth and the COCO ground truth into a directory.

use std::path::Path;

use anyhow::{Context, Result};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::util;
use crate::video::encode::{EncodeOptions, Mp4Writer};

use super::gt::{FrameGt, GT_FORMAT, GraspInterval, GroundTruth, SceneKind, SourceDemo, VideoRef};
use super::overlay;
use super::render::{Actors, Effects, FrameInput, Renderer};
use super::scene::Scene;
use super::script::Timeline;

/// How frames are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// H.264 in MP4 (`video.mp4`).
    Mp4,
    /// Lossless PNG frames (`frames/NNNNN.png`).
    Png,
    /// JPEG frames, quality 90 (`frames/NNNNN.jpg`).
    Jpg,
}

impl FrameFormat {
    pub fn name(self) -> &'static str {
        match self {
            FrameFormat::Mp4 => "mp4",
            FrameFormat::Png => "png",
            FrameFormat::Jpg => "jpg",
        }
    }
}

/// Version of the renderer; part of `generator` in the ground truth. Bump when the pixels or
/// designs a seed produces change.
pub const RENDERER_VERSION: u32 = 1;

pub fn generator() -> String {
    format!(
        "showtell {} synth/{RENDERER_VERSION}",
        env!("CARGO_PKG_VERSION")
    )
}

/// The renderer version in a `generator` string (`… synth/N`).
pub fn renderer_version(generator: &str) -> Option<u32> {
    generator
        .rsplit_once("synth/")
        .and_then(|(_, v)| v.trim().parse().ok())
}

pub struct Clip {
    pub scene: Scene,
    pub timeline: Timeline,
    pub actors: Option<Actors>,
    pub effects: Effects,
    /// Canvas position of each frame's top-left corner.
    pub cams: Vec<[f32; 2]>,
    pub fps: f64,
    pub seed: u64,
    pub preset: String,
    pub kind: SceneKind,
    pub source: Option<SourceDemo>,
    renderer: Renderer,
}

impl Clip {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        scene: Scene,
        timeline: Timeline,
        actors: Option<Actors>,
        effects: Effects,
        cams: Vec<[f32; 2]>,
        fps: f64,
        seed: u64,
        preset: String,
        kind: SceneKind,
        source: Option<SourceDemo>,
        noise_seed: u64,
    ) -> Self {
        let renderer = Renderer::new(scene.frame_w, scene.frame_h, noise_seed);
        Self {
            scene,
            timeline,
            actors,
            effects,
            cams,
            fps,
            seed,
            preset,
            kind,
            source,
            renderer,
        }
    }

    pub fn frame_count(&self) -> usize {
        self.timeline.frames
    }

    pub fn width(&self) -> u32 {
        self.scene.frame_w
    }

    pub fn height(&self) -> u32 {
        self.scene.frame_h
    }

    /// Render frame `t` (any order; motion blur looks one frame back).
    pub fn render(&mut self, t: usize) -> (RgbImage, FrameGt) {
        let tl = &self.timeline;
        let inp = FrameInput {
            index: t,
            timestamp: t as f64 / self.fps,
            poses: &tl.poses[t],
            held: &tl.held[t],
            hands: &tl.hands[t],
            holding: &tl.holding[t],
            prev_hands: t.checked_sub(1).map(|p| &tl.hands[p]),
            cam: self.cams[t],
        };
        self.renderer
            .render(&mut self.scene, self.actors.as_ref(), &self.effects, &inp)
    }

    /// The id buffer of the last rendered frame (object index + 1; 250.. hands).
    pub fn ids(&self) -> &[u8] {
        self.renderer.ids()
    }

    /// Grasp intervals from the timeline, and object ids in order of first grasp.
    pub fn grasps(&self) -> (Vec<GraspInterval>, Vec<u32>) {
        let mut out: Vec<GraspInterval> = Vec::new();
        for (o, obj) in self.scene.objects.iter().enumerate() {
            let mut cur: Option<GraspInterval> = None;
            for t in 0..self.timeline.frames {
                let now = self.timeline.held[t][o];
                if let (Some(s), Some(g)) = (now, cur.as_mut())
                    && g.hand == s
                {
                    g.last_frame = t;
                    continue;
                }
                out.extend(cur.take());
                cur = now.map(|s| GraspInterval {
                    object: obj.info.id,
                    hand: s,
                    first_frame: t,
                    last_frame: t,
                });
            }
            out.extend(cur);
        }
        out.sort_by_key(|g| (g.first_frame, g.hand.index(), g.object));
        let mut order = Vec::new();
        for g in &out {
            if !order.contains(&g.object) {
                order.push(g.object);
            }
        }
        (out, order)
    }

    /// Render every frame into `dir` (which must exist): the video, `gt.json`, `coco_gt.json`.
    ///
    /// With `sheet`, also a contact sheet of 12 frames with the ground truth drawn on them.
    pub fn write(
        &mut self,
        dir: &Path,
        format: FrameFormat,
        what: &str,
        sheet: Option<&Path>,
    ) -> Result<GroundTruth> {
        let n = self.frame_count();
        let (w, h) = (self.width(), self.height());
        let pb = util::progress(n as u64, what);
        let mut frames = Vec::with_capacity(n);
        let picks = if sheet.is_some() {
            crate::primitives::draw::evenly_spaced(n, 12)
        } else {
            Vec::new()
        };
        let mut tiles = Vec::new();
        let objects: Vec<_> = self.scene.objects.iter().map(|o| o.info.clone()).collect();
        let mut keep = |t: usize, img: &RgbImage, gt: &FrameGt| {
            if picks.contains(&t) {
                let mut im = img.clone();
                overlay::draw_frame_gt(&mut im, &objects, gt);
                tiles.push((im, format!("{t}")));
            }
        };
        let video = match format {
            FrameFormat::Mp4 => {
                let path = dir.join("video.mp4");
                let mut mp4 = Mp4Writer::create(&path, w, h, self.fps, EncodeOptions::default())?;
                for t in 0..n {
                    let (img, gt) = self.render(t);
                    keep(t, &img, &gt);
                    mp4.write(&img)?;
                    frames.push(gt);
                    pb.inc(1);
                }
                mp4.finish()?;
                VideoRef {
                    format: "mp4".into(),
                    path: "video.mp4".into(),
                    sha256: util::sha256_file(&path)?,
                }
            }
            FrameFormat::Png | FrameFormat::Jpg => {
                let fdir = dir.join("frames");
                std::fs::create_dir_all(&fdir)
                    .with_context(|| format!("creating {}", fdir.display()))?;
                let ext = format.name();
                let mut manifest = String::new();
                for t in 0..n {
                    let (img, gt) = self.render(t);
                    keep(t, &img, &gt);
                    let name = format!("{t:05}.{ext}");
                    let bytes = encode_image(&img, format)
                        .with_context(|| format!("encoding frame {name}"))?;
                    util::atomic_write(&fdir.join(&name), &bytes)?;
                    manifest.push_str(&format!("{name} {}\n", util::sha256_bytes(&bytes)));
                    frames.push(gt);
                    pb.inc(1);
                }
                VideoRef {
                    format: ext.into(),
                    path: "frames".into(),
                    sha256: util::sha256_bytes(manifest.as_bytes()),
                }
            }
        };
        pb.finish_and_clear();
        if let Some(p) = sheet {
            util::save_image(p, &overlay::sheet(&tiles))?;
        }
        let (grasps, grasp_order) = self.grasps();
        let gt = GroundTruth {
            format: GT_FORMAT.into(),
            generator: generator(),
            synthetic: true,
            kind: self.kind,
            seed: self.seed,
            preset: self.preset.clone(),
            width: w,
            height: h,
            fps: self.fps,
            frame_count: n,
            video,
            source_demo: self.source.clone(),
            objects: self.scene.objects.iter().map(|o| o.info.clone()).collect(),
            frames,
            grasps,
            grasp_order,
        };
        gt.validate()
            .context("internal error: generated ground truth is inconsistent")?;
        util::write_json(&dir.join("gt.json"), &gt)?;
        util::write_json(&dir.join("coco_gt.json"), &gt.to_coco(0, ""))?;
        Ok(gt)
    }
}

fn encode_image(img: &RgbImage, format: FrameFormat) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    match format {
        FrameFormat::Png => {
            let enc = image::codecs::png::PngEncoder::new_with_quality(
                &mut buf,
                image::codecs::png::CompressionType::Fast,
                image::codecs::png::FilterType::Adaptive,
            );
            img.write_with_encoder(enc)?;
        }
        FrameFormat::Jpg => {
            let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 90);
            img.write_with_encoder(enc)?;
        }
        FrameFormat::Mp4 => anyhow::bail!("MP4 frames are not encoded one by one"),
    }
    Ok(buf)
}
