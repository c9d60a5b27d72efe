//! Shared helpers for the video tests and benchmark: H.264 streams made here with openh264's
//! encoder, muxed into MP4 in memory with the `mp4` crate, so no media needs committing.
#![allow(dead_code)]

use std::io::Cursor;
use std::path::Path;

use image::RgbImage;
use openh264::OpenH264API;
use openh264::encoder::{
    Encoder, EncoderConfig, FrameRate, IntraFramePeriod, QpRange, RateControlMode,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};

pub const GALLERY: &str = "../shared/data/sam2_gallery";

pub fn gallery(name: &str) -> std::path::PathBuf {
    Path::new(GALLERY).join(name)
}

/// An encoded clip: parameter sets plus one AVCC (length-prefixed) sample per frame.
pub struct Clip {
    pub width: u32,
    pub height: u32,
    pub sps: Vec<u8>,
    pub pps: Vec<u8>,
    /// `(sample bytes, is IDR)`.
    pub samples: Vec<(Vec<u8>, bool)>,
    /// The same stream as Annex-B, one access unit per frame (SPS/PPS in the first).
    pub annexb: Vec<Vec<u8>>,
}

/// Split an Annex-B buffer into NAL units without start codes.
pub fn split_annexb(buf: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= buf.len() {
        if buf[i] == 0 && buf[i + 1] == 0 && buf[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut out = Vec::new();
    for (k, &s) in starts.iter().enumerate() {
        let mut e = starts.get(k + 1).map_or(buf.len(), |&n| n - 3);
        while e > s && buf[e - 1] == 0 {
            e -= 1;
        }
        out.push(&buf[s..e]);
    }
    out
}

/// Encode frames (even width and height) as Constrained Baseline H.264 at QP 18–24 with an IDR
/// every `idr_period` frames.
pub fn encode(frames: &[RgbImage], fps: f32, idr_period: u32) -> Clip {
    let (w, h) = frames[0].dimensions();
    let config = EncoderConfig::new()
        .max_frame_rate(FrameRate::from_hz(fps))
        .skip_frames(false)
        // Fixed quality: every frame is coded (no skipping) and rate control stays quiet.
        .rate_control_mode(RateControlMode::Off)
        .qp(QpRange::new(18, 24))
        .intra_frame_period(IntraFramePeriod::from_num_frames(idr_period));
    let mut enc = Encoder::with_api_config(OpenH264API::from_source(), config).unwrap();
    let mut clip = Clip {
        width: w,
        height: h,
        sps: Vec::new(),
        pps: Vec::new(),
        samples: Vec::new(),
        annexb: Vec::new(),
    };
    for f in frames {
        let yuv =
            YUVBuffer::from_rgb8_source(RgbSliceU8::new(f.as_raw(), (w as usize, h as usize)));
        let au = enc.encode(&yuv).unwrap().to_vec();
        let mut sample = Vec::new();
        let mut idr = false;
        for nal in split_annexb(&au) {
            match nal[0] & 0x1f {
                7 => clip.sps = nal.to_vec(),
                8 => clip.pps = nal.to_vec(),
                t => {
                    idr |= t == 5;
                    sample.extend_from_slice(&(nal.len() as u32).to_be_bytes());
                    sample.extend_from_slice(nal);
                }
            }
        }
        assert!(!sample.is_empty(), "encoder skipped a frame");
        clip.samples.push((sample, idr));
        clip.annexb.push(au);
    }
    clip
}

/// Mux a clip into an MP4 in memory; sample `i` is shown at `i * delta / timescale` seconds.
pub fn mux(clip: &Clip, timescale: u32, delta: u32) -> Vec<u8> {
    let config = mp4::Mp4Config {
        major_brand: "isom".parse().unwrap(),
        minor_version: 512,
        compatible_brands: vec!["isom".parse().unwrap(), "avc1".parse().unwrap()],
        timescale: 1000,
    };
    let mut w = mp4::Mp4Writer::write_start(Cursor::new(Vec::new()), &config).unwrap();
    w.add_track(&mp4::TrackConfig {
        track_type: mp4::TrackType::Video,
        timescale,
        language: "und".into(),
        media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
            width: clip.width as u16,
            height: clip.height as u16,
            seq_param_set: clip.sps.clone(),
            pic_param_set: clip.pps.clone(),
        }),
    })
    .unwrap();
    for (i, (bytes, idr)) in clip.samples.iter().enumerate() {
        w.write_sample(
            1,
            &mp4::Mp4Sample {
                start_time: i as u64 * u64::from(delta),
                duration: delta,
                rendering_offset: 0,
                is_sync: *idr,
                bytes: mp4::Bytes::copy_from_slice(bytes),
            },
        )
        .unwrap();
    }
    w.write_end().unwrap();
    w.into_writer().into_inner()
}

/// Byte offset of the first box named `fourcc` at or after `from` (a plain search: good enough
/// for files made by `mux`).
pub fn find_box(file: &[u8], fourcc: &[u8; 4], from: usize) -> Option<usize> {
    (from..file.len().saturating_sub(4)).find(|&i| &file[i + 4..i + 8] == fourcc)
}

/// Overwrite the video track's `tkhd` matrix with a rotation (a, b, c, d in 16.16).
pub fn set_matrix(file: &mut [u8], a: i32, b: i32, c: i32, d: i32) {
    let at = find_box(file, b"tkhd", 0).unwrap();
    let version = file[at + 8];
    // header(8) version/flags(4) times+id+reserved+duration, reserved(8) layer/group/volume/
    // reserved(8), then the matrix.
    let matrix = at + 12 + if version == 1 { 32 } else { 20 } + 8 + 8;
    for (k, v) in [a, b, 0, c, d, 0].iter().enumerate() {
        let p = matrix + [0, 4, 8, 12, 16, 20][k];
        file[p..p + 4].copy_from_slice(&v.to_be_bytes());
    }
}

pub fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let se: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum();
    let mse = se / a.as_raw().len() as f64;
    if mse == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0f64 * 255.0 / mse).log10()
}

/// Frames with a moving gradient, a moving square and fine texture, so that motion compensation
/// and the reordering of pictures both matter; frame `i` is distinguishable from frame `i±1`.
pub fn moving_frames(n: usize, w: u32, h: u32) -> Vec<RgbImage> {
    (0..n)
        .map(|i| {
            let i = i as u32;
            RgbImage::from_fn(w, h, |x, y| {
                let sq = x.wrapping_sub(4 * i) % w < w / 4 && (y + 2 * i) % h < h / 4;
                if sq {
                    image::Rgb([240, 40, 40])
                } else {
                    let g = ((x + 3 * i) * 255 / w) as u8;
                    let t = (((x / 4 + y / 4) % 2) * 30) as u8;
                    image::Rgb([g, (y * 255 / h) as u8, 128u8.wrapping_add(t)])
                }
            })
        })
        .collect()
}
