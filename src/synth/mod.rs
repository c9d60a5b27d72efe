//! Synthetic demonstrations. (placeholder: being written)
pub mod cli;
