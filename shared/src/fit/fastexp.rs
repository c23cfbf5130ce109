//! A fast `exp(−x)` for the pixel loops of the fits and adaptive moments.
//!
//! `exp(−x) = exp(−k/8) · exp(−f)` with `k = ⌊8x⌋` taken from a table and `f = x − k/8 ∈ [0, 1/8)`
//! evaluated by its degree-5 Taylor polynomial. The truncation error of the polynomial is below
//! `(1/8)⁶/720 ≈ 5.3e-9` relative, far inside the ≤ 2e-6 budget that ngmix's `exp5_smooth` meets.
//! The table covers `x < 32`; beyond, the function returns 0 (the callers cut at `χ²/2 < 12.5`).

/// Number of table entries (steps of 1/8 up to x = 32).
const NTAB: usize = 256;
/// Table step inverse.
const STEP_INV: f64 = 8.0;

/// `exp(−k/8)` for `k = 0..NTAB`, filled once.
fn table() -> &'static [f64; NTAB] {
    use std::sync::OnceLock;
    static TAB: OnceLock<[f64; NTAB]> = OnceLock::new();
    TAB.get_or_init(|| {
        let mut t = [0.0; NTAB];
        for (k, v) in t.iter_mut().enumerate() {
            *v = (-(k as f64) / STEP_INV).exp();
        }
        t
    })
}

/// Evaluator holding the table; take one per fit so the inner loop does no synchronisation.
#[derive(Clone, Copy)]
pub struct FastExp {
    tab: &'static [f64; NTAB],
}

impl Default for FastExp {
    fn default() -> Self {
        Self::new()
    }
}

impl FastExp {
    /// The evaluator.
    pub fn new() -> Self {
        Self { tab: table() }
    }

    /// `exp(−x)` for `x ≥ 0` with relative error below 1e-8; 0 for `x ≥ 32`, 1 for `x ≤ 0`
    /// (negative arguments are not supported: the callers pass `χ²/2 ≥ 0`).
    #[inline(always)]
    pub fn exp_neg(&self, x: f64) -> f64 {
        if !(x > 0.0) {
            return 1.0;
        }
        if x * STEP_INV >= NTAB as f64 {
            return 0.0;
        }
        self.exp_neg_in_range(x)
    }

    /// The table `exp(−k/8)`, `k = 0..256` (for vectorised copies of [`FastExp::exp_neg_in_range`]).
    pub(crate) fn table(&self) -> &'static [f64; NTAB] {
        self.tab
    }

    /// [`FastExp::exp_neg`] without its range branches, for vectorised loops: the same bits for
    /// `0 ≤ x < 32` (the callers guarantee the range; outside it the result is meaningless but
    /// the table index stays in bounds).
    #[inline(always)]
    pub fn exp_neg_in_range(&self, x: f64) -> f64 {
        let t = x * STEP_INV;
        // A signed conversion is one instruction (unsigned ones are not on x86-64); the mask
        // keeps the index in range.
        let k = t as i64;
        let f = (t - k as f64) * (1.0 / STEP_INV);
        let k = (k as usize) & (NTAB - 1);
        // exp(−f) ≈ Σ_{n≤5} (−f)ⁿ/n!, Horner form.
        let p =
            1.0 - f * (1.0 - f * (0.5 - f * (1.0 / 6.0 - f * (1.0 / 24.0 - f * (1.0 / 120.0)))));
        self.tab[k] * p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answer: f64::exp. Budget 2e-6 relative (ngmix fastexp); we reach ~1e-8, over the
    /// whole table (0 ≤ x < 32, the last entry included) and for both entry points (the
    /// vectorised kernels call `exp_neg_in_range` directly); 1 at 0 and 0 beyond the table.
    #[test]
    fn fast_exp_matches_std_exp() {
        let fe = FastExp::new();
        let (mut worst, mut worst_in) = (0.0f64, 0.0f64);
        let n = 400_000;
        let top = NTAB as f64 / STEP_INV;
        for i in 0..n {
            let x = top * i as f64 / n as f64 + 1e-9;
            let e = (-x).exp();
            worst = worst.max((fe.exp_neg(x) / e - 1.0).abs());
            worst_in = worst_in.max((fe.exp_neg_in_range(x) / e - 1.0).abs());
        }
        assert!(worst < 2e-6, "worst relative error {worst}");
        assert!(
            worst < 1e-8 && worst_in < 1e-8,
            "expected ~5e-9 from the degree-5 remainder, got {worst}, {worst_in}"
        );
        assert_eq!(fe.exp_neg(0.0), 1.0);
        assert_eq!(fe.exp_neg_in_range(0.0), 1.0);
        assert_eq!(fe.exp_neg(top), 0.0);
        assert_eq!(fe.exp_neg(40.0), 0.0);
    }
}
