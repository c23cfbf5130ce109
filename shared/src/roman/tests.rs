use super::optics::RomanOptics;
use super::pupil::PupilMask;
use super::zernike::{AberrationTable, J_MAX, Zernike, noll_nm};
use super::*;
use crate::profile::KValue;
use crate::render::Band;
use std::f64::consts::PI;

#[test]
fn noll_indices_match_the_standard_sequence() {
    // roman-galsim.md §5.2 (GalSim zernike.py).
    let want = [
        (0, 0),
        (1, 1),
        (1, -1),
        (2, 0),
        (2, -2),
        (2, 2),
        (3, -1),
        (3, 1),
        (3, -3),
        (3, 3),
        (4, 0),
        (4, 2),
        (4, -2),
        (4, 4),
        (4, -4),
    ];
    for (j, w) in want.iter().enumerate() {
        assert_eq!(noll_nm(j + 1), *w, "j = {}", j + 1);
    }
    // Z22 is the secondary spherical (6, 0).
    assert_eq!(noll_nm(22), (6, 0));
}

#[test]
fn zernikes_are_orthonormal_on_the_unit_disk() {
    // ∫ Z_i Z_j dA = π δ_ij: Gauss–Legendre in ρ (exact for polynomials of degree ≤ 2·40−1)
    // and the trapezoid rule in θ (exact for trigonometric degree < 64). Tolerance 1e-10.
    let (x, w) = crate::profile::special::gauss_legendre(40);
    let nth = 64;
    let z: Vec<Zernike> = (1..=J_MAX).map(Zernike::new).collect();
    let mut g = vec![[0.0; J_MAX]; J_MAX];
    for (xi, wi) in x.iter().zip(&w) {
        let rho = 0.5 * (xi + 1.0);
        for t in 0..nth {
            let th = 2.0 * PI * t as f64 / nth as f64;
            let vals: Vec<f64> = z.iter().map(|z| z.eval_polar(rho, th)).collect();
            let dw = 0.5 * wi * rho * 2.0 * PI / nth as f64;
            for (gi, vi) in g.iter_mut().zip(&vals) {
                for (gij, vj) in gi.iter_mut().zip(&vals) {
                    *gij += dw * vi * vj;
                }
            }
        }
    }
    for (i, gi) in g.iter().enumerate() {
        for (j, gij) in gi.iter().enumerate() {
            let want = if i == j { PI } else { 0.0 };
            assert!((gij - want).abs() < 1e-10, "Z{} Z{}: {gij}", i + 1, j + 1);
        }
    }
    // Orientation: Z5 ∝ sin 2θ, Z6 ∝ cos 2θ, Z8 (coma x) odd in u.
    assert!((Zernike::new(6).eval(1.0, 0.0) - 6f64.sqrt()).abs() < 1e-12);
    assert!(Zernike::new(5).eval(1.0, 0.0).abs() < 1e-12);
    let z8 = Zernike::new(8);
    assert!((z8.eval(0.5, 0.0) + z8.eval(-0.5, 0.0)).abs() < 1e-12 && z8.eval(0.5, 0.0) != 0.0);
}

#[test]
fn band_numbers_match_the_effective_area_table() {
    // roman-galsim.md §2 (computed from the same file, ±0.5 nm).
    let want = [
        (Band::Y106, 880.0, 1250.0, 1059.5),
        (Band::J129, 1075.0, 1525.0, 1293.6),
        (Band::H158, 1310.0, 1865.0, 1579.1),
        (Band::F184, 1600.0, 2100.0, 1841.8),
    ];
    for (b, lo, hi, eff) in want {
        let i = band_info(b);
        assert!((i.blue_limit - lo).abs() < 0.5, "{b:?} {i:?}");
        assert!((i.red_limit - hi).abs() < 0.5, "{b:?} {i:?}");
        assert!((i.effective_wavelength - eff).abs() < 0.5, "{b:?} {i:?}");
        // The effective wavelength used by the render module's photometry agrees.
        assert!((b.effective_wavelength_nm() - i.effective_wavelength).abs() < 0.5);
    }
}

#[test]
fn sampling_factors_are_the_papers() {
    // Paper Sec. 2.1: Q = 0.88, 1.08, 1.31 (two decimals) for J129, H158, F184.
    for (b, q) in [(Band::J129, 0.88), (Band::H158, 1.08), (Band::F184, 1.31)] {
        let got = sampling_factor(b);
        assert!((got - q).abs() < 0.006, "{b:?}: Q = {got}");
    }
    assert!(sampling_factor(Band::Y106) < sampling_factor(Band::J129));
}

#[test]
fn roman_pupils_parse_and_have_the_measured_geometry() {
    // roman-galsim.md §5.4: SCA2 short-wave clear area 3.455 m² at full resolution (binning
    // with "any sub-pixel open" adds a rim: allow 6 %); the F184 mask (cold stop) is smaller.
    let s = PupilMask::roman(2, Band::H158).unwrap();
    let l = PupilMask::roman(2, Band::F184).unwrap();
    assert_eq!(s.npix, 512);
    assert!((s.scale / 4.69e-3 - 1.0).abs() < 0.01, "{}", s.scale);
    assert!((s.area() / 3.455 - 1.0).abs() < 0.06, "{}", s.area());
    assert!(l.area() < s.area());
    // Centre obscured, a point at 0.8 m open.
    let c = s.npix / 2;
    assert!(!s.open[c * s.npix + c]);
    assert!(PupilMask::roman(0, Band::H158).is_err());
    assert!(PupilMask::parse_rle("npix 4\nscale_m 1\n0 5\n", "x").is_err());
}

#[test]
fn zernike_table_reads_galsims_file() {
    // SCA1 centre row (Roman_Cycle-9_..._01.txt): Z4 = −0.01499, Z7 = 0.02149, Z11 = 0.00525.
    let t = AberrationTable::load(1).unwrap();
    assert_eq!(t.coef[0][4], -0.01499);
    assert_eq!(t.coef[0][7], 0.02149);
    assert_eq!(t.coef[0][11], 0.00525);
    // Centre row in pixels: (0.06, 0.31) mm negated (SCA 1 % 3 ≠ 0) → (2038, 2013).
    assert!((t.pos[0][0] - 2038.0).abs() < 1e-9 && (t.pos[0][1] - 2013.0).abs() < 1e-9);
    // The bilinear value at the centre is within a few per cent of the centre row (GalSim's
    // comment); tilts and piston are zeroed.
    let a = t.at(2044.0, 2044.0).unwrap();
    assert!(a[..4].iter().all(|&v| v == 0.0));
    assert!((a[7] - 0.02149).abs() < 0.002, "{}", a[7]);
    assert!(AberrationTable::load(19).is_err());
}

fn airy_otf(q: f64) -> f64 {
    if q >= 1.0 {
        0.0
    } else {
        2.0 / PI * (q.acos() - q * (1.0 - q * q).sqrt())
    }
}

#[test]
fn clear_unaberrated_pupil_gives_the_airy_otf() {
    // A clear disk of D = 2 m on 0.01 m pixels (radius 100 px): the OTF is the disk's
    // autocorrelation (2/π)(acos q − q√(1−q²)), q = |s|/D. Pixelising the disk's edge costs
    // ~1/100 of the overlap near q → 1: tolerance 0.006 absolute.
    let mask = PupilMask::annulus(256, 0.01, 2.0, 0.0);
    let o = RomanOptics::from_pupil(&mask, &[0.0; J_MAX + 1], 1500.0, 2.0).unwrap();
    assert!((o.otf_at_lag(0, 0).re - 1.0).abs() < 1e-12);
    for (sx, sy) in [(10, 0), (0, 50), (30, 40), (-70, 20), (0, -150), (120, 90)] {
        let q = ((sx * sx + sy * sy) as f64).sqrt() * 0.01 / 2.0;
        let z = o.otf_at_lag(sx, sy);
        assert!(
            (z.re - airy_otf(q)).abs() < 6e-3,
            "({sx},{sy}): {z} vs {}",
            airy_otf(q)
        );
        assert!(z.im.abs() < 1e-6);
    }
    // k per lag: 2π·dx/λ in rad/arcsec; maxk ≈ 2πD/λ (cutoff).
    let dk = 2.0 * PI * 0.01 / 1.5e-6 / ARCSEC_PER_RAD;
    assert!((o.dk / dk - 1.0).abs() < 1e-12);
    let cut = 2.0 * PI * 2.0 / 1.5e-6 / ARCSEC_PER_RAD;
    assert!((o.maxk / cut - 1.0).abs() < 0.03, "{} vs {cut}", o.maxk);
    // Interpolation reproduces the grid and is smooth between lags.
    let z = o.otf(30.0 * o.dk, 40.0 * o.dk);
    assert!((z - o.otf_at_lag(30, 40)).norm() < 1e-7);
    let mid = o.otf(30.5 * o.dk, 0.0).re;
    assert!((mid - airy_otf(30.5 * 0.005)).abs() < 6e-3);
    // The Airy core: adaptive T of an unobscured Airy pattern is close to that of the
    // Gaussian fitting its core, σ ≈ 0.42 λ/D (per axis): T ≈ 2 (0.42 λ/D)², within 10 %.
    let ld = 1.5e-6 / 2.0 * ARCSEC_PER_RAD;
    let t_gauss = 2.0 * (0.42 * ld).powi(2);
    assert!(
        (o.admom_t / t_gauss - 1.0).abs() < 0.1,
        "{} vs {t_gauss}",
        o.admom_t
    );
    assert!(o.admom_e[0].abs() < 1e-3 && o.admom_e[1].abs() < 1e-3);
}

#[test]
fn aberrations_break_the_symmetry_the_right_way() {
    // With some defocus (alone, astigmatism's two line foci cancel in the second moments),
    // astigmatism Z6 (cos 2θ) elongates the PSF along a pixel axis (|e1| > 0, e2 ≈ 0) and Z5
    // (sin 2θ) along a diagonal (e2 ≠ 0, e1 ≈ 0). Tolerances: the other component < 1e-3.
    let mask = PupilMask::annulus(256, 0.01, 2.0, 0.3);
    let mut a = [0.0; J_MAX + 1];
    a[4] = 0.1;
    a[6] = 0.08;
    let o6 = RomanOptics::from_pupil(&mask, &a, 1293.0, 2.0).unwrap();
    a[6] = 0.0;
    a[5] = 0.08;
    let o5 = RomanOptics::from_pupil(&mask, &a, 1293.0, 2.0).unwrap();
    assert!(
        o6.admom_e[0].abs() > 0.02 && o6.admom_e[1].abs() < 1e-3,
        "{:?}",
        o6.admom_e
    );
    assert!(
        o5.admom_e[1].abs() > 0.02 && o5.admom_e[0].abs() < 1e-3,
        "{:?}",
        o5.admom_e
    );
    // Hermitian OTF (real PSF).
    let z = o5.otf(3.3, -1.7);
    assert!((z - o5.otf(-3.3, 1.7).conj()).norm() < 1e-6);
}

#[test]
fn cache_builds_once_and_rotation_keeps_flux() {
    let a = RomanPsf::centre(Band::H158, 1).unwrap();
    let b = RomanPsf::centre(Band::H158, 1).unwrap();
    assert!(std::ptr::eq(a.optics(), b.optics()));
    assert!((a.kvalue(0.0, 0.0).re - 1.0).abs() < 1e-6);
    let r = a.rotated(0.5);
    // Rotating by θ turns the k-values: p̃_rot(R k) = p̃(k).
    let (s, c) = 0.5f64.sin_cos();
    let (ku, kv) = (7.0, -3.0);
    let z = r.kvalue(c * ku - s * kv, s * ku + c * kv);
    assert!((z - a.kvalue(ku, kv)).norm() < 1e-9);
    // Optical PSF size: H158 adaptive σ ≈ 0.38 λ/D = 0.052″ (the obscured Airy core is
    // narrower than the clear one's 0.42 λ/D).
    let s2 = a.sigma2().sqrt();
    assert!((0.045..0.06).contains(&s2), "{s2}");
    assert!(RomanPsf::centre(Band::H158, 0).is_err());
}

#[test]
fn quintic_transform_known_values() {
    // Q̂(0) = 1; Q̂(1/2) = (2/π)⁶ (55 − 19π²/4) = 0.540510; Q̂(1) = 0 (sinc zero); to 1e-12.
    assert!((quintic_ft(0.0) - 1.0).abs() < 1e-12);
    let s: f64 = 2.0 / PI;
    let want = s.powi(6) * (55.0 - 19.0 * PI * PI / 4.0);
    assert!((quintic_ft(0.5) - want).abs() < 1e-12 && (want - 0.540510).abs() < 1e-6);
    assert!(quintic_ft(1.0).abs() < 1e-12);
    assert_eq!(quintic_ft(-0.3), quintic_ft(0.3));
    // The default (GalSim-equivalent) PSF is the exact OTF times Q̂(u)Q̂(v), u = k Δθ/2π.
    let p = RomanPsf::centre(Band::H158, 1).unwrap();
    let e = p.exact();
    let (ku, kv) = (20.0, -11.0);
    let s = p.optics().image_scale / (2.0 * PI);
    let want = e.kvalue(ku, kv) * quintic_ft(ku * s) * quintic_ft(kv * s);
    assert!((p.kvalue(ku, kv) - want).norm() < 1e-7);
}
