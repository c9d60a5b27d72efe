//! EfficientNet-Lite0 cut at c3/c4 (what the detector's default head and the tracker read):
//! the native channels-last runner against tract, the runner it replaced, on the same frames in
//! the same run. `cargo bench --bench backbone` (fetches the model on first use). Prints the
//! median wall time of each (alternating the two runners, so machine load hits both alike) and
//! the largest difference between their outputs.

use std::time::Instant;

use anyhow::Result;
use image::RgbImage;
use showtell::models::{Backbone, ModelId, ensure, imgops, runtime};

const FRAME: &str = "../shared/data/sam2_gallery/04_coffee_frames_960x540/00120.jpg";
const ROUNDS: usize = 15;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time(f: &mut dyn FnMut() -> Result<()>) -> Result<f64> {
    let s = Instant::now();
    f()?;
    Ok(s.elapsed().as_secs_f64() * 1e3)
}

fn max_diff(net: &Backbone, img: &RgbImage) -> Result<f32> {
    let a = net.features_c4(img)?;
    let b = net.features_c4_tract(img)?;
    let d = |x: &[f32], y: &[f32]| x.iter().zip(y).fold(0f32, |m, (p, q)| m.max((p - q).abs()));
    Ok(d(&a.c3.data, &b.c3.data).max(d(&a.c4.data, &b.c4.data)))
}

fn main() -> Result<()> {
    let paths = ensure(&[ModelId::EfficientNetLite0])?;
    let net = Backbone::load(&paths)?;
    let frame = image::open(FRAME)?.to_rgb8();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "backbone bench: EfficientNet-Lite0 to c3/c4, median of {ROUNDS}, {cores} cores, load {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "{:<10} {:>7} {:>10} {:>10} {:>7} {:>14}",
        "size", "threads", "tract ms", "native ms", "ratio", "max |diff|"
    );
    for (w, h) in [(640, 480), (854, 480)] {
        let img = imgops::resize_rgb(&frame, w, h);
        let diff = max_diff(&net, &img)?;
        for threads in [1usize, 2] {
            if threads > cores {
                continue;
            }
            runtime::set_threads(threads);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let (mut tract, mut native) = (Vec::new(), Vec::new());
            pool.install(|| -> Result<()> {
                // Warm-up: plans, buffers.
                net.features_c4(&img)?;
                net.features_c4_tract(&img)?;
                for _ in 0..ROUNDS {
                    tract.push(time(&mut || net.features_c4_tract(&img).map(drop))?);
                    native.push(time(&mut || net.features_c4(&img).map(drop))?);
                }
                Ok(())
            })?;
            let (t, n) = (median(tract), median(native));
            println!(
                "{:<10} {threads:>7} {t:>10.1} {n:>10.1} {:>6.2}x {diff:>14.2e}",
                format!("{w}x{h}"),
                t / n
            );
        }
    }
    split(&net, &imgops::resize_rgb(&frame, 640, 480), cores)
}

/// Where the native runner's time goes at 640×480: per layer kind, the median over rounds of
/// the kind's summed wall time.
fn split(net: &Backbone, img: &RgbImage, cores: usize) -> Result<()> {
    println!("\nnative split at 640x480 (ms, median of {ROUNDS}; layers timed one by one)");
    let mut kinds: Vec<&'static str> = Vec::new();
    let mut rows = Vec::new();
    for threads in [1usize, 2].into_iter().filter(|&t| t <= cores) {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        let mut per: Vec<Vec<(&'static str, f64)>> = Vec::new();
        pool.install(|| -> Result<()> {
            net.profile_c4(img)?;
            for _ in 0..ROUNDS {
                let mut sums: Vec<(&'static str, f64)> = Vec::new();
                for l in net.profile_c4(img)? {
                    match sums.iter_mut().find(|(k, _)| *k == l.kind) {
                        Some((_, ms)) => *ms += l.ms,
                        None => sums.push((l.kind, l.ms)),
                    }
                }
                per.push(sums);
            }
            Ok(())
        })?;
        if std::env::var_os("SHOWTELL_BENCH_LAYERS").is_some() {
            // One more round, layer by layer.
            for l in pool.install(|| net.profile_c4(img))? {
                println!("  {threads}T {:>7.2} ms  {:<12} {}", l.ms, l.kind, l.name);
            }
        }
        for (k, _) in &per[0] {
            if !kinds.contains(k) {
                kinds.push(k);
            }
        }
        rows.push((threads, per));
    }
    print!("{:<8}", "threads");
    for k in kinds.iter().chain(&["total"]) {
        print!(" {k:>13}");
    }
    println!();
    for (threads, per) in rows {
        print!("{threads:<8}");
        for k in &kinds {
            let v: Vec<f64> = per
                .iter()
                .map(|s| s.iter().filter(|(n, _)| n == k).map(|(_, ms)| ms).sum())
                .collect();
            print!(" {:>13.1}", median(v));
        }
        let total: Vec<f64> = per
            .iter()
            .map(|s| s.iter().map(|(_, ms)| ms).sum())
            .collect();
        println!(" {:>13.1}", median(total));
    }
    Ok(())
}
