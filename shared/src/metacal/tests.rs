//! Known-answer tests of the metacal operator (analytic Gaussians), noise symmetrisation,
//! masks and bad input. Target-recipe tests are in `tests_target.rs`.

use super::*;
use crate::jacobian::Jacobian;

/// Point-sampled 2-D Gaussian (density × pixel area) with world covariance
/// `[[cuu, cuv], [cuv, cvv]]` (arcsec²), centred at pixel `(r0, c0)`.
pub(crate) fn gauss_cov_image(
    nr: usize,
    nc: usize,
    jac: &Jacobian,
    cov: [f64; 3],
    flux: f64,
    r0: f64,
    c0: f64,
) -> Image {
    let [cuu, cuv, cvv] = cov;
    let det = cuu * cvv - cuv * cuv;
    let (iuu, iuv, ivv) = (cvv / det, -cuv / det, cuu / det);
    let j = jac.with_center(r0, c0);
    let norm = flux * j.area() / (2.0 * std::f64::consts::PI * det.sqrt());
    Image::from_fn(nr, nc, |r, c| {
        let (v, u) = j.vu(r as f64, c as f64);
        norm * (-0.5 * (iuu * u * u + 2.0 * iuv * u * v + ivv * v * v)).exp()
    })
}

/// Shear a world covariance by the reduced-shear matrix S: C' = S C Sᵀ.
pub(crate) fn shear_cov(cov: [f64; 3], g1: f64, g2: f64) -> [f64; 3] {
    let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
    let s = [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]];
    let c = [[cov[0], cov[1]], [cov[1], cov[2]]];
    let mut o = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                for l in 0..2 {
                    o[i][j] += s[i][k] * c[k][l] * s[j][l];
                }
            }
        }
    }
    [o[0][0], o[0][1], o[1][1]]
}

pub(crate) struct Setup {
    pub obs: Observation,
    pub gal_cov: [f64; 3],
    pub flux: f64,
}

/// Gaussian galaxy (σ_g, ellipticity via covariance) ⊗ round Gaussian PSF (σ_p), both
/// point-sampled, noiseless, on an n×n stamp of `scale` arcsec pixels; the galaxy is centred at
/// the stamp centre plus `(dr, dc)` pixels.
pub(crate) fn setup(n: usize, scale: f64, sigma_g: f64, sigma_p: f64, gal_g: (f64, f64), off: (f64, f64)) -> Setup {
    let jac = Jacobian::from_scale((n as f64 - 1.0) / 2.0, (n as f64 - 1.0) / 2.0, scale);
    let gal_cov = shear_cov([sigma_g * sigma_g, 0.0, sigma_g * sigma_g], gal_g.0, gal_g.1);
    let sp2 = sigma_p * sigma_p;
    let obs_cov = [gal_cov[0] + sp2, gal_cov[1], gal_cov[2] + sp2];
    let flux = 1000.0;
    let c = (n as f64 - 1.0) / 2.0;
    let image = gauss_cov_image(n, n, &jac, obs_cov, flux, c + off.0, c + off.1);
    let np = n;
    let pjac = Jacobian::from_scale((np as f64 - 1.0) / 2.0, (np as f64 - 1.0) / 2.0, scale);
    let pc = (np as f64 - 1.0) / 2.0;
    let psf_img = gauss_cov_image(np, np, &pjac, [sp2, 0.0, sp2], 1.0, pc, pc);
    let psf = PsfObs::new(psf_img, 1e6, pjac);
    Setup { obs: Observation::simple(image, 1e4, jac, psf), gal_cov, flux }
}

fn max_abs_diff(a: &Image, b: &Image) -> f64 {
    a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn nofix() -> MetacalConfig {
    MetacalConfig { fixnoise: false, ..Default::default() }
}

/// Main accuracy test: noiseless Gaussian galaxy ⊗ Gaussian PSF. The metacal noshear image must
/// equal the analytic galaxy ⊗ dilated target (point-sampled), and every sheared type the
/// analytic sheared galaxy (covariance sheared about the stamp centre, including the centroid
/// shift of an off-centre object) ⊗ target, to 1e-5 of the peak.
#[test]
fn gaussian_known_answer_all_types() {
    let s = setup(48, 0.2, 0.297, 0.382, (0.1, -0.05), (0.3, -0.6));
    let mut rng = SfRng::from_seed(1);
    let res = metacal(&s.obs, &nofix(), &mut rng).unwrap();
    let sig = res.target_sigma;
    let n = 48;
    let c = (n as f64 - 1.0) / 2.0;
    for t in MetacalType::ALL {
        let (g1, g2) = t.shear(0.01);
        let gc = shear_cov(s.gal_cov, g1, g2);
        let cov = [gc[0] + sig * sig, gc[1], gc[2] + sig * sig];
        // The centroid offset (u, v) moves to S·(u, v).
        let (du, dv) = (-0.6 * 0.2, 0.3 * 0.2);
        let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
        let (su, sv) = (f * ((1.0 + g1) * du + g2 * dv), f * (g2 * du + (1.0 - g1) * dv));
        let expect = gauss_cov_image(n, n, &s.obs.jacobian, cov, s.flux, c + sv / 0.2, c + su / 0.2);
        let got = &res.obs[t as usize].image;
        let peak = expect.max();
        let err = max_abs_diff(got, &expect) / peak;
        assert!(err < 1e-5, "{}: max |Δ| = {err:.3e} of the peak", t.name());
    }
}
