//! Test-only: the metacal operator with the stamp's transform evaluated exactly, as the
//! trigonometric sum `Σ_p z_p e^{−2πi a·(p − o)/n_pad}` at every type's (sheared) index-space
//! frequency `a`, instead of being interpolated from a grid. Everything else (the factors `H`,
//! the Lanczos FT and sub-pixel phase, the cut, the inverse FFT) is the operator's own, so the
//! difference from [`Reconvolver::apply`] is the k-interpolation error alone: the "exact
//! transform" issue 18 measures each interpolation against.

use super::{MARGIN, Reconvolver, inverse_to_image};
use crate::metacal::kgrid::wrap_index;
use num_complex::Complex64 as C64;
use std::f64::consts::PI;

impl Reconvolver {
    /// The five output images of [`Reconvolver::apply`] with the exact transform.
    pub(crate) fn apply_exact(&self, z: &[C64], fixnoise: bool) -> [Vec<f64>; 5] {
        let (nrow, ncol, n, np) = (self.nrow, self.ncol, self.n_out, self.n_pad);
        let (o_col, o_row) = self.origin;
        let exact = |ac: f64, ar: f64| -> C64 {
            let h = -2.0 * PI / np as f64;
            let ex: Vec<C64> = (0..ncol)
                .map(|c| C64::from_polar(1.0, h * ac * (c as f64 - o_col as f64)))
                .collect();
            let mut s = C64::new(0.0, 0.0);
            for (r, row) in z.chunks_exact(ncol).enumerate() {
                let ey = C64::from_polar(1.0, h * ar * (r as f64 - o_row as f64));
                let t: C64 = row.iter().zip(&ex).map(|(a, b)| a * b).sum();
                s += t * ey;
            }
            s
        };
        let nn = n as i64;
        let mut tbuf = Vec::new();
        std::array::from_fn(|t| {
            let mut acc = vec![C64::new(0.0, 0.0); n * n];
            let m = self.maps[t];
            let (src, flip) = match self.mirror_of[t] {
                Some(a) => (a, -1),
                None => (t, 1),
            };
            if let Some(plan) = &self.plans[src] {
                for ((mc, mr), &hv) in plan.points().zip(&self.slots[t]) {
                    let mr = flip * mr;
                    let (x, y) = (mc as f64, mr as f64);
                    let v = exact(m[0][0] * x + m[0][1] * y, m[1][0] * x + m[1][1] * y);
                    acc[wrap_index(mr, nn) * n + wrap_index(mc, nn)] += v * hv;
                }
            } else {
                let (zoff, zlen) = ((np / 2 + MARGIN) as i64, (np + 2 * MARGIN) as i64);
                for &(gi, hv, i) in &self.direct[t] {
                    let (ar, ac) = (gi as i64 / zlen - zoff, gi as i64 % zlen - zoff);
                    acc[i] += exact(ac as f64, ar as f64) * hv;
                }
            }
            inverse_to_image(&mut acc, &mut tbuf, n, nrow, ncol, fixnoise)
        })
    }
}
