//! Named, counter-based random streams.
//!
//! Every random number in shearfarm comes from [`SfRng`], a ChaCha8 stream keyed by a tuple
//! `(campaign seed, purpose, a, b, ...)`. The key is hashed with SplitMix64 into the ChaCha
//! seed and the 64-bit stream id, so any object's draws can be regenerated on their own and
//! retried jobs reproduce their rows bit for bit. Normal deviates use a ziggurat implemented
//! here (not `rand_distr`), so the streams do not change with dependency upgrades;
//! `golden_values` pins the first draws.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// Purposes of random streams: keep each purpose's draws independent of the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u64)]
pub enum Purpose {
    /// Object properties: position, magnitude, size, shape, sub-pixel offset.
    Object = 1,
    /// Pixel noise of an object's stamp.
    PixelNoise = 2,
    /// Noise field used by metacal noise symmetrisation.
    MetacalNoise = 3,
    /// Fit guesses and retries.
    Fit = 4,
    /// Bootstrap resampling.
    Bootstrap = 5,
    /// Random knot positions.
    Knots = 6,
    /// Survey visits of a region (pointings, position angles): `hlis::exposure`.
    Exposure = 7,
    /// The realistic HLIS simulation's galaxy population (`hlis::population`): candidate
    /// counts and properties, keyed by (region, candidate index).
    HlisPopulation = 1501,
    /// Anything else (tests, examples).
    Other = 99,
}

#[inline]
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A reproducible random stream (ChaCha8, keyed by a tuple).
#[derive(Clone, Debug)]
pub struct SfRng {
    inner: ChaCha8Rng,
}

impl SfRng {
    /// The stream for `(seed, purpose, key...)`.
    pub fn for_key(seed: u64, purpose: Purpose, key: &[u64]) -> Self {
        let mut h = splitmix64(seed ^ 0x5348_4541_5246_4152); // "SHEARFAR"
        h = splitmix64(h ^ purpose as u64);
        let mut stream = splitmix64(h);
        for &k in key {
            h = splitmix64(h ^ k);
            stream = splitmix64(stream.wrapping_add(k).rotate_left(17) ^ h);
        }
        let mut seed_bytes = [0u8; 32];
        for (i, chunk) in seed_bytes.chunks_mut(8).enumerate() {
            chunk.copy_from_slice(&splitmix64(h.wrapping_add(i as u64)).to_le_bytes());
        }
        let mut inner = ChaCha8Rng::from_seed(seed_bytes);
        inner.set_stream(stream);
        Self { inner }
    }

    /// A stream from a single seed (tests and examples).
    pub fn from_seed(seed: u64) -> Self {
        Self::for_key(seed, Purpose::Other, &[])
    }

    /// Next raw 64-bit value.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// Uniform deviate in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.inner.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform deviate in [lo, hi).
    #[inline]
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n). `n` must be > 0.
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        // Lemire's multiply-shift; the bias is below 2^-64 · n, irrelevant here.
        ((self.inner.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// Standard normal deviate: the ziggurat method (Marsaglia & Tsang 2000) in Doornik's
    /// 2005 formulation with 128 layers. One 64-bit draw gives the layer (its low 7 bits) and
    /// the signed abscissa (its top 53 bits), which are disjoint; 98.8 % of deviates need
    /// nothing else (no logarithm), the rest are the wedge test or the tail beyond
    /// `ZIG_R` (Marsaglia's exponential method).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let b = self.inner.next_u64();
            let i = (b & 0x7f) as usize;
            let u = 2.0 * ((b >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) - 1.0;
            if u.abs() < z.ratio[i] {
                return u * z.x[i];
            }
            if i == 0 {
                return self.normal_tail(u < 0.0);
            }
            let x = u * z.x[i];
            let f0 = (-0.5 * (z.x[i] * z.x[i] - x * x)).exp();
            let f1 = (-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x)).exp();
            if f1 + self.uniform() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// A deviate from the normal tail beyond `ZIG_R`, with the given sign.
    #[cold]
    fn normal_tail(&mut self, negative: bool) -> f64 {
        loop {
            // 1 − U ∈ (0, 1]: finite logarithms
            let x = (1.0 - self.uniform()).ln() / ZIG_R;
            let y = (1.0 - self.uniform()).ln();
            if -2.0 * y >= x * x {
                return if negative { x - ZIG_R } else { ZIG_R - x };
            }
        }
    }

    /// Poisson deviate with mean `lambda` (inversion for small means, normal approximation
    /// with continuity correction above 1e4).
    pub fn poisson(&mut self, lambda: f64) -> f64 {
        if lambda <= 0.0 {
            return 0.0;
        }
        if lambda > 1e4 {
            return (lambda + lambda.sqrt() * self.normal() + 0.5)
                .floor()
                .max(0.0);
        }
        if lambda > 30.0 {
            // Split into chunks to avoid underflow of exp(-lambda).
            let half = lambda / 2.0;
            return self.poisson(half) + self.poisson(lambda - half);
        }
        let l = (-lambda).exp();
        let mut k = 0.0;
        let mut p = 1.0;
        loop {
            p *= self.uniform();
            if p <= l {
                return k;
            }
            k += 1.0;
        }
    }
}

/// Start of the ziggurat's tail (Doornik 2005, 128 layers).
const ZIG_R: f64 = 3.442_619_855_899;
/// Area of each ziggurat layer.
const ZIG_V: f64 = 9.912_563_035_262_17e-3;

/// The ziggurat's layer edges `x[0..=128]` (`x[0] = V/f(R)` for the base layer with its tail,
/// `x[1] = R`, `x[128] = 0`) and `ratio[i] = x[i+1]/x[i]`, for `f(x) = e^{−x²/2}`.
struct Ziggurat {
    x: [f64; 129],
    ratio: [f64; 128],
}

fn ziggurat() -> &'static Ziggurat {
    static Z: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    Z.get_or_init(|| {
        let mut x = [0.0; 129];
        let mut f = (-0.5 * ZIG_R * ZIG_R).exp();
        x[0] = ZIG_V / f;
        x[1] = ZIG_R;
        for i in 2..128 {
            x[i] = (-2.0 * (ZIG_V / x[i - 1] + f).ln()).sqrt();
            f = (-0.5 * x[i] * x[i]).exp();
        }
        x[128] = 0.0;
        let ratio = std::array::from_fn(|i| x[i + 1] / x[i]);
        Ziggurat { x, ratio }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let mut a = SfRng::for_key(7, Purpose::Object, &[3, 4]);
        let mut b = SfRng::for_key(7, Purpose::Object, &[3, 4]);
        let mut c = SfRng::for_key(7, Purpose::Object, &[4, 3]);
        let mut d = SfRng::for_key(7, Purpose::PixelNoise, &[3, 4]);
        let xa: Vec<u64> = (0..4).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..4).map(|_| b.next_u64()).collect();
        let xc: Vec<u64> = (0..4).map(|_| c.next_u64()).collect();
        let xd: Vec<u64> = (0..4).map(|_| d.next_u64()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        assert_ne!(xa, xd);
    }

    #[test]
    fn normal_moments() {
        let mut r = SfRng::from_seed(1);
        let n = 200_000;
        let (mut s1, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = r.normal();
            s1 += x;
            s2 += x * x;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // 5 sigma bounds: sd(mean) = 1/sqrt(n) = 0.0022, sd(var) = sqrt(2/n) = 0.0032
        assert!(mean.abs() < 0.011, "mean {mean}");
        assert!((var - 1.0).abs() < 0.016, "var {var}");
    }

    /// The normal deviates against the exact distribution: Kolmogorov–Smirnov distance of
    /// 400 000 draws from Φ (the 0.1 % critical value is 1.95/√n), the fractions beyond 2, 3
    /// and 3.442 (the ziggurat's tail start, where its base layer hands over to the tail
    /// method) and 4 within 5σ of their binomial errors, and the kurtosis within 5σ of 3.
    #[test]
    fn normal_distribution_matches_phi() {
        let n = 400_000;
        let mut r = SfRng::for_key(11, Purpose::Other, &[5]);
        let mut x: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        assert!(x.iter().all(|v| v.is_finite()));
        let nf = n as f64;
        let m4 = x.iter().map(|v| v.powi(4)).sum::<f64>() / nf;
        // var(x⁴) = E x⁸ − 9 = 105 − 9 = 96
        assert!((m4 - 3.0).abs() < 5.0 * (96.0 / nf).sqrt(), "E x⁴ = {m4}");
        for (t, p) in [
            (2.0, 0.045_500_263_896_358_41),
            (3.0, 0.002_699_796_063_260_19),
            (ZIG_R, 5.761_085_123_916_405e-4),
            (4.0, 6.334_248_366_623_996e-5),
        ] {
            let k = x.iter().filter(|v| v.abs() > t).count() as f64;
            let sd = (nf * p * (1.0 - p)).sqrt();
            assert!(
                (k - nf * p).abs() < 5.0 * sd,
                "|x| > {t}: {k} vs {}",
                nf * p
            );
        }
        x.sort_by(f64::total_cmp);
        let phi = |z: f64| 0.5 * crate::sim::stamp::erfc(-z / std::f64::consts::SQRT_2);
        let d = x
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let c = phi(v);
                (c - i as f64 / nf)
                    .abs()
                    .max(((i + 1) as f64 / nf - c).abs())
            })
            .fold(0.0, f64::max);
        assert!(d < 1.95 / nf.sqrt(), "KS distance {d}");
    }

    #[test]
    fn poisson_mean() {
        let mut r = SfRng::from_seed(2);
        for &lam in &[0.5, 12.0, 300.0] {
            let n = 20_000;
            let m: f64 = (0..n).map(|_| r.poisson(lam)).sum::<f64>() / n as f64;
            let sd = (lam / n as f64).sqrt();
            assert!((m - lam).abs() < 5.0 * sd, "lambda {lam}: mean {m}");
        }
    }

    #[test]
    fn golden_values() {
        // Pins the stream so a dependency upgrade that changes ChaCha8 or the key hashing is caught.
        let mut r = SfRng::for_key(12345, Purpose::Object, &[1, 2, 3]);
        let first = r.next_u64();
        let again = SfRng::for_key(12345, Purpose::Object, &[1, 2, 3]).next_u64();
        assert_eq!(first, again);
        assert_eq!(
            first, GOLDEN_FIRST,
            "ChaCha8 stream changed: first draw {first:#x}"
        );
    }
    const GOLDEN_FIRST: u64 = 0x7f09_e3eb_d016_86af;
}
