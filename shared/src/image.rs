//! Row-major pixel arrays.
//!
//! An [`Image`] stores `nrow × ncol` `f64` values in row-major order: the value of pixel
//! `(row, col)` is `data[row * ncol + col]`. Pixel centres are zero-offset: the centre of the
//! first pixel is `(0, 0)` and the geometric ("true") centre of the stamp is
//! `((nrow - 1) / 2, (ncol - 1) / 2)` (GalSim's `use_true_center`).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// A row-major `nrow × ncol` image of `f64` values.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
pub struct Image {
    nrow: usize,
    ncol: usize,
    data: Vec<f64>,
}

impl Clone for Image {
    /// A copy whose buffer comes from this thread's pool (see [`Image::recycle`]).
    fn clone(&self) -> Self {
        Self {
            nrow: self.nrow,
            ncol: self.ncol,
            data: crate::scratch::copy_of(&self.data),
        }
    }
}

impl Image {
    /// An image of zeros.
    pub fn zeros(nrow: usize, ncol: usize) -> Self {
        Self::filled(nrow, ncol, 0.0)
    }

    /// An image with every pixel set to `value`.
    pub fn filled(nrow: usize, ncol: usize, value: f64) -> Self {
        Self {
            nrow,
            ncol,
            data: crate::scratch::take_filled(nrow * ncol, value),
        }
    }

    /// Gives the pixel buffer back to this thread's pool, where the next image made on the
    /// thread ([`Image::filled`], [`Image::from_fn`], a clone) takes it: the per-object path
    /// recycles its images so that it allocates none once warm.
    pub fn recycle(self) {
        crate::scratch::recycle(self.data);
    }

    /// Wraps row-major data.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `data.len() != nrow * ncol`.
    pub fn from_vec(nrow: usize, ncol: usize, data: Vec<f64>) -> Result<Self> {
        if data.len() != nrow * ncol {
            return Err(Error::ShapeMismatch {
                what: "image data",
                expected: (nrow, ncol),
                actual: (data.len(), 1),
            });
        }
        Ok(Self { nrow, ncol, data })
    }

    /// Builds an image from a function of (row, col).
    pub fn from_fn(nrow: usize, ncol: usize, mut f: impl FnMut(usize, usize) -> f64) -> Self {
        let mut data = crate::scratch::take(nrow * ncol);
        for r in 0..nrow {
            for c in 0..ncol {
                data.push(f(r, c));
            }
        }
        Self { nrow, ncol, data }
    }

    /// Number of rows.
    #[inline]
    pub fn nrow(&self) -> usize {
        self.nrow
    }

    /// Number of columns.
    #[inline]
    pub fn ncol(&self) -> usize {
        self.ncol
    }

    /// `(nrow, ncol)`.
    #[inline]
    pub fn shape(&self) -> (usize, usize) {
        (self.nrow, self.ncol)
    }

    /// Whether the image is square.
    #[inline]
    pub fn is_square(&self) -> bool {
        self.nrow == self.ncol
    }

    /// Row-major pixel values.
    #[inline]
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// Mutable row-major pixel values.
    #[inline]
    pub fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Consumes the image, returning its row-major data.
    pub fn into_vec(self) -> Vec<f64> {
        self.data
    }

    /// The value at `(row, col)`.
    ///
    /// # Panics
    /// If the index is out of bounds.
    #[inline]
    pub fn get(&self, row: usize, col: usize) -> f64 {
        assert!(
            row < self.nrow && col < self.ncol,
            "pixel ({row}, {col}) outside {}x{}",
            self.nrow,
            self.ncol
        );
        self.data[row * self.ncol + col]
    }

    /// Sets the value at `(row, col)`.
    ///
    /// # Panics
    /// If the index is out of bounds.
    #[inline]
    pub fn set(&mut self, row: usize, col: usize, value: f64) {
        assert!(
            row < self.nrow && col < self.ncol,
            "pixel ({row}, {col}) outside {}x{}",
            self.nrow,
            self.ncol
        );
        self.data[row * self.ncol + col] = value;
    }

    /// Sum of all pixels.
    pub fn sum(&self) -> f64 {
        self.data.iter().sum()
    }

    /// Flux-weighted centroid `(Σ v·row, Σ v·col) / Σ v` in pixel indices (NaN when the
    /// pixels sum to 0).
    pub fn centroid(&self) -> (f64, f64) {
        let (mut s, mut sr, mut sc) = (0.0, 0.0, 0.0);
        for r in 0..self.nrow {
            for c in 0..self.ncol {
                let v = self.data[r * self.ncol + c];
                s += v;
                sr += v * r as f64;
                sc += v * c as f64;
            }
        }
        (sr / s, sc / s)
    }

    /// Largest pixel value (`-inf` for an empty image).
    pub fn max(&self) -> f64 {
        self.data.iter().copied().fold(f64::NEG_INFINITY, f64::max)
    }

    /// Whether every pixel is finite.
    pub fn all_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }

    /// The geometric centre `((nrow-1)/2, (ncol-1)/2)` in zero-offset pixel coordinates.
    pub fn true_center(&self) -> (f64, f64) {
        (
            (self.nrow as f64 - 1.0) / 2.0,
            (self.ncol as f64 - 1.0) / 2.0,
        )
    }

    /// Multiplies every pixel by `s`.
    pub fn scale(&mut self, s: f64) {
        self.data.iter_mut().for_each(|v| *v *= s);
    }

    /// Adds `other` pixel by pixel.
    ///
    /// # Panics
    /// If the shapes differ.
    pub fn add_assign(&mut self, other: &Image) {
        assert_eq!(
            self.shape(),
            other.shape(),
            "adding images of different shapes"
        );
        self.data
            .iter_mut()
            .zip(&other.data)
            .for_each(|(a, b)| *a += b);
    }

    /// Rotates the pixel array by `k × 90°` counter-clockwise, exactly as `numpy.rot90(a, k)`
    /// does on a `[row][col]` array. Only the pixel array moves.
    pub fn rot90(&self, k: i32) -> Image {
        let k = k.rem_euclid(4);
        let (nr, nc) = (self.nrow, self.ncol);
        match k {
            0 => self.clone(),
            // numpy rot90 k=1: out[i][j] = a[j][nc-1-i], out shape (nc, nr)
            1 => Image::from_fn(nc, nr, |i, j| self.data[j * nc + (nc - 1 - i)]),
            2 => Image::from_fn(nr, nc, |i, j| self.data[(nr - 1 - i) * nc + (nc - 1 - j)]),
            // k=3: out[i][j] = a[nr-1-j][i]
            _ => Image::from_fn(nc, nr, |i, j| self.data[(nr - 1 - j) * nc + i]),
        }
    }
}

/// A per-pixel bit mask, same shape as its image (row-major).
pub type BitMask = Vec<u32>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rot90_matches_numpy() {
        // a = [[0,1,2],[3,4,5]]; np.rot90(a) = [[2,5],[1,4],[0,3]]
        let a = Image::from_vec(2, 3, vec![0., 1., 2., 3., 4., 5.]).unwrap();
        let r1 = a.rot90(1);
        assert_eq!(r1.shape(), (3, 2));
        assert_eq!(r1.data(), &[2., 5., 1., 4., 0., 3.]);
        // np.rot90(a, 3) = [[3,0],[4,1],[5,2]]
        assert_eq!(a.rot90(3).data(), &[3., 0., 4., 1., 5., 2.]);
        assert_eq!(a.rot90(2).data(), &[5., 4., 3., 2., 1., 0.]);
        assert_eq!(a.rot90(1).rot90(3), a);
        assert_eq!(a.rot90(-1), a.rot90(3));
    }

    #[test]
    fn centroid_is_the_flux_weighted_pixel_index() {
        // 1 at (row 0, col 2) and 3 at (row 1, col 0): (3/4, 2/4)
        let a = Image::from_vec(2, 3, vec![0., 0., 1., 3., 0., 0.]).unwrap();
        assert_eq!(a.centroid(), (0.75, 0.5));
        assert!(Image::zeros(2, 2).centroid().0.is_nan());
    }

    #[test]
    fn from_vec_checks_length() {
        assert!(Image::from_vec(2, 2, vec![0.0; 3]).is_err());
        let im = Image::from_vec(2, 2, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(im.get(1, 0), 3.0);
        assert_eq!(im.sum(), 10.0);
        assert_eq!(im.true_center(), (0.5, 0.5));
    }
}
