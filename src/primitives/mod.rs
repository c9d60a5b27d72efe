//! Primitives shared by every stage: frames, boxes, masks and drawing.
//!
//! Kept dependency-light and free of stage logic so that each stage (video, synth, sodc, detector,
//! eval) can exchange these small typed values, and every boundary stays serialisable.

pub mod bbox;
pub mod draw;
pub mod frame;
pub mod mask;

pub use bbox::BBox;
pub use frame::Frame;
pub use mask::{CocoRle, Mask, Rle};

/// Which hand: the demonstrator's (synth ground truth), the detected one (seeds), the one a
/// track's seed came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}
