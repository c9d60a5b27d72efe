//! Video input and output: H.264 MP4 and frame folders.

pub mod encode;
