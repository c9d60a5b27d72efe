//! The tracker end to end: descriptors for every frame once, then one forward and one backward
//! pass carrying all seeds at the same time.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::features::{FeatureConfig, FeatureExtractor, FeatureStore, FrameFeatures};
use super::propagate::{PassSeed, PassTimings, PropagationParams, run_pass};
use super::{Direction, SeedRef, Track, TrackPoint, TrackSet, VideoRef};
use crate::primitives::Mask;
use crate::sodc::seed::SeedSet;

/// Name and version written into every track set this tracker makes.
pub const PRODUCER: &str = concat!(
    "showtell ",
    env!("CARGO_PKG_VERSION"),
    " track: label propagation on EfficientNet-Lite0 c3+c4, wide search on jumps, keyframes (v3)"
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackerConfig {
    pub features: FeatureConfig,
    pub propagation: PropagationParams,
}

/// Where the time went (milliseconds).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    pub frames: usize,
    /// Frames whose descriptors came from the disk cache.
    pub cached_frames: usize,
    pub decode_ms: f64,
    pub backbone_ms: f64,
    pub forward: PassTimings,
    pub backward: PassTimings,
    /// Wall time of the passes (`track_all` runs its two at the same time, so their own times
    /// overlap).
    pub passes_ms: f64,
    pub total_ms: f64,
}

impl Timings {
    /// One line per stage, per frame and per track-frame.
    pub fn summary(&self) -> String {
        let per = |v: f64, n: usize| if n == 0 { 0.0 } else { v / n as f64 };
        let mut all = self.forward.clone();
        all.add(&self.backward);
        let computed = self.frames - self.cached_frames;
        format!(
            "{} frames ({} from the feature cache): decode {:.1} ms/frame, backbone {:.1} ms/frame computed; \
             passes {:.1} ms/frame wall; {} pass-frames: affinity {:.1} ms, feature load {:.1} ms, \
             wide search on {} ({:.1} ms each, {} tracks carried); {} track-frames: propagation {:.3} ms, \
             mask+RLE {:.3} ms, re-acquisition {:.3} ms ({} re-acquired); total {:.1} s",
            self.frames,
            self.cached_frames,
            per(self.decode_ms, self.frames),
            per(self.backbone_ms, computed),
            per(self.passes_ms, self.frames),
            all.frames,
            per(all.affinity_ms, all.frames),
            per(all.features_ms, all.frames),
            all.coarse_frames,
            per(all.coarse_ms, all.coarse_frames),
            all.coarse_rescues,
            all.track_frames,
            per(all.propagate_ms, all.track_frames),
            per(all.output_ms, all.track_frames),
            per(all.reacquire_ms, all.track_frames),
            all.reacquisitions,
            self.total_ms / 1e3
        )
    }
}

/// Phase 1: descriptors of every frame into `store` (frames already there are not recomputed).
/// `frames` yields `(frame number, image)` in order.
///
/// Frames go through the backbone as many at a time as the rayon pool has threads (measured
/// with tract, whose depthwise convolutions did not split across threads: 87 → ~60 ms per
/// 640-wide frame on 2 cores). The native runner (`models::effnet_native`) splits its layers
/// over the same pool, so a short last batch still uses every core.
pub fn compute_features(
    frames: impl Iterator<Item = Result<(u32, RgbImage)>>,
    extractor: &FeatureExtractor,
    store: &FeatureStore,
    timings: &mut Timings,
    on_frame: &(dyn Fn() + Sync),
) -> Result<u32> {
    use rayon::prelude::*;
    let batch_len = rayon::current_num_threads().max(1);
    let mut n = 0u32;
    let mut frames = frames.peekable();
    while frames.peek().is_some() {
        let t = Instant::now();
        let mut batch = Vec::with_capacity(batch_len);
        while batch.len() < batch_len {
            let Some(item) = frames.next() else { break };
            let (frame, img) = item?;
            ensure!(
                frame == n + batch.len() as u32,
                "frames out of order: got {frame}, expected {}",
                n + batch.len() as u32
            );
            if store.get(frame)?.is_some() {
                timings.cached_frames += 1;
                batch.push((frame, None));
            } else {
                batch.push((frame, Some(img)));
            }
        }
        timings.decode_ms += ms(t);
        let s = Instant::now();
        let computed: Vec<Result<(u32, Option<FrameFeatures>)>> = batch
            .into_par_iter()
            .map(|(frame, img)| {
                let Some(img) = img else {
                    return Ok((frame, None));
                };
                let f = extractor
                    .extract(&img)
                    .with_context(|| format!("descriptors of frame {frame}"))?;
                Ok((frame, Some(f)))
            })
            .collect();
        let mut any = false;
        for c in computed {
            let (_, f) = c?;
            any |= f.is_some();
            n += 1;
            timings.frames += 1;
            on_frame();
            if let Some(f) = f {
                store.put(n - 1, &f)?;
            }
        }
        if any {
            timings.backbone_ms += ms(s);
        }
    }
    ensure!(n > 0, "the video has no frames");
    Ok(n)
}

/// Phase 2: both passes. `seeds[i]` becomes tracks `2i` (forward) and `2i + 1` (backward).
pub fn track_all(
    seeds: &[(SeedRef, PassSeed)],
    num_frames: u32,
    store: &FeatureStore,
    out_size: (u32, u32),
    p: &PropagationParams,
    timings: &mut Timings,
    on_frame: &(dyn Fn() + Sync),
) -> Result<Vec<Track>> {
    let pass_seeds: Vec<PassSeed> = seeds.iter().map(|(_, s)| s.clone()).collect();
    let get = |f: u32| -> Result<Arc<FrameFeatures>> { store.load(f) };
    let forward: Vec<u32> = (0..num_frames).collect();
    let backward: Vec<u32> = (0..num_frames).rev().collect();
    // The passes are independent: run together, the serial parts of one (feature loads, mask
    // encoding) overlap the parallel parts of the other.
    let wall = Instant::now();
    let (fwd, bwd) = rayon::join(
        || run_pass(&forward, &pass_seeds, &get, out_size, p, on_frame),
        || run_pass(&backward, &pass_seeds, &get, out_size, p, on_frame),
    );
    timings.passes_ms = ms(wall);
    let (fw, tf) = fwd?;
    let (bw, tb) = bwd?;
    timings.forward = tf;
    timings.backward = tb;
    let mut tracks = Vec::with_capacity(2 * seeds.len());
    for (i, ((sref, _), (f, b))) in seeds.iter().zip(fw.into_iter().zip(bw)).enumerate() {
        for (dir, points) in [(Direction::Forward, f), (Direction::Backward, b)] {
            tracks.push(Track {
                id: (2 * i + (dir == Direction::Backward) as usize) as u32,
                seed: sref.clone(),
                direction: dir,
                points,
            });
        }
    }
    Ok(tracks)
}

/// The pass seeds of a seed set: masks decoded (a seed with only a box is its filled box).
pub fn pass_seeds(set: &SeedSet) -> Result<Vec<(SeedRef, PassSeed)>> {
    let (w, h) = (set.video.width, set.video.height);
    set.seeds
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mask = match &s.mask {
                Some(m) => Mask::from_coco(m).with_context(|| format!("seeds[{i}]: mask"))?,
                None => Mask::from_box(w, h, &s.bbox),
            };
            Ok((
                SeedRef {
                    frame: s.frame,
                    index: i as u32,
                    hand: s.hand,
                    score: s.score,
                },
                PassSeed {
                    frame: s.frame,
                    mask,
                    score: s.score,
                },
            ))
        })
        .collect()
}

/// Assemble the track set (video record from the seeds, hands carried through).
pub fn track_set(seeds: &SeedSet, video: VideoRef, tracks: Vec<Track>) -> Result<TrackSet> {
    let mut set = TrackSet::new(video, PRODUCER, tracks);
    set.hands = seeds.hands.clone();
    set.models = seeds.models.clone();
    set.validate()?;
    Ok(set)
}

/// Points of a single forward track as per-frame masks (`None` where lost).
pub fn masks_of(points: &[TrackPoint], num_frames: u32, size: (u32, u32)) -> Result<Vec<Mask>> {
    let mut out = vec![Mask::new(size.0, size.1); num_frames as usize];
    for p in points {
        out[p.frame as usize] = p.decode_mask(size.0, size.1)?;
    }
    Ok(out)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The tracker as a library call: descriptors of every frame (into `store`, so a re-run with
/// the same store skips the backbone), then both passes for every seed of `seeds`.
///
/// `frames` yields the video's frames in order, exactly the frames the seeder saw (same rate and
/// size as `seeds.video`); a [`crate::video::VideoSource`] maps to it with
/// `src.map(|f| f.map(|f| f.image).map_err(anyhow::Error::from))`, a `Vec<RgbImage>` with
/// `v.into_iter().map(Ok)`. The track set's video record is `seeds.video`; hands are carried.
pub fn track_seeds(
    frames: impl Iterator<Item = Result<RgbImage>>,
    seeds: &SeedSet,
    extractor: &FeatureExtractor,
    cfg: &TrackerConfig,
    store: &FeatureStore,
    show_progress: bool,
) -> Result<(TrackSet, Timings)> {
    let start = Instant::now();
    seeds.validate()?;
    let v = &seeds.video;
    let n = v.num_frames as u64;
    let bar = |len: u64, what: &str| {
        if show_progress {
            crate::util::progress(len, what)
        } else {
            indicatif::ProgressBar::hidden()
        }
    };
    let mut timings = Timings::default();
    let pb = bar(n, "features");
    let size = (v.width, v.height);
    let frames = frames.enumerate().map(|(i, f)| {
        let img = f.with_context(|| format!("reading frame {i}"))?;
        ensure!(
            img.dimensions() == size,
            "frame {i} is {}x{}, the seeds were made on {}x{} frames",
            img.width(),
            img.height(),
            size.0,
            size.1
        );
        Ok((i as u32, img))
    });
    let num = compute_features(frames, extractor, store, &mut timings, &|| pb.inc(1))?;
    pb.finish_and_clear();
    ensure!(
        num == v.num_frames,
        "the video yields {num} frames, the seed set describes {}",
        v.num_frames
    );
    let pass = pass_seeds(seeds)?;
    let pb = bar(2 * n, "tracking");
    let tracks = track_all(
        &pass,
        num,
        store,
        size,
        &cfg.propagation,
        &mut timings,
        &|| pb.inc(1),
    )?;
    pb.finish_and_clear();
    let set = track_set(seeds, v.clone(), tracks)?;
    timings.total_ms = ms(start);
    Ok((set, timings))
}
