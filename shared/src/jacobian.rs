//! Local affine WCS in the MEDS/ngmix convention.
//!
//! A [`Jacobian`] maps a zero-offset pixel position `(row, col)` to a sky offset `(v, u)` in
//! arcsec relative to the reference pixel `(row0, col0)`:
//!
//! ```text
//! v = dvdrow·(row − row0) + dvdcol·(col − col0)
//! u = dudrow·(row − row0) + dudcol·(col − col0)
//! ```
//!
//! In GalSim terms u is x (columns) and v is y (rows), so this is
//! `JacobianWCS(dudx=dudcol, dudy=dudrow, dvdx=dvdcol, dvdy=dvdrow)`.

use serde::{Deserialize, Serialize};

/// Local affine pixel → sky mapping (arcsec), zero-offset, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Jacobian {
    /// Reference row (zero-offset pixel coordinate) where (v, u) = (0, 0).
    pub row0: f64,
    /// Reference column (zero-offset pixel coordinate) where (v, u) = (0, 0).
    pub col0: f64,
    /// ∂v/∂row in arcsec per pixel.
    pub dvdrow: f64,
    /// ∂v/∂col in arcsec per pixel.
    pub dvdcol: f64,
    /// ∂u/∂row in arcsec per pixel.
    pub dudrow: f64,
    /// ∂u/∂col in arcsec per pixel.
    pub dudcol: f64,
}

impl Jacobian {
    /// A general Jacobian.
    pub fn new(row0: f64, col0: f64, dvdrow: f64, dvdcol: f64, dudrow: f64, dudcol: f64) -> Self {
        Self {
            row0,
            col0,
            dvdrow,
            dvdcol,
            dudrow,
            dudcol,
        }
    }

    /// A square pixel grid of `scale` arcsec per pixel, u along columns and v along rows.
    pub fn from_scale(row0: f64, col0: f64, scale: f64) -> Self {
        Self::new(row0, col0, scale, 0.0, 0.0, scale)
    }

    /// Determinant `dvdrow·dudcol − dvdcol·dudrow` (arcsec² per pixel, signed).
    #[inline]
    pub fn det(&self) -> f64 {
        self.dvdrow * self.dudcol - self.dvdcol * self.dudrow
    }

    /// Linear pixel scale `sqrt(|det|)` in arcsec.
    #[inline]
    pub fn scale(&self) -> f64 {
        self.det().abs().sqrt()
    }

    /// Pixel area `|det|` in arcsec².
    #[inline]
    pub fn area(&self) -> f64 {
        self.det().abs()
    }

    /// Sky offset `(v, u)` of pixel position `(row, col)`.
    #[inline]
    pub fn vu(&self, row: f64, col: f64) -> (f64, f64) {
        let dr = row - self.row0;
        let dc = col - self.col0;
        (
            self.dvdrow * dr + self.dvdcol * dc,
            self.dudrow * dr + self.dudcol * dc,
        )
    }

    /// Pixel position `(row, col)` of sky offset `(v, u)`.
    #[inline]
    pub fn rowcol(&self, v: f64, u: f64) -> (f64, f64) {
        let idet = 1.0 / self.det();
        let dr = (self.dudcol * v - self.dvdcol * u) * idet;
        let dc = (-self.dudrow * v + self.dvdrow * u) * idet;
        (self.row0 + dr, self.col0 + dc)
    }

    /// The same linear map with a new reference pixel.
    pub fn with_center(&self, row0: f64, col0: f64) -> Self {
        Self {
            row0,
            col0,
            ..*self
        }
    }

    /// The linear part as GalSim orders it: `[[dudx, dudy], [dvdx, dvdy]]` with x = col, y = row.
    pub fn uv_matrix(&self) -> [[f64; 2]; 2] {
        [[self.dudcol, self.dudrow], [self.dvdcol, self.dvdrow]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_area() {
        let j = Jacobian::new(10.3, 11.7, 0.26, 0.01, -0.02, 0.27);
        let (v, u) = j.vu(3.0, 5.0);
        let (r, c) = j.rowcol(v, u);
        assert!((r - 3.0).abs() < 1e-12 && (c - 5.0).abs() < 1e-12);
        assert!((j.det() - (0.26 * 0.27 + 0.01 * 0.02)).abs() < 1e-15);
        let s = Jacobian::from_scale(0.0, 0.0, 0.11);
        assert!((s.area() - 0.0121).abs() < 1e-15);
        // u follows columns, v follows rows
        assert_eq!(s.vu(1.0, 0.0), (0.11, 0.0));
        assert_eq!(s.vu(0.0, 1.0), (0.0, 0.11));
    }
}
