//! Geodesic distances on the voxel neighbourhood graph.
//!
//! The graph has only three edge lengths, `s`, `s sqrt 2` and `s sqrt 3`
//! (`s` the voxel size). Dijkstra's algorithm then needs no heap: keep one
//! FIFO queue per edge class. Every vertex pushed onto queue `c` gets the
//! tentative distance `d(u) + w_c` where `d(u)` is non-decreasing in pop
//! order, so each queue is sorted, and the smallest tentative distance is
//! at the front of one of the three queues. Popping the smallest front and
//! skipping stale entries gives exact shortest paths in `O(N + E)`.

use crate::graph::{VoxelGraph, MAX_EDGE_CLASS, PACKED_TARGET_BITS};

const QUEUES: usize = MAX_EDGE_CLASS as usize;

/// Reusable buffers for repeated sweeps over one graph.
#[derive(Debug, Default)]
pub struct SweepBuffers {
    /// One FIFO per edge class 1..=15 (index = class - 1).
    queues: [Vec<(f32, u32)>; QUEUES],
}

/// Exact single-source shortest-path distances (mm) from `source`, written
/// into `dist` (length `graph.len()`); unreachable vertices get `f32::INFINITY`.
///
/// One FIFO queue per edge class present (three for the plain stencils,
/// more when gap bridges add longer edges); each stays sorted, so the
/// smallest tentative distance is at one of their fronts.
///
/// Complexity: O(N + E) time, O(N) extra memory in `buf`.
pub fn sweep(graph: &VoxelGraph, source: usize, dist: &mut [f32], buf: &mut SweepBuffers) {
    assert_eq!(
        dist.len(),
        graph.len(),
        "distance buffer must match the graph"
    );
    dist.fill(f32::INFINITY);
    let mut w = [0.0f32; QUEUES + 1];
    for (c, wc) in w.iter_mut().enumerate().skip(1) {
        *wc = graph.edge_length(c as u8) as f32;
    }
    let classes = graph.max_class() as usize;
    let (offsets, _, _) = graph.csr();
    let packed = graph.packed_edges();
    const MASK: u32 = (1 << PACKED_TARGET_BITS) - 1;
    let mut heads = [0usize; QUEUES];
    for q in buf.queues.iter_mut() {
        q.clear();
    }
    dist[source] = 0.0;
    let mut cur = (0.0f32, source as u32);
    loop {
        let (d, u) = cur;
        if d <= dist[u as usize] {
            let u = u as usize;
            for &e in &packed[offsets[u] as usize..offsets[u + 1] as usize] {
                let t = (e & MASK) as usize;
                let c = (e >> PACKED_TARGET_BITS) as usize;
                let nd = d + w[c];
                if nd < dist[t] {
                    dist[t] = nd;
                    buf.queues[c - 1].push((nd, t as u32));
                }
            }
        }
        // Smallest front among the queues.
        let mut best = usize::MAX;
        let mut best_d = f32::INFINITY;
        for (k, (q, &h)) in buf.queues.iter().zip(&heads).take(classes).enumerate() {
            if let Some(&(qd, _)) = q.get(h) {
                if best == usize::MAX || qd < best_d {
                    best_d = qd;
                    best = k;
                }
            }
        }
        if best == usize::MAX {
            break;
        }
        cur = buf.queues[best][heads[best]];
        heads[best] += 1;
    }
}

/// Shortest-path distances from `source` (convenience wrapper of [`sweep`]).
pub fn geodesic_distances(graph: &VoxelGraph, source: usize) -> Vec<f32> {
    let mut d = vec![0.0; graph.len()];
    sweep(graph, source, &mut d, &mut SweepBuffers::default());
    d
}

/// Reference Dijkstra with a binary heap, for tests.
pub fn dijkstra_reference(graph: &VoxelGraph, source: usize) -> Vec<f64> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let mut dist = vec![f64::INFINITY; graph.len()];
    let mut heap = BinaryHeap::new();
    dist[source] = 0.0;
    heap.push(Reverse((0u64, source)));
    // Keys are distances scaled to integers of 1e-9 mm to order the heap.
    while let Some(Reverse((_, u))) = heap.pop() {
        let du = dist[u];
        for (t, c) in graph.neighbours(u) {
            let nd = du + graph.edge_length(c);
            if nd < dist[t] - 1e-12 {
                dist[t] = nd;
                heap.push(Reverse(((nd * 1e9) as u64, t)));
            }
        }
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Connectivity;
    use crate::volume::PointVolume;

    fn bar(len: i32, l_shape: bool) -> PointVolume {
        let mut v = Vec::new();
        for x in 0..len {
            for y in 0..3 {
                for z in 0..3 {
                    v.push([x, y, z]);
                    if l_shape {
                        v.push([y, x, z]);
                    }
                }
            }
        }
        PointVolume::from_indices([0.0; 3], 10.0, v).unwrap()
    }

    #[test]
    fn straight_and_l_bar_lengths() {
        let v = bar(40, false);
        let g = VoxelGraph::new(&v, Connectivity::Eighteen);
        let s = v.find([0, 1, 1]).unwrap();
        let t = v.find([39, 1, 1]).unwrap();
        let d = geodesic_distances(&g, s);
        assert!((d[t] - 390.0).abs() < 1e-3, "{}", d[t]);
        // L-shaped bar: from one arm's end to the other's end through the corner.
        let v = bar(40, true);
        let g = VoxelGraph::new(&v, Connectivity::TwentySix);
        let s = v.find([39, 1, 1]).unwrap();
        let t = v.find([1, 39, 1]).unwrap();
        let d = geodesic_distances(&g, s)[t] as f64;
        // The continuous shortest path between the two centres hugs the
        // inner corner, the voxel centre (2, 2): 2 * |(37, 1)| voxels.
        let known = 2.0 * (37.0f64 * 37.0 + 1.0).sqrt() * 10.0;
        assert!((d - known).abs() <= 10.0, "{d} vs {known}");
    }

    #[test]
    fn three_queues_match_heap_dijkstra() {
        // A random blob with holes, 26-connectivity.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut v = Vec::new();
        for x in 0..20 {
            for y in 0..14 {
                for z in 0..9 {
                    if rng.random::<f64>() < 0.7 {
                        v.push([x, y, z]);
                    }
                }
            }
        }
        let vol = PointVolume::from_indices([0.0; 3], 7.0, v).unwrap();
        for conn in [
            Connectivity::Six,
            Connectivity::Eighteen,
            Connectivity::TwentySix,
        ] {
            let g = VoxelGraph::new(&vol, conn);
            for s in [0, 100, 777] {
                let a = geodesic_distances(&g, s);
                let b = dijkstra_reference(&g, s);
                for (x, y) in a.iter().zip(&b) {
                    if y.is_finite() {
                        assert!((*x as f64 - y).abs() < 1e-3 * y.max(1.0), "{x} vs {y}");
                    } else {
                        assert!(x.is_infinite());
                    }
                }
            }
        }
    }
}
