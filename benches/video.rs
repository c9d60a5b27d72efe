//! Video decoding speed: `cargo bench --bench video`.
//!
//! 720p: the real 04_coffee clip (H.264 High, B-frames). 1080p: its first frames upscaled and
//! encoded here with openh264 (Constrained Baseline), muxed in memory — no media is committed.
//! Decode-only (demux + openh264, no RGB) and the full source (plus RGB) are timed apart, and
//! the RGB conversion and resize costs on their own. Medians over repeated runs.

#[path = "../tests/video_support/mod.rs"]
mod video_support;

mod common;

use common::time;
use std::io::Cursor;
use std::path::Path;
use std::time::{Duration, Instant};

use fast_image_resize as fr;
use image::RgbImage;
use openh264::formats::{RgbSliceU8, YUVBuffer, YUVSource};
use showtell::video::h264::Picture;
use showtell::video::select::resize_rgb;
use showtell::video::{
    ColourSpace, H264Decoder, Matrix, Mp4Demuxer, Mp4Source, Resize, SourceOptions, open,
};

/// Demux and decode every picture, no colour conversion; returns the picture count.
fn decode_only(bytes: &[u8]) -> usize {
    let mut demux = Mp4Demuxer::new(
        Cursor::new(bytes),
        bytes.len() as u64,
        Path::new("bench.mp4"),
    )
    .unwrap();
    let mut dec = H264Decoder::new().unwrap();
    let mut au = Vec::new();
    let mut n = 0;
    for s in 0..demux.track.samples.len() {
        demux.read_access_unit(s, s == 0, &mut au).unwrap();
        if dec.decode(&au, s as u64).unwrap().is_some() {
            n += 1;
        }
    }
    while dec.flush().unwrap().is_some() {
        n += 1;
    }
    n
}

/// The full source: decode + RGB (+ resize when asked); returns the frame count.
fn full_source(bytes: &[u8], resize: Option<Resize>) -> usize {
    let opts = SourceOptions {
        resize,
        ..SourceOptions::default()
    };
    let source = Mp4Source::from_reader(
        Cursor::new(bytes),
        bytes.len() as u64,
        Path::new("bench.mp4"),
        &opts,
    )
    .unwrap();
    let mut n = 0;
    for frame in source {
        std::hint::black_box(frame.unwrap());
        n += 1;
    }
    n
}

struct Row {
    case: String,
    median: Duration,
    frames: usize,
}

fn print(rows: &[Row]) {
    println!(
        "| {:<58} | {:>10} | {:>10} | {:>8} |",
        "case", "median", "per frame", "fps"
    );
    println!("|{:-<60}|{:-<12}|{:-<12}|{:-<10}|", "", "", "", "");
    for r in rows {
        let per = r.median.as_secs_f64() / r.frames as f64;
        println!(
            "| {:<58} | {:>8.1}ms | {:>8.2}ms | {:>8.1} |",
            r.case,
            r.median.as_secs_f64() * 1e3,
            per * 1e3,
            1.0 / per
        );
    }
}

fn planes(img: &RgbImage) -> YUVBuffer {
    let (w, h) = img.dimensions();
    YUVBuffer::from_rgb8_source(RgbSliceU8::new(img.as_raw(), (w as usize, h as usize)))
}

fn picture(yuv: &YUVBuffer) -> Picture<'_> {
    let (w, h) = yuv.dimensions();
    let (ys, us, _) = yuv.strides();
    Picture {
        tag: 0,
        width: w as u32,
        height: h as u32,
        y: yuv.y(),
        u: yuv.u(),
        v: yuv.v(),
        y_stride: ys as u32,
        uv_stride: us as u32,
    }
}

fn main() {
    let runs: usize = std::env::var("VIDEO_BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let coffee_path = video_support::gallery("04_coffee.mp4");
    let coffee = std::fs::read(&coffee_path).expect("../shared/data/sam2_gallery/04_coffee.mp4");
    let mut rows = Vec::new();

    rows.push(Row {
        case: "720p High+B (04_coffee, 287 fr): decode only".into(),
        median: time(runs, || decode_only(&coffee)),
        frames: 287,
    });
    rows.push(Row {
        case: "720p High+B: decode + RGB (Mp4Source)".into(),
        median: time(runs, || full_source(&coffee, None)),
        frames: 287,
    });
    rows.push(Row {
        case: "720p High+B: decode + RGB + resize to 960x540".into(),
        median: time(runs, || full_source(&coffee, Some(Resize::MaxSide(960)))),
        frames: 287,
    });

    // 1080p: 90 real frames upscaled, encoded here.
    let mut resizer = fr::Resizer::new();
    let up =
        fr::ResizeOptions::new().resize_alg(fr::ResizeAlg::Convolution(fr::FilterType::Bilinear));
    let source = open(
        &coffee_path,
        &SourceOptions {
            range: Some(0..90),
            ..SourceOptions::default()
        },
    )
    .unwrap();
    let frames_1080: Vec<RgbImage> = source
        .map(|f| resize_rgb(&mut resizer, &up, &f.unwrap().image, 1920, 1080).unwrap())
        .collect();
    let t = Instant::now();
    let clip = video_support::encode(&frames_1080, 30.0, 30);
    let encode_time = t.elapsed();
    let mp4_1080 = video_support::mux(&clip, 30_000, 1001);
    let n = frames_1080.len();
    rows.push(Row {
        case: format!(
            "1080p Baseline ({n} fr, {} KiB): decode only",
            mp4_1080.len() / 1024
        ),
        median: time(runs, || decode_only(&mp4_1080)),
        frames: n,
    });
    rows.push(Row {
        case: "1080p Baseline: decode + RGB (Mp4Source)".into(),
        median: time(runs, || full_source(&mp4_1080, None)),
        frames: n,
    });
    rows.push(Row {
        case: "1080p Baseline: decode + RGB + resize to 960x540".into(),
        median: time(runs, || full_source(&mp4_1080, Some(Resize::MaxSide(960)))),
        frames: n,
    });

    // Conversion and resize alone, per frame.
    let reps = 30;
    let frame_720 = open(
        &coffee_path,
        &SourceOptions {
            range: Some(100..101),
            ..SourceOptions::default()
        },
    )
    .unwrap()
    .next()
    .unwrap()
    .unwrap()
    .image;
    let colour = ColourSpace {
        matrix: Matrix::Bt709,
        full_range: false,
    };
    for (name, img) in [("720p", &frame_720), ("1080p", &frames_1080[50])] {
        let yuv = planes(img);
        let pic = picture(&yuv);
        let mut out = Vec::new();
        rows.push(Row {
            case: format!("{name}: YUV->RGB (yuv crate, replicated chroma; used)"),
            median: time(reps, || pic.to_rgb(colour, &mut out).unwrap()),
            frames: 1,
        });
        let planar = yuv::YuvPlanarImage {
            y_plane: pic.y,
            y_stride: pic.y_stride,
            u_plane: pic.u,
            u_stride: pic.uv_stride,
            v_plane: pic.v,
            v_stride: pic.uv_stride,
            width: pic.width,
            height: pic.height,
        };
        rows.push(Row {
            case: format!("{name}: YUV->RGB (yuv crate, bilinear chroma)"),
            median: time(reps, || {
                yuv::yuv420_to_rgb_bilinear(
                    &planar,
                    &mut out,
                    pic.width * 3,
                    yuv::YuvRange::Limited,
                    yuv::YuvStandardMatrix::Bt709,
                )
                .unwrap()
            }),
            frames: 1,
        });
        for (label, alg) in [
            (
                "catmull-rom; used",
                fr::ResizeAlg::Convolution(fr::FilterType::CatmullRom),
            ),
            (
                "bilinear",
                fr::ResizeAlg::Convolution(fr::FilterType::Bilinear),
            ),
        ] {
            let options = fr::ResizeOptions::new().resize_alg(alg);
            rows.push(Row {
                case: format!("{name}: resize to 960x540 ({label})"),
                median: time(reps, || {
                    resize_rgb(&mut resizer, &options, img, 960, 540).unwrap()
                }),
                frames: 1,
            });
        }
    }

    println!(
        "video decoding, {} runs per case (median), {} CPUs visible; 1080p encode took {:.1} s",
        runs,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        encode_time.as_secs_f64()
    );
    print(&rows);
}
