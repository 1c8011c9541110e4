//! Generic numerical helpers the pipeline's stages share: none of them
//! knows about voxels, skeletons or frames.
//!
//! - [`assignment`]: minimum-cost assignment (Hungarian algorithm).
//! - [`rotation`]: best-fit rotation of point pairs (Kabsch) and the mean
//!   of rotations.
//! - [`lines`]: the point nearest to a bundle of lines (a pivot).
//! - [`filter`]: zero-phase Butterworth low-pass.
//! - [`polyline`]: arc-length sampling of polylines.
//! - [`stats`]: quantiles and the peaks of a kernel density.

pub mod assignment;
pub mod filter;
pub mod lines;
pub mod polyline;
pub mod rotation;
pub mod stats;
