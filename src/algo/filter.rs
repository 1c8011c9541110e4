//! Zero-phase low-pass filtering.

/// A second-order IIR section `y = (b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2)`.
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Butterworth low-pass section with quality `q` (bilinear transform
    /// with pre-warping).
    fn lowpass(cutoff_hz: f64, fs: f64, q: f64) -> Self {
        let w0 = 2.0 * std::f64::consts::PI * cutoff_hz / fs;
        let (s, c) = w0.sin_cos();
        let alpha = s / (2.0 * q);
        let a0 = 1.0 + alpha;
        Biquad {
            b: [(1.0 - c) / 2.0 / a0, (1.0 - c) / a0, (1.0 - c) / 2.0 / a0],
            a: [-2.0 * c / a0, (1.0 - alpha) / a0],
        }
    }

    fn run(&self, x: &mut [f64]) {
        // Start in steady state for the first sample (DC gain 1).
        let (mut x1, mut x2, mut y1, mut y2) = (x[0], x[0], x[0], x[0]);
        for v in x.iter_mut() {
            let y =
                self.b[0] * *v + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            x2 = x1;
            x1 = *v;
            y2 = y1;
            y1 = y;
            *v = y;
        }
    }
}

/// Zero-phase 4th-order Butterworth low-pass (two biquads, run forward and
/// backward over the signal padded by odd reflection). Signals shorter
/// than 4 samples, or a cut-off at or above Nyquist, pass unchanged.
pub fn butterworth_filtfilt(x: &[f64], cutoff_hz: f64, fs: f64) -> Vec<f64> {
    let n = x.len();
    if n < 4 || !(cutoff_hz > 0.0 && cutoff_hz < 0.5 * fs) {
        return x.to_vec();
    }
    // Q of the two sections of a 4th-order Butterworth.
    let sections = [
        Biquad::lowpass(cutoff_hz, fs, 0.541_196_100_146_197),
        Biquad::lowpass(cutoff_hz, fs, 1.306_562_964_876_376_5),
    ];
    let pad = (3 * 4 * 2).min(n - 1);
    let mut y = Vec::with_capacity(n + 2 * pad);
    for i in (1..=pad).rev() {
        y.push(2.0 * x[0] - x[i]);
    }
    y.extend_from_slice(x);
    for i in 1..=pad {
        y.push(2.0 * x[n - 1] - x[n - 1 - i]);
    }
    for s in &sections {
        s.run(&mut y);
    }
    y.reverse();
    for s in &sections {
        s.run(&mut y);
    }
    y.reverse();
    y[pad..pad + n].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn butterworth_passes_slow_and_stops_fast() {
        let fs = 120.0;
        let slow: Vec<f64> = (0..600)
            .map(|i| (2.0 * std::f64::consts::PI * 1.0 * i as f64 / fs).sin())
            .collect();
        let fast: Vec<f64> = (0..600)
            .map(|i| (2.0 * std::f64::consts::PI * 30.0 * i as f64 / fs).sin())
            .collect();
        let ys = butterworth_filtfilt(&slow, 6.0, fs);
        let yf = butterworth_filtfilt(&fast, 6.0, fs);
        let err = ys
            .iter()
            .zip(&slow)
            .skip(50)
            .take(500)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.01, "1 Hz passes: {err}");
        let amp = yf
            .iter()
            .skip(50)
            .take(500)
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        assert!(amp < 0.01, "30 Hz is stopped: {amp}");
        // Zero phase: the filtered slow sine peaks where the input does.
        let peak_in = (100..220)
            .max_by(|&a, &b| slow[a].total_cmp(&slow[b]))
            .unwrap();
        let peak_out = (100..220).max_by(|&a, &b| ys[a].total_cmp(&ys[b])).unwrap();
        assert_eq!(peak_in, peak_out);
        // A constant stays constant.
        let c = butterworth_filtfilt(&[5.0; 40], 6.0, fs);
        assert!(c.iter().all(|v| (v - 5.0).abs() < 1e-9));
    }
}
