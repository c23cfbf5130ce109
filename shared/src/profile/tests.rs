//! Known-answer tests of the profiles: normalisation, half-light radii, real/Fourier
//! consistency, transformations.

use super::special::{bessel_j0, gauss_legendre};
use super::*;
use std::f64::consts::PI;

/// ∫₀^R 2π r I(r) dr with the substitution r = t⁴ (handles the Sérsic cusp), 8-point GL panels.
fn enclosed(p: &Profile, rmax: f64) -> f64 {
    let (x, w) = gauss_legendre(8);
    let tmax = rmax.powf(0.25);
    let np = 400;
    let h = tmax / np as f64;
    let mut s = 0.0;
    for i in 0..np {
        let mid = (i as f64 + 0.5) * h;
        for (xi, wi) in x.iter().zip(&w) {
            let t = mid + 0.5 * h * xi;
            let r = t.powi(4);
            s += 0.5 * h * wi * 2.0 * PI * r * p.xvalue(r, 0.0).unwrap() * 4.0 * t.powi(3);
        }
    }
    s
}

/// (1/2π) ∫₀^K f̃(k) w(k) J0(kr) k dk with GL panels of at most π/r in k.
fn inverse_hankel(p: &Profile, r: f64, kmax: f64, weight: impl Fn(f64) -> f64) -> f64 {
    let (x, w) = gauss_legendre(8);
    let dk = if r > 0.0 { (PI / r).min(0.5) } else { 0.5 };
    let np = (kmax / dk).ceil() as usize;
    let h = kmax / np as f64;
    let mut s = 0.0;
    for i in 0..np {
        let mid = (i as f64 + 0.5) * h;
        for (xi, wi) in x.iter().zip(&w) {
            let k = mid + 0.5 * h * xi;
            s += 0.5 * h * wi * p.kvalue(k, 0.0).re * weight(k) * bessel_j0(k * r) * k;
        }
    }
    s / (2.0 * PI)
}

#[test]
fn flux_at_k_zero_and_half_light_radii() {
    let profiles = [
        Profile::gaussian_hlr(0.8, 3.0),
        Profile::exponential_hlr(0.8, 3.0),
        Profile::devaucouleurs_hlr(0.8, 3.0),
        Profile::moffat_fwhm(3.5, 0.8, 3.0),
        Profile::moffat_fwhm(2.5, 0.8, 3.0),
        Profile::moffat_fwhm_truncated(3.0, 0.8, 1.5, 3.0),
    ];
    for p in &profiles {
        assert!((p.kvalue(0.0, 0.0).re - 3.0).abs() < 1e-12, "{p:?}");
        assert_eq!(p.flux(), 3.0);
        let hlr = p.half_light_radius().unwrap();
        let half = enclosed(p, hlr) / 3.0;
        assert!((half - 0.5).abs() < 1e-4, "{p:?}: encloses {half}");
        // Total flux by the same quadrature (de Vaucouleurs needs ~1e4 hlr for 1e-6).
        let far = if matches!(p, Profile::Sersic { .. }) {
            1e4
        } else {
            3e3
        };
        let total = enclosed(p, far * hlr) / 3.0;
        assert!((total - 1.0).abs() < 2e-4, "{p:?}: total {total}");
    }
    // Moffat FWHM: I(fwhm/2) = I(0)/2.
    let m = Profile::moffat_fwhm(3.5, 0.8, 1.0);
    assert!((m.xvalue(0.4, 0.0).unwrap() / m.xvalue(0.0, 0.0).unwrap() - 0.5).abs() < 1e-14);
    let g = Profile::gaussian_fwhm(0.8, 1.0);
    assert!((g.xvalue(0.0, 0.4).unwrap() / g.xvalue(0.0, 0.0).unwrap() - 0.5).abs() < 1e-14);
}

#[test]
fn xvalue_is_the_inverse_transform() {
    // Exponential (unit r0): f̃ ∝ k^{-3} at large k, so K = 4000 leaves < 1e-6 of the peak.
    let e = Profile::Exponential {
        scale_radius: 1.0,
        flux: 1.0,
    };
    let peak = e.xvalue(0.0, 0.0).unwrap();
    for &r in &[0.3, 1.0, 2.5] {
        let inv = inverse_hankel(&e, r, 4000.0, |_| 1.0);
        let x = e.xvalue(r, 0.0).unwrap();
        assert!((inv - x).abs() < 1e-5 * peak, "exp r={r}: {inv} vs {x}");
    }
    // Truncated Moffat: the hard edge rings in k; the table ends where the ringing envelope is
    // 1e-6 (100/r0 at most), which limits the inverse transform to ~1e-4 of the peak.
    let t = Profile::MoffatTruncated {
        beta: 3.0,
        scale_radius: 1.0,
        trunc: 3.0,
        flux: 1.0,
    };
    let peak = t.xvalue(0.0, 0.0).unwrap();
    for &r in &[0.0, 0.7, 1.5, 2.5] {
        let inv = inverse_hankel(&t, r, 100.0, |_| 1.0);
        let x = t.xvalue(r, 0.0).unwrap();
        assert!(
            (inv - x).abs() < 1e-4 * peak,
            "truncated moffat r={r}: {inv} vs {x}"
        );
    }
    // Moffat β = 3.5 (tabulated K_ν transform); the spectrum falls exponentially.
    let m = Profile::Moffat {
        beta: 3.5,
        scale_radius: 1.0,
        flux: 1.0,
    };
    let peak = m.xvalue(0.0, 0.0).unwrap();
    for &r in &[0.0, 0.5, 1.0, 3.0] {
        let inv = inverse_hankel(&m, r, 80.0, |_| 1.0);
        let x = m.xvalue(r, 0.0).unwrap();
        assert!((inv - x).abs() < 1e-8 * peak, "moffat r={r}: {inv} vs {x}");
    }
}

#[test]
fn devaucouleurs_transform_matches_real_space_convolution() {
    // The cusp makes the bare inverse transform converge too slowly; compare instead the
    // profile smoothed by a Gaussian of σ = s, computed in k space (tabulated f̃ × e^{−k²s²/2})
    // and in real space (radial GL in t = r'^{1/4} × trapezoid in angle).
    let p = Profile::devaucouleurs_hlr(1.0, 1.0);
    let s = 0.3;
    let (x, w) = gauss_legendre(8);
    let real = |r: f64| -> f64 {
        let tmax = (r + 12.0 * s).powf(0.25);
        let np = 300;
        let h = tmax / np as f64;
        let nth = 512;
        let mut tot = 0.0;
        for i in 0..np {
            let mid = (i as f64 + 0.5) * h;
            for (xi, wi) in x.iter().zip(&w) {
                let t = mid + 0.5 * h * xi;
                let rp = t.powi(4);
                let mut ang = 0.0;
                for j in 0..nth {
                    let th = 2.0 * PI * j as f64 / nth as f64;
                    ang += (-(r * r + rp * rp - 2.0 * r * rp * th.cos()) / (2.0 * s * s)).exp();
                }
                ang *= 2.0 * PI / nth as f64 / (2.0 * PI * s * s);
                tot += 0.5 * h * wi * p.xvalue(rp, 0.0).unwrap() * rp * ang * 4.0 * t.powi(3);
            }
        }
        tot
    };
    let g0 = real(0.0);
    for &r in &[0.0, 0.4, 1.0, 2.0] {
        let k = inverse_hankel(&p, r, 14.0 / s, |k| (-0.5 * k * k * s * s).exp());
        let x = real(r);
        assert!(
            (k - x).abs() < 1e-5 * g0,
            "r={r}: k-space {k} real {x} (g0 {g0})"
        );
    }
}

#[test]
fn maxk_stepk_follow_galsim() {
    let g = Profile::gaussian_sigma(2.0, 1.0);
    assert!((g.maxk() * 2.0 - 3.716_922).abs() < 1e-5);
    // π / (5 hlr) since 5 hlr/σ = 5.887 > 3.255.
    assert!((g.stepk() - PI / (5.0 * 2.0 * 1.177_410_022_515_474_7)).abs() < 1e-12);
    let e = Profile::Exponential {
        scale_radius: 1.0,
        flux: 1.0,
    };
    assert!((e.maxk() - 10.0).abs() < 1e-9);
    assert!((e.stepk() - PI / (5.0 * EXP_HLR_PER_R0)).abs() < 1e-12);
    // The Sérsic maxk is where the tabulated f̃ falls to 1e-3.
    let d = Profile::devaucouleurs_hlr(1.0, 1.0);
    assert!((d.kvalue(d.maxk(), 0.0).re - 1e-3).abs() < 1e-9);
    // Transformations: maxk / minor, stepk / major singular value; a shift lowers stepk.
    let t = Profile::gaussian_sigma(1.0, 1.0).shear(0.3, 0.0);
    let s = crate::shape::shear_matrix(0.3, 0.0);
    assert!((t.maxk() - 3.716_922 / s[1][1]).abs() < 1e-5);
    assert!((t.stepk() - Profile::gaussian_sigma(1.0, 1.0).stepk() / s[0][0]).abs() < 1e-12);
    let sh = Profile::gaussian_sigma(1.0, 1.0).shift(0.5, -2.0);
    assert!(
        (PI / sh.stepk() - (PI / Profile::gaussian_sigma(1.0, 1.0).stepk() + 2.0)).abs() < 1e-12
    );
    let conv = Convolution::new(vec![&g, &e]);
    assert!((conv.stepk() - (g.stepk().powi(-2) + e.stepk().powi(-2)).powf(-0.5)).abs() < 1e-12);
    assert_eq!(conv.maxk(), g.maxk().min(e.maxk()));
}

#[test]
fn transformations_compose_like_galsim() {
    let base = Profile::exponential_hlr(0.5, 2.0);
    // Dilation keeps the flux and scales the hlr.
    let d = base.clone().dilate(1.7);
    assert!((d.flux() - 2.0).abs() < 1e-15);
    assert!((d.half_light_radius().unwrap() - 0.85).abs() < 1e-12);
    assert!((d.kvalue(0.9, 0.4).re - base.kvalue(1.7 * 0.9, 1.7 * 0.4).re).abs() < 1e-15);
    assert!(
        (d.xvalue(0.3, 0.2).unwrap() - base.xvalue(0.3 / 1.7, 0.2 / 1.7).unwrap() / 1.7f64.powi(2))
            .abs()
            < 1e-12
    );
    // A sheared Gaussian is the anisotropic Gaussian of covariance σ² S Sᵀ.
    let sigma = 0.4;
    let j = [[1.1, 0.3], [-0.2, 0.8]];
    let t = Profile::gaussian_sigma(sigma, 5.0).transform(j);
    let c = [
        [
            sigma * sigma * (j[0][0] * j[0][0] + j[0][1] * j[0][1]),
            sigma * sigma * (j[0][0] * j[1][0] + j[0][1] * j[1][1]),
        ],
        [0.0, sigma * sigma * (j[1][0] * j[1][0] + j[1][1] * j[1][1])],
    ];
    let det = c[0][0] * c[1][1] - c[0][1] * c[0][1];
    for &(u, v) in &[(0.0, 0.0), (0.3, -0.1), (-0.5, 0.7)] {
        let q = (c[1][1] * u * u - 2.0 * c[0][1] * u * v + c[0][0] * v * v) / det;
        let want = 5.0 / (2.0 * PI * det.sqrt()) * (-0.5 * q).exp();
        assert!((t.xvalue(u, v).unwrap() - want).abs() < 1e-12 * want.max(1.0));
        // k-space: F exp(−kᵀ C k / 2).
        let (ku, kv) = (3.0 * u, 2.0 * v + 1.0);
        let kq = c[0][0] * ku * ku + 2.0 * c[0][1] * ku * kv + c[1][1] * kv * kv;
        assert!((t.kvalue(ku, kv).re - 5.0 * (-0.5 * kq).exp()).abs() < 1e-12);
    }
    // Shear then shift: the shift is not sheared; shift then shear: it is.
    let a = Profile::gaussian_sigma(0.3, 1.0)
        .shear(0.2, 0.1)
        .shift(1.0, 0.0);
    let b = Profile::gaussian_sigma(0.3, 1.0)
        .shift(1.0, 0.0)
        .shear(0.2, 0.1);
    let s = crate::shape::shear_matrix(0.2, 0.1);
    let Profile::Transformed { offset: oa, .. } = &a else {
        panic!()
    };
    let Profile::Transformed { offset: ob, .. } = &b else {
        panic!()
    };
    assert_eq!(*oa, [1.0, 0.0]);
    assert!((ob[0] - s[0][0]).abs() < 1e-15 && (ob[1] - s[1][0]).abs() < 1e-15);
    // A shift is a phase.
    let k = a.kvalue(2.0, 1.0);
    let k0 = Profile::gaussian_sigma(0.3, 1.0)
        .shear(0.2, 0.1)
        .kvalue(2.0, 1.0);
    assert!((k - k0 * Complex64::new((-2.0f64).cos(), (-2.0f64).sin())).norm() < 1e-15);
    // with_flux on sums and transformed profiles.
    let sum = Profile::sum(vec![
        base.clone(),
        Profile::gaussian_sigma(0.2, 1.0).shear(0.1, 0.0),
    ])
    .rotate(0.3);
    assert!((sum.flux() - 3.0).abs() < 1e-15);
    let f = sum.with_flux(12.0);
    assert!((f.flux() - 12.0).abs() < 1e-12 && (f.kvalue(0.0, 0.0).re - 12.0).abs() < 1e-12);
    // Rotation by θ then −θ is the identity.
    let r = base.clone().rotate(0.7).rotate(-0.7);
    assert!((r.xvalue(0.2, 0.1).unwrap() - base.xvalue(0.2, 0.1).unwrap()).abs() < 1e-13);
}

#[test]
fn pixel_and_knots_transforms() {
    let p = Profile::pixel(0.11);
    assert_eq!(p.flux(), 1.0);
    // Box of side w: sinc(k w / 2π) per axis; first zero at k = 2π/w.
    assert!(p.kvalue(2.0 * PI / 0.11, 0.0).re.abs() < 1e-15);
    let k: f64 = 10.0;
    assert!((p.kvalue(k, k).re - ((k * 0.055).sin() / (k * 0.055)).powi(2)).abs() < 1e-15);
    assert_eq!(p.xvalue(0.05, -0.05), Some(1.0 / 0.0121));
    assert_eq!(p.xvalue(0.06, 0.0), Some(0.0));
    let mut rng = crate::rng::SfRng::from_seed(3);
    let kn = Profile::knots(100, 0.5, 10.0, &mut rng);
    assert!((kn.kvalue(0.0, 0.0).re - 10.0).abs() < 1e-12);
    assert!(kn.xvalue(0.0, 0.0).is_none());
    let Profile::Knots { positions, .. } = &kn else {
        panic!()
    };
    // Points are N(0, σ²) per axis with σ = hlr/1.1774: the sample variance of 200 draws
    // is within 5 sd (sd ≈ σ² sqrt(2/200) = 10%).
    let var = positions
        .iter()
        .map(|p| p[0] * p[0] + p[1] * p[1])
        .sum::<f64>()
        / 200.0;
    let s2 = (0.5f64 / crate::shape::HLR_PER_SIGMA).powi(2);
    assert!((var / s2 - 1.0).abs() < 0.5, "{var} {s2}");
    // Serde round trip keeps the profile (serde_json may change the last bit of a float).
    let sum = Profile::sum(vec![
        kn.clone(),
        Profile::devaucouleurs_hlr(0.3, 1.0)
            .shear(0.1, 0.2)
            .shift(0.1, 0.0),
    ]);
    let js = serde_json::to_string(&sum).unwrap();
    let back: Profile = serde_json::from_str(&js).unwrap();
    assert_eq!(std::mem::discriminant(&back), std::mem::discriminant(&sum));
    for &(ku, kv) in &[(0.0, 0.0), (1.0, 2.0), (-3.0, 0.5)] {
        assert!((back.kvalue(ku, kv) - sum.kvalue(ku, kv)).norm() < 1e-12);
    }
}

#[test]
fn validation_and_point_sources() {
    assert!(
        Profile::gaussian_sigma(0.3, 1.0)
            .shear(0.1, 0.0)
            .validate()
            .is_ok()
    );
    assert!(Profile::gaussian_sigma(-0.3, 1.0).validate().is_err());
    assert!(Profile::sersic_hlr(9.0, 1.0, 1.0).validate().is_err());
    assert!(Profile::moffat_fwhm(0.9, 1.0, 1.0).validate().is_err());
    assert!(
        Profile::sum(vec![Profile::exponential_hlr(f64::NAN, 1.0)])
            .validate()
            .is_err()
    );
    assert!(
        Profile::gaussian_sigma(0.3, 1.0)
            .dilate(0.0)
            .validate()
            .is_err()
    );
    assert!(
        Profile::gaussian_sigma(0.3, 1.0)
            .try_shear(0.8, 0.7)
            .is_err()
    );
    assert!(
        Profile::gaussian_sigma(0.3, 1.0)
            .try_shear(0.3, 0.2)
            .is_ok()
    );
    // A shifted point source convolved with a PSF is the shifted PSF.
    let p = Profile::point_source(2.0).shift(0.3, -0.1);
    let g = Profile::gaussian_sigma(0.2, 1.0);
    let c = Convolution::new(vec![&p, &g]);
    let want = Profile::gaussian_sigma(0.2, 2.0).shift(0.3, -0.1);
    for &(ku, kv) in &[(0.0, 0.0), (3.0, -1.0), (7.5, 2.0)] {
        assert!((c.kvalue(ku, kv) - want.kvalue(ku, kv)).norm() < 1e-14);
    }
}
