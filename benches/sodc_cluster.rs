//! SODC step 3 speed: 2,000 tracks × 450 frames (issue target: < 1 s on 2 cores).
//!
//! `cargo bench --bench sodc_cluster` prints the median of several runs.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use showtell::primitives::BBox;
use showtell::sodc::cluster::{ClusterParams, cluster};
use showtell::sodc::track::{Direction, SeedRef, Track, TrackPoint, TrackSet, VideoRef};

fn make_set(num_tracks: u32, frames: u32, objects: u32, seed: u64) -> TrackSet {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Each object moves on its own smooth path; tracks follow one object with jitter, are lost
    // 10 % of the time and sometimes jump to another object for a while.
    let path = |o: u32, t: u32| {
        let ph = o as f32 * 0.7;
        let cx = 320.0 + 250.0 * (t as f32 * 0.01 + ph).sin();
        let cy = 240.0 + 180.0 * (t as f32 * 0.013 + 2.0 * ph).cos();
        BBox::new(cx - 40.0, cy - 30.0, cx + 40.0, cy + 30.0)
    };
    let mut tracks = Vec::new();
    for s in 0..num_tracks / 2 {
        let obj = rng.random_range(0..objects);
        let seed_frame = rng.random_range(0..frames);
        for dir in [Direction::Forward, Direction::Backward] {
            let range: Vec<u32> = match dir {
                Direction::Forward => (seed_frame..frames).collect(),
                Direction::Backward => (0..=seed_frame).collect(),
            };
            let jump_at = rng.random_range(0..frames);
            let jump_to = rng.random_range(0..objects);
            let mut points = Vec::new();
            for t in range {
                if t != seed_frame && rng.random_bool(0.1) {
                    continue;
                }
                let o = if (jump_at..jump_at + 15).contains(&t) {
                    jump_to
                } else {
                    obj
                };
                let b = path(o, t);
                let mut j = || rng.random_range(-4.0..4.0f32);
                let bbox = BBox::new(b.x0 + j(), b.y0 + j(), b.x1 + j(), b.y1 + j());
                points.push(TrackPoint {
                    frame: t,
                    bbox,
                    mask: None,
                    confidence: 1.0,
                });
            }
            tracks.push(Track {
                id: tracks.len() as u32,
                seed: SeedRef {
                    frame: seed_frame,
                    index: s,
                    hand: None,
                    score: 1.0,
                },
                direction: dir,
                points,
            });
        }
    }
    let video = VideoRef {
        num_frames: frames,
        width: 640,
        height: 480,
        fps: 30.0,
        sha256: None,
        path: None,
    };
    TrackSet::new(video, "bench", tracks)
}

fn main() {
    let set = make_set(2000, 450, 8, 1);
    let boxes: usize = set.tracks.iter().map(|t| t.points.len()).sum();
    let params = ClusterParams::default();
    let mut times = Vec::new();
    let mut objects = 0;
    for _ in 0..7 {
        let t0 = Instant::now();
        let c = cluster(&set, &params).expect("cluster");
        times.push(t0.elapsed().as_secs_f64());
        objects = c.objects.len();
        eprintln!("{:?}", c.timings);
    }
    times.sort_by(f64::total_cmp);
    println!("| case | tracks | frames | boxes | threads | objects | median s | min s |");
    println!("|---|---|---|---|---|---|---|---|");
    println!(
        "| sodc cluster (3a–3c) | {} | 450 | {} | {} | {} | {:.3} | {:.3} |",
        set.tracks.len(),
        boxes,
        rayon::current_num_threads(),
        objects,
        times[times.len() / 2],
        times[0]
    );
}
