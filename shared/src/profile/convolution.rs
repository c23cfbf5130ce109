//! Convolution of several [`KValue`] components.

use super::KValue;
use num_complex::Complex64;

/// A convolution of several [`KValue`] components: k-values multiply, flux is the product of
/// fluxes, maxk is the smallest component maxk and stepk is `(Σ stepk_i⁻²)^{−1/2}` (GalSim
/// `Convolve`).
pub struct Convolution<'a> {
    parts: Vec<&'a dyn KValue>,
}

impl<'a> Convolution<'a> {
    /// The convolution of `parts` (an empty list is the unit delta function).
    pub fn new(parts: Vec<&'a dyn KValue>) -> Self {
        Self { parts }
    }

    /// The components.
    pub fn parts(&self) -> &[&'a dyn KValue] {
        &self.parts
    }
}

impl KValue for Convolution<'_> {
    fn kvalue(&self, ku: f64, kv: f64) -> Complex64 {
        let mut z = Complex64::new(1.0, 0.0);
        for p in &self.parts {
            z *= p.kvalue(ku, kv);
        }
        z
    }
    fn flux(&self) -> f64 {
        self.parts.iter().map(|p| p.flux()).product()
    }
    fn maxk(&self) -> f64 {
        self.parts
            .iter()
            .map(|p| p.maxk())
            .fold(f64::INFINITY, f64::min)
    }
    fn stepk(&self) -> f64 {
        let s: f64 = self.parts.iter().map(|p| p.stepk().powi(-2)).sum();
        if s > 0.0 { s.powf(-0.5) } else { f64::INFINITY }
    }
}
