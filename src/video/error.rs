//! Video input errors.
//!
//! Every variant names the input and says what was found, so that a user who hands the robot a
//! phone recording learns what to do (re-encode, re-record, pass frames) rather than reading a
//! decoder status code.

use std::path::PathBuf;

/// Why a video or frame folder could not be opened or decoded.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{}: {what}: {source}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },

    #[error(
        "{}: HEVC video: re-record as H.264 or pass a folder of frames (sample entry '{fourcc}')",
        path.display()
    )]
    Hevc { path: PathBuf, fourcc: String },

    #[error(
        "{}: unsupported video codec '{fourcc}' (only H.264 'avc1' is supported): re-encode as H.264 or pass a folder of frames",
        path.display()
    )]
    UnsupportedCodec { path: PathBuf, fourcc: String },

    #[error("{}: unsupported H.264 stream: {detail}", path.display())]
    UnsupportedH264 { path: PathBuf, detail: String },

    #[error("{}: no video track (tracks found: {found})", path.display())]
    NoVideoTrack { path: PathBuf, found: String },

    #[error("{}: not an MP4/MOV file: {detail}", path.display())]
    NotMp4 { path: PathBuf, detail: String },

    #[error("{}: truncated file: {detail}", path.display())]
    Truncated { path: PathBuf, detail: String },

    #[error("{}: corrupt MP4: {detail}", path.display())]
    Corrupt { path: PathBuf, detail: String },

    /// A frame that the decoder rejected (or that is malformed before it reaches the decoder).
    /// `frame` counts in display order, `sample` in decode (file) order, both from 0.
    #[error(
        "{}: corrupt frame {frame} (sample {sample} in file order, {size} bytes at offset {offset}): {detail}",
        path.display()
    )]
    CorruptFrame {
        path: PathBuf,
        frame: usize,
        sample: usize,
        offset: u64,
        size: u32,
        detail: String,
    },

    #[error(
        "{}: no JPEG/PNG frames found (looked for *.jpg, *.jpeg, *.png; {other} other entries)",
        path.display()
    )]
    NoFrames { path: PathBuf, other: usize },

    #[error(
        "{}: frames differ in size: {first} is {}x{} but {other} is {}x{}; all frames must have one size",
        path.display(), first_size.0, first_size.1, other_size.0, other_size.1
    )]
    MixedSizes {
        path: PathBuf,
        first: String,
        first_size: (u32, u32),
        other: String,
        other_size: (u32, u32),
    },

    #[error("{}: cannot read image: {source}", path.display())]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },

    #[error("{}: {detail}", path.display())]
    Sidecar { path: PathBuf, detail: String },

    #[error("{}: invalid option: {detail}", path.display())]
    Options { path: PathBuf, detail: String },
}

pub type Result<T, E = VideoError> = std::result::Result<T, E>;
