//! Salient Objects Dataset Creation (SODC): from one demonstration video to a labelled dataset.
//!
//! seeds (step 1) → tracks (step 2) → [`cluster`] (step 3) → [`dataset`] (step 4).

pub mod assemble;
pub mod cli;
pub mod cluster;
pub mod dataset;
pub mod dbscan;
pub mod hold;
pub mod metrics;
pub mod oracle;
pub mod pipeline;
pub mod refine;
pub mod review;
pub mod seed;
pub mod track;
