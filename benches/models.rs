//! Latency of each model at the sizes the pipeline uses, single-threaded (tract's default) and
//! with tract's 2-thread matmul executor. `cargo bench --bench models` (fetches the models on
//! first use). Prints a table of medians.

use std::time::{Duration, Instant};

use anyhow::Result;
use showtell::models::{
    Backbone, HandLandmarker, ModelId, PalmDetector, Prompt, Sam, Ssd, ensure, imgops, runtime,
};
use showtell::primitives::BBox;

const FRAME: &str = "../shared/data/sam2_gallery/04_coffee_frames_960x540/00120.jpg";

fn median_ms(mut f: impl FnMut() -> Result<()>) -> Result<(f64, usize)> {
    f()?; // warm-up (plan caches, allocations)
    let mut t = Vec::new();
    let start = Instant::now();
    while t.len() < 5 || (start.elapsed() < Duration::from_secs(3) && t.len() < 50) {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok((t[t.len() / 2], t.len()))
}

fn main() -> Result<()> {
    let paths = ensure(&ModelId::ALL)?;
    let frame = image::open(FRAME)?.to_rgb8();
    let at = |w, h| imgops::resize_rgb(&frame, w, h);
    let f640 = at(640, 480);
    let f854 = at(854, 480);
    let sq192 = at(192, 192);
    let sq224 = at(224, 224);
    let sq300 = at(300, 300);

    let backbone = Backbone::load(&paths)?;
    let palm = PalmDetector::load(&paths)?;
    let lm = HandLandmarker::load(&paths)?;
    let sam = Sam::load(&paths)?;
    let ssd = Ssd::load(&paths)?;
    let emb = sam.embed(&frame)?;
    let mug = Prompt::Box(BBox::new(556.0, 262.0, 698.0, 404.0));

    type Case<'a> = (&'a str, Box<dyn FnMut() -> Result<()> + 'a>);
    let mut rows: Vec<(String, Vec<(f64, usize)>)> = Vec::new();
    let threads = [1usize, 2];
    let mut cases: Vec<Case> = vec![
        (
            "backbone c3/c4/c5 640x480",
            Box::new(|| backbone.features(&f640).map(drop)),
        ),
        (
            "backbone c3/c4/c5 854x480 (pad 864x480)",
            Box::new(|| backbone.features(&f854).map(drop)),
        ),
        (
            "palm detection 192 (incl. decode+NMS)",
            Box::new(|| palm.detect(&sq192).map(drop)),
        ),
        (
            "hand landmarks 224",
            Box::new(|| lm.run_crop(&sq224).map(drop)),
        ),
        ("SAM encoder 1024", Box::new(|| sam.embed(&frame).map(drop))),
        (
            "SAM decoder, 1 box prompt (+upsample)",
            Box::new(|| sam.decode(&emb, &[mug], None).map(drop)),
        ),
        (
            "SSD-MobileNetV2 300 (incl. decode+NMS)",
            Box::new(|| ssd.detect(&sq300).map(drop)),
        ),
    ];
    for (name, f) in cases.iter_mut() {
        let mut cols = Vec::new();
        for &n in &threads {
            runtime::set_threads(n);
            cols.push(median_ms(&mut *f)?);
        }
        rows.push((name.to_string(), cols));
    }
    runtime::set_threads(1);
    println!();
    println!(
        "{:<42} {:>14} {:>14} {:>8}",
        "model (input)", "1 thread ms", "2 threads ms", "speedup"
    );
    for (name, c) in rows {
        println!(
            "{:<42} {:>9.1} (n{:>2}) {:>9.1} (n{:>2}) {:>7.2}x",
            name,
            c[0].0,
            c[0].1,
            c[1].0,
            c[1].1,
            c[0].0 / c[1].0
        );
    }
    Ok(())
}
