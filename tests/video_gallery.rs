//! Decoding the real H.264 clips (High profile, B-frames, AAC audio beside the video).

mod video_support;

use showtell::video::{Matrix, Mp4Source, Resize, SourceOptions, open};
use video_support::{gallery, psnr};

const NTSC: f64 = 30000.0 / 1001.0;

fn reference(i: usize) -> image::RgbImage {
    let p = gallery("04_coffee_frames_960x540").join(format!("{i:05}.jpg"));
    image::open(&p).unwrap().into_rgb8()
}

#[test]
fn clips_have_expected_metadata_and_decode_every_frame() {
    for (name, n) in [
        ("02_cups.mp4", 300),
        ("03_blocks.mp4", 292),
        ("04_coffee.mp4", 287),
    ] {
        let opts = SourceOptions {
            resize: Some(Resize::MaxSide(160)),
            ..SourceOptions::default()
        };
        let mut src = open(&gallery(name), &opts).unwrap();
        let info = src.info().clone();
        assert_eq!(info.frame_count, n, "{name}");
        assert_eq!((info.width, info.height), (1280, 720), "{name}");
        assert!((info.fps - NTSC).abs() < 1e-9, "{name}: fps {}", info.fps);
        assert!(
            (info.duration - n as f64 / NTSC).abs() < 1e-9,
            "{name}: {}",
            info.duration
        );
        assert_eq!(info.codec, "H.264 High L3.1 (avc1)", "{name}");
        assert_eq!(info.rotation, 0);
        assert!(!info.rotation_applied);
        assert_eq!(info.colour.as_deref(), Some("BT.709 limited range"));
        assert_eq!((info.output_width, info.output_height), (160, 90));
        for (k, t) in info.timestamps.iter().enumerate() {
            assert!(
                (t - k as f64 / NTSC).abs() < 1e-9,
                "{name}: frame {k} at {t}"
            );
        }
        let mut count = 0;
        for (k, frame) in src.by_ref().enumerate() {
            let frame = frame.unwrap();
            assert_eq!(frame.index, k, "{name}");
            assert_eq!(frame.image.dimensions(), (160, 90));
            count += 1;
        }
        assert_eq!(count, n, "{name}: decoded frames");
        assert!(src.skipped().is_empty());
    }
}

/// Every decoded frame of 04_coffee against the reference decoder's frames: proves the pictures
/// are right and come out in presentation order (a frame off by one scores below 34 dB).
#[test]
fn coffee_matches_reference_decoder_every_frame() {
    let opts = SourceOptions {
        resize: Some(Resize::MaxSide(960)),
        ..SourceOptions::default()
    };
    let src = open(&gallery("04_coffee.mp4"), &opts).unwrap();
    let mut scores = Vec::new();
    let mut frames = Vec::new();
    for (i, frame) in src.enumerate() {
        let frame = frame.unwrap();
        assert_eq!(frame.index, i);
        assert!((frame.timestamp - i as f64 / NTSC).abs() < 1e-9);
        assert_eq!(frame.image.dimensions(), (960, 540));
        let p = psnr(&frame.image, &reference(i));
        assert!(p >= 35.0, "frame {i}: PSNR {p:.2} dB");
        scores.push(p);
        if i % 40 == 1 {
            frames.push((i, frame.image));
        }
    }
    assert_eq!(scores.len(), 287);
    // Order check with teeth: each sampled frame is much closer to its own reference than to
    // its neighbours'.
    for (i, img) in &frames {
        let own = psnr(img, &reference(*i));
        for j in [i - 1, i + 1] {
            let other = psnr(img, &reference(j));
            assert!(
                own > other + 1.0,
                "frame {i}: own {own:.2} vs frame {j} {other:.2}"
            );
        }
    }
    let mut sorted = scores.clone();
    sorted.sort_by(f64::total_cmp);
    eprintln!(
        "04_coffee vs reference, BT.709 (from the file): min {:.2} dB, median {:.2} dB",
        sorted[0],
        sorted[sorted.len() / 2]
    );
}

/// The reference frames went through JPEG (BT.601 YCbCr), so decoding with BT.601 matches them
/// more closely still; subsampled at 5 fps, which also checks that selection keeps timing.
#[test]
fn coffee_bt601_subsampled_matches_reference_closer() {
    let opts = SourceOptions {
        resize: Some(Resize::MaxSide(960)),
        matrix: Some(Matrix::Bt601),
        fps: Some(5.0),
        ..SourceOptions::default()
    };
    let src = open(&gallery("04_coffee.mp4"), &opts).unwrap();
    let expect: Vec<usize> = (0..287usize)
        .filter(|&i| i == 0 || (i * 5005) / 30000 > ((i - 1) * 5005) / 30000)
        .collect();
    assert_eq!(src.info().selected, expect);
    let mut scores = Vec::new();
    for frame in src {
        let frame = frame.unwrap();
        scores.push(psnr(&frame.image, &reference(frame.index)));
    }
    assert_eq!(scores.len(), expect.len());
    let min = scores.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(min >= 38.0, "BT.601 min PSNR {min:.2}");
    eprintln!(
        "04_coffee vs reference, BT.601, {} frames: min {min:.2} dB",
        scores.len()
    );
}

#[test]
fn range_subsample_and_resize_are_exact() {
    let opts = SourceOptions {
        range: Some(100..130),
        fps: Some(10.0),
        resize: Some(Resize::Exact {
            width: 320,
            height: 200,
        }),
        ..SourceOptions::default()
    };
    let src = open(&gallery("04_coffee.mp4"), &opts).unwrap();
    let want = vec![100, 103, 106, 109, 112, 115, 118, 121, 124, 127];
    assert_eq!(src.info().selected, want);
    assert_eq!(
        (src.info().output_width, src.info().output_height),
        (320, 200)
    );
    let got: Vec<(usize, f64, (u32, u32))> = src
        .map(|f| {
            let f = f.unwrap();
            (f.index, f.timestamp, f.image.dimensions())
        })
        .collect();
    assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), want);
    for (k, t, d) in got {
        assert_eq!(t, k as f64 * 1001.0 / 30000.0);
        assert_eq!(d, (320, 200));
    }
}

/// A range after the second IDR (sample 250) starts decoding there; the pictures must be
/// identical to those decoded from the start of the file.
#[test]
fn starting_at_a_later_idr_gives_identical_frames() {
    let whole = open(
        &gallery("04_coffee.mp4"),
        &SourceOptions {
            range: Some(248..262),
            ..SourceOptions::default()
        },
    )
    .unwrap();
    let whole: Vec<_> = whole.map(|f| f.unwrap()).collect();
    let late = Mp4Source::open(
        &gallery("04_coffee.mp4"),
        &SourceOptions {
            range: Some(255..262),
            ..SourceOptions::default()
        },
    )
    .unwrap();
    assert_eq!(
        late.start_sample(),
        250,
        "decoding should start at the second IDR"
    );
    let late: Vec<_> = late.map(|f| f.unwrap()).collect();
    assert_eq!(late.len(), 7);
    for f in &late {
        let w = whole.iter().find(|w| w.index == f.index).unwrap();
        assert!(w.image == f.image, "frame {} differs", f.index);
    }
}

/// Which scaling filter reproduces the reference frames best (run with `--ignored
/// --nocapture`); the winner is what `Resize` uses. Decoded at full size, then scaled here.
#[test]
#[ignore = "survey for choosing the filter; prints a table"]
fn scaling_filter_survey() {
    use fast_image_resize as fr;
    let algs: [(&str, fr::ResizeAlg); 7] = [
        ("nearest", fr::ResizeAlg::Nearest),
        (
            "box (area)",
            fr::ResizeAlg::Convolution(fr::FilterType::Box),
        ),
        (
            "bilinear, antialiased",
            fr::ResizeAlg::Convolution(fr::FilterType::Bilinear),
        ),
        (
            "bilinear, fixed kernel",
            fr::ResizeAlg::Interpolation(fr::FilterType::Bilinear),
        ),
        (
            "hamming",
            fr::ResizeAlg::Convolution(fr::FilterType::Hamming),
        ),
        (
            "catmull-rom (bicubic)",
            fr::ResizeAlg::Convolution(fr::FilterType::CatmullRom),
        ),
        (
            "lanczos3",
            fr::ResizeAlg::Convolution(fr::FilterType::Lanczos3),
        ),
    ];
    for matrix in [Matrix::Bt709, Matrix::Bt601] {
        let opts = SourceOptions {
            fps: Some(3.0),
            matrix: Some(matrix),
            ..SourceOptions::default()
        };
        let frames: Vec<_> = open(&gallery("04_coffee.mp4"), &opts)
            .unwrap()
            .map(|f| f.unwrap())
            .collect();
        for (name, alg) in &algs {
            let mut resizer = fr::Resizer::new();
            let options = fr::ResizeOptions::new().resize_alg(*alg);
            let mut s: Vec<f64> = frames
                .iter()
                .map(|f| {
                    let small = showtell::video::select::resize_rgb(
                        &mut resizer,
                        &options,
                        &f.image,
                        960,
                        540,
                    )
                    .unwrap();
                    psnr(&small, &reference(f.index))
                })
                .collect();
            s.sort_by(f64::total_cmp);
            eprintln!(
                "{matrix:?} {name:<24} min {:.2} median {:.2} ({} frames)",
                s[0],
                s[s.len() / 2],
                s.len()
            );
        }
    }
}
