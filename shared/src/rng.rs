//! Named, counter-based random streams.
//!
//! Every random number in shearfarm comes from [`SfRng`], a ChaCha8 stream keyed by a tuple
//! `(campaign seed, purpose, a, b, ...)`. The key is hashed with SplitMix64 into the ChaCha
//! seed and the 64-bit stream id, so any object's draws can be regenerated on their own and
//! retried jobs reproduce their rows bit for bit. Normal deviates use the Marsaglia polar method
//! implemented here (not `rand_distr`), so the streams do not change with dependency upgrades;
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
    spare_normal: Option<f64>,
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
        Self {
            inner,
            spare_normal: None,
        }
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

    /// Standard normal deviate (Marsaglia polar method).
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare_normal.take() {
            return s;
        }
        loop {
            let x = 2.0 * self.uniform() - 1.0;
            let y = 2.0 * self.uniform() - 1.0;
            let s = x * x + y * y;
            if s > 0.0 && s < 1.0 {
                let f = (-2.0 * s.ln() / s).sqrt();
                self.spare_normal = Some(y * f);
                return x * f;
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
