//! Bad input gives a specific error, never a panic.

mod video_support;

use std::io::Cursor;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use showtell::video::{
    CorruptFrames, Mp4Source, Resize, SourceOptions, VideoError, VideoSource, open,
};
use video_support::{find_box, gallery};

const NAME: &str = "04_coffee.mp4";

fn coffee() -> Vec<u8> {
    std::fs::read(gallery(NAME)).unwrap()
}

fn open_bytes(
    bytes: Vec<u8>,
    opts: &SourceOptions,
) -> Result<Mp4Source<Cursor<Vec<u8>>>, VideoError> {
    let len = bytes.len() as u64;
    Mp4Source::from_reader(Cursor::new(bytes), len, Path::new(NAME), opts)
}

/// Open and decode every selected frame; the first error, or the number of frames.
fn decode(bytes: Vec<u8>, opts: &SourceOptions) -> Result<usize, VideoError> {
    let src = open_bytes(bytes, opts)?;
    let mut n = 0;
    for f in src {
        f?;
        n += 1;
    }
    Ok(n)
}

fn small() -> SourceOptions {
    SourceOptions {
        resize: Some(Resize::MaxSide(64)),
        ..SourceOptions::default()
    }
}

fn msg(e: &VideoError) -> String {
    let m = e.to_string();
    assert!(m.starts_with(NAME), "message does not name the file: {m}");
    m
}

/// Offset of the fourcc of the video track's sample entry (`avc1`).
fn entry_fourcc_at(file: &[u8]) -> usize {
    let stsd = find_box(file, b"stsd", 0).unwrap();
    // header(8) version/flags(4) entry_count(4), then the entry's size(4) and fourcc.
    let at = stsd + 16 + 4;
    assert_eq!(&file[at..at + 4], b"avc1");
    at
}

#[test]
fn hevc_is_refused_with_advice() {
    for fourcc in [b"hvc1", b"hev1"] {
        let mut f = coffee();
        let at = entry_fourcc_at(&f);
        f[at..at + 4].copy_from_slice(fourcc);
        let e = open_bytes(f, &small()).err().unwrap();
        assert!(matches!(e, VideoError::Hevc { .. }), "{e:?}");
        let m = msg(&e);
        assert!(
            m.contains("HEVC video: re-record as H.264 or pass a folder of frames"),
            "{m}"
        );
        assert!(m.contains(std::str::from_utf8(fourcc).unwrap()), "{m}");
    }
}

#[test]
fn other_codecs_are_named() {
    for fourcc in ["vp09", "av01", "mp4v", "mjpa"] {
        let mut f = coffee();
        let at = entry_fourcc_at(&f);
        f[at..at + 4].copy_from_slice(fourcc.as_bytes());
        let e = open_bytes(f, &small()).err().unwrap();
        assert!(matches!(e, VideoError::UnsupportedCodec { .. }), "{e:?}");
        let m = msg(&e);
        assert!(
            m.contains(&format!("unsupported video codec '{fourcc}'")),
            "{m}"
        );
    }
    let mut f = coffee();
    let at = entry_fourcc_at(&f);
    f[at..at + 4].copy_from_slice(b"avc3");
    let m = msg(&open_bytes(f, &small()).err().unwrap());
    assert!(m.contains("in-band parameter sets ('avc3')"), "{m}");
}

#[test]
fn no_video_track_lists_what_is_there() {
    let mut f = coffee();
    let hdlr = find_box(&f, b"hdlr", 0).unwrap();
    // header(8) version/flags(4) pre_defined(4), then the handler type.
    assert_eq!(&f[hdlr + 16..hdlr + 20], b"vide");
    f[hdlr + 16..hdlr + 20].copy_from_slice(b"text");
    let e = open_bytes(f, &small()).err().unwrap();
    assert!(matches!(e, VideoError::NoVideoTrack { .. }), "{e:?}");
    assert_eq!(
        msg(&e),
        "04_coffee.mp4: no video track (tracks found: #1 text 'avc1', #2 soun 'mp4a')"
    );
}

#[test]
fn not_an_mp4() {
    let e = open_bytes(Vec::new(), &small()).err().unwrap();
    assert_eq!(
        msg(&e),
        "04_coffee.mp4: not an MP4/MOV file: it does not start with an MP4 box (first bytes: none: the file is empty)"
    );
    let png = std::fs::read("../shared/data/photos/coffee.png").unwrap();
    let m = msg(&open_bytes(png, &small()).err().unwrap());
    assert!(
        m.contains("not an MP4/MOV file") && m.contains("89 50 4e 47"),
        "{m}"
    );
    let m = msg(
        &open_bytes(b"hello, this is text and not a video".to_vec(), &small())
            .err()
            .unwrap(),
    );
    assert!(m.contains("not an MP4/MOV file"), "{m}");
}

#[test]
fn truncation_is_reported_as_such() {
    let full = coffee();
    let moov = find_box(&full, b"moov", 0).unwrap();
    let mdat = find_box(&full, b"mdat", moov + 8).unwrap();
    // Inside ftyp, inside the index, just into the media, and half-way through it.
    let cases: [(usize, &str); 5] = [
        (
            20,
            "box 'ftyp' at offset 0 declares 32 bytes but the file ends after 20 bytes",
        ),
        (moov + 100, "box 'moov' at offset 32 declares"),
        (
            mdat + 4,
            "287 of 287 video samples lie beyond the end of the file",
        ),
        (mdat + 1000, "lie beyond the end of the file"),
        (
            full.len() / 2,
            "video samples lie beyond the end of the file",
        ),
    ];
    for (cut, expect) in cases {
        let e = open_bytes(full[..cut].to_vec(), &small()).err().unwrap();
        let m = msg(&e);
        assert!(matches!(e, VideoError::Truncated { .. }), "cut {cut}: {m}");
        assert!(m.contains(expect), "cut {cut}: {m}");
    }
    // No index at all: ftyp followed by media.
    let mut no_moov = full[..32].to_vec();
    no_moov.extend_from_slice(&full[mdat..mdat + 5000]);
    let m = msg(&open_bytes(no_moov, &small()).err().unwrap());
    assert!(m.contains("no 'moov' index was found before it"), "{m}");
    // Complete boxes, none of them an index.
    let mut no_moov = full[..32].to_vec();
    no_moov.extend_from_slice(&[0, 0, 0, 8, b'f', b'r', b'e', b'e']);
    let m = msg(&open_bytes(no_moov, &small()).err().unwrap());
    assert!(
        m.ends_with("no 'moov' box (the index of the file) among the top-level boxes [ftyp, free]: the recording was not finalised or the file was cut"),
        "{m}"
    );
}

/// Cut the real clip at many offsets: every cut is an error (or a complete video when only
/// audio was lost), never a panic.
#[test]
fn truncation_sweep_never_panics() {
    let full = coffee();
    let mut cuts: Vec<usize> = (0..12_100).step_by(211).collect();
    cuts.extend((12_100..full.len()).step_by(97_003));
    cuts.push(full.len() - 1);
    for cut in cuts {
        let opts = SourceOptions {
            range: Some(0..3),
            ..small()
        };
        match decode(full[..cut].to_vec(), &opts) {
            Ok(n) => assert_eq!(n, 3, "cut {cut}"),
            Err(e) => {
                let m = msg(&e);
                assert!(
                    matches!(e, VideoError::Truncated { .. } | VideoError::NotMp4 { .. }),
                    "cut {cut}: {m}"
                );
            }
        }
    }
}

/// Flip bytes in the index: an error or a video, never a panic.
#[test]
fn flipped_index_bytes_never_panic() {
    let full = coffee();
    let moov_end = find_box(&full, b"free", 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut errors = 0;
    for _ in 0..300 {
        let mut f = full.clone();
        for _ in 0..rng.random_range(1..4) {
            let at = rng.random_range(0..moov_end);
            f[at] ^= 1 << rng.random_range(0..8);
        }
        let opts = SourceOptions {
            range: Some(0..2),
            ..small()
        };
        match decode(f, &opts) {
            Ok(_) => {}
            Err(e) => {
                msg(&e);
                errors += 1;
            }
        }
    }
    assert!(errors > 0, "300 damaged indexes and not one error");
}

/// Overwrite the first NAL length of sample 100 with an impossible value.
fn break_sample_100(f: &mut [u8]) -> (u64, usize) {
    let demux =
        showtell::video::Mp4Demuxer::new(Cursor::new(f.to_vec()), f.len() as u64, Path::new(NAME))
            .unwrap();
    let s = demux.track.samples[100];
    let at = s.offset as usize;
    f[at..at + 4].copy_from_slice(&0x7fff_0000u32.to_be_bytes());
    (s.offset, demux.track.rank[100])
}

#[test]
fn corrupt_frame_fails_by_default_and_is_skipped_on_request() {
    let mut f = coffee();
    let (offset, frame) = break_sample_100(&mut f);
    let e = decode(f.clone(), &small()).unwrap_err();
    assert!(
        matches!(e, VideoError::CorruptFrame { sample: 100, .. }),
        "{e:?}"
    );
    let m = msg(&e);
    assert!(
        m.contains(&format!("corrupt frame {frame} (sample 100 in file order"))
            && m.contains(&format!("at offset {offset}"))
            && m.contains("declares 2147418112 bytes"),
        "{m}"
    );

    let opts = SourceOptions {
        corrupt_frames: CorruptFrames::Skip,
        ..small()
    };
    let mut src = open_bytes(f, &opts).unwrap();
    let frames: Vec<usize> = src.by_ref().map(|f| f.unwrap().index).collect();
    let skipped = src.skipped().to_vec();
    assert!(skipped.contains(&frame), "{skipped:?}");
    assert_eq!(frames.len() + skipped.len(), 287);
    assert!(frames.windows(2).all(|w| w[0] < w[1]));
    assert!(frames.iter().all(|k| !skipped.contains(k)));
}

/// Garbage in the middle of coded pictures: the decoder either rejects them (an error naming
/// the frame) or conceals; never a panic, and with `Skip` the rest of the video still decodes.
#[test]
fn garbage_slice_data_is_an_error_or_skipped() {
    let full = coffee();
    let demux = showtell::video::Mp4Demuxer::new(
        Cursor::new(full.clone()),
        full.len() as u64,
        Path::new(NAME),
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut f = full.clone();
    for s in [30usize, 31, 120] {
        let smp = demux.track.samples[s];
        let (a, b) = (
            smp.offset as usize + 8,
            (smp.offset + u64::from(smp.size)) as usize,
        );
        for byte in &mut f[a..b] {
            *byte = rng.random();
        }
    }
    match decode(f.clone(), &small()) {
        Ok(n) => assert_eq!(n, 287),
        Err(e) => {
            let m = msg(&e);
            assert!(matches!(e, VideoError::CorruptFrame { .. }), "{m}");
        }
    }
    let opts = SourceOptions {
        corrupt_frames: CorruptFrames::Skip,
        ..small()
    };
    let mut src = open_bytes(f, &opts).unwrap();
    let mut n = 0;
    for f in src.by_ref() {
        f.unwrap();
        n += 1;
    }
    assert_eq!(n + src.skipped().len(), 287, "skipped {:?}", src.skipped());
    eprintln!(
        "garbage in samples 30, 31, 120: {n} frames decoded, skipped {:?}",
        src.skipped()
    );
}

#[test]
fn bad_options_are_named() {
    let opts = SourceOptions {
        range: Some(280..300),
        ..small()
    };
    let m = msg(&open_bytes(coffee(), &opts).err().unwrap());
    assert!(
        m.contains("invalid option: frame range 280..300 is empty or outside the 287 frames"),
        "{m}"
    );
    let opts = SourceOptions {
        fps: Some(-1.0),
        ..small()
    };
    let m = msg(&open_bytes(coffee(), &opts).err().unwrap());
    assert!(m.contains("target fps must be a positive number"), "{m}");
}

#[test]
fn missing_path_is_named() {
    let e = open(Path::new("no/such/video.mp4"), &small())
        .err()
        .unwrap();
    let m = e.to_string();
    assert!(m.starts_with("no/such/video.mp4: cannot open"), "{m}");
}

mod folders {
    use super::*;

    fn write_png(dir: &Path, name: &str, w: u32, h: u32) {
        image::RgbImage::from_pixel(w, h, image::Rgb([10, 20, 30]))
            .save(dir.join(name))
            .unwrap();
    }

    #[test]
    fn empty_folder() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("notes.txt"), "x").unwrap();
        let e = open(d.path(), &SourceOptions::default()).err().unwrap();
        assert!(matches!(e, VideoError::NoFrames { other: 1, .. }), "{e:?}");
        assert!(e.to_string().contains("no JPEG/PNG frames found"), "{e}");
    }

    #[test]
    fn mixed_sizes() {
        let d = tempfile::tempdir().unwrap();
        write_png(d.path(), "1.png", 8, 6);
        write_png(d.path(), "2.png", 8, 6);
        write_png(d.path(), "10.png", 6, 8);
        let e = open(d.path(), &SourceOptions::default()).err().unwrap();
        let m = e.to_string();
        assert!(
            m.ends_with("frames differ in size: 1.png is 8x6 but 10.png is 6x8; all frames must have one size"),
            "{m}"
        );
    }

    #[test]
    fn unreadable_image_is_named() {
        let d = tempfile::tempdir().unwrap();
        write_png(d.path(), "a.png", 8, 6);
        std::fs::write(d.path().join("b.jpg"), b"not a jpeg").unwrap();
        let e = open(d.path(), &SourceOptions::default()).err().unwrap();
        assert!(matches!(e, VideoError::Image { .. }), "{e:?}");
        assert!(e.to_string().contains("b.jpg: cannot read image"), "{e}");
    }

    #[test]
    fn bad_sidecar_is_named() {
        let d = tempfile::tempdir().unwrap();
        write_png(d.path(), "a.png", 8, 6);
        std::fs::write(d.path().join("frames.json"), b"{\"fps\": \"fast\"}").unwrap();
        let m = open(d.path(), &SourceOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(m.contains("frames.json: not a valid sidecar"), "{m}");
        std::fs::write(
            d.path().join("frames.json"),
            br#"{"fps": 10, "frames": [{"file": "a.png", "timestamp": 0}, {"file": "b.png", "timestamp": 0.1}]}"#,
        )
        .unwrap();
        let m = open(d.path(), &SourceOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            m.contains("lists 2 frames but the folder holds 1 images"),
            "{m}"
        );
    }
}

/// Found by the fuzzer: a box of size 0 (or under 8) inside the index made the `mp4` crate loop
/// forever. It must be a prompt, specific error.
#[test]
fn undersized_box_in_index_is_an_error_not_a_hang() {
    let clip = video_support::encode(&video_support::moving_frames(2, 32, 32), 30.0, 2);
    let good = video_support::mux(&clip, 30, 1);
    for size in [0u32, 4, 7] {
        let mut f = good.clone();
        let stts = find_box(&f, b"stts", 0).unwrap();
        f[stts..stts + 4].copy_from_slice(&size.to_be_bytes());
        let t = std::time::Instant::now();
        let e = open_bytes(f, &small()).err().unwrap();
        assert!(t.elapsed().as_secs() < 2);
        let m = msg(&e);
        assert!(
            m.contains(&format!("box 'stts' inside 'stbl' declares {size} bytes")),
            "{m}"
        );
    }
}
