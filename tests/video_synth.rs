//! Streams made here with openh264's encoder (Constrained Baseline), muxed in memory: exact
//! checks of timing, rotation, seeking and the frame-folder source.

mod video_support;

use std::io::Cursor;
use std::path::Path;

use showtell::video::{
    DEFAULT_FOLDER_FPS, FolderSource, Mp4Source, Resize, SourceOptions, VideoSource,
};
use video_support::{encode, moving_frames, mux, psnr, set_matrix};

fn source(bytes: Vec<u8>, opts: &SourceOptions) -> Mp4Source<Cursor<Vec<u8>>> {
    let len = bytes.len() as u64;
    Mp4Source::from_reader(Cursor::new(bytes), len, Path::new("synthetic.mp4"), opts).unwrap()
}

#[test]
fn baseline_stream_round_trips() {
    let frames = moving_frames(40, 320, 240);
    let clip = encode(&frames, 25.0, 16);
    let file = mux(&clip, 90_000, 3_600);
    let src = source(file, &SourceOptions::default());
    let info = src.info().clone();
    assert_eq!(info.frame_count, 40);
    assert_eq!(info.fps, 25.0);
    assert!((info.duration - 1.6).abs() < 1e-12);
    assert!(
        info.codec.starts_with("H.264 Constrained Baseline"),
        "{}",
        info.codec
    );
    assert_eq!((info.width, info.height), (320, 240));
    // No colr box and under 720 lines: BT.601, as players assume.
    assert_eq!(info.colour.as_deref(), Some("BT.601 limited range"));
    let decoded: Vec<_> = src.map(|f| f.unwrap()).collect();
    assert_eq!(decoded.len(), 40);
    for (i, f) in decoded.iter().enumerate() {
        assert_eq!(f.index, i);
        assert!((f.timestamp - i as f64 * 0.04).abs() < 1e-12);
        let own = psnr(&f.image, &frames[i]);
        assert!(own > 30.0, "frame {i}: {own:.2} dB");
        if i > 0 {
            assert!(
                own > psnr(&f.image, &frames[i - 1]) + 3.0,
                "frame {i} looks like {}",
                i - 1
            );
        }
    }
}

#[test]
fn rotation_from_track_matrix() {
    let frames = moving_frames(4, 64, 48);
    let clip = encode(&frames, 30.0, 30);
    let plain: Vec<_> = source(mux(&clip, 30, 1), &SourceOptions::default())
        .map(|f| f.unwrap().image)
        .collect();
    const O: i32 = 1 << 16;
    for (deg, m) in [
        (90, (0, O, -O, 0)),
        (180, (-O, 0, 0, -O)),
        (270, (0, -O, O, 0)),
    ] {
        let mut file = mux(&clip, 30, 1);
        set_matrix(&mut file, m.0, m.1, m.2, m.3);
        let src = source(file.clone(), &SourceOptions::default());
        assert_eq!(src.info().rotation, deg);
        assert!(src.info().rotation_applied);
        let expect_dims = if deg == 180 { (64, 48) } else { (48, 64) };
        assert_eq!(
            (src.info().output_width, src.info().output_height),
            expect_dims
        );
        for (f, p) in src.zip(&plain) {
            let f = f.unwrap();
            let want = match deg {
                90 => image::imageops::rotate90(p),
                180 => image::imageops::rotate180(p),
                _ => image::imageops::rotate270(p),
            };
            assert!(f.image == want, "{deg}°: frame {} not rotated", f.index);
        }
        // Not applied on request: stored orientation, metadata still reported.
        let opts = SourceOptions {
            apply_rotation: false,
            resize: Some(Resize::MaxSide(32)),
            ..SourceOptions::default()
        };
        let src = source(file, &opts);
        assert_eq!(src.info().rotation, deg);
        assert!(!src.info().rotation_applied);
        assert_eq!(
            (src.info().output_width, src.info().output_height),
            (32, 24)
        );
    }
}

#[test]
fn late_range_starts_at_the_idr_before_it() {
    let frames = moving_frames(48, 96, 64);
    let clip = encode(&frames, 30.0, 16);
    let idrs: Vec<usize> = clip
        .samples
        .iter()
        .enumerate()
        .filter(|(_, s)| s.1)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(idrs, vec![0, 16, 32]);
    let file = mux(&clip, 30, 1);
    let all: Vec<_> = source(file.clone(), &SourceOptions::default())
        .map(|f| f.unwrap())
        .collect();
    let opts = SourceOptions {
        range: Some(40..45),
        ..SourceOptions::default()
    };
    let late = source(file, &opts);
    assert_eq!(late.start_sample(), 32);
    let late: Vec<_> = late.map(|f| f.unwrap()).collect();
    assert_eq!(
        late.iter().map(|f| f.index).collect::<Vec<_>>(),
        vec![40, 41, 42, 43, 44]
    );
    for f in &late {
        assert!(f.image == all[f.index].image);
    }
}

mod folders {
    use super::*;

    fn write_frames(dir: &Path, names: &[&str]) {
        for (i, n) in names.iter().enumerate() {
            image::RgbImage::from_pixel(40, 30, image::Rgb([i as u8 * 20, 0, 0]))
                .save(dir.join(n))
                .unwrap();
        }
    }

    #[test]
    fn natural_order_default_fps_subsampling_and_resize() {
        let d = tempfile::tempdir().unwrap();
        let names = [
            "f1.png", "f2.png", "f10.png", "f3.png", "f20.png", "f11.png",
        ];
        write_frames(d.path(), &names);
        std::fs::write(d.path().join("README"), "ignored").unwrap();
        let src = FolderSource::open(d.path(), &SourceOptions::default()).unwrap();
        let order: Vec<String> = src
            .files()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            order,
            [
                "f1.png", "f2.png", "f3.png", "f10.png", "f11.png", "f20.png"
            ]
        );
        assert_eq!(src.info().fps, DEFAULT_FOLDER_FPS);
        assert_eq!(src.info().codec, "PNG frames");
        assert_eq!(src.info().timestamps[3], 3.0 / 30.0);
        // Red channel tells which file a frame came from (written in `names` order).
        let reds: Vec<u8> = src.map(|f| f.unwrap().image.get_pixel(0, 0).0[0]).collect();
        assert_eq!(reds, vec![0, 20, 60, 40, 100, 80]);

        let opts = SourceOptions {
            folder_fps: Some(10.0),
            fps: Some(5.0),
            resize: Some(Resize::MaxSide(20)),
            ..SourceOptions::default()
        };
        let src = FolderSource::open(d.path(), &opts).unwrap();
        assert_eq!(src.info().selected, vec![0, 2, 4]);
        let got: Vec<(usize, f64, (u32, u32))> = src
            .map(|f| {
                let f = f.unwrap();
                (f.index, f.timestamp, f.image.dimensions())
            })
            .collect();
        assert_eq!(
            got,
            vec![(0, 0.0, (20, 15)), (2, 0.2, (20, 15)), (4, 0.4, (20, 15))]
        );
    }

    #[test]
    fn sidecar_gives_fps_and_timestamps() {
        let d = tempfile::tempdir().unwrap();
        write_frames(d.path(), &["00000.jpg", "00003.jpg", "00006.jpg"]);
        std::fs::write(
            d.path().join("frames.json"),
            br#"{"fps": 10, "frames": [{"file": "00000.jpg", "timestamp": 0.0},
                {"file": "00003.jpg", "timestamp": 0.1001}, {"file": "00006.jpg", "timestamp": 0.2002}]}"#,
        )
        .unwrap();
        let src = FolderSource::open(d.path(), &SourceOptions::default()).unwrap();
        assert_eq!(src.info().fps, 10.0);
        assert_eq!(src.info().timestamps, vec![0.0, 0.1001, 0.2002]);
        assert_eq!(src.info().codec, "JPEG frames");
        // An explicit rate overrides the sidecar, timestamps included.
        let opts = SourceOptions {
            folder_fps: Some(4.0),
            ..SourceOptions::default()
        };
        let src = FolderSource::open(d.path(), &opts).unwrap();
        assert_eq!(src.info().timestamps, vec![0.0, 0.25, 0.5]);
    }
}

/// Writes the fuzzer's seed inputs (`fuzz/seeds/`): tiny valid MP4s, so that mutation starts
/// from files that reach the decoder. Run with `--ignored` after changing the muxing.
#[test]
#[ignore = "writes fuzz/seeds"]
fn write_fuzz_seeds() {
    let dir = Path::new("fuzz/seeds");
    std::fs::create_dir_all(dir).unwrap();
    let frames = moving_frames(4, 32, 32);
    let clip = encode(&frames, 30.0, 2);
    let plain = mux(&clip, 30, 1);
    std::fs::write(dir.join("tiny_baseline.mp4"), &plain).unwrap();
    let mut rotated = plain.clone();
    set_matrix(&mut rotated, 0, 1 << 16, -(1 << 16), 0);
    std::fs::write(dir.join("tiny_rotated.mp4"), &rotated).unwrap();
    // Each seed decodes, so the fuzzer starts from the happy path.
    for seed in [plain, rotated] {
        assert_eq!(source(seed, &SourceOptions::default()).count(), 4);
    }
}
