//! Scoring reconstructions against a known phantom (the demo's table).

mod metrics;

pub use metrics::{compare, cylinder_mask, Scores};
