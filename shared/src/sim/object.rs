//! Deterministic objects: everything about object `index` of `region` that a renderer needs,
//! drawn from `SfRng::for_key(seed, Purpose::Object, &[region, index])`, so the four shear
//! realisations (and any retry or re-inspection) see the same galaxy.

use super::regions::position_in_pixel;
use super::stamp::stamp_size_of;
use super::{EllipticityDist, MagnitudeDist, SimSpec};
use crate::job::realisation_shear;
use crate::rng::{Purpose, SfRng};
use crate::row::Truth;

/// The truth of one simulated object, shared by the four realisations.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectTruth {
    /// Region (HEALPix nside 512 nested pixel).
    pub region: u64,
    /// Object index within the region.
    pub index: u32,
    /// Sky position, degrees (inside the region; a ring twin sits at its parent's position).
    pub lon_deg: f64,
    /// Sky position, degrees.
    pub lat_deg: f64,
    /// AB magnitude in the spec's band.
    pub mag: f64,
    /// Total flux in electrons over the exposure.
    pub flux: f64,
    /// Half-light radius of the galaxy model in arcsec (the disk's for bulge + disk + knots).
    pub hlr: f64,
    /// Intrinsic reduced-shear ellipticity (g1, g2), before the applied shear.
    pub g: [f64; 2],
    /// Sub-pixel offset (row, col) of the object centre from the stamp's true centre
    /// `((n−1)/2, (n−1)/2)`, pixels.
    pub offset: [f64; 2],
    /// Stamp side in pixels (square), the same in all four realisations.
    pub stamp: usize,
    /// Whether this is the 90°-rotated ring twin of object `index − 1`.
    pub ring_twin: bool,
    /// Rotation (radians, counter-clockwise in (u, v)) applied to the intrinsic galaxy before
    /// any shear: 0, or π/2 for a ring twin (g → −g, knot positions rotated by 90°).
    pub rotation: f64,
    /// Index keying the knots stream `Purpose::Knots` (the parent's index for a ring twin, so
    /// the twin has the same knots, rotated).
    pub knots_index: u32,
}

impl ObjectTruth {
    /// The pixel-noise stream of this object: `SfRng::for_key(seed, Purpose::PixelNoise,
    /// &[region, index])`, the same in all four realisations (a ring twin has its own).
    pub fn noise_rng(&self, seed: u64) -> SfRng {
        SfRng::for_key(seed, Purpose::PixelNoise, &[self.region, self.index as u64])
    }

    /// The stream of the stamp's noise image (`SimSpec::noise_image`):
    /// `SfRng::for_key(seed, Purpose::PixelNoise, &[region, index, 1])`, independent of the
    /// pixel noise and the same in all four realisations.
    pub fn noise_image_rng(&self, seed: u64) -> SfRng {
        SfRng::for_key(
            seed,
            Purpose::PixelNoise,
            &[self.region, self.index as u64, 1],
        )
    }

    /// The knot-position stream: `SfRng::for_key(seed, Purpose::Knots, &[region, knots_index])`.
    pub fn knots_rng(&self, seed: u64) -> SfRng {
        SfRng::for_key(
            seed,
            Purpose::Knots,
            &[self.region, self.knots_index as u64],
        )
    }

    /// The row's truth record.
    pub fn to_truth(&self) -> Truth {
        Truth {
            mag: self.mag,
            hlr: self.hlr,
            g: self.g,
            offset: self.offset,
            flux: self.flux,
        }
    }
}

/// A magnitude from the distribution (one uniform).
///
/// `PowerLaw`: number counts `dN/dm ∝ 10^{slope·m}` on [min, max), by inversion:
/// `m = min + log10(1 + u (10^{slope (max−min)} − 1)) / slope` (uniform when slope = 0).
pub fn draw_magnitude(dist: &MagnitudeDist, rng: &mut SfRng) -> f64 {
    let u = rng.uniform();
    match *dist {
        MagnitudeDist::Fixed { mag } => mag,
        MagnitudeDist::PowerLaw { min, max, slope } => {
            if slope == 0.0 {
                min + u * (max - min)
            } else {
                min + (1.0 + u * (10f64.powf(slope * (max - min)) - 1.0)).log10() / slope
            }
        }
    }
}

/// An intrinsic ellipticity: (g1, g2) each Normal(0, σ), redrawn while |g| ≥ max_g (a
/// truncated, not clipped, 2-d Gaussian; the per-component σ after truncation is slightly
/// smaller, see [`EllipticityDist::truncated_sigma`]). After 1000 rejections (|g| ≥ max_g is
/// essentially impossible unless σ ≫ max_g) it returns (0, 0).
pub fn draw_ellipticity(dist: &EllipticityDist, rng: &mut SfRng) -> [f64; 2] {
    if dist.sigma == 0.0 {
        return [0.0, 0.0];
    }
    for _ in 0..1000 {
        let g = [dist.sigma * rng.normal(), dist.sigma * rng.normal()];
        if g[0] * g[0] + g[1] * g[1] < dist.max_g * dist.max_g {
            return g;
        }
    }
    [0.0, 0.0]
}

/// The truth of object `index` of `region`, deterministic in (seed, region, index) and the
/// spec, identical for the four realisations.
///
/// Draw order from `SfRng::for_key(seed, Purpose::Object, &[region, index])`: position in the
/// pixel (2 uniforms), magnitude (1), offset row then col (2, uniform in ±max_offset px), then
/// the ellipticity (2 normals per try). With `spec.ring`, an odd index 2k+1 is the ring twin of
/// 2k: the same draws (the stream of 2k), rotated by 90° (g → −g), with the same offset and
/// position but its own pixel noise ([`ObjectTruth::noise_rng`]).
///
/// The stamp is [`super::stamp::stamp_size`] over the four applied shears. If the rule fails (only for the
/// not-yet-implemented Roman PSF or a total |g| ≥ 1, both excluded by [`SimSpec::validate`]) the
/// stamp falls back to `spec.stamp_max`.
pub fn object_truth(spec: &SimSpec, seed: u64, region: u64, index: u32) -> ObjectTruth {
    let twin = spec.ring && index % 2 == 1;
    let parent = if twin { index - 1 } else { index };
    let mut rng = SfRng::for_key(seed, Purpose::Object, &[region, parent as u64]);
    let (lon_deg, lat_deg) = position_in_pixel(&mut rng, region);
    let mag = draw_magnitude(&spec.magnitudes, &mut rng);
    let m = spec.max_offset;
    let offset = [rng.uniform_range(-m, m), rng.uniform_range(-m, m)];
    let mut g = draw_ellipticity(&spec.ellipticity, &mut rng);
    if twin {
        g = [-g[0], -g[1]];
    }
    let applied: [(f64, f64); 4] = std::array::from_fn(|r| realisation_shear(r as u8, spec.shear));
    // A size per object from its own stream (the object stream's draws above are unchanged).
    let hlr = match &spec.size {
        None => spec.galaxy.hlr(),
        Some(d) => {
            let mut r = SfRng::for_key(seed, Purpose::Object, &[region, parent as u64, 1]);
            (d.median_hlr.ln() + d.sigma_ln * r.normal())
                .exp()
                .clamp(d.min_hlr, d.max_hlr)
        }
    };
    let galaxy = match &spec.size {
        None => spec.galaxy,
        Some(_) => spec.galaxy.scaled(hlr / spec.galaxy.hlr()),
    };
    let stamp = stamp_size_of(spec, &galaxy, g, offset, &applied).unwrap_or(spec.stamp_max);
    ObjectTruth {
        region,
        index,
        lon_deg,
        lat_deg,
        mag,
        flux: spec.flux_of(mag),
        hlr,
        g,
        offset,
        stamp,
        ring_twin: twin,
        rotation: if twin {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        },
        knots_index: parent,
    }
}
