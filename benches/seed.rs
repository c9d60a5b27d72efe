//! The `hands` seeder against its budget: a 15 s, 640×480, 10 fps synthetic demonstration
//! (150 frames; the whole SODC run must take ≤ 120 s on 2 cores, tracking ≈ 25–40 s of it).
//! `cargo bench --bench seed` (fetches the models on first use). One run per configuration —
//! the seeder is a pipeline over 150 frames, so the per-call figures are already means over many
//! calls; the table prints them with each pass's wall time.

use std::time::Instant;

use anyhow::Result;
use showtell::models::ensure;
use showtell::sodc::seed::frames::SeedVideo;
use showtell::sodc::seed::hands::{self, HandsConfig, HandsSeeder};
use showtell::synth::{DemoConfig, FrameFormat, Preset};

fn main() -> Result<()> {
    let paths = ensure(&hands::MODELS)?;
    let dir = tempfile::tempdir()?;
    let demo = DemoConfig {
        preset: Preset::Sort,
        format: FrameFormat::Mp4,
        ..DemoConfig::default()
    };
    let out = dir.path().join("demo");
    showtell::synth::write_demo(&demo, &out, None)?;
    let video = SeedVideo::open(&out.join("video.mp4"), None, None)?;
    println!(
        "| config | frames | hands ms/frame | SAM frames | encode ms/call | decode ms/call | \
         pass 1 wall s | pass 2 wall s | total wall s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (name, threads, max_sam) in [
        ("default (2 threads, ≤40 SAM frames)", 2, 40),
        ("1 thread, ≤24 SAM frames", 1, 24),
        ("2 threads, ≤48 SAM frames", 2, 48),
    ] {
        let cfg = HandsConfig {
            threads,
            max_sam_frames: max_sam,
            ..HandsConfig::default()
        };
        let seeder = HandsSeeder::load(&paths, cfg)?;
        let t = Instant::now();
        let (_, r) = seeder.run(&video)?;
        let total = t.elapsed().as_secs_f64();
        println!(
            "| {name} | {} | {:.1} | {} | {:.0} | {:.0} | {:.1} | {:.1} | {:.1} |",
            r.frames,
            hands::HandsReport::per_call_ms(r.hands_s, r.frames),
            r.sam_frames.len(),
            hands::HandsReport::per_call_ms(r.encode_s, r.encodes),
            hands::HandsReport::per_call_ms(r.decode_s, r.decodes),
            r.pass1_wall_s,
            r.pass2_wall_s,
            total
        );
    }
    Ok(())
}
