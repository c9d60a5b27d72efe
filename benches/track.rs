//! Tracker speed, as the pipeline runs it: descriptors for every frame (frames through the
//! backbone in parallel), then the forward and the backward pass together over all seeds — ms per
//! video frame, so both passes are in it. Per configuration (full analysis size, and frames
//! analysed at ≤ 640 px), at 854×480 (DAVIS's size) and 640×480, with 1 and 100 seeds (the
//! difference is what one more seed costs). Medians of 3 runs after a warm-up.
//!
//! `cargo bench --bench track` — needs EfficientNet-Lite0 (fetched on first use) and
//! `../shared/data/davis2016` (real frames: blackswan, resized for 640×480).

use std::path::Path;
use std::time::Instant;

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use showtell::models::{ModelId, ensure};
use showtell::primitives::{BBox, Mask};
use showtell::sodc::track::SeedRef;
use showtell::sodc::track::features::{FeatureConfig, FeatureExtractor, FeatureStore};
use showtell::sodc::track::propagate::PassSeed;
use showtell::sodc::track::run::{Timings, TrackerConfig, compute_features, track_all};

const FRAMES: usize = 30;
const RUNS: usize = 3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn frames(w: u32, h: u32) -> Vec<RgbImage> {
    let dir = Path::new("../shared/data/davis2016/JPEGImages/blackswan");
    (0..FRAMES)
        .map(|i| {
            let img = image::open(dir.join(format!("{i:05}.jpg")))
                .expect("DAVIS frame (../shared/data/davis2016)")
                .to_rgb8();
            if img.dimensions() == (w, h) {
                img
            } else {
                image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle)
            }
        })
        .collect()
}

fn seeds(n: usize, w: u32, h: u32) -> Vec<PassSeed> {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    (0..n)
        .map(|_| {
            let (bw, bh) = (rng.random_range(60.0..160.0), rng.random_range(60.0..160.0));
            let x = rng.random_range(0.0..w as f32 - bw);
            let y = rng.random_range(0.0..h as f32 - bh);
            PassSeed {
                frame: 0,
                mask: Mask::from_box(w, h, &BBox::new(x, y, x + bw, y + bh)),
                score: 1.0,
            }
        })
        .collect()
}

fn seed_refs(s: Vec<PassSeed>) -> Vec<(SeedRef, PassSeed)> {
    s.into_iter()
        .enumerate()
        .map(|(i, p)| {
            (
                SeedRef {
                    frame: p.frame,
                    index: i as u32,
                    hand: None,
                    score: p.score,
                },
                p,
            )
        })
        .collect()
}

fn main() {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    showtell::models::runtime::set_threads(threads);
    let paths = ensure(&[ModelId::EfficientNetLite0]).expect("fetching EfficientNet-Lite0");
    println!(
        "track bench: {FRAMES} real frames (DAVIS blackswan), {threads} threads, both passes, median of {RUNS}"
    );
    println!(
        "{:>16} {:>9} {:>6} {:>12} {:>12} {:>12} {:>13} {:>15}",
        "config",
        "size",
        "seeds",
        "backbone ms",
        "affinity ms",
        "per-seed ms",
        "tracking ms",
        "total ms/frame"
    );
    let configs = [
        ("default", FeatureConfig::default()),
        (
            "analysis<=640",
            FeatureConfig {
                max_side: Some(640),
                ..FeatureConfig::default()
            },
        ),
    ];
    for (name, fc) in configs {
        let cfg = TrackerConfig {
            features: fc,
            ..TrackerConfig::default()
        };
        let ex = FeatureExtractor::load(&paths, cfg.features.clone()).expect("backbone");
        for (w, h) in [(854u32, 480u32), (640, 480)] {
            let imgs = frames(w, h);
            let mut backbone = Vec::new();
            let mut store = FeatureStore::memory();
            for run in 0..=RUNS {
                store = FeatureStore::memory();
                let mut t = Timings::default();
                let it = imgs
                    .iter()
                    .enumerate()
                    .map(|(i, f)| Ok((i as u32, f.clone())));
                let s = Instant::now();
                compute_features(it, &ex, &store, &mut t, &|| {}).expect("descriptors");
                if run > 0 {
                    backbone.push(s.elapsed().as_secs_f64() * 1e3 / FRAMES as f64);
                }
            }
            let bb = median(backbone);
            let mut per_frame = Vec::new();
            for n in [1usize, 100] {
                let pass = seed_refs(seeds(n, w, h));
                let (mut wall, mut aff) = (Vec::new(), Vec::new());
                for run in 0..=RUNS {
                    let mut t = Timings::default();
                    let s = Instant::now();
                    track_all(
                        &pass,
                        FRAMES as u32,
                        &store,
                        (w, h),
                        &cfg.propagation,
                        &mut t,
                        &|| {},
                    )
                    .expect("passes");
                    if run > 0 {
                        wall.push(s.elapsed().as_secs_f64() * 1e3 / FRAMES as f64);
                        aff.push((t.forward.affinity_ms + t.backward.affinity_ms) / FRAMES as f64);
                    }
                }
                let wall = median(wall);
                per_frame.push(wall);
                let per_seed = if n > 1 {
                    format!("{:.3}", (wall - per_frame[0]) / (n - 1) as f64)
                } else {
                    "-".into()
                };
                println!(
                    "{:>16} {:>9} {:>6} {:>12.1} {:>12.1} {:>12} {:>13.1} {:>15.1}",
                    name,
                    format!("{w}x{h}"),
                    n,
                    bb,
                    median(aff),
                    per_seed,
                    wall,
                    bb + wall
                );
            }
        }
    }
}
