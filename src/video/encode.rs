//! H.264 MP4 writer: openh264 (bundled C source, so no system codec) + the `mp4` muxer.
//!
//! openh264 emits Annex-B NAL units (start-code prefixed); MP4 wants AVCC: SPS/PPS in the `avcC`
//! box and every other NAL length-prefixed inside its sample. The encoder runs single-threaded
//! with frame skipping off, so every input frame becomes exactly one sample and the output is
//! byte-identical for identical input.

use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;
use openh264::OpenH264API;
use openh264::encoder::{
    BitRate, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange,
    RateControlMode, UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};

/// How the encoder spends bits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RateControl {
    /// openh264's base quantiser (QP 26) with adaptive quantisation: constant quality (about
    /// 40 dB PSNR, 0.07 bits per pixel on `showtell synth`'s default video). The crate's
    /// configuration API does not expose the quantiser itself.
    ConstantQuality,
    /// Aim at this many bits per second. Frame skipping stays off (every frame is kept), so the
    /// rate is approximate; openh264 says so once on stderr.
    Bitrate(u32),
}

/// Encoding settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncodeOptions {
    pub rate: RateControl,
    /// Seconds between IDR (sync) frames, so decoders can seek.
    pub keyframe_seconds: f64,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        Self {
            rate: RateControl::ConstantQuality,
            keyframe_seconds: 2.0,
        }
    }
}

/// An MP4 file being written; it appears at its path only after [`Mp4Writer::finish`].
pub struct Mp4Writer {
    path: PathBuf,
    width: u32,
    height: u32,
    /// Track ticks per second and per frame: `fps = timescale / frame_ticks`.
    timescale: u32,
    frame_ticks: u32,
    encoder: Encoder,
    yuv: YUVBuffer,
    tmp: Option<tempfile::NamedTempFile>,
    mux: Option<mp4::Mp4Writer<BufWriter<File>>>,
    frames: u64,
    sample: Vec<u8>,
}

const TRACK_ID: u32 = 1;

impl Mp4Writer {
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        fps: f64,
        options: EncodeOptions,
    ) -> Result<Self> {
        ensure!(
            width >= 16 && height >= 16 && width.is_multiple_of(2) && height.is_multiple_of(2),
            "H.264 (4:2:0) needs even frame sizes of at least 16x16, got {width}x{height} for {}",
            path.display()
        );
        ensure!(
            width.max(height) <= 3840 && width.min(height) <= 2160,
            "openh264 encodes at most 3840x2160, got {width}x{height} for {}",
            path.display()
        );
        ensure!(
            fps.is_finite() && (0.1..=240.0).contains(&fps),
            "frame rate must be within 0.1..=240 fps, got {fps} for {}",
            path.display()
        );
        // Millisecond-exact ticks: 10 fps → 10000/1000, 29.97 fps → 29970/1000.
        let frame_ticks = 1000u32;
        let timescale = (fps * frame_ticks as f64).round() as u32;
        let (mode, bitrate) = match options.rate {
            RateControl::ConstantQuality => (RateControlMode::Off, 1_000_000),
            RateControl::Bitrate(bps) => {
                ensure!(
                    (10_000..=200_000_000).contains(&bps),
                    "bit rate must be within 10 kbit/s..200 Mbit/s, got {bps} for {}",
                    path.display()
                );
                (RateControlMode::Bitrate, bps)
            }
        };
        let gop = (options.keyframe_seconds * fps).round().max(1.0) as u32;
        let config = EncoderConfig::new()
            // The bundled build rejects the non-real-time usage types.
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(mode)
            .bitrate(BitRate::from_bps(bitrate))
            .max_frame_rate(FrameRate::from_hz(fps as f32))
            .skip_frames(false)
            .qp(QpRange::new(8, 44))
            .intra_frame_period(IntraFramePeriod::from_num_frames(gop))
            .num_threads(1);
        let encoder = Encoder::with_api_config(OpenH264API::from_source(), config)
            .context("creating the openh264 encoder")?;

        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let tmp = tempfile::Builder::new()
            .prefix(".mp4-")
            .tempfile_in(&dir)
            .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
        crate::util::make_shareable(tmp.path(), 0o644);
        let file = tmp
            .reopen()
            .with_context(|| format!("opening the temporary file for {}", path.display()))?;
        let mux_config = mp4::Mp4Config {
            major_brand: mp4::FourCC::from(*b"isom"),
            minor_version: 512,
            compatible_brands: [*b"isom", *b"iso2", *b"avc1", *b"mp41"]
                .into_iter()
                .map(mp4::FourCC::from)
                .collect(),
            timescale: 1000,
        };
        let mux = mp4::Mp4Writer::write_start(BufWriter::new(file), &mux_config)
            .with_context(|| format!("starting {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            width,
            height,
            timescale,
            frame_ticks,
            encoder,
            yuv: YUVBuffer::new(width as usize, height as usize),
            tmp: Some(tmp),
            mux: Some(mux),
            frames: 0,
            sample: Vec::new(),
        })
    }

    /// Frames written so far.
    pub fn frame_count(&self) -> u64 {
        self.frames
    }

    /// Encode one frame; its size must match the size given to [`Mp4Writer::create`].
    pub fn write(&mut self, img: &RgbImage) -> Result<()> {
        ensure!(
            img.dimensions() == (self.width, self.height),
            "frame {} is {}x{}, but {} was created for {}x{}",
            self.frames,
            img.width(),
            img.height(),
            self.path.display(),
            self.width,
            self.height
        );
        let mux = self.mux.as_mut().context("Mp4Writer used after finish()")?;
        self.yuv.read_rgb8(RgbSliceU8::new(
            img.as_raw(),
            (self.width as usize, self.height as usize),
        ));
        let ts = openh264::Timestamp::from_millis(
            self.frames * 1000 * self.frame_ticks as u64 / self.timescale.max(1) as u64,
        );
        let bits = self.encoder.encode_at(&self.yuv, ts).with_context(|| {
            format!("encoding frame {} of {}", self.frames, self.path.display())
        })?;
        let frame_type = bits.frame_type();
        if matches!(frame_type, FrameType::Skip | FrameType::Invalid) {
            bail!(
                "openh264 returned a {frame_type:?} frame for frame {} of {} (frame skipping is off)",
                self.frames,
                self.path.display()
            );
        }
        self.sample.clear();
        let (mut sps, mut pps) = (None, None);
        for l in 0..bits.num_layers() {
            let Some(layer) = bits.layer(l) else { continue };
            for n in 0..layer.nal_count() {
                let Some(nal) = layer.nal_unit(n) else {
                    continue;
                };
                let nal = strip_start_code(nal);
                let Some(&header) = nal.first() else { continue };
                match header & 0x1f {
                    7 => sps = Some(nal.to_vec()),
                    8 => pps = Some(nal.to_vec()),
                    _ => {
                        self.sample
                            .extend_from_slice(&(nal.len() as u32).to_be_bytes());
                        self.sample.extend_from_slice(nal);
                    }
                }
            }
        }
        if self.frames == 0 {
            let (Some(sps), Some(pps)) = (sps, pps) else {
                bail!("openh264 did not emit SPS/PPS with the first frame");
            };
            mux.add_track(&mp4::TrackConfig {
                track_type: mp4::TrackType::Video,
                timescale: self.timescale,
                language: "und".into(),
                media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
                    width: self.width as u16,
                    height: self.height as u16,
                    seq_param_set: sps,
                    pic_param_set: pps,
                }),
            })
            .with_context(|| format!("adding the video track to {}", self.path.display()))?;
        }
        let sample = mp4::Mp4Sample {
            start_time: self.frames * self.frame_ticks as u64,
            duration: self.frame_ticks,
            rendering_offset: 0,
            is_sync: frame_type == FrameType::IDR,
            bytes: mp4::Bytes::copy_from_slice(&self.sample),
        };
        mux.write_sample(TRACK_ID, &sample)
            .with_context(|| format!("writing frame {} to {}", self.frames, self.path.display()))?;
        self.frames += 1;
        Ok(())
    }

    /// Write the index (`moov`), flush and move the file into place.
    pub fn finish(mut self) -> Result<()> {
        ensure!(
            self.frames > 0,
            "no frames were written to {}",
            self.path.display()
        );
        let mut mux = self.mux.take().context("Mp4Writer finished twice")?;
        mux.write_end()
            .with_context(|| format!("writing the index of {}", self.path.display()))?;
        let mut w = mux.into_writer();
        w.flush()
            .and_then(|_| w.stream_position().map(|_| ()))
            .with_context(|| format!("flushing {}", self.path.display()))?;
        let file = w
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("flushing {}", self.path.display()))?;
        file.sync_all().ok();
        drop(file);
        let tmp = self.tmp.take().context("Mp4Writer finished twice")?;
        tmp.persist(&self.path)
            .with_context(|| format!("renaming into {}", self.path.display()))?;
        Ok(())
    }
}

/// Drop an Annex-B start code (`00 00 01` or `00 00 00 01`).
fn strip_start_code(nal: &[u8]) -> &[u8] {
    let zeros = nal.iter().take_while(|b| **b == 0).count();
    if zeros >= 2 && nal.get(zeros) == Some(&1) {
        &nal[zeros + 1..]
    } else {
        nal
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_codes_are_stripped() {
        assert_eq!(strip_start_code(&[0, 0, 0, 1, 0x67, 5]), &[0x67, 5]);
        assert_eq!(strip_start_code(&[0, 0, 1, 0x68]), &[0x68]);
        assert_eq!(strip_start_code(&[0x65, 0, 0, 1]), &[0x65, 0, 0, 1]);
    }

    #[test]
    fn bad_sizes_are_rejected_with_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("odd.mp4");
        let err = Mp4Writer::create(&p, 641, 480, 10.0, EncodeOptions::default())
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("odd.mp4"), "{err:#}");
        let mut w = Mp4Writer::create(&p, 64, 48, 10.0, EncodeOptions::default()).unwrap();
        let err = w.write(&RgbImage::new(32, 48)).unwrap_err();
        assert!(format!("{err:#}").contains("64x48"), "{err:#}");
        drop(w);
        assert!(!p.exists(), "an unfinished writer must not leave the file");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
