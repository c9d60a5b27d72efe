//! Round trip of the MP4 writer through an independent reader path: the `mp4` crate's demuxer and
//! openh264's decoder, with PSNR against the frames that went in.

use image::{Rgb, RgbImage};
use openh264::OpenH264API;
use openh264::decoder::{Decoder, DecoderConfig, Flush};
use openh264::formats::YUVSource;
use showtell::video::encode::{EncodeOptions, Mp4Writer, RateControl};

/// A moving test pattern: gradients, a drifting texture and a bright disc.
fn frame(t: u32, w: u32, h: u32) -> RgbImage {
    let cx = 20.0 + 4.0 * t as f32;
    let cy = h as f32 / 2.0;
    RgbImage::from_fn(w, h, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        let d = ((xf - cx).powi(2) + (yf - cy).powi(2)).sqrt();
        let tex = ((xf + 3.0 * t as f32) * 0.45).sin() * (yf * 0.3).cos();
        if d < 18.0 {
            Rgb([240, 200, 40])
        } else {
            // Texture in luma only: 4:2:0 would otherwise cap the PSNR, whatever the bit rate.
            let l = 40.0 * tex;
            Rgb([
                (40.0 + 150.0 * xf / w as f32 + l) as u8,
                (100.0 + l) as u8,
                (40.0 + 150.0 * yf / h as f32 + l) as u8,
            ])
        }
    })
}

fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    let mse: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

/// AVCC sample (4-byte big-endian lengths) → Annex-B (start codes).
fn avcc_to_annexb(sample: &[u8], out: &mut Vec<u8>) {
    let mut p = 0;
    while p + 4 <= sample.len() {
        let n =
            u32::from_be_bytes([sample[p], sample[p + 1], sample[p + 2], sample[p + 3]]) as usize;
        p += 4;
        out.extend_from_slice(&[0, 0, 0, 1]);
        out.extend_from_slice(&sample[p..p + n]);
        p += n;
    }
    assert_eq!(p, sample.len(), "sample has a truncated NAL");
}

#[test]
fn mp4_round_trip_decodes_with_good_psnr() {
    round_trip(RateControl::ConstantQuality, 30.0);
    // The bit-rate mode follows its target: more bits, bigger file, better pictures; and a
    // tight budget still decodes every frame.
    let lo = round_trip(RateControl::Bitrate(20_000), 20.0);
    let hi = round_trip(RateControl::Bitrate(400_000), 30.0);
    assert!(
        hi.1 * 2 > 3 * lo.1,
        "400 kbit/s gave {} bytes, 20 kbit/s {} bytes",
        hi.1,
        lo.1
    );
    assert!(hi.0 > lo.0 + 1.0, "PSNR {:.2} vs {:.2}", hi.0, lo.0);
}

/// Encode, demux, decode; returns (minimum PSNR, file size).
fn round_trip(rate: RateControl, min_psnr: f64) -> (f64, u64) {
    let (w, h, n) = (160u32, 120u32, 25u32);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rt.mp4");
    let opts = EncodeOptions {
        rate,
        keyframe_seconds: 1.0,
    };
    let mut wr = Mp4Writer::create(&path, w, h, 10.0, opts).unwrap();
    let input: Vec<RgbImage> = (0..n).map(|t| frame(t, w, h)).collect();
    for f in &input {
        wr.write(f).unwrap();
    }
    assert!(!path.exists(), "file must appear only on finish");
    wr.finish().unwrap();

    let file = std::fs::File::open(&path).unwrap();
    let mut mp4 = mp4::read_mp4(file).unwrap();
    let track_id = *mp4.tracks().keys().next().unwrap();
    let (sps, pps, timescale, count, fps) = {
        let t = &mp4.tracks()[&track_id];
        assert_eq!((t.width() as u32, t.height() as u32), (w, h));
        (
            t.sequence_parameter_set().unwrap().to_vec(),
            t.picture_parameter_set().unwrap().to_vec(),
            t.timescale(),
            t.sample_count(),
            t.frame_rate(),
        )
    };
    assert_eq!(count, n);
    assert_eq!(timescale, 10_000);
    assert!((fps - 10.0).abs() < 1e-6, "frame rate {fps}");

    let mut dec = Decoder::with_api_config(
        OpenH264API::from_source(),
        DecoderConfig::new().flush_after_decode(Flush::NoFlush),
    )
    .unwrap();
    let mut decoded: Vec<RgbImage> = Vec::new();
    let mut syncs = Vec::new();
    let mut packet = Vec::new();
    let to_rgb = |y: &dyn Fn(&mut [u8])| {
        let mut buf = vec![0u8; (w * h * 3) as usize];
        y(&mut buf);
        RgbImage::from_raw(w, h, buf).unwrap()
    };
    for i in 1..=count {
        let s = mp4.read_sample(track_id, i).unwrap().unwrap();
        assert_eq!(s.start_time, (i as u64 - 1) * 1000);
        assert_eq!(s.duration, 1000);
        if s.is_sync {
            syncs.push(i - 1);
        }
        packet.clear();
        if i == 1 {
            for ps in [&sps, &pps] {
                packet.extend_from_slice(&[0, 0, 0, 1]);
                packet.extend_from_slice(ps);
            }
        }
        avcc_to_annexb(&s.bytes, &mut packet);
        if let Some(yuv) = dec.decode(&packet).unwrap() {
            assert_eq!(yuv.dimensions(), (w as usize, h as usize));
            decoded.push(to_rgb(&|b| yuv.write_rgb8(b)));
        }
    }
    for yuv in dec.flush_remaining().unwrap() {
        decoded.push(to_rgb(&|b| yuv.write_rgb8(b)));
    }
    assert_eq!(syncs, vec![0, 10, 20], "an IDR every second");
    assert_eq!(decoded.len(), n as usize);
    let psnrs: Vec<f64> = input
        .iter()
        .zip(&decoded)
        .map(|(a, b)| psnr(a, b))
        .collect();
    let min = psnrs.iter().cloned().fold(f64::INFINITY, f64::min);
    let mean = psnrs.iter().sum::<f64>() / psnrs.len() as f64;
    let size = std::fs::metadata(&path).unwrap().len();
    eprintln!("{rate:?}: PSNR min {min:.2} dB, mean {mean:.2} dB, {size} bytes for {n} frames");
    assert!(min > min_psnr, "PSNR per frame {psnrs:?}");
    // A decoded frame must match its own input far better than its neighbour's.
    assert!(psnr(&input[5], &decoded[5]) > psnr(&input[6], &decoded[5]) + 3.0);
    (min, size)
}

#[test]
fn same_frames_give_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str| {
        let p = dir.path().join(name);
        let mut wr = Mp4Writer::create(&p, 64, 48, 30.0, EncodeOptions::default()).unwrap();
        for t in 0..8 {
            wr.write(&frame(t, 64, 48)).unwrap();
        }
        wr.finish().unwrap();
        std::fs::read(p).unwrap()
    };
    assert_eq!(write("a.mp4"), write("b.mp4"));
}
