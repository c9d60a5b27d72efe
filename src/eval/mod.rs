//! Evaluation: COCO detection metrics identical to pycocotools, the paper's P/R/F1, and DAVIS
//! J&F for mask sequences.
//!
//! Call [`evaluate`] with a [`CocoGt`] and its detections (in memory or loaded with
//! [`CocoGt::load`] / [`load_results`]); call [`vos::j_measure`], [`vos::f_measure`] and
//! [`vos::evaluate_sequence`] for masks.

pub mod cli;
pub mod cocoeval;
pub mod prf;
pub mod vos;

pub use crate::coco::{
    CocoAnnotation, CocoCategory, CocoDetection, CocoGt, CocoImage, load_results,
};
pub use cocoeval::{ClassMetrics, CocoEvalResult, Params, Summary, evaluate, format_table};
pub use prf::{Prf, PrfAtIou};
