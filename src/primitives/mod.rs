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
