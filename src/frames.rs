//! Frame sequences: a directory of PLY volumes in natural file-name order.

use crate::fsutil::natural_cmp;
use crate::ply::{read_volume, PlyError};
use crate::volume::PointVolume;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors reading a frame sequence.
#[derive(Debug, Error)]
pub enum FramesError {
    /// The directory could not be listed.
    #[error("{path}: cannot read directory: {source}")]
    Dir {
        /// Directory.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// No `.ply` file in the directory.
    #[error("{0}: no .ply files in this directory")]
    Empty(PathBuf),
    /// A frame file is bad.
    #[error(transparent)]
    Ply(#[from] PlyError),
    /// Frames disagree on the voxel size.
    #[error("{path}: voxel size {} mm differs from {} mm of the first frame", crate::text::num(*.got), crate::text::num(*.expected))]
    MixedVoxelSize {
        /// Offending frame.
        path: PathBuf,
        /// Voxel size of the first frame.
        expected: f64,
        /// Voxel size of this frame.
        got: f64,
    },
}

/// The `.ply` files of `dir` (case-insensitive extension), in natural order
/// of their file names (`f2` before `f10`).
pub fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, FramesError> {
    let rd = std::fs::read_dir(dir).map_err(|source| FramesError::Dir {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|source| FramesError::Dir {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = entry.path();
        let is_ply = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if is_ply && !hidden && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(FramesError::Empty(dir.to_path_buf()));
    }
    files.sort_by(|a, b| {
        natural_cmp(
            &a.file_name().unwrap().to_string_lossy(),
            &b.file_name().unwrap().to_string_lossy(),
        )
    });
    Ok(files)
}

/// Reads every frame of `dir`; all frames must share one voxel size.
pub fn read_sequence(
    dir: &Path,
    voxel_size: Option<f64>,
) -> Result<Vec<(PathBuf, PointVolume)>, FramesError> {
    let files = list_frames(dir)?;
    let mut out: Vec<(PathBuf, PointVolume)> = Vec::with_capacity(files.len());
    for f in files {
        let v = read_volume(&f, voxel_size)?;
        if let Some((_, first)) = out.first() {
            let (e, g) = (first.voxel_size(), v.voxel_size());
            if (e - g).abs() > 1e-9 * e {
                return Err(FramesError::MixedVoxelSize {
                    path: f,
                    expected: e,
                    got: g,
                });
            }
        }
        out.push((f, v));
    }
    Ok(out)
}
