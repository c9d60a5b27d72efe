//! Evaluation: COCO detection metrics and DAVIS J&F. (placeholder: being written)
pub mod cli;
