//! Video input and output: H.264 MP4/MOV files and folders of JPEG/PNG frames.
//!
//! Everything downstream reads frames through [`VideoSource`] (see [`open`]): display order,
//! one `Result` per frame, with the source's metadata in [`VideoInfo`]. MP4 is demuxed with the
//! `mp4` crate and decoded with openh264 (Baseline, Main and High profile, B-frames included);
//! anything else (HEVC, other codecs, broken files) is refused with an error that says what was
//! found and what to do.

mod boxes;
pub mod cli;
pub mod demux;
pub mod encode;
pub mod error;
pub mod folder;
pub mod h264;
pub mod mp4_source;
pub mod select;
pub mod source;

pub use boxes::ColourBox;
pub use demux::{Mp4Demuxer, Rotation, VideoTrack};
pub use error::VideoError;
pub use folder::FolderSource;
pub use h264::{ColourSpace, H264Decoder, Matrix};
pub use mp4_source::Mp4Source;
pub use select::{Resize, select_frames};
pub use source::{CorruptFrames, DEFAULT_FOLDER_FPS, SourceOptions, VideoInfo, VideoSource, open};
