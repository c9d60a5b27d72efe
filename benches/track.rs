//! Tracker speed: ms per frame at 640×480 and 854×480 with 1, 10 and 100 seeds, split into the
//! backbone (once per frame, shared), the affinity (once per frame, shared) and the per-seed
//! propagation + mask encoding — to show what one more seed costs.
//!
//! `cargo bench --bench track` — needs EfficientNet-Lite0 (fetched on first use) and
//! `../shared/data/davis2016` (real frames: blackswan, resized for 640×480).

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use showtell::models::{ModelId, ensure};
use showtell::primitives::{BBox, Mask};
use showtell::sodc::track::features::{FeatureExtractor, FeatureStore, FrameFeatures};
use showtell::sodc::track::propagate::{PassSeed, run_pass};
use showtell::sodc::track::run::TrackerConfig;

const FRAMES: usize = 12;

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

fn main() {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    showtell::models::runtime::set_threads(threads);
    let paths = ensure(&[ModelId::EfficientNetLite0]).expect("fetching EfficientNet-Lite0");
    let cfg = TrackerConfig::default();
    let ex = FeatureExtractor::load(&paths, cfg.features.clone()).expect("backbone");
    println!("track bench: {FRAMES} real frames per size, {threads} threads, default config");
    println!(
        "{:>9} {:>6} {:>13} {:>13} {:>16} {:>14} {:>14}",
        "size",
        "seeds",
        "backbone ms",
        "affinity ms",
        "per-seed ms",
        "tracking ms",
        "total ms/frame"
    );
    for (w, h) in [(640u32, 480u32), (854, 480)] {
        let imgs = frames(w, h);
        let store = FeatureStore::memory();
        let mut backbone = Vec::new();
        for (i, img) in imgs.iter().enumerate() {
            let t = Instant::now();
            let f = ex.extract(img).expect("descriptors");
            backbone.push(t.elapsed().as_secs_f64() * 1e3);
            store.put(i as u32, &f).expect("store");
        }
        let bb = median(backbone[1..].to_vec());
        let maps: Vec<Arc<FrameFeatures>> = (0..FRAMES as u32)
            .map(|i| store.load(i).expect("stored"))
            .collect();
        let get = |f: u32| Ok(maps[f as usize].clone());
        let order: Vec<u32> = (0..FRAMES as u32).collect();
        for n in [1usize, 10, 100] {
            let s = seeds(n, w, h);
            let t = Instant::now();
            let (_, pt) =
                run_pass(&order, &s, &get, (w, h), &cfg.propagation, &|| {}).expect("pass");
            let wall = t.elapsed().as_secs_f64() * 1e3 / (FRAMES - 1) as f64;
            let frames = pt.frames.saturating_sub(1).max(1) as f64;
            let per_seed =
                (pt.propagate_ms + pt.output_ms + pt.reacquire_ms) / pt.track_frames.max(1) as f64;
            println!(
                "{:>9} {:>6} {:>13.1} {:>13.1} {:>16.3} {:>14.1} {:>14.1}",
                format!("{w}x{h}"),
                n,
                bb,
                pt.affinity_ms / frames,
                per_seed,
                wall,
                bb + wall
            );
        }
    }
}
