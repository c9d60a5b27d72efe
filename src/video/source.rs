//! The interface the pipeline reads frames through, whatever the input is.

use std::ops::Range;
use std::path::{Path, PathBuf};

use super::error::{Result, VideoError};
use super::folder::FolderSource;
use super::h264::Matrix;
use super::mp4_source::Mp4Source;
use super::select::Resize;
use crate::primitives::Frame;

/// What to do with a frame the decoder rejects in the middle of a video.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum CorruptFrames {
    /// Stop with [`VideoError::CorruptFrame`] naming the frame (default: a dataset built from a
    /// silently damaged video is worse than no dataset).
    #[default]
    Fail,
    /// Leave the frame out (and frames that cannot be decoded without it, up to the next IDR
    /// picture), log a warning, and go on; the source counts what it skipped.
    Skip,
}

/// How a source is read. `Default` gives every frame at full size, rotation applied.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SourceOptions {
    /// Subsample to this rate (see [`super::select_frames`] for the rule).
    pub fps: Option<f64>,
    pub resize: Option<Resize>,
    /// Source frames (display order, half-open) to read; applied before subsampling.
    pub range: Option<Range<usize>>,
    /// Turn frames upright according to the MP4 track matrix.
    pub apply_rotation: bool,
    /// Override the YUV matrix (default: from the file's `colr` box, else by frame height:
    /// BT.709 from 720 lines up, BT.601 below, as players do).
    pub matrix: Option<Matrix>,
    pub corrupt_frames: CorruptFrames,
    /// Frame rate of a frame folder when its sidecar gives none (default [`DEFAULT_FOLDER_FPS`]).
    pub folder_fps: Option<f64>,
}

impl Default for SourceOptions {
    fn default() -> Self {
        Self {
            fps: None,
            resize: None,
            range: None,
            apply_rotation: true,
            matrix: None,
            corrupt_frames: CorruptFrames::Fail,
            folder_fps: None,
        }
    }
}

/// Frame rate assumed for a folder of frames with neither an `fps` option nor a sidecar.
pub const DEFAULT_FOLDER_FPS: f64 = 30.0;

/// Metadata of an opened source. Sizes are of the stored frames; `output_*` of what is yielded.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VideoInfo {
    pub path: PathBuf,
    /// `"mp4"` or `"folder"`.
    pub container: &'static str,
    /// E.g. `"H.264 High L3.1 (avc1)"` or `"JPEG frames"`.
    pub codec: String,
    pub width: u32,
    pub height: u32,
    /// Clockwise rotation from the track header (0, 90, 180, 270); always 0 for folders.
    pub rotation: u16,
    pub rotation_applied: bool,
    /// Frames in the source (before range and subsampling).
    pub frame_count: usize,
    pub fps: f64,
    /// Seconds, from the first frame's presentation to the end of the last frame.
    pub duration: f64,
    /// Presentation time of every source frame in display order, seconds from the first.
    pub timestamps: Vec<f64>,
    /// Source frame indices the source yields, in order.
    pub selected: Vec<usize>,
    pub output_width: u32,
    pub output_height: u32,
    /// YUV conversion used (MP4 only).
    pub colour: Option<String>,
}

/// A sequence of decoded frames plus metadata.
///
/// Frames come in display order. `Frame::index` is the frame's index in the *source* (display
/// order, before range and subsampling), `Frame::timestamp` its presentation time, so that every
/// later artefact can point back at the video.
pub trait VideoSource: Iterator<Item = Result<Frame>> + Send {
    fn info(&self) -> &VideoInfo;
    /// Source frame indices left out under [`CorruptFrames::Skip`] so far.
    fn skipped(&self) -> &[usize];
}

/// Open an MP4/MOV file or a folder of JPEG/PNG frames.
pub fn open(path: &Path, options: &SourceOptions) -> Result<Box<dyn VideoSource>> {
    let meta = std::fs::metadata(path).map_err(|source| VideoError::Io {
        path: path.to_path_buf(),
        what: "cannot open",
        source,
    })?;
    if meta.is_dir() {
        Ok(Box::new(FolderSource::open(path, options)?))
    } else {
        Ok(Box::new(Mp4Source::open(path, options)?))
    }
}
