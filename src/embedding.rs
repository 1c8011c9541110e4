//! Isomap: the pose-invariant intrinsic space of a volume (paper section 3).
//!
//! Isomap (Tenenbaum, de Silva, Langford 2000) embeds the voxels so that
//! Euclidean distances in the embedding approximate geodesic distances in the
//! volume. Given squared geodesic distances `D2` among `n` points, classical
//! MDS double-centres them,
//!
//! ```text
//! B = -1/2 * H * D2 * H,     H = I - (1/n) 1 1^T,
//! ```
//!
//! and takes the top three eigenpairs `(lambda_k, v_k)` of `B`: point `i` has
//! coordinates `y_ik = sqrt(lambda_k) * v_k[i]`.
//!
//! [`exact_isomap`] does this for all `N` voxels (O(N^2) memory: small volumes
//! and tests only). [`landmark_isomap`] (de Silva and Tenenbaum 2004) runs
//! MDS on `L` landmarks only and places every voxel by distance-based
//! triangulation from its squared geodesic distances `delta` to the
//! landmarks:
//!
//! ```text
//! y_k = -1/2 * v_k . (delta - mean_delta) / sqrt(lambda_k),
//! ```
//!
//! where `mean_delta` is the mean column of the landmark `D2`. Time
//! O(L (N + E)), memory O(L N).

use crate::geodesic::{sweep, SweepBuffers};
use crate::graph::VoxelGraph;
use faer::Mat;
use rayon::prelude::*;
use thiserror::Error;

/// Errors of the embedding stage.
#[derive(Debug, Error, PartialEq, Clone)]
pub enum EmbeddingError {
    /// Fewer points than needed for a 3-D embedding.
    #[error("Isomap needs at least 4 voxels, got {0}")]
    TooFewPoints(usize),
    /// The graph is not connected.
    #[error("the neighbourhood graph is not connected: voxel {0} cannot be reached; solve one component")]
    Disconnected(usize),
    /// The eigen-decomposition failed.
    #[error("eigen-decomposition of the centred distance matrix failed")]
    Eigen,
    /// Exact Isomap refused for a large volume.
    #[error("exact Isomap needs an N x N matrix; {0} voxels is more than the limit of {1}")]
    TooLargeForExact(usize, usize),
}

/// Largest volume exact Isomap accepts.
pub const EXACT_LIMIT: usize = 6000;

/// A 3-D intrinsic-space embedding of a volume's voxels.
#[derive(Debug, Clone)]
pub struct Embedding {
    /// Intrinsic coordinates per voxel (mm-like units: geodesic lengths).
    pub coords: Vec<[f64; 3]>,
    /// Voxel indices used as landmarks (all voxels for exact Isomap: empty).
    pub landmarks: Vec<usize>,
    /// The three eigenvalues used, largest first.
    pub eigenvalues: [f64; 3],
}

/// Top three eigenpairs of the double-centred `-1/2 D2`, largest first.
/// Non-positive eigenvalues (a flat or degenerate volume) are kept as tiny
/// positive values so the corresponding coordinate is zero, not NaN.
fn mds_top3(d2: &Mat<f64>) -> Result<([f64; 3], Mat<f64>), EmbeddingError> {
    let n = d2.nrows();
    let row_mean: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| d2[(i, j)]).sum::<f64>() / n as f64)
        .collect();
    let total = row_mean.iter().sum::<f64>() / n as f64;
    let b = Mat::from_fn(n, n, |i, j| {
        -0.5 * (d2[(i, j)] - row_mean[i] - row_mean[j] + total)
    });
    let evd = b
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| EmbeddingError::Eigen)?;
    let s = evd.S().column_vector();
    let u = evd.U();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    let mut lambdas = [0.0; 3];
    let mut vecs = Mat::zeros(n, 3);
    for k in 0..3.min(n) {
        let idx = order[k];
        lambdas[k] = s[idx].max(1e-12);
        for i in 0..n {
            vecs[(i, k)] = u[(i, idx)];
        }
    }
    Ok((lambdas, vecs))
}

/// Geodesic distances from each of `sources`, one row per source, computed
/// in parallel on the current rayon pool with per-thread buffers.
fn sweeps_from(graph: &VoxelGraph, sources: &[usize]) -> Vec<Vec<f32>> {
    let n = graph.len();
    sources
        .par_iter()
        .map_init(SweepBuffers::default, |buf, &s| {
            let mut d = vec![0.0; n];
            sweep(graph, s, &mut d, buf);
            d
        })
        .collect()
}

/// Exact Isomap over every voxel: all-pairs geodesics, then classical MDS.
///
/// Complexity: O(N (N + E)) time and O(N^2) memory; refused above
/// [`EXACT_LIMIT`] voxels.
pub fn exact_isomap(graph: &VoxelGraph) -> Result<Embedding, EmbeddingError> {
    let n = graph.len();
    if n < 4 {
        return Err(EmbeddingError::TooFewPoints(n));
    }
    if n > EXACT_LIMIT {
        return Err(EmbeddingError::TooLargeForExact(n, EXACT_LIMIT));
    }
    let all: Vec<usize> = (0..n).collect();
    let rows = sweeps_from(graph, &all);
    if let Some(bad) = rows[0].iter().position(|d| !d.is_finite()) {
        return Err(EmbeddingError::Disconnected(bad));
    }
    let d2 = Mat::from_fn(n, n, |i, j| {
        let d = 0.5 * (rows[i][j] as f64 + rows[j][i] as f64);
        d * d
    });
    let (lambdas, v) = mds_top3(&d2)?;
    let coords = (0..n)
        .map(|i| std::array::from_fn(|k| lambdas[k].sqrt() * v[(i, k)]))
        .collect();
    Ok(Embedding {
        coords,
        landmarks: Vec::new(),
        eigenvalues: lambdas,
    })
}

/// Farthest-point sampling of `count` landmarks on the voxel centres,
/// starting from the voxel farthest from the centroid. O(N count).
pub fn farthest_point_landmarks(centres: &[[f64; 3]], count: usize) -> Vec<usize> {
    let n = centres.len();
    let count = count.min(n);
    if count == 0 {
        return Vec::new();
    }
    let mut mean = [0.0; 3];
    for c in centres {
        for a in 0..3 {
            mean[a] += c[a] / n as f64;
        }
    }
    let d2 = |p: &[f64; 3], q: &[f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>();
    let first = (0..n)
        .max_by(|&a, &b| d2(&centres[a], &mean).total_cmp(&d2(&centres[b], &mean)))
        .unwrap();
    let mut chosen = vec![first];
    let mut near: Vec<f64> = centres.iter().map(|c| d2(c, &centres[first])).collect();
    while chosen.len() < count {
        let next = (0..n).max_by(|&a, &b| near[a].total_cmp(&near[b])).unwrap();
        if near[next] <= 0.0 {
            break;
        }
        chosen.push(next);
        for (i, c) in centres.iter().enumerate() {
            near[i] = near[i].min(d2(c, &centres[next]));
        }
    }
    chosen
}

/// Landmark Isomap: geodesic sweeps from `landmarks` (run in parallel on the
/// current rayon pool), MDS on the landmark distances, triangulation of the
/// rest. Needs at least 4 landmarks on a connected graph.
///
/// Complexity: O(L (N + E)) time, O(L N) memory.
pub fn landmark_isomap(
    graph: &VoxelGraph,
    landmarks: &[usize],
) -> Result<Embedding, EmbeddingError> {
    let n = graph.len();
    if n < 4 {
        return Err(EmbeddingError::TooFewPoints(n));
    }
    let l = landmarks.len();
    if l < 4 {
        return Err(EmbeddingError::TooFewPoints(l));
    }
    let rows = sweeps_from(graph, landmarks);
    if let Some(bad) = rows[0].iter().position(|d| !d.is_finite()) {
        return Err(EmbeddingError::Disconnected(bad));
    }
    let d2 = Mat::from_fn(l, l, |i, j| {
        let d = 0.5 * (rows[i][landmarks[j]] as f64 + rows[j][landmarks[i]] as f64);
        d * d
    });
    let (lambdas, v) = mds_top3(&d2)?;
    let mean_delta: Vec<f64> = (0..l)
        .map(|i| (0..l).map(|j| d2[(i, j)]).sum::<f64>() / l as f64)
        .collect();
    // Pseudo-inverse rows: v_k / sqrt(lambda_k).
    let pinv: Vec<[f64; 3]> = (0..l)
        .map(|i| std::array::from_fn(|k| v[(i, k)] / lambdas[k].sqrt()))
        .collect();
    let mut coords = vec![[0.0f64; 3]; n];
    coords
        .par_chunks_mut(4096)
        .enumerate()
        .for_each(|(chunk, out)| {
            let base = chunk * 4096;
            for (o, y) in out.iter_mut().enumerate() {
                let p = base + o;
                let mut acc = [0.0f64; 3];
                for (i, row) in rows.iter().enumerate() {
                    let d = row[p] as f64;
                    let delta = d * d - mean_delta[i];
                    for k in 0..3 {
                        acc[k] += pinv[i][k] * delta;
                    }
                }
                *y = acc.map(|a| -0.5 * a);
            }
        });
    Ok(Embedding {
        coords,
        landmarks: landmarks.to_vec(),
        eigenvalues: lambdas,
    })
}

/// Least-squares rigid alignment (rotation or reflection, and translation)
/// of `a` onto `b`; returns the RMS residual. For comparing embeddings,
/// which are defined up to a rigid motion and reflection.
pub fn procrustes_rms(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    use nalgebra::{Matrix3, Vector3};
    let n = a.len() as f64;
    let ma: Vector3<f64> = a.iter().map(|p| Vector3::from(*p)).sum::<Vector3<f64>>() / n;
    let mb: Vector3<f64> = b.iter().map(|p| Vector3::from(*p)).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (Vector3::from(*p) - ma) * (Vector3::from(*q) - mb).transpose();
    }
    let svd = h.svd(true, true);
    let r = svd.v_t.unwrap().transpose() * svd.u.unwrap().transpose();
    let ss: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (r * (Vector3::from(*p) - ma) - (Vector3::from(*q) - mb)).norm_squared())
        .sum();
    (ss / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mds_recovers_an_exact_euclidean_configuration() {
        let pts: Vec<[f64; 3]> = (0..30)
            .map(|i| {
                let t = i as f64;
                [
                    t.sin() * 40.0,
                    (0.7 * t).cos() * 25.0 + t,
                    (t * 0.3).sin() * 10.0,
                ]
            })
            .collect();
        let n = pts.len();
        let d2 = Mat::from_fn(n, n, |i, j| {
            (0..3).map(|a| (pts[i][a] - pts[j][a]).powi(2)).sum::<f64>()
        });
        let (l, v) = mds_top3(&d2).unwrap();
        let y: Vec<[f64; 3]> = (0..n)
            .map(|i| std::array::from_fn(|k| l[k].sqrt() * v[(i, k)]))
            .collect();
        assert!(
            procrustes_rms(&y, &pts) < 1e-8,
            "{}",
            procrustes_rms(&y, &pts)
        );
        assert!(l[0] >= l[1] && l[1] >= l[2]);
    }
}
