//! Timing helpers shared by the benchmarks (each bench is its own crate, so it `mod`s this in).
#![allow(dead_code)]

use std::time::{Duration, Instant};

/// Median of a set of durations (the upper median for an even count).
pub fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Median wall time of `runs` calls of `f` after one warm-up call.
pub fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> Duration {
    let _ = f(); // warm-up
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(f());
                t.elapsed()
            })
            .collect(),
    )
}
