//! Synthetic demonstration speed: `cargo bench --bench synth`.
//!
//! Target: ≥ 50 frames/s at 640×480 on one core, video writing included. Everything here runs
//! on one thread (openh264 is configured single-threaded). Each stage is timed twice: wall
//! clock, and the thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), which is what one core spends
//! and does not grow when other processes share the machine.

use std::time::Instant;

use showtell::synth::presets::plan;
use showtell::synth::{DemoConfig, Preset, write_demo};
use showtell::video::encode::{EncodeOptions, Mp4Writer};

/// CPU seconds used by this thread.
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("synth bench: 640x480, 10 fps, 15 s (150 frames), seed 0, one thread");
    println!(
        "load average: {}\n",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );

    // Per-frame split for the default preset.
    let cfg = DemoConfig::default();
    let t0 = Instant::now();
    let mut clip = plan(&cfg)?;
    let plan_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut mp4 = Mp4Writer::create(
        &dir.path().join("split.mp4"),
        640,
        480,
        10.0,
        EncodeOptions::default(),
    )?;
    // [wall, cpu] × [render, encode, total], ms per frame.
    let mut ms: [[Vec<f64>; 3]; 2] = Default::default();
    for t in 0..clip.frame_count() {
        let (a, ac) = (Instant::now(), thread_cpu());
        let (img, gt) = clip.render(t);
        let (b, bc) = (Instant::now(), thread_cpu());
        mp4.write(&img)?;
        let (c, cc) = (Instant::now(), thread_cpu());
        std::hint::black_box(gt);
        for (k, (wall, cpu)) in [
            ((b - a).as_secs_f64(), bc - ac),
            ((c - b).as_secs_f64(), cc - bc),
            ((c - a).as_secs_f64(), cc - ac),
        ]
        .into_iter()
        .enumerate()
        {
            ms[0][k].push(wall * 1e3);
            ms[1][k].push(cpu * 1e3);
        }
    }
    mp4.finish()?;
    let views = clip.scene.views_rendered();
    println!("| stage (preset sort, per frame)             | median wall ms | median CPU ms |");
    println!("|--------------------------------------------|----------------|---------------|");
    let names = [
        "render (views on first use, composite, GT)",
        "encode (RGB→YUV, H.264, MP4 mux)",
        "total",
    ];
    for (k, name) in names.iter().enumerate() {
        println!(
            "| {name:<42} | {:>14.2} | {:>13.2} |",
            median(&mut ms[0][k]),
            median(&mut ms[1][k])
        );
    }
    let (fw, fc) = (1e3 / median(&mut ms[0][2]), 1e3 / median(&mut ms[1][2]));
    println!("| → frames/s                                 | {fw:>14.1} | {fc:>13.1} |");
    println!(
        "\nscene planning (background, designs, script): {plan_ms:.0} ms; {views} object views rendered\n"
    );

    // End to end, as `showtell synth` runs it: planning, frames, MP4, gt.json, coco_gt.json.
    println!(
        "End to end (`write_demo`: planning, views, frames, MP4, gt.json, coco_gt.json), median of 3:"
    );
    println!("| preset      | wall s | CPU s | frames | fps (wall) | fps (CPU) |");
    println!("|-------------|--------|-------|--------|------------|-----------|");
    for preset in [
        Preset::Sort,
        Preset::Freeform,
        Preset::Partial,
        Preset::Bimanual,
        Preset::Sequential,
        Preset::Distractors,
    ] {
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        let mut frames = 0;
        for rep in 0..3 {
            let c = DemoConfig {
                preset,
                ..DemoConfig::default()
            };
            let out = dir.path().join(format!("{preset:?}-{rep}"));
            let (a, ac) = (Instant::now(), thread_cpu());
            let gt = write_demo(&c, &out, None)?;
            wall.push(a.elapsed().as_secs_f64());
            cpu.push(thread_cpu() - ac);
            frames = gt.frame_count;
        }
        let (w, c) = (median(&mut wall), median(&mut cpu));
        let f = frames as f64;
        println!(
            "| {:<11} | {w:>6.2} | {c:>5.2} | {frames:>6} | {:>10.1} | {:>9.1} |",
            preset.name(),
            f / w,
            f / c
        );
    }
    Ok(())
}
