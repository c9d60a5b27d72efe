//! Arbitrary bytes through the MP4 demuxer and the H.264 decoder, from memory: every input must
//! end in frames or an error, never a panic, a hang or an allocation the input did not pay for.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use showtell::video::{CorruptFrames, Mp4Source, Resize, SourceOptions};

fuzz_target!(|data: &[u8]| {
    // The last byte picks the options, so both corrupt-frame policies and resizing get fuzzed.
    let knob = data.last().copied().unwrap_or(0);
    let opts = SourceOptions {
        corrupt_frames: if knob & 1 == 0 {
            CorruptFrames::Fail
        } else {
            CorruptFrames::Skip
        },
        resize: (knob & 2 != 0).then_some(Resize::MaxSide(16)),
        ..SourceOptions::default()
    };
    let len = data.len() as u64;
    if let Ok(source) = Mp4Source::from_reader(Cursor::new(data), len, Path::new("fuzz.mp4"), &opts)
    {
        for frame in source.take(32) {
            if frame.is_err() {
                break;
            }
        }
    }
});
