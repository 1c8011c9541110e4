//! Background segmentation for rigs without a segmenter of their own.
//!
//! A per-camera background model is the per-pixel, per-channel median of
//! empty frames or, when no empty frames exist, of the sequence itself
//! (a person who moves is rarely at the same pixel in most frames). A
//! pixel is foreground when its RGB distance from the background exceeds a
//! threshold. Clean-up: foreground blobs smaller than `min_blob` pixels are
//! removed, and background holes not touching the image border and
//! smaller than `max_hole` pixels are filled (4-connectivity).

use image::RgbImage;
use thiserror::Error;

/// Errors of segmentation.
#[derive(Debug, Error, PartialEq)]
pub enum SegmentError {
    /// No image to build a model from.
    #[error("no images to build a background model from")]
    NoImages,
    /// Images of different sizes.
    #[error("image {index} is {got:?} but the first is {expected:?}")]
    SizeMismatch {
        /// Offending image.
        index: usize,
        /// Size of the first.
        expected: (u32, u32),
        /// Its size.
        got: (u32, u32),
    },
}

/// Parameters of segmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentParams {
    /// RGB distance above which a pixel is foreground; default 40.
    pub threshold: f32,
    /// Foreground blobs smaller than this are removed; default 50 px.
    pub min_blob: usize,
    /// Holes smaller than this are filled; default 5000 px.
    pub max_hole: usize,
}

impl Default for SegmentParams {
    fn default() -> Self {
        SegmentParams {
            threshold: 40.0,
            min_blob: 50,
            max_hole: 5000,
        }
    }
}

/// A per-pixel median background.
#[derive(Debug, Clone)]
pub struct Background {
    image: RgbImage,
}

impl Background {
    /// The per-pixel, per-channel median of `frames`.
    pub fn median(frames: &[RgbImage]) -> Result<Self, SegmentError> {
        let first = frames.first().ok_or(SegmentError::NoImages)?;
        let dims = first.dimensions();
        for (i, f) in frames.iter().enumerate() {
            if f.dimensions() != dims {
                return Err(SegmentError::SizeMismatch {
                    index: i,
                    expected: dims,
                    got: f.dimensions(),
                });
            }
        }
        let mut out = RgbImage::new(dims.0, dims.1);
        let raw: Vec<&[u8]> = frames.iter().map(|f| f.as_raw().as_slice()).collect();
        let mut buf = vec![0u8; frames.len()];
        for (i, o) in out.iter_mut().enumerate() {
            for (k, r) in raw.iter().enumerate() {
                buf[k] = r[i];
            }
            let mid = buf.len() / 2;
            *o = *buf.select_nth_unstable(mid).1;
        }
        Ok(Background { image: out })
    }

    /// The model image.
    pub fn image(&self) -> &RgbImage {
        &self.image
    }

    /// The cleaned foreground mask of `frame` (255 foreground, 0 background).
    pub fn segment(
        &self,
        frame: &RgbImage,
        params: &SegmentParams,
    ) -> Result<Vec<u8>, SegmentError> {
        if frame.dimensions() != self.image.dimensions() {
            return Err(SegmentError::SizeMismatch {
                index: 0,
                expected: self.image.dimensions(),
                got: frame.dimensions(),
            });
        }
        let t2 = params.threshold * params.threshold;
        let mut mask: Vec<u8> = frame
            .pixels()
            .zip(self.image.pixels())
            .map(|(a, b)| {
                let d: f32 = (0..3).map(|c| (a[c] as f32 - b[c] as f32).powi(2)).sum();
                if d > t2 {
                    255
                } else {
                    0
                }
            })
            .collect();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        clean(&mut mask, w, h, params.min_blob, params.max_hole);
        Ok(mask)
    }
}

/// Removes foreground blobs under `min_blob` pixels and fills interior holes
/// under `max_hole` pixels (4-connectivity).
pub fn clean(mask: &mut [u8], w: usize, h: usize, min_blob: usize, max_hole: usize) {
    for (value, limit, interior_only) in [(255u8, min_blob, false), (0u8, max_hole, true)] {
        let mut seen = vec![false; w * h];
        let mut stack = Vec::new();
        let mut comp = Vec::new();
        for s in 0..w * h {
            if seen[s] || mask[s] != value {
                continue;
            }
            seen[s] = true;
            stack.push(s);
            comp.clear();
            let mut border = false;
            while let Some(p) = stack.pop() {
                comp.push(p);
                let (x, y) = (p % w, p / w);
                border |= x == 0 || y == 0 || x == w - 1 || y == h - 1;
                let mut visit = |q: usize| {
                    if !seen[q] && mask[q] == value {
                        seen[q] = true;
                        stack.push(q);
                    }
                };
                if x > 0 {
                    visit(p - 1);
                }
                if x + 1 < w {
                    visit(p + 1);
                }
                if y > 0 {
                    visit(p - w);
                }
                if y + 1 < h {
                    visit(p + w);
                }
            }
            if comp.len() < limit && !(interior_only && border) {
                for &p in &comp {
                    mask[p] = 255 - value;
                }
            }
        }
    }
}

/// Square morphological dilation (`grow`) or erosion of a 0/255 mask by
/// `r` pixels (a `(2r+1) x (2r+1)` window), separably. Outside the image
/// counts as background for dilation and foreground for erosion (so the
/// border does not eat objects).
pub fn morph(mask: &[u8], w: usize, h: usize, r: usize, grow: bool) -> Vec<u8> {
    let pick = |a: u8, b: u8| if grow { a.max(b) } else { a.min(b) };
    let mut tmp = mask.to_vec();
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        for x in 0..w {
            let window = &row[x.saturating_sub(r)..=(x + r).min(w - 1)];
            tmp[y * w + x] = window.iter().fold(row[x], |v, &b| pick(v, b));
        }
    }
    let mut out = tmp.clone();
    for y in 0..h {
        for x in 0..w {
            let mut v = tmp[y * w + x];
            for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                v = pick(v, tmp[yy * w + x]);
            }
            out[y * w + x] = v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_background_and_cleaned_mask() {
        // Five frames of grey with a moving red square; frame 2 is segmented.
        let frames: Vec<RgbImage> = (0..5)
            .map(|k| {
                RgbImage::from_fn(40, 30, |x, y| {
                    if (x as i32 - 5 - 7 * k).abs() < 4 && (y as i32 - 15).abs() < 4 {
                        image::Rgb([200, 30, 30])
                    } else {
                        image::Rgb([90, 90, 90])
                    }
                })
            })
            .collect();
        let bg = Background::median(&frames).unwrap();
        assert_eq!(
            bg.image().get_pixel(19, 15),
            &image::Rgb([90, 90, 90]),
            "the mover is not in the median"
        );
        let mut f = frames[2].clone();
        f.put_pixel(1, 1, image::Rgb([255, 255, 255])); // a one-pixel speck
        f.put_pixel(19, 15, image::Rgb([90, 90, 90])); // a hole inside the square
        let m = bg
            .segment(
                &f,
                &SegmentParams {
                    min_blob: 5,
                    ..SegmentParams::default()
                },
            )
            .unwrap();
        let at = |x: usize, y: usize| m[y * 40 + x];
        assert_eq!(at(19, 15), 255, "hole filled");
        assert_eq!(at(1, 1), 0, "speck removed");
        assert_eq!(at(17, 13), 255);
        assert_eq!(m.iter().filter(|&&v| v == 255).count(), 49);
        assert!(Background::median(&[]).is_err());
    }
}
