//! Frames of an H.264 MP4/MOV file, in display order.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;

use image::RgbImage;

use super::demux::Mp4Demuxer;
use super::error::{Result, VideoError};
use super::h264::{ColourSpace, H264Decoder, Matrix, Picture};
use super::select::{Shaper, select_frames};
use super::source::{CorruptFrames, SourceOptions, VideoInfo, VideoSource};
use crate::primitives::Frame;

/// Decodes the H.264 track of an MP4/MOV. Generic over the reader so that tests and the fuzz
/// target can decode from memory.
pub struct Mp4Source<R> {
    demux: Mp4Demuxer<R>,
    decoder: H264Decoder,
    info: VideoInfo,
    colour: ColourSpace,
    shaper: Shaper,
    policy: CorruptFrames,
    /// `wanted[k]`: display frame k is to be yielded.
    wanted: Vec<bool>,
    remaining: usize,
    /// Next sample to feed, in decode order.
    next_sample: usize,
    /// First sample fed; SPS/PPS go in front of it.
    start_sample: usize,
    last_display: Option<usize>,
    ready: VecDeque<Frame>,
    flushed: bool,
    finished: bool,
    skipped: Vec<usize>,
    au: Vec<u8>,
    rgb: Vec<u8>,
}

impl Mp4Source<BufReader<File>> {
    pub fn open(path: &Path, options: &SourceOptions) -> Result<Self> {
        let file = File::open(path).map_err(|source| VideoError::Io {
            path: path.to_path_buf(),
            what: "cannot open",
            source,
        })?;
        let len = file
            .metadata()
            .map_err(|source| VideoError::Io {
                path: path.to_path_buf(),
                what: "cannot read metadata",
                source,
            })?
            .len();
        Self::from_reader(BufReader::new(file), len, path, options)
    }
}

impl<R: Read + Seek> Mp4Source<R> {
    /// Open from any seekable reader of `len` bytes; `name` is used in messages.
    pub fn from_reader(reader: R, len: u64, name: &Path, options: &SourceOptions) -> Result<Self> {
        let mut demux = Mp4Demuxer::new(reader, len, name)?;
        let track = &demux.track;
        let options_error = |detail: String| VideoError::Options {
            path: name.to_path_buf(),
            detail,
        };
        let selected = select_frames(&track.timestamps, options.range.clone(), options.fps)
            .map_err(options_error)?;
        let rotation = options.apply_rotation.then_some(track.rotation);
        let (output_width, output_height) =
            Shaper::output_size(track.width, track.height, rotation, options.resize);
        if output_width == 0 || output_height == 0 {
            return Err(options_error(format!(
                "output size {output_width}x{output_height} is empty"
            )));
        }
        let colour = colour_space(track, options.matrix);
        let n = track.samples.len();
        let mut wanted = vec![false; n];
        for &k in &selected {
            wanted[k] = true;
        }
        let info = VideoInfo {
            path: name.to_path_buf(),
            container: "mp4",
            codec: track.codec.clone(),
            width: track.width,
            height: track.height,
            rotation: track.rotation.degrees(),
            rotation_applied: options.apply_rotation && track.rotation.degrees() != 0,
            frame_count: n,
            fps: track.fps,
            duration: track.duration,
            timestamps: track.timestamps.clone(),
            selected: selected.clone(),
            output_width,
            output_height,
            colour: Some(colour.to_string()),
        };
        let shaper = Shaper::new(track.width, track.height, rotation, options.resize);
        let start_sample = start_sample(&mut demux, &selected)?;
        let decoder = H264Decoder::new().map_err(|e| VideoError::UnsupportedH264 {
            path: name.to_path_buf(),
            detail: e.to_string(),
        })?;
        Ok(Self {
            demux,
            decoder,
            info,
            colour,
            shaper,
            policy: options.corrupt_frames,
            remaining: selected.len(),
            wanted,
            next_sample: start_sample,
            start_sample,
            last_display: None,
            ready: VecDeque::new(),
            flushed: false,
            finished: false,
            skipped: Vec::new(),
            au: Vec::new(),
            rgb: Vec::new(),
        })
    }

    /// The sample (decode order) decoding starts at: the last IDR picture before every
    /// selected frame, so a range late in a video does not decode it all.
    pub fn start_sample(&self) -> usize {
        self.start_sample
    }

    fn corrupt(&self, sample: usize, detail: String) -> VideoError {
        let s = self.demux.track.samples[sample];
        VideoError::CorruptFrame {
            path: self.demux.path().to_path_buf(),
            frame: self.demux.track.rank[sample],
            sample,
            offset: s.offset,
            size: s.size,
            detail,
        }
    }

    /// Feed sample `s` to the decoder and queue what comes out.
    fn feed(&mut self, s: usize) -> Result<()> {
        self.demux
            .read_access_unit(s, s == self.start_sample, &mut self.au)?;
        let out = match self.decoder.decode(&self.au, s as u64) {
            Ok(Some(p)) => take(
                &p,
                &self.demux.track.rank,
                &self.wanted,
                self.colour,
                &mut self.rgb,
            )
            .map(Some),
            Ok(None) => Ok(None),
            Err(e) => Err(e.to_string()),
        };
        match out {
            Ok(Some(out)) => self.emit(out),
            Ok(None) => Ok(()),
            Err(detail) => Err(self.corrupt(s, detail)),
        }
    }

    /// Drain the pictures held for reordering at end of stream.
    fn flush(&mut self) -> Result<()> {
        loop {
            let out = match self.decoder.flush() {
                Ok(Some(p)) => take(
                    &p,
                    &self.demux.track.rank,
                    &self.wanted,
                    self.colour,
                    &mut self.rgb,
                ),
                Ok(None) => return Ok(()),
                Err(e) => Err(e.to_string()),
            };
            match out {
                Ok(out) => self.emit(out)?,
                Err(detail) => {
                    let last = self.demux.track.samples.len() - 1;
                    return Err(self.corrupt(last, format!("at end of stream: {detail}")));
                }
            }
        }
    }

    /// Queue a picture that [`take`] converted into `self.rgb`, if it is wanted.
    fn emit(&mut self, out: Taken) -> Result<()> {
        let Taken {
            sample,
            display,
            width,
            height,
        } = out;
        let track = &self.demux.track;
        if (width, height) != (track.width, track.height) {
            return Err(self.corrupt(
                sample,
                format!(
                    "decoded picture is {width}x{height} but the track header says {}x{}",
                    track.width, track.height
                ),
            ));
        }
        if self.last_display.is_some_and(|l| display <= l) {
            return Err(self.corrupt(
                sample,
                format!(
                    "the decoder returned frame {display} after frame {}: presentation order broken",
                    self.last_display.unwrap_or(0)
                ),
            ));
        }
        // Wanted frames between the previous picture and this one never came out.
        let from = self.last_display.map_or(0, |l| l + 1);
        self.account_missing(from..display)?;
        self.last_display = Some(display);
        if !self.wanted[display] {
            return Ok(());
        }
        let img = RgbImage::from_raw(width, height, std::mem::take(&mut self.rgb))
            .ok_or_else(|| self.corrupt(sample, "RGB buffer has the wrong size".into()))?;
        let img = self
            .shaper
            .shape(img)
            .map_err(|detail| self.corrupt(sample, detail))?;
        self.remaining -= 1;
        self.ready.push_back(Frame::new(
            display,
            self.demux.track.timestamps[display],
            img,
        ));
        Ok(())
    }

    /// Wanted display frames in `range` that the decoder did not produce.
    fn account_missing(&mut self, range: std::ops::Range<usize>) -> Result<()> {
        // Frames before the first wanted one were never meant to be decoded cleanly.
        for k in range {
            if !self.wanted[k] {
                continue;
            }
            match self.policy {
                CorruptFrames::Fail => {
                    let s = self.demux.track.display[k];
                    return Err(
                        self.corrupt(s, "the decoder produced no picture for this frame".into())
                    );
                }
                CorruptFrames::Skip => {
                    self.wanted[k] = false;
                    self.remaining -= 1;
                    self.skipped.push(k);
                }
            }
        }
        Ok(())
    }

    fn step(&mut self) -> Result<()> {
        let n = self.demux.track.samples.len();
        if self.next_sample < n {
            let s = self.next_sample;
            self.next_sample += 1;
            match self.feed(s) {
                Err(VideoError::CorruptFrame { detail, .. })
                    if self.policy == CorruptFrames::Skip =>
                {
                    tracing::warn!(
                        "{}: skipping sample {s} (frame {}): {detail}",
                        self.demux.path().display(),
                        self.demux.track.rank[s]
                    );
                    Ok(())
                }
                other => other,
            }
        } else if !self.flushed {
            self.flushed = true;
            self.flush()
        } else {
            // End of stream: whatever is still wanted was never produced.
            self.account_missing(self.last_display.map_or(0, |l| l + 1)..n)?;
            self.finished = true;
            Ok(())
        }
    }
}

/// A picture the decoder returned, identified and (if wanted) converted to RGB.
struct Taken {
    sample: usize,
    display: usize,
    width: u32,
    height: u32,
}

/// Identify a picture by its tag and convert it into `rgb` if its frame is wanted; unwanted
/// frames (references for wanted ones, or outside the selection) cost no conversion.
fn take(
    p: &Picture<'_>,
    rank: &[usize],
    wanted: &[bool],
    colour: ColourSpace,
    rgb: &mut Vec<u8>,
) -> std::result::Result<Taken, String> {
    let sample = usize::try_from(p.tag).ok().filter(|&s| s < rank.len());
    let Some(sample) = sample else {
        return Err(format!(
            "the decoder returned a picture for unknown sample {}",
            p.tag
        ));
    };
    let display = rank[sample];
    if wanted[display] {
        p.to_rgb(colour, rgb).map_err(|e| e.to_string())?;
    }
    Ok(Taken {
        sample,
        display,
        width: p.width,
        height: p.height,
    })
}

/// YUV matrix: the caller's, else the `colr` box's, else by height as players do.
fn colour_space(track: &super::demux::VideoTrack, matrix: Option<Matrix>) -> ColourSpace {
    let from_box = track.colour.and_then(|c| match c.matrix {
        1 => Some(Matrix::Bt709),
        5 | 6 => Some(Matrix::Bt601),
        _ => None,
    });
    let by_height = if track.height >= 720 {
        Matrix::Bt709
    } else {
        Matrix::Bt601
    };
    ColourSpace {
        matrix: matrix.or(from_box).unwrap_or(by_height),
        full_range: track.colour.and_then(|c| c.full_range).unwrap_or(false),
    }
}

/// Where to start decoding: the last IDR picture (decode order) at or before every wanted frame.
fn start_sample<R: Read + Seek>(demux: &mut Mp4Demuxer<R>, selected: &[usize]) -> Result<usize> {
    let track = &demux.track;
    let Some(first_needed) = selected.iter().map(|&k| track.display[k]).min() else {
        return Ok(0);
    };
    let candidates: Vec<usize> = (0..=first_needed)
        .rev()
        .filter(|&s| track.samples[s].sync)
        .collect();
    for s in candidates {
        if s == 0 || demux.is_idr(s)? {
            return Ok(s);
        }
    }
    Ok(0)
}

impl<R: Read + Seek + Send> Iterator for Mp4Source<R> {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(f) = self.ready.pop_front() {
                return Some(Ok(f));
            }
            if self.finished || self.remaining == 0 {
                self.finished = true;
                return None;
            }
            if let Err(e) = self.step() {
                self.finished = true;
                return Some(Err(e));
            }
        }
    }
}

impl<R: Read + Seek + Send> VideoSource for Mp4Source<R> {
    fn info(&self) -> &VideoInfo {
        &self.info
    }

    fn skipped(&self) -> &[usize] {
        &self.skipped
    }
}
