//! # voxkin: model-free markerless motion capture from volume sequences
//!
//! An implementation of Chu, Jenkins and Mataric, *Markerless Kinematic Model
//! and Motion Capture from Volume Sequences* (CVPR 2003). The modules follow
//! the paper's pipeline:
//!
//! | stage | modules |
//! |---|---|
//! | calibrated carver (section 2) | [`camera`], [`calibration`], [`carve`], [`segment`] |
//! | volumes (section 2) | [`grid`], [`volume`], [`graph`], [`ply`], [`frames`] |
//! | synthetic subjects (section 2) | [`synth`], [`bvh`] |
//! | per-frame NSS (sections 3, 3.1, 4) | [`geodesic`], [`embedding`], [`shells`], [`skeleton`], [`model`], [`solver`] |
//! | limits, messages, files | [`limits`], [`text`], [`fsutil`] |
//! | sequence: model and motion (section 4) | [`sequence`]: the driver, [`sequence::normalise`] (pass 2), [`sequence::motion`] (pass 3), [`sequence::report`] (the sidecar); BVH writing in [`bvh`] |
//! | model-based tracking (beyond the paper) | [`sequence::track`] (pass 4) |
//! | generic numerics (assignment, rotations, filters, statistics) | [`algo`] |
//!
//! Units: millimetres, right-handed world, Y up unless stated.

#![warn(missing_docs)]

pub mod algo;
pub mod bvh;
pub mod calibration;
pub mod camera;
pub mod carve;
pub mod embedding;
pub mod ffi;
pub mod figures;
pub mod frame_codec;
pub mod frames;
pub mod fsutil;
pub mod geodesic;
pub mod graph;
pub mod grid;
pub mod limits;
pub mod model;
pub mod naming;
pub mod options;
pub mod ply;
pub mod progress;
pub mod segment;
pub mod sequence;
pub mod shells;
pub mod skeleton;
pub mod solver;
pub mod synth;
pub mod text;
pub mod viewer;
pub mod volume;
