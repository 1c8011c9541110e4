//! Order statistics and kernel density peaks.

/// The `q` quantile of `v` (the element of rank `round((n - 1) q)`), in
/// O(n): `v` is reordered, not sorted. `None` when `v` is empty.
pub fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    Some(*v.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1)
}

/// Peaks of a Gaussian kernel density of `samples` on [0, 1] with the given
/// bandwidth, keeping peaks whose kernel mass (samples within one bandwidth)
/// is at least `min_mass`.
pub fn density_peaks(samples: &[f64], bandwidth: f64, min_mass: f64) -> Vec<f64> {
    if samples.is_empty() {
        return Vec::new();
    }
    const GRID: usize = 400;
    let dens: Vec<f64> = (0..=GRID)
        .map(|i| {
            let x = i as f64 / GRID as f64;
            samples
                .iter()
                .map(|&s| (-0.5 * ((x - s) / bandwidth).powi(2)).exp())
                .sum()
        })
        .collect();
    let mut peaks = Vec::new();
    for i in 1..GRID {
        if dens[i] > dens[i - 1] && dens[i] >= dens[i + 1] {
            let x = i as f64 / GRID as f64;
            let mass = samples
                .iter()
                .filter(|&&s| (s - x).abs() <= bandwidth)
                .count() as f64;
            if mass >= min_mass.max(1.0) && x > 0.02 && x < 0.98 {
                peaks.push(x);
            }
        }
    }
    peaks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_takes_the_rounded_rank() {
        let mut v = vec![5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile(&mut v, 0.0), Some(1.0));
        assert_eq!(quantile(&mut v, 0.5), Some(3.0));
        assert_eq!(quantile(&mut v, 1.0), Some(5.0));
        // Rank round(3 * 0.5) = 2 of four: the upper median.
        assert_eq!(quantile(&mut [4.0, 1.0, 3.0, 2.0], 0.5), Some(3.0));
        assert_eq!(quantile(&mut [], 0.5), None);
    }

    #[test]
    fn density_peaks_find_three_clusters() {
        let mut s = Vec::new();
        for k in 0..30 {
            let j = (k % 7) as f64 * 0.004;
            s.extend([0.25 + j, 0.5 - j, 0.75 + j]);
        }
        s.push(0.9); // one outlier
        let p = density_peaks(&s, 0.03, 5.0);
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(
            (p[0] - 0.26).abs() < 0.02 && (p[1] - 0.49).abs() < 0.02 && (p[2] - 0.76).abs() < 0.02,
            "{p:?}"
        );
    }
}
