//! Decoded video frames.

use image::RgbImage;

/// One RGB8 frame of a video or frame folder.
///
/// `index` is the position in the (possibly subsampled) sequence the frame came from, and
/// `timestamp` its presentation time in seconds, so later stages can map back to the source.
#[derive(Clone, Debug)]
pub struct Frame {
    pub index: usize,
    pub timestamp: f64,
    pub image: RgbImage,
}

impl Frame {
    pub fn new(index: usize, timestamp: f64, image: RgbImage) -> Self {
        Self {
            index,
            timestamp,
            image,
        }
    }

    pub fn width(&self) -> u32 {
        self.image.width()
    }

    pub fn height(&self) -> u32 {
        self.image.height()
    }
}
