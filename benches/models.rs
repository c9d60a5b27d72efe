//! Latency of each model at the sizes the pipeline uses, single-threaded (tract's default) and
//! with tract's 2-thread matmul executor. `cargo bench --bench models` (fetches the models on
//! first use). Prints medians of wall time and of CPU time: the CPU column stays meaningful
//! when other processes share the cores (1 thread: this thread's CPU time, i.e. what an idle
//! core would take; 2 threads: the whole process, i.e. the total work).

use std::time::{Duration, Instant};

use anyhow::Result;
use showtell::models::{
    Backbone, HandLandmarker, ModelId, PalmDetector, Prompt, Sam, Ssd, ensure, imgops, runtime,
};
use showtell::primitives::BBox;

const FRAME: &str = "../shared/data/sam2_gallery/04_coffee_frames_960x540/00120.jpg";

fn cpu_ms(clock: libc::clockid_t) -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

struct Stat {
    wall: f64,
    cpu: f64,
    n: usize,
}

fn measure(threads: usize, f: &mut dyn FnMut() -> Result<()>) -> Result<Stat> {
    runtime::set_threads(threads);
    let clock = if threads == 1 {
        libc::CLOCK_THREAD_CPUTIME_ID
    } else {
        libc::CLOCK_PROCESS_CPUTIME_ID
    };
    f()?; // warm-up: plan caches, allocations
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let start = Instant::now();
    while wall.len() < 5 || (start.elapsed() < Duration::from_secs(3) && wall.len() < 50) {
        let (s, c) = (Instant::now(), cpu_ms(clock));
        f()?;
        cpu.push(cpu_ms(clock) - c);
        wall.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let n = wall.len();
    Ok(Stat {
        wall: median(wall),
        cpu: median(cpu),
        n,
    })
}

fn main() -> Result<()> {
    let paths = ensure(&ModelId::ALL)?;
    let frame = image::open(FRAME)?.to_rgb8();
    let at = |w, h| imgops::resize_rgb(&frame, w, h);
    let (f640, f854) = (at(640, 480), at(854, 480));
    let (sq192, sq224, sq300) = (at(192, 192), at(224, 224), at(300, 300));

    let backbone = Backbone::load(&paths)?;
    let palm = PalmDetector::load(&paths)?;
    let lm = HandLandmarker::load(&paths)?;
    let sam = Sam::load(&paths)?;
    let ssd = Ssd::load(&paths)?;
    let emb = sam.embed(&frame)?;
    let mug = Prompt::Box(BBox::new(556.0, 262.0, 698.0, 404.0));

    type Case<'a> = (&'a str, Box<dyn FnMut() -> Result<()> + 'a>);
    let mut cases: Vec<Case> = vec![
        (
            "backbone c3/c4/c5 640x480",
            Box::new(|| backbone.features(&f640).map(drop)),
        ),
        (
            "backbone c3/c4/c5 854x480 (pad 864)",
            Box::new(|| backbone.features(&f854).map(drop)),
        ),
        (
            "palm detection 192 (+decode, NMS)",
            Box::new(|| palm.detect(&sq192).map(drop)),
        ),
        (
            "hand landmarks 224",
            Box::new(|| lm.run_crop(&sq224).map(drop)),
        ),
        ("SAM encoder 1024", Box::new(|| sam.embed(&frame).map(drop))),
        (
            "SAM decoder, box prompt (+upsample)",
            Box::new(|| sam.decode(&emb, &[mug], None).map(drop)),
        ),
        (
            "SSD-MobileNetV2 300 (+decode, NMS)",
            Box::new(|| ssd.detect(&sq300).map(drop)),
        ),
    ];
    let mut rows = Vec::new();
    for (name, f) in cases.iter_mut() {
        let one = measure(1, f.as_mut())?;
        let two = measure(2, f.as_mut())?;
        runtime::set_threading_panel_threshold(0);
        let all = measure(2, f.as_mut())?;
        runtime::set_threading_panel_threshold(64);
        rows.push((*name, one, two, all));
    }
    runtime::set_threads(1);

    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load: Vec<&str> = load.split_whitespace().take(3).collect();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!("\ncores: {cores}, load average: {}", load.join(" "));
    println!("2T: tract's 2-thread executor; 2T*: the same, threading every matmul (threshold 0)");
    println!(
        "{:<38} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6}",
        "model (input), median ms",
        "1T wall",
        "1T cpu",
        "2T wall",
        "2T cpu",
        "2T* wall",
        "2T* cpu",
        "1T/2T"
    );
    for (name, a, b, c) in rows {
        println!(
            "{:<38} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>5.2}x  (n {}/{}/{})",
            name,
            a.wall,
            a.cpu,
            b.wall,
            b.cpu,
            c.wall,
            c.cpu,
            a.wall / b.wall,
            a.n,
            b.n,
            c.n
        );
    }
    Ok(())
}
