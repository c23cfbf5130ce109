//! The kept pixels of one observation for the fits, with a per-thread cache of their
//! geometry (the five metacal images of one object share weight map and Jacobian).

use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::row::flags;
use std::rc::Rc;

/// Kept pixels of one observation (row-major order): sky position, value and `sqrt(weight)`,
/// with a row index so loops can be restricted to the box where a model is nonzero.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pixels {
    /// Geometry (sky position, `sqrt(w)`, column, row index) is shared (`Rc`) between the
    /// metacal images of one object; only `d` is per image.
    pub v: Rc<[f64]>,
    pub u: Rc<[f64]>,
    pub d: Vec<f64>,
    pub ierr: Rc<[f64]>,
    /// Column of each kept pixel.
    pub col: Rc<[u32]>,
    /// `row_start[r]..row_start[r + 1]` are the kept pixels of image row r.
    pub row_start: Rc<[usize]>,
    pub nrow: usize,
    pub ncol: usize,
    /// Pixel area in arcsec².
    pub area: f64,
    /// `Σ (d·sqrt(w))²`: the χ² of a zero model.
    pub dsq: f64,
    /// `sqrt(w)` when every pixel of the stamp is kept with the same weight (the closed-form
    /// normal matrix of `fastgrad` needs it), else `None`.
    pub uniform_ierr: Option<f64>,
    /// `(dv/dcol, du/dcol)`: the sky step of one column (the cheap pass advances along rows).
    pub col_step: (f64, f64),
    /// Inverse Jacobian `[[drow/dv, drow/du], [dcol/dv, dcol/du]]` and the reference pixel.
    jinv: [[f64; 2]; 2],
    row0: f64,
    col0: f64,
}

/// Key (Jacobian bits, weight map) and geometry of the last [`Pixels`] built on this thread.
type GeometryCache = Option<(([u64; 6], Vec<f64>), Pixels)>;

thread_local! {
    static GEOMETRY: std::cell::RefCell<GeometryCache> = const { std::cell::RefCell::new(None) };
}

/// Whether two slices hold the same bits (one `memcmp`).
fn same_bits(a: &[f64], b: &[f64]) -> bool {
    let bytes = |x: &[f64]| {
        // SAFETY: f64 has no padding and no invalid byte patterns; the view covers exactly the
        // slice's memory for the slice's lifetime.
        unsafe { std::slice::from_raw_parts(x.as_ptr().cast::<u8>(), std::mem::size_of_val(x)) }
    };
    a.len() == b.len() && bytes(a) == bytes(b)
}

/// `Σ d²w` in four interleaved partial sums (vectorisable; one fixed order) and whether every
/// `d` is finite; with `copy`, the values are appended to it in the same pass.
fn sum_d2w(d: &[f64], w: &[f64], mut copy: Option<&mut Vec<f64>>) -> (f64, bool) {
    let mut acc = [0.0f64; 4];
    let mut ok = true;
    let mut dc = d.chunks_exact(4);
    let mut wc = w.chunks_exact(4);
    for (d4, w4) in (&mut dc).zip(&mut wc) {
        for l in 0..4 {
            ok &= d4[l].is_finite();
            acc[l] += d4[l] * d4[l] * w4[l];
        }
        if let Some(c) = copy.as_mut() {
            c.extend_from_slice(d4);
        }
    }
    for (l, (x, y)) in dc.remainder().iter().zip(wc.remainder()).enumerate() {
        ok &= x.is_finite();
        acc[l] += x * x * y;
    }
    if let Some(c) = copy {
        c.extend_from_slice(dc.remainder());
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3]), ok)
}

/// A half-open pixel box `rows r0..r1, cols c0..c1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PixBox {
    pub r0: usize,
    pub r1: usize,
    pub c0: usize,
    pub c1: usize,
}

impl Pixels {
    /// Keeps the pixels with weight > 0. Errors with flags: `NONFINITE_INPUT` if a kept pixel
    /// (value or weight) is not finite or the Jacobian is degenerate, `ZERO_WEIGHT` if none is kept.
    ///
    /// The geometry (positions, `sqrt(w)`, kept set) of the last successful call on this
    /// thread is cached: the five metacal images of one object share weight map and
    /// Jacobian, so only the pixel values are read again (bit-identical to a fresh build).
    pub fn new(image: &Image, weight: &Image, jac: &Jacobian) -> Result<Pixels, u32> {
        if image.shape() != weight.shape() {
            return Err(flags::BAD_INPUT);
        }
        let jbits = [
            jac.row0, jac.col0, jac.dvdrow, jac.dvdcol, jac.dudrow, jac.dudcol,
        ]
        .map(f64::to_bits);
        let hit = GEOMETRY.with(|g| {
            let g = g.borrow();
            let (key, geo) = g.as_ref()?;
            let same = key.0 == jbits
                && geo.nrow == image.nrow()
                && geo.ncol == image.ncol()
                && same_bits(&key.1, weight.data());
            same.then(|| geo.with_values(image, weight))
        });
        if let Some(p) = hit {
            return p;
        }
        // A new geometry (the next object). The previous one leaves the cache; its buffers are
        // rewritten in place when no other `Pixels` holds them and the layout is the same.
        let old = GEOMETRY.with(|g| g.borrow_mut().take());
        let (mut key_w, mut p) = match old {
            Some(((_, w), mut geo)) => match Self::rebuild(&mut geo, image, weight, jac) {
                Some(p) => (w, p?),
                None => (w, Self::build(image, weight, jac)?),
            },
            None => (Vec::new(), Self::build(image, weight, jac)?),
        };
        key_w.clear();
        key_w.extend_from_slice(weight.data());
        GEOMETRY.with(|g| {
            // the geometry without the values (not copied only to be dropped)
            let d = std::mem::take(&mut p.d);
            let mut geo = p.clone();
            p.d = d;
            geo.dsq = 0.0;
            *g.borrow_mut() = Some(((jbits, key_w), geo));
        });
        Ok(p)
    }

    /// [`Pixels::build`] into the buffers of the previous geometry `old` when every pixel is
    /// kept, the shape is `old`'s, `old` kept every pixel too and nothing else shares its
    /// position and weight buffers: the geometry is rewritten in place and the values read as
    /// on a cache hit, the same bits as a fresh build. `None` when that does not apply (then
    /// `build` runs, and reports any bad input).
    fn rebuild(
        old: &mut Pixels,
        image: &Image,
        weight: &Image,
        jac: &Jacobian,
    ) -> Option<Result<Pixels, u32>> {
        let (nr, nc) = image.shape();
        let wd = weight.data();
        let area = jac.area();
        let all_kept = wd.iter().all(|&w| w > 0.0 && w != f64::INFINITY);
        if old.nrow != nr || old.ncol != nc || old.v.len() != nr * nc || !all_kept {
            return None;
        }
        if !(area > 0.0) || !area.is_finite() {
            return None;
        }
        let (pv, pu, pierr) = (
            Rc::get_mut(&mut old.v)?,
            Rc::get_mut(&mut old.u)?,
            Rc::get_mut(&mut old.ierr)?,
        );
        for r in 0..nr {
            for c in 0..nc {
                let k = r * nc + c;
                let (v, u) = jac.vu(r as f64, c as f64);
                pv[k] = v;
                pu[k] = u;
                pierr[k] = wd[k].sqrt();
            }
        }
        let e0 = pierr[0];
        old.uniform_ierr = pierr
            .iter()
            .all(|e| e.to_bits() == e0.to_bits())
            .then_some(e0);
        // every pixel kept: the columns and row starts are `old`'s
        old.set_frame(jac, area);
        Some(old.with_values(image, weight))
    }

    /// The fields that follow from the Jacobian: pixel area, inverse Jacobian, the sky step of
    /// one column and the reference pixel.
    fn set_frame(&mut self, jac: &Jacobian, area: f64) {
        let idet = 1.0 / jac.det();
        self.area = area;
        self.jinv = [
            [jac.dudcol * idet, -jac.dvdcol * idet],
            [-jac.dudrow * idet, jac.dvdrow * idet],
        ];
        self.col_step = (jac.dvdcol, jac.dudcol);
        (self.row0, self.col0) = (jac.row0, jac.col0);
    }

    /// A copy of this geometry with the values of `image` (same shape and weights as the
    /// build that made it): the kept pixels' values and `Σ d² w`, in pixel order.
    fn with_values(&self, image: &Image, weight: &Image) -> Result<Pixels, u32> {
        let (id, wd) = (image.data(), weight.data());
        let (d, dsq) = if self.v.len() == id.len() {
            // every pixel kept (the usual case): the values in storage order
            // one pass: the copy, the finiteness check and the build's Σd²w (same bits)
            let mut d = crate::scratch::take(id.len());
            let (dsq, ok) = sum_d2w(id, wd, Some(&mut d));
            if !ok {
                return Err(flags::NONFINITE_INPUT);
            }
            (d, dsq)
        } else {
            let nc = self.ncol;
            let mut d = crate::scratch::take(self.v.len());
            let mut dsq = 0.0;
            for r in 0..self.nrow {
                for &c in &self.col[self.row_start[r]..self.row_start[r + 1]] {
                    let k = r * nc + c as usize;
                    let x = id[k];
                    if !x.is_finite() {
                        return Err(flags::NONFINITE_INPUT);
                    }
                    d.push(x);
                    dsq += x * x * wd[k];
                }
            }
            (d, dsq)
        };
        Ok(Pixels {
            v: self.v.clone(),
            u: self.u.clone(),
            d,
            ierr: self.ierr.clone(),
            col: self.col.clone(),
            row_start: self.row_start.clone(),
            dsq,
            ..*self
        })
    }

    fn build(image: &Image, weight: &Image, jac: &Jacobian) -> Result<Pixels, u32> {
        let area = jac.area();
        if !(area > 0.0) || !area.is_finite() {
            return Err(flags::NONFINITE_INPUT);
        }
        let (nr, nc) = image.shape();
        let mut p = Pixels {
            nrow: nr,
            ncol: nc,
            ..Default::default()
        };
        p.set_frame(jac, area);
        let mut row_start = Vec::with_capacity(nr + 1);
        let (mut pv, mut pu, mut pierr) = (
            Vec::with_capacity(nr * nc),
            Vec::with_capacity(nr * nc),
            Vec::with_capacity(nr * nc),
        );
        let mut pcol = Vec::with_capacity(nr * nc);
        p.d = crate::scratch::take(nr * nc);
        let (id, wd) = (image.data(), weight.data());
        for r in 0..nr {
            row_start.push(p.d.len());
            for c in 0..nc {
                let k = r * nc + c;
                let w = wd[k];
                if w.is_nan() || w == f64::INFINITY {
                    return Err(flags::NONFINITE_INPUT);
                }
                if w <= 0.0 {
                    continue;
                }
                if !id[k].is_finite() {
                    return Err(flags::NONFINITE_INPUT);
                }
                let (v, u) = jac.vu(r as f64, c as f64);
                pv.push(v);
                pu.push(u);
                p.d.push(id[k]);
                pierr.push(w.sqrt());
                pcol.push(c as u32);
                p.dsq += id[k] * id[k] * w;
            }
        }
        row_start.push(p.d.len());
        if p.d.is_empty() {
            return Err(flags::ZERO_WEIGHT);
        }
        if p.d.len() == nr * nc {
            // the sum of `with_values`' full-layout path (bit-identical cache hits)
            p.dsq = sum_d2w(id, wd, None).0;
        }
        let e0 = pierr[0];
        p.uniform_ierr = (pierr.len() == nr * nc
            && pierr.iter().all(|e: &f64| e.to_bits() == e0.to_bits()))
        .then_some(e0);
        (p.v, p.u, p.ierr, p.col, p.row_start) = (
            pv.into(),
            pu.into(),
            pierr.into(),
            pcol.into(),
            row_start.into(),
        );
        Ok(p)
    }

    /// Pixel coordinates `(row, col)` of the sky point `(v, u)`.
    pub fn pixel_of(&self, v: f64, u: f64) -> (f64, f64) {
        let j = &self.jinv;
        (
            self.row0 + j[0][0] * v + j[0][1] * u,
            self.col0 + j[1][0] * v + j[1][1] * u,
        )
    }

    /// A sky covariance `(irr, irc, icc)` in pixel coordinates, `J⁻¹ Σ J⁻ᵀ`, as
    /// `[σ²_row, cov(row, col), σ²_col]`.
    pub fn pixel_cov(&self, [irr, irc, icc]: [f64; 3]) -> [f64; 3] {
        let j = &self.jinv;
        [
            j[0][0] * j[0][0] * irr + 2.0 * j[0][0] * j[0][1] * irc + j[0][1] * j[0][1] * icc,
            j[0][0] * j[1][0] * irr
                + (j[0][0] * j[1][1] + j[0][1] * j[1][0]) * irc
                + j[0][1] * j[1][1] * icc,
            j[1][0] * j[1][0] * irr + 2.0 * j[1][0] * j[1][1] * irc + j[1][1] * j[1][1] * icc,
        ]
    }

    pub fn len(&self) -> usize {
        self.d.len()
    }

    pub fn sum(&self) -> f64 {
        self.d.iter().sum()
    }

    /// The pixel box containing `χ² < chi2max` of every Gaussian `(v, u, irr, irc, icc)` (sky
    /// units), with one pixel of margin, clipped to the image.
    pub fn box_of(
        &self,
        gs: impl Iterator<Item = (f64, f64, f64, f64, f64)>,
        chi2max: f64,
    ) -> PixBox {
        let (mut rlo, mut rhi, mut clo, mut chi) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let k = chi2max.sqrt();
        for (v, u, irr, irc, icc) in gs {
            let (rc, cc) = self.pixel_of(v, u);
            let [crr, _, ccc] = self.pixel_cov([irr, irc, icc]);
            let (er, ec) = (k * crr.max(0.0).sqrt() + 1.0, k * ccc.max(0.0).sqrt() + 1.0);
            rlo = rlo.min(rc - er);
            rhi = rhi.max(rc + er);
            clo = clo.min(cc - ec);
            chi = chi.max(cc + ec);
        }
        let clip = |x: f64, n: usize| -> usize {
            if !(x > 0.0) {
                0
            } else if x >= n as f64 {
                n
            } else {
                x as usize
            }
        };
        let (r0, c0) = (clip(rlo.floor(), self.nrow), clip(clo.floor(), self.ncol));
        let (r1, c1) = (
            clip(rhi.ceil() + 1.0, self.nrow),
            clip(chi.ceil() + 1.0, self.ncol),
        );
        PixBox {
            r0,
            r1: r1.max(r0),
            c0,
            c1: c1.max(c0),
        }
    }

    /// Calls `f(v, u, d, ierr)` for every kept pixel inside `b`, in row-major order (full rows
    /// as contiguous slices, without per-pixel bounds checks).
    #[inline(always)]
    pub fn for_each_value_in(&self, b: PixBox, mut f: impl FnMut(f64, f64, f64, f64)) {
        for r in b.r0..b.r1 {
            let (s, e) = (self.row_start[r], self.row_start[r + 1]);
            if e - s == self.ncol {
                let (i0, i1) = (s + b.c0, s + b.c1);
                let v = &self.v[i0..i1];
                let u = &self.u[i0..i1];
                let d = &self.d[i0..i1];
                let ie = &self.ierr[i0..i1];
                for (((&v, &u), &d), &ie) in v.iter().zip(u).zip(d).zip(ie) {
                    f(v, u, d, ie);
                }
            } else {
                for i in s..e {
                    let c = self.col[i] as usize;
                    if c >= b.c0 && c < b.c1 {
                        f(self.v[i], self.u[i], self.d[i], self.ierr[i]);
                    }
                }
            }
        }
    }

    /// Calls `f(i)` for every kept pixel index inside `b`, in row-major order.
    #[inline(always)]
    pub fn for_each_in(&self, b: PixBox, mut f: impl FnMut(usize)) {
        for r in b.r0..b.r1 {
            let (s, e) = (self.row_start[r], self.row_start[r + 1]);
            if e - s == self.ncol {
                for i in s + b.c0..s + b.c1 {
                    f(i);
                }
            } else {
                for i in s..e {
                    let c = self.col[i] as usize;
                    if c >= b.c0 && c < b.c1 {
                        f(i);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamp(seed: u64, n: usize) -> Image {
        let mut rng = crate::SfRng::from_seed(seed);
        Image::from_fn(n, n, |_, _| rng.normal())
    }

    /// A geometry-cache hit gives the same pixels and `Σ d²w`, bit for bit, as a fresh build
    /// (on another thread, whose cache is empty), for a full layout and for one with a
    /// zero-weight pixel; a non-finite value is still refused on a hit.
    #[test]
    fn cache_hit_equals_fresh_build() {
        let jac = Jacobian::new(9.7, 10.2, 0.11, 0.01, -0.02, 0.12);
        for masked in [false, true] {
            let mut wt = Image::filled(21, 21, 0.7);
            if masked {
                wt.data_mut()[37] = 0.0;
            }
            let (a, b) = (stamp(1, 21), stamp(2, 21));
            Pixels::new(&a, &wt, &jac).unwrap();
            let hit = Pixels::new(&b, &wt, &jac).unwrap();
            let (b2, wt2) = (b.clone(), wt.clone());
            // (plain data back: Pixels shares its geometry through Rc)
            let (dsq, d, v) = std::thread::spawn(move || {
                let p = Pixels::new(&b2, &wt2, &jac).unwrap();
                (p.dsq, p.d.clone(), p.v.to_vec())
            })
            .join()
            .unwrap();
            assert_eq!(hit.d.len(), if masked { 440 } else { 441 });
            assert_eq!(hit.dsq.to_bits(), dsq.to_bits(), "masked {masked}");
            assert!(
                hit.d
                    .iter()
                    .zip(&d)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
            assert!(
                hit.v
                    .iter()
                    .zip(&v)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
            let want: f64 = b.data().iter().zip(wt.data()).map(|(x, w)| x * x * w).sum();
            assert!((hit.dsq - want).abs() < 1e-12 * want);
            let mut bad = b.clone();
            bad.data_mut()[5] = f64::NAN;
            assert_eq!(
                Pixels::new(&bad, &wt, &jac).unwrap_err(),
                flags::NONFINITE_INPUT
            );
        }
    }

    /// Every number of a `Pixels`, as bits (for bit-for-bit comparisons).
    fn bits(p: &Pixels) -> Vec<u64> {
        let mut out: Vec<u64> = [&p.v[..], &p.u[..], &p.d[..], &p.ierr[..]]
            .iter()
            .flat_map(|x| x.iter().map(|v| v.to_bits()))
            .collect();
        out.extend(p.col.iter().map(|&c| c as u64));
        out.extend(p.row_start.iter().map(|&r| r as u64));
        out.extend([p.nrow as u64, p.ncol as u64]);
        out.extend(
            [
                p.area,
                p.dsq,
                p.uniform_ierr.unwrap_or(-1.0),
                p.col_step.0,
                p.col_step.1,
            ]
            .map(f64::to_bits),
        );
        out.extend(p.jinv.iter().flatten().map(|v| v.to_bits()));
        out.extend([p.row0.to_bits(), p.col0.to_bits()]);
        out
    }

    /// The next object's geometry, written into the previous one's buffers when nothing else
    /// holds them, is the fresh build's bit for bit (uniform and non-uniform weights); a
    /// geometry still held elsewhere is left alone (a new one is built), and a non-finite
    /// value is still refused.
    #[test]
    fn rebuilt_geometry_equals_fresh_build() {
        let fresh = |im: &Image, wt: &Image, jac: Jacobian| {
            let (im, wt) = (im.clone(), wt.clone());
            std::thread::spawn(move || bits(&Pixels::new(&im, &wt, &jac).unwrap()))
                .join()
                .unwrap()
        };
        let j1 = Jacobian::new(9.7, 10.2, 0.11, 0.01, -0.02, 0.12);
        let j2 = Jacobian::new(10.3, 9.6, 0.109, 0.013, -0.018, 0.121);
        let mut rng = crate::SfRng::from_seed(9);
        let w_var = Image::from_fn(21, 21, |_, _| 0.5 + rng.uniform());
        for wt in [Image::filled(21, 21, 0.7), w_var] {
            let first = Pixels::new(&stamp(1, 21), &wt, &j1).unwrap();
            let buf = Rc::as_ptr(&first.v);
            drop(first);
            // the cached geometry is now the only holder: rewritten in place
            let b = stamp(2, 21);
            let next = Pixels::new(&b, &wt, &j2).unwrap();
            assert_eq!(Rc::as_ptr(&next.v), buf, "the buffers are reused");
            assert_eq!(bits(&next), fresh(&b, &wt, j2));
            // held elsewhere: a new geometry, and the held one is unchanged
            let held = bits(&next);
            let c = stamp(3, 21);
            let other = Pixels::new(&c, &wt, &j1).unwrap();
            assert_ne!(Rc::as_ptr(&other.v), Rc::as_ptr(&next.v));
            assert_eq!(bits(&next), held);
            assert_eq!(bits(&other), fresh(&c, &wt, j1));
            drop((next, other));
            let mut bad = stamp(4, 21);
            bad.data_mut()[7] = f64::INFINITY;
            assert_eq!(
                Pixels::new(&bad, &wt, &j2).unwrap_err(),
                flags::NONFINITE_INPUT
            );
            let d = stamp(5, 21);
            assert_eq!(
                bits(&Pixels::new(&d, &wt, &j2).unwrap()),
                fresh(&d, &wt, j2)
            );
        }
    }
}
