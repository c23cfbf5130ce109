//! Parity of the size parameters and the target derivation with GalSim 2.8.5: every number
//! is compared with the `diagnostics` GalSim printed for the metacal reference cases
//! (`shared/tests/data/galsim/metacal_*.json`, written by `scripts/galsim_reference.py`; see
//! that directory's README). The image-level comparison is `shared/tests/galsim_reference.rs`.

use super::interp_sizes::{
    galsim_pad_size, interpolated_maxk_pixel, interpolated_stepk, numpy_sum, size_containing_flux,
};
use super::kgrid::{padded_dft, singular_values};
use super::operator::{build_psf, jt};
use super::target::{AZ_SMALLER_KVAL, GAUSS_SMALLER_KVAL};
use super::*;
use crate::jacobian::Jacobian;
use serde_json::Value;

const CASES: [&str; 4] = [
    "metacal_gauss_oracle_0p263",
    "metacal_basic_0p11",
    "metacal_exp_moffat_0p263",
    "metacal_exp_moffat_jac",
];

fn load(case: &str) -> Value {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/galsim")
        .join(format!("{case}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).expect("reference file")).expect("json")
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k}"))
}

fn jac(v: &Value) -> Jacobian {
    Jacobian::new(
        num(v, "row0"),
        num(v, "col0"),
        num(v, "dvdrow"),
        num(v, "dvdcol"),
        num(v, "dudrow"),
        num(v, "dudcol"),
    )
}

/// (pixels, nrow, ncol, Jacobian) of the PSF stamp or of the galaxy stamp.
fn stamp(d: &Value, psf: bool) -> (Vec<f64>, usize, usize, Jacobian) {
    let (k, r, c, j) = if psf {
        ("psf_image", "psf_nrow", "psf_ncol", "psf_jacobian")
    } else {
        ("image", "nrow", "ncol", "jacobian")
    };
    let px: Vec<f64> = d[k]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    (px, num(d, r) as usize, num(d, c) as usize, jac(&d[j]))
}

/// GalSim's values are stored to 10 significant digits.
const TOL_STORED: f64 = 2e-9;

fn rel(a: f64, b: f64) -> f64 {
    (a / b - 1.0).abs()
}

/// stepk and maxk of both InterpolatedImages (PSF and galaxy) equal GalSim's to the 10 digits
/// stored, for 38-, 48- and 64-pixel stamps, with pixel-scale and general
/// Jacobians.
#[test]
fn stepk_maxk_match_galsim() {
    for case in CASES {
        let d = load(case);
        let diag = &d["gauss"]["diagnostics"];
        for (psf, what) in [(true, "psf_int"), (false, "gal_int")] {
            let (px, nr, nc, j) = stamp(&d, psf);
            let (smaj, smin) = singular_values(jt(&j));
            let stepk = interpolated_stepk(&px, nr, nc, smin);
            let n = galsim_pad_size(nr, nc);
            let z: Vec<_> = px.iter().map(|&v| C64::new(v, 0.0)).collect();
            let dft = padded_dft(&z, nr, nc, n, false);
            let maxk = interpolated_maxk_pixel(&dft, n, numpy_sum(&px)) / smaj;
            let (ws, wm) = (
                num(diag, &format!("{what}_stepk")),
                num(diag, &format!("{what}_maxk")),
            );
            println!("{case} {what}: stepk {stepk} vs {ws}, maxk {maxk} vs {wm}");
            assert!(rel(stepk, ws) < TOL_STORED, "{case} {what} stepk");
            assert!(rel(maxk, wm) < TOL_STORED, "{case} {what} maxk");
        }
    }
}

/// The PSF model's k-image grid (dk = stepk/4, odd side nk) and the threshold frequency of
/// each recipe (`ksq_max` for 'gauss', `k_cross` for 'azgauss', read back from σ) equal
/// GalSim's; so does σ itself.
#[test]
fn target_grid_and_threshold_match_galsim() {
    for case in CASES {
        let d = load(case);
        let (px, nr, nc, j) = stamp(&d, true);
        for (kind, name) in [(TargetPsf::Gauss, "gauss"), (TargetPsf::AzGauss, "azgauss")] {
            let diag = &d[name]["diagnostics"];
            let m = build_psf(&px, nr, nc, &j, kind, true).expect("psf model");
            let (dk, n_even) = m.kimage;
            assert!(rel(dk, num(diag, "dk")) < TOL_STORED, "{case} dk");
            assert_eq!(n_even + 1, num(diag, "nk") as usize, "{case} nk");
            assert!(
                rel(m.maxk, num(diag, "psf_int_maxk")) < TOL_STORED,
                "{case} maxk"
            );
            let s2 = m.sigma_t * m.sigma_t;
            match kind {
                TargetPsf::Gauss => {
                    let ksq = -2.0 * GAUSS_SMALLER_KVAL.ln() / s2;
                    println!("{case} gauss ksq_max {ksq} vs {}", num(diag, "ksq_max"));
                    assert!(
                        rel(ksq, num(diag, "ksq_max")) < TOL_STORED,
                        "{case} ksq_max"
                    );
                }
                TargetPsf::AzGauss => {
                    let kc = (-2.0 * AZ_SMALLER_KVAL.ln() / s2).sqrt();
                    println!("{case} azgauss k_cross {kc} vs {}", num(diag, "k_cross"));
                    assert!(rel(kc, num(diag, "k_cross")) < 1e-6, "{case} k_cross");
                }
            }
            let want = num(&d[name], "target_sigma");
            assert!(rel(m.sigma_t, want) < 1e-6, "{case} {name} sigma");
        }
    }
}

/// `size_containing_flux` on small hand-made images: rings about pixel (n/2, n/2), first
/// tested box 3×3, `dmax + 1.5` when never enough.
#[test]
fn size_containing_flux_rules() {
    // 6×6, all flux in the 3×3 box about (3, 3) (zero-offset): d = 1.
    let mut img = vec![0.0; 36];
    for r in 2..5 {
        for c in 2..5 {
            img[r * 6 + c] = 1.0;
        }
    }
    assert_eq!(size_containing_flux(&img, 6, 6, 9.0), 1.5);
    // One more pixel at (0, 0), outside the d = 2 box (rows/cols 1..5): never reached,
    // dmax = 2 → 3.5.
    img[0] = 1.0;
    assert_eq!(size_containing_flux(&img, 6, 6, 10.0), 3.5);
    // At (1, 1) it is inside the d = 2 box.
    img[0] = 0.0;
    img[7] = 1.0;
    assert_eq!(size_containing_flux(&img, 6, 6, 10.0), 2.5);
    // A single bright pixel at the origin still gives d = 1 (the origin alone is not tested).
    let mut one = vec![0.0; 25];
    one[12] = 1.0;
    assert_eq!(size_containing_flux(&one, 5, 5, 1.0), 1.5);
}

/// The pad size is goodFFTSize(ceil(4·max dim)).
#[test]
fn pad_sizes() {
    assert_eq!(galsim_pad_size(64, 64), 256);
    assert_eq!(galsim_pad_size(48, 48), 192);
    assert_eq!(galsim_pad_size(38, 38), 192);
    assert_eq!(galsim_pad_size(38, 25), 192);
    assert_eq!(galsim_pad_size(25, 25), 128);
}

/// numpy's pairwise summation: exact on integers, and equal to the naive sum for < 8 items.
#[test]
fn numpy_sum_basic() {
    let v: Vec<f64> = (0..1000).map(|i| i as f64).collect();
    assert_eq!(numpy_sum(&v), 499500.0);
    let w = [0.1, 0.2, 0.3];
    assert_eq!(numpy_sum(&w), 0.1 + 0.2 + 0.3);
}

/// Odd PSF stamps (centred on a pixel), which the reference files do not cover: a
/// point-sampled round Gaussian `exp(−(Δr² + Δc²)/(2s²))/(2πs²)` about pixel `(n/2, n/2)`.
/// Reference values from GalSim 2.8.5 on the same pixels (`InterpolatedImage(image,
/// x_interpolant='lanczos15')`, its `.stepk` and `.maxk`, and the target σ of
/// `scripts/galsim_reference.py`'s `gauss_target_sigma` / `azgauss_target_sigma`):
/// `(n, s px, WCS, stepk, maxk, σ gauss, σ azgauss)`. The first is undersampled so much
/// (σ = 0.077″ at 0.11″) that maxk exceeds Nyquist (GalSim's ring n/2 is above threshold) and
/// the 'gauss' crossing lies in the corners of the k-image.
#[test]
fn odd_stamps_match_galsim() {
    type Case = (usize, f64, [f64; 4], f64, f64, f64, f64);
    // WCS as (dudcol, dudrow, dvdcol, dvdrow) = GalSim (dudx, dudy, dvdx, dvdy).
    let cases: [Case; 3] = [
        (
            33,
            0.7,
            [0.11, 0.0, 0.0, 0.11],
            1.8780896391858621,
            28.857432518769876,
            0.08622585983517987,
            0.08485348870989592,
        ),
        (
            25,
            1.6,
            [0.2580, 0.0300, -0.0450, 0.2700],
            0.7649925748097793,
            8.529064543532808,
            0.4996258580960503,
            0.4920863018789666,
        ),
        (
            31,
            2.2,
            [0.263, 0.0, 0.0, 0.263],
            0.7122752579002004,
            6.532541758296266,
            0.663423792640164,
            0.6675452114964062,
        ),
    ];
    for (n, s, w, stepk, maxk, sg, sa) in cases {
        let h = (n / 2) as f64;
        let px: Vec<f64> = (0..n * n)
            .map(|i| {
                let (r, c) = ((i / n) as f64 - h, (i % n) as f64 - h);
                (-0.5 * (r * r + c * c) / (s * s)).exp() / (2.0 * std::f64::consts::PI * s * s)
            })
            .collect();
        let j = Jacobian::new(h, h, w[3], w[2], w[1], w[0]);
        let (smaj, smin) = singular_values(jt(&j));
        let got_stepk = interpolated_stepk(&px, n, n, smin);
        let np = galsim_pad_size(n, n);
        let z: Vec<_> = px.iter().map(|&v| C64::new(v, 0.0)).collect();
        let got_maxk =
            interpolated_maxk_pixel(&padded_dft(&z, n, n, np, false), np, numpy_sum(&px)) / smaj;
        let g = build_psf(&px, n, n, &j, TargetPsf::Gauss, true).unwrap();
        let a = build_psf(&px, n, n, &j, TargetPsf::AzGauss, true).unwrap();
        println!(
            "odd {n}: stepk {got_stepk} vs {stepk}, maxk {got_maxk} vs {maxk}, gauss {} vs {sg} ({:.2e}), azgauss {} vs {sa} ({:.2e})",
            g.sigma_t,
            rel(g.sigma_t, sg),
            a.sigma_t,
            rel(a.sigma_t, sa)
        );
        assert!(rel(got_stepk, stepk) < 1e-12, "{n} stepk");
        assert!(rel(got_maxk, maxk) < 1e-12, "{n} maxk");
        assert!(rel(g.sigma_t, sg) < 1e-6, "{n} gauss sigma");
        assert!(rel(a.sigma_t, sa) < 1e-6, "{n} azgauss sigma");
    }
}
