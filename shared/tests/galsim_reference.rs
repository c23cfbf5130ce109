//! Reference tests against GalSim 2.8.5 (issue 2, acceptance "Reference tests against GalSim").
//!
//! The reference files in `tests/data/galsim/` were written by `python3 scripts/galsim_reference.py`
//! (GalSim from PyPI); their README describes every case and the conventions. These tests read
//! them with `serde_json` and need no Python.
//!
//! API used (the contract of the profile, render and metacal modules): `Profile::{gaussian_hlr,
//! exponential_hlr, devaucouleurs_hlr, moffat_fwhm, sum, shear, shift, rotate}` with `Profile:
//! KValue`, `render::{draw_fft, draw_no_pixel}`, `metacal::{metacal, MetacalConfig, TargetPsf,
//! target_sigma}` with `MetacalResult { obs: [Observation; 5], target_sigma }` (dilated σ).
//! This file was type-checked against a mock of exactly those signatures before they landed.
//!
//! Tolerance: every image comparison asserts `max |rust − galsim| ≤ tol × peak(galsim)` per
//! pixel, at a level set by what is achieved (so a regression of a few times shows): metacal
//! images and their PSFs `2e-6` (worst measured 7.2e-7, `metacal_gauss_oracle_0p263` 1m),
//! rendered images `2e-5` (worst measured 9.6e-6 for sheared or WCS cases, where GalSim's own
//! `kvalue_accuracy` 1e-5 and folding limit the reference). Issue 2 asked for 1e-4. Target-PSF
//! sizes are
//! compared to 1e-4 relative; analytic k-values to 1e-5 of the flux (GalSim's own
//! `kvalue_accuracy`), the tabulated Sersic n=4 Hankel transform to 1e-4 of the flux.
//!
//! Every comparison prints one line `GALSIM-REF <case> <what> max|diff|/peak = …`, so
//! the measured figures can be collected with
//! `cargo test -p shearfarm --test galsim_reference -- --nocapture 2>&1 | grep GALSIM-REF`.
//!
//! Two tests check the reference data itself against closed forms (a point-sampled Gaussian
//! on a general Jacobian; the metacal images of a Gaussian galaxy with a Gaussian PSF, whose
//! deconvolve–shear–reconvolve result is again a Gaussian). They pin the conventions of the
//! files (row-major, zero offset, (row, col) = (v, u) through the Jacobian) independently
//! of the Rust renderers.

use std::path::PathBuf;

use serde_json::Value;
use shearfarm::metacal::{MetacalConfig, TargetPsf, metacal, target_sigma};
use shearfarm::profile::{KValue, Profile};
use shearfarm::render::{draw_fft, draw_no_pixel};
use shearfarm::{Image, Jacobian, MetacalType, Observation, PsfObs, SfRng};

/// Per-pixel tolerance of rendered images, as a fraction of the GalSim image peak.
const TOL_RENDER: f64 = 2e-5;
/// Per-pixel tolerance of metacal images and metacal PSF images, fraction of the peak.
const TOL_METACAL: f64 = 2e-6;
/// Relative tolerance on the target-PSF sigma.
const TOL_SIGMA: f64 = 1e-4;
/// Absolute tolerance on analytic k-values of unit-flux profiles (GalSim kvalue_accuracy).
const TOL_KVALUE_ANALYTIC: f64 = 1e-5;
/// Absolute tolerance on the Sersic n=4 k-values of a unit-flux profile (tabulated transform).
const TOL_KVALUE_SERSIC: f64 = 1e-4;
/// Half-light radius (arcsec) of the narrow Gaussian standing in for a knot delta function.
/// Its k-value differs from 1 by k²σ²/2 < 4e-9 for |k| < 100 rad/arcsec. Used because the
/// profile API has no point-source constructor; replace by one if `Profile` gains it.
const DELTA_HLR: f64 = 1e-6;

// ------------------------------------------------------------------------------------------
// Helpers (test-only)
// ------------------------------------------------------------------------------------------

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("data")
        .join("galsim")
}

fn load(case: &str) -> Value {
    let path = data_dir().join(format!("{case}.json"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

fn num(v: &Value, key: &str) -> f64 {
    v.get(key)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("missing number {key:?}"))
}

fn opt_num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

fn count(v: &Value, key: &str) -> usize {
    v.get(key)
        .and_then(Value::as_u64)
        .unwrap_or_else(|| panic!("missing integer {key:?}")) as usize
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array of numbers")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn image(v: &Value, nrow: usize, ncol: usize) -> Image {
    Image::from_vec(nrow, ncol, floats(v)).expect("image length matches nrow × ncol")
}

/// The main image of a case (`image`, `nrow`, `ncol`).
fn main_image(d: &Value) -> Image {
    image(&d["image"], count(d, "nrow"), count(d, "ncol"))
}

fn jacobian(v: &Value) -> Jacobian {
    Jacobian::new(
        num(v, "row0"),
        num(v, "col0"),
        num(v, "dvdrow"),
        num(v, "dvdcol"),
        num(v, "dudrow"),
        num(v, "dudcol"),
    )
}

/// max |got − want| / peak(want), printed for the report (`want` is the reference image).
fn max_rel_diff(case: &str, what: &str, got: &Image, want: &Image) -> f64 {
    assert_eq!(got.shape(), want.shape(), "{case} {what}: shape");
    let peak = want.max();
    let maxdiff = got
        .data()
        .iter()
        .zip(want.data())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let rel = maxdiff / peak;
    println!(
        "GALSIM-REF {case} {what} max|diff|/peak = {rel:.3e} (peak {peak:.6e}, sum tested {:.8e} reference {:.8e})",
        got.sum(),
        want.sum()
    );
    rel
}

fn assert_image_close_to(case: &str, what: &str, got: &Image, want: &Image, tol: f64) {
    assert!(got.all_finite(), "{case} {what}: non-finite pixels");
    let rel = max_rel_diff(case, what, got, want);
    assert!(
        rel <= tol,
        "{case} {what}: max|diff|/peak = {rel:.3e} > {tol:e}"
    );
}

fn assert_image_close(case: &str, what: &str, got: &Image, want: &Image) {
    assert_image_close_to(case, what, got, want, TOL_RENDER);
}

/// A profile from a JSON spec `{type, hlr|fwhm, flux, [beta], [g1, g2], [shift_u, shift_v]}`.
/// Gaussian FWHM → hlr is exactly FWHM/2.
fn profile(spec: &Value) -> Profile {
    let flux = num(spec, "flux");
    let kind = spec["type"].as_str().expect("profile type");
    let mut p = match kind {
        "gaussian" => {
            let hlr = opt_num(spec, "hlr").unwrap_or_else(|| num(spec, "fwhm") / 2.0);
            Profile::gaussian_hlr(hlr, flux)
        }
        "exponential" => Profile::exponential_hlr(num(spec, "hlr"), flux),
        "devaucouleurs" => Profile::devaucouleurs_hlr(num(spec, "hlr"), flux),
        "moffat" => Profile::moffat_fwhm(num(spec, "beta"), num(spec, "fwhm"), flux),
        other => panic!("unknown profile type {other}"),
    };
    if let (Some(g1), Some(g2)) = (opt_num(spec, "g1"), opt_num(spec, "g2")) {
        p = p.shear(g1, g2);
    }
    if let (Some(du), Some(dv)) = (opt_num(spec, "shift_u"), opt_num(spec, "shift_v")) {
        p = p.shift(du, dv);
    }
    p
}

/// Draws `components` (convolved) with the pixel by FFT and compares with the image of `d`.
fn check_fft_render(case: &str, components: &[&dyn KValue], d: &Value) {
    assert_eq!(
        d["method"].as_str(),
        Some("auto"),
        "{case}: drawn with the pixel"
    );
    let want = main_image(d);
    let jac = jacobian(&d["jacobian"]);
    let got = draw_fft(components, want.nrow(), want.ncol(), &jac, true).expect("draw_fft");
    assert_image_close(case, "image", &got, &want);
}

/// Galaxy ⊗ PSF case.
fn check_gal_psf(case: &str) {
    let d = load(case);
    let gal = profile(&d["params"]["gal"]);
    let psf = profile(&d["params"]["psf"]);
    check_fft_render(case, &[&gal, &psf], &d);
}

fn target_kind(name: &str) -> TargetPsf {
    match name {
        "gauss" => TargetPsf::Gauss,
        "azgauss" => TargetPsf::AzGauss,
        other => panic!("unknown target {other}"),
    }
}

fn psf_obs(d: &Value) -> PsfObs {
    let psf = image(&d["psf_image"], count(d, "psf_nrow"), count(d, "psf_ncol"));
    PsfObs::new(psf, 1.0, jacobian(&d["psf_jacobian"]))
}

fn check_target_sigma(case: &str) {
    let d = load(case);
    let psf = psf_obs(&d);
    for name in ["gauss", "azgauss"] {
        let want = num(&d[name], "target_sigma");
        let got = target_sigma(&psf, target_kind(name)).expect("target_sigma");
        let rel = (got / want - 1.0).abs();
        println!(
            "GALSIM-REF {case} target_sigma[{name}] rust {got:.8} galsim {want:.8} rel {rel:.3e}"
        );
        assert!(rel <= TOL_SIGMA, "{case} {name}: sigma {got} vs {want}");
    }
}

fn check_metacal(case: &str, name: &str) {
    check_metacal_tol(case, name, TOL_METACAL)
}

fn check_metacal_tol(case: &str, name: &str, tol: f64) {
    let d = load(case);
    let block = &d[name];
    let psf = psf_obs(&d);
    let obs = Observation::simple(main_image(&d), 1.0, jacobian(&d["jacobian"]), psf);
    let config = MetacalConfig {
        step: num(&d, "step"),
        target: target_kind(name),
        fixnoise: false,
        use_noise_image: false,
        psf_noise: false,
        ..Default::default()
    };
    let mut rng = SfRng::from_seed(20261212);
    let res = metacal(&obs, &config, &mut rng).expect("metacal");

    let want_sigma = num(block, "target_sigma_dilated");
    let rel = (res.target_sigma / want_sigma - 1.0).abs();
    println!(
        "GALSIM-REF {case} [{name}] result.target_sigma rust {:.8} galsim (dilated 1.02) {want_sigma:.8} rel {rel:.3e}",
        res.target_sigma
    );
    assert!(
        rel <= TOL_SIGMA,
        "{case} {name}: MetacalResult.target_sigma is the dilated sigma"
    );

    let want_psf = image(
        &block["target_psf_image"],
        count(&d, "psf_nrow"),
        count(&d, "psf_ncol"),
    );
    for t in MetacalType::ALL {
        let o = &res.obs[t as usize];
        let want = image(
            &block["images"][t.name()]["image"],
            count(&d, "nrow"),
            count(&d, "ncol"),
        );
        let what = format!("[{name}] {}", t.name());
        assert_image_close_to(case, &what, &o.image, &want, tol);
        let what = format!("[{name}] {} psf", t.name());
        assert_image_close_to(case, &what, &o.psf.image, &want_psf, tol);
        // ngmix: the output keeps the input Jacobian; the PSF Jacobian centre is the stamp centre.
        assert_eq!(
            o.jacobian, obs.jacobian,
            "{case}: output Jacobian copied unchanged"
        );
        let (pr, pc) = want_psf.true_center();
        assert!(
            (o.psf.jacobian.row0 - pr).abs() < 1e-12 && (o.psf.jacobian.col0 - pc).abs() < 1e-12
        );
    }
}

// ------------------------------------------------------------------------------------------
// Closed-form checks of the reference data (pin the file conventions)
// ------------------------------------------------------------------------------------------

/// 2×2 matrices on (u, v).
type M2 = [[f64; 2]; 2];

fn mat_mul(a: &M2, b: &M2) -> M2 {
    let mut c = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
        }
    }
    c
}

fn transpose(a: &M2) -> M2 {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

/// GalSim's shear matrix (1 − g²)^(−1/2) [[1 + g1, g2], [g2, 1 − g1]] acting on (u, v).
fn shear_matrix(g1: f64, g2: f64) -> M2 {
    let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
    [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]]
}

/// A Gaussian with covariance `cov` (arcsec², on (u, v)) and `flux`, point-sampled at pixel
/// centres times the pixel area, centred at the Jacobian's reference pixel.
fn sampled_gaussian(nrow: usize, ncol: usize, jac: &Jacobian, cov: &M2, flux: f64) -> Image {
    let det = cov[0][0] * cov[1][1] - cov[0][1] * cov[1][0];
    let inv = [
        [cov[1][1] / det, -cov[0][1] / det],
        [-cov[1][0] / det, cov[0][0] / det],
    ];
    let norm = flux * jac.area() / (2.0 * std::f64::consts::PI * det.sqrt());
    Image::from_fn(nrow, ncol, |r, c| {
        let (v, u) = jac.vu(r as f64, c as f64);
        let chi2 = u * (inv[0][0] * u + inv[0][1] * v) + v * (inv[1][0] * u + inv[1][1] * v);
        norm * (-0.5 * chi2).exp()
    })
}

/// The same Gaussian (centred at sky offset `centre_uv`) integrated over each pixel: the pixel
/// is the unit square in (row, col), a parallelogram on the sky, integrated by 5×5-point
/// Gauss–Legendre quadrature (error far below 1e-8 of the peak for these sizes).
fn pixelised_gaussian(
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    cov: &M2,
    flux: f64,
    centre_uv: (f64, f64),
) -> Image {
    let a = (5.0 - 2.0 * (10.0f64 / 7.0).sqrt()).sqrt() / 3.0;
    let b = (5.0 + 2.0 * (10.0f64 / 7.0).sqrt()).sqrt() / 3.0;
    let wa = (322.0 + 13.0 * 70.0f64.sqrt()) / 900.0;
    let wb = (322.0 - 13.0 * 70.0f64.sqrt()) / 900.0;
    // nodes on [−1/2, 1/2], weights summing to 1
    let nodes = [
        (-b / 2.0, wb / 2.0),
        (-a / 2.0, wa / 2.0),
        (0.0, 128.0 / 450.0),
        (a / 2.0, wa / 2.0),
        (b / 2.0, wb / 2.0),
    ];
    let det = cov[0][0] * cov[1][1] - cov[0][1] * cov[1][0];
    let inv = [
        [cov[1][1] / det, -cov[0][1] / det],
        [-cov[1][0] / det, cov[0][0] / det],
    ];
    let norm = flux * jac.area() / (2.0 * std::f64::consts::PI * det.sqrt());
    Image::from_fn(nrow, ncol, |r, c| {
        let mut acc = 0.0;
        for &(dr, wr) in &nodes {
            for &(dc, wc) in &nodes {
                let (v, u) = jac.vu(r as f64 + dr, c as f64 + dc);
                let (u, v) = (u - centre_uv.0, v - centre_uv.1);
                let chi2 =
                    u * (inv[0][0] * u + inv[0][1] * v) + v * (inv[1][0] * u + inv[1][1] * v);
                acc += wr * wc * (-0.5 * chi2).exp();
            }
        }
        norm * acc
    })
}

const SIGMA_PER_HLR: f64 = 1.0 / 1.177_410_022_515_474_7; // 1/sqrt(2 ln 2)

#[test]
fn reference_files_are_consistent() {
    let mut n = 0;
    for entry in std::fs::read_dir(data_dir()).expect("data dir") {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.extension().and_then(|e| e.to_str()) != Some("json") || name == "timing" {
            continue;
        }
        let d = load(&name);
        assert_eq!(d["case"].as_str(), Some(name.as_str()));
        assert!(d["galsim_version"].as_str().is_some());
        if d.get("image").is_some() {
            let im = main_image(&d);
            // stored peak/sum are rounded to 10 significant digits
            assert!(
                (im.max() / num(&d, "peak") - 1.0).abs() < 1e-8,
                "{name}: peak"
            );
            assert!(
                (im.sum() / num(&d, "sum") - 1.0).abs() < 1e-8,
                "{name}: sum"
            );
        }
        n += 1;
    }
    assert!(n >= 15, "expected at least 15 reference cases, found {n}");
}

#[test]
fn reference_no_pixel_gaussian_matches_closed_form() {
    let case = "render_gauss_nopixel_jac";
    let d = load(case);
    let g = &d["params"]["gal"];
    let sigma = num(g, "hlr") * SIGMA_PER_HLR;
    let s = shear_matrix(num(g, "g1"), num(g, "g2"));
    let cov = mat_mul(
        &mat_mul(&s, &[[sigma * sigma, 0.0], [0.0, sigma * sigma]]),
        &transpose(&s),
    );
    let want = main_image(&d);
    let jac = jacobian(&d["jacobian"]);
    let analytic = sampled_gaussian(want.nrow(), want.ncol(), &jac, &cov, num(g, "flux"));
    // GalSim evaluates the Gaussian exactly; only the 10-digit rounding of the file remains.
    let rel = max_rel_diff(case, "closed form", &analytic, &want);
    assert!(
        rel < 1e-8,
        "{case}: the reference does not follow the stated conventions ({rel:e})"
    );
}

#[test]
fn reference_pixelised_gaussians_match_closed_form() {
    // Gaussian (⊗ Gaussian PSF) drawn with the pixel: the exact pixel integral of a Gaussian
    // on the case's Jacobian, centred at its row0/col0 plus the profile shift. GalSim's FFT
    // with default GSParams differs from its own real-space integration by ~1e-5 of the peak
    // (measured 9.6e-6 for render_gauss_sheared_0p11), hence the 3e-5 bound here; this pins
    // the pixel, offset and Jacobian conventions of the render files.
    for case in [
        "render_gauss_sheared_0p11",
        "render_gauss_sheared_jac",
        "render_basic_0p11",
        "render_basic_jac",
    ] {
        let d = load(case);
        let g = &d["params"]["gal"];
        let sigma = num(g, "hlr") * SIGMA_PER_HLR;
        let s = shear_matrix(
            opt_num(g, "g1").unwrap_or(0.0),
            opt_num(g, "g2").unwrap_or(0.0),
        );
        let mut cov = mat_mul(
            &mat_mul(&s, &[[sigma * sigma, 0.0], [0.0, sigma * sigma]]),
            &transpose(&s),
        );
        if let Some(psf) = d["params"].get("psf") {
            assert_eq!(psf["type"].as_str(), Some("gaussian"));
            let sp = num(psf, "hlr") * SIGMA_PER_HLR;
            cov[0][0] += sp * sp;
            cov[1][1] += sp * sp;
        }
        let centre = (
            opt_num(g, "shift_u").unwrap_or(0.0),
            opt_num(g, "shift_v").unwrap_or(0.0),
        );
        let want = main_image(&d);
        let jac = jacobian(&d["jacobian"]);
        let analytic =
            pixelised_gaussian(want.nrow(), want.ncol(), &jac, &cov, num(g, "flux"), centre);
        let rel = max_rel_diff(case, "closed form (pixel integral)", &analytic, &want);
        assert!(rel < 3e-5, "{case}: {rel:e}");
    }
}

#[test]
fn reference_metacal_gaussian_matches_closed_form() {
    // Gaussian galaxy ⊗ Gaussian PSF: deconvolve, shear by s, reconvolve with the target gives
    // the galaxy sheared by g then by s, convolved with the target Gaussian, point-sampled.
    // The residual measures GalSim's own interpolation error (measured 1e-6 of the peak).
    let case = "metacal_gauss_oracle_0p263";
    let d = load(case);
    let g = &d["params"]["gal"];
    let sg = num(g, "fwhm") / 2.0 * SIGMA_PER_HLR;
    let sgal = shear_matrix(num(g, "g1"), num(g, "g2"));
    let jac = jacobian(&d["jacobian"]);
    let (nrow, ncol) = (count(&d, "nrow"), count(&d, "ncol"));
    let step = num(&d, "step");
    for name in ["gauss", "azgauss"] {
        let st = num(&d[name], "target_sigma_dilated");
        assert!((st / num(&d[name], "target_sigma") - 1.02).abs() < 1e-8);
        for t in MetacalType::ALL {
            let (s1, s2) = t.shear(step);
            let a = mat_mul(&shear_matrix(s1, s2), &sgal);
            let mut cov = mat_mul(
                &mat_mul(&a, &[[sg * sg, 0.0], [0.0, sg * sg]]),
                &transpose(&a),
            );
            cov[0][0] += st * st;
            cov[1][1] += st * st;
            let flux = num(g, "flux") * num(&d, "psf_sum");
            let analytic = sampled_gaussian(nrow, ncol, &jac, &cov, flux);
            let want = image(&d[name]["images"][t.name()]["image"], nrow, ncol);
            let rel = max_rel_diff(
                case,
                &format!("[{name}] {} closed form", t.name()),
                &analytic,
                &want,
            );
            assert!(rel < 1e-5, "{case} {name} {}: {rel:e}", t.name());
        }
    }
}

#[test]
fn reference_gauss_target_matches_pixelised_gaussian() {
    // The 'gauss' rule on the round Gaussian PSF (FWHM 0.9″, 0.263″ pixel): the PSF image's
    // interpolant has K(k) ≈ exp(−k²σ²/2)·sinc(k_u p/2π)·sinc(k_v p/2π) well below Nyquist.
    // GalSim's k image has odd size nk with k = 0 at index (nk−1)/2, while ngmix's |k|² grid is
    // arange(−nk/2, nk/2)·dk, i.e. offset by −dk/2. Recomputing the smallest grid |k|² with
    // K < 1e-2 from this closed form (with dk, nk from the file) must give the file's value
    // exactly; without the −dk/2 offset it would not. Then σ_t² = −2 ln(3e-3)/k².
    let d = load("metacal_gauss_oracle_0p263");
    let diag = &d["gauss"]["diagnostics"];
    let (dk, nk) = (num(diag, "dk"), count(diag, "nk"));
    assert_eq!(nk % 2, 1, "GalSim k images are odd-sized");
    let sigma = 0.9 / 2.354_820_045_030_949_3;
    let p = d["wcs"]["dudx"].as_f64().unwrap();
    let sinc = |x: f64| {
        if x == 0.0 {
            1.0
        } else {
            (std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x)
        }
    };
    let kval = |ku: f64, kv: f64| {
        (-(ku * ku + kv * kv) * sigma * sigma / 2.0).exp()
            * sinc(ku * p / (2.0 * std::f64::consts::PI))
            * sinc(kv * p / (2.0 * std::f64::consts::PI))
    };
    let (mut best, mut best_no_offset) = (f64::INFINITY, f64::INFINITY);
    for i in 0..nk {
        for j in 0..nk {
            let (ku, kv) = (
                (i as f64 - (nk as f64 - 1.0) / 2.0) * dk,
                (j as f64 - (nk as f64 - 1.0) / 2.0) * dk,
            );
            if kval(ku, kv) < 1e-2 {
                let (gu, gv) = (
                    (i as f64 - nk as f64 / 2.0) * dk,
                    (j as f64 - nk as f64 / 2.0) * dk,
                );
                best = best.min(gu * gu + gv * gv);
                best_no_offset = best_no_offset.min(ku * ku + kv * kv);
            }
        }
    }
    let ksq_max = num(diag, "ksq_max");
    assert!(
        (best / ksq_max - 1.0).abs() < 1e-8,
        "closed form {best} vs file {ksq_max}"
    );
    assert!(
        (best_no_offset / ksq_max - 1.0).abs() > 1e-3,
        "the offset grid matters here"
    );
    let st = num(&d["gauss"], "target_sigma");
    assert!((st * st * best / (-2.0 * 3e-3f64.ln()) - 1.0).abs() < 1e-8);
}

// ------------------------------------------------------------------------------------------
// 1. Rendered profiles (draw_fft with the pixel; draw_no_pixel)
// ------------------------------------------------------------------------------------------

#[test]
fn galsim_render_gauss_sheared_0p11() {
    let case = "render_gauss_sheared_0p11";
    let d = load(case);
    let gal = profile(&d["params"]["gal"]);
    check_fft_render(case, &[&gal], &d);
}

#[test]
fn galsim_render_transform_chain_0p11() {
    // The same Gaussian built through dilate, with_flux, shear and rotate: rotating a shear g
    // counter-clockwise by θ gives g·e^{2iθ} (GalSim convention; verified with GalSim to 1e-7),
    // so shear(g·e^{−2iθ}).rotate(θ) must reproduce render_gauss_sheared_0p11.
    let case = "render_gauss_sheared_0p11";
    let d = load(case);
    let g = &d["params"]["gal"];
    let theta: f64 = 0.3;
    let (c, s) = ((2.0 * theta).cos(), (2.0 * theta).sin());
    let (g1, g2) = (num(g, "g1"), num(g, "g2"));
    let (h1, h2) = (g1 * c + g2 * s, g2 * c - g1 * s); // g·e^{−2iθ}
    let gal = Profile::gaussian_hlr(num(g, "hlr") / 2.0, 1.0)
        .dilate(2.0)
        .with_flux(num(g, "flux"))
        .shear(h1, h2)
        .rotate(theta);
    check_fft_render(
        &format!("{case} (dilate/with_flux/shear/rotate)"),
        &[&gal],
        &d,
    );
}

#[test]
fn galsim_render_basic_0p11_explicit_pixel() {
    // Square grid: convolving with Profile::pixel(0.11) and drawing without the renderer's
    // pixel must give the same image as add_pixel = true.
    let case = "render_basic_0p11";
    let d = load(case);
    let gal = profile(&d["params"]["gal"]);
    let psf = profile(&d["params"]["psf"]);
    let pix = Profile::pixel(num(&d["jacobian"], "dudcol"));
    let want = main_image(&d);
    let jac = jacobian(&d["jacobian"]);
    let got =
        draw_fft(&[&gal, &psf, &pix], want.nrow(), want.ncol(), &jac, false).expect("draw_fft");
    assert_image_close(case, "image (explicit Profile::pixel)", &got, &want);
}

#[test]
fn galsim_render_gauss_sheared_jac() {
    let case = "render_gauss_sheared_jac";
    let d = load(case);
    let gal = profile(&d["params"]["gal"]);
    check_fft_render(case, &[&gal], &d);
}

#[test]
fn galsim_render_basic_0p11() {
    check_gal_psf("render_basic_0p11");
}

#[test]
fn galsim_render_basic_jac() {
    check_gal_psf("render_basic_jac");
}

#[test]
fn galsim_render_exp_moffat_0p263() {
    check_gal_psf("render_exp_moffat_0p263");
}

#[test]
fn galsim_render_exp_moffat_jac() {
    check_gal_psf("render_exp_moffat_jac");
}

#[test]
fn galsim_render_dev_gauss_0p11() {
    check_gal_psf("render_dev_gauss_0p11");
}

#[test]
fn galsim_render_moffat_psf_0p263() {
    let case = "render_moffat_psf_0p263";
    let d = load(case);
    let psf = profile(&d["params"]["psf"]);
    check_fft_render(case, &[&psf], &d);
}

#[test]
fn galsim_render_bulge_disk_knots_0p11() {
    let case = "render_bulge_disk_knots_0p11";
    let d = load(case);
    let p = &d["params"];
    let bulge = profile(&p["bulge"]);
    let knots = &p["knots"];
    let per_point = num(knots, "flux_per_point");
    let mut parts = vec![profile(&p["disk"])];
    for uv in knots["points_uv"].as_array().expect("knot points") {
        let uv = floats(uv);
        // (u, v) = GalSim (x, y) in arcsec, before the disk transform
        parts.push(Profile::gaussian_hlr(DELTA_HLR, per_point).shift(uv[0], uv[1]));
    }
    assert_eq!(parts.len(), 1 + count(knots, "npoints"));
    let tr = &p["disk_knots_transform"];
    let disk_knots = Profile::sum(parts)
        .shear(num(tr, "shear_g1"), num(tr, "shear_g2"))
        .rotate(num(tr, "rotate_rad"));
    let gal = Profile::sum(vec![bulge, disk_knots]);
    let psf = profile(&p["psf"]);
    check_fft_render(case, &[&gal, &psf], &d);
}

#[test]
fn galsim_render_gauss_nopixel_jac() {
    let case = "render_gauss_nopixel_jac";
    let d = load(case);
    assert_eq!(d["method"].as_str(), Some("no_pixel"));
    let gal = profile(&d["params"]["gal"]);
    let want = main_image(&d);
    let jac = jacobian(&d["jacobian"]);
    let got = draw_no_pixel(&gal, want.nrow(), want.ncol(), &jac).expect("draw_no_pixel");
    assert_image_close(case, "image", &got, &want);
}

// ------------------------------------------------------------------------------------------
// 2. Metacal (ngmix recipe, GalSim only)
// ------------------------------------------------------------------------------------------

#[test]
fn galsim_target_sigma_gauss_oracle_0p263() {
    check_target_sigma("metacal_gauss_oracle_0p263");
}

#[test]
fn galsim_target_sigma_basic_0p11() {
    check_target_sigma("metacal_basic_0p11");
}

#[test]
fn galsim_target_sigma_exp_moffat_0p263() {
    check_target_sigma("metacal_exp_moffat_0p263");
}

#[test]
fn galsim_target_sigma_exp_moffat_jac() {
    check_target_sigma("metacal_exp_moffat_jac");
}

#[test]
fn galsim_metacal_gauss_oracle_0p263_gauss() {
    check_metacal("metacal_gauss_oracle_0p263", "gauss");
}

#[test]
fn galsim_metacal_gauss_oracle_0p263_azgauss() {
    check_metacal("metacal_gauss_oracle_0p263", "azgauss");
}

#[test]
fn galsim_metacal_basic_0p11_gauss() {
    check_metacal("metacal_basic_0p11", "gauss");
}

#[test]
fn galsim_metacal_basic_0p11_azgauss() {
    check_metacal("metacal_basic_0p11", "azgauss");
}

#[test]
fn galsim_metacal_exp_moffat_0p263_gauss() {
    check_metacal("metacal_exp_moffat_0p263", "gauss");
}

#[test]
fn galsim_metacal_exp_moffat_0p263_azgauss() {
    check_metacal("metacal_exp_moffat_0p263", "azgauss");
}

#[test]
fn galsim_metacal_exp_moffat_jac_gauss() {
    check_metacal("metacal_exp_moffat_jac", "gauss");
}

#[test]
fn galsim_metacal_exp_moffat_jac_azgauss() {
    check_metacal("metacal_exp_moffat_jac", "azgauss");
}

/// Issue 14: an undersampled PSF (Gaussian FWHM 1.6 pixels) and a galaxy of about its size, on
/// odd and even PSF stamps, centred and offset (`scripts/galsim_reference.py
/// --only-undersampled`): the five metacal images, the target PSF image and the target σ.
/// Measured (max |Δ|/peak): `gauss` target 2e-9–6e-8 except `1p` in the odd cases (1.06e-6
/// centred, 7.0e-7 offset); `azgauss` ≤ 9.6e-7 except `1p` odd (1.37e-6, 1.08e-6), its even
/// centred case carrying a uniform 9.5e-7 from the azgauss σ (1.2e-6 relative). The `1p`-only
/// excess (1m and 2p/2m agree to 1e-7) is GalSim's: it draws the sheared object only out to the
/// convolution's maxk, which here is the *galaxy stamp* interpolant's (26.48 rad/″ at GalSim's
/// maxk_threshold 1e-3, below the PSF's 28.86 and the Nyquist 28.56), while shearfarm keeps every
/// frequency inside the PSF's maxk. Redrawn with `GSParams(maxk_threshold=1e-4)` for the
/// galaxy interpolant (maxk → the PSF's), GalSim's images agree with shearfarm's to 1e-6 (the
/// `*_fullk` cases below). The tolerance here stays at 2e-6.
fn check_undersampled(case: &str) {
    check_target_sigma(case);
    check_metacal(case, "gauss");
    check_metacal(case, "azgauss");
}

#[test]
fn galsim_metacal_undersampled_odd_centred() {
    check_undersampled("metacal_undersampled_odd_centred");
}

#[test]
fn galsim_metacal_undersampled_odd_offset() {
    check_undersampled("metacal_undersampled_odd_offset");
}

#[test]
fn galsim_metacal_undersampled_even_centred() {
    check_undersampled("metacal_undersampled_even_centred");
}

#[test]
fn galsim_metacal_undersampled_even_offset() {
    check_undersampled("metacal_undersampled_even_offset");
}

/// The same four undersampled cases with GalSim's galaxy interpolant at
/// `GSParams(maxk_threshold=1e-4)` (`*_fullk`, same script): GalSim then keeps the sheared
/// object's frequencies out to the PSF's maxk as shearfarm does. With the `gauss` target (ngmix's
/// default) the five images and the target PSF image agree to 1e-6 of the peak, the issue's
/// tolerance, odd and even stamps, centred and offset (measured ≤ 6.6e-8; odd stamps ≤ 3.3e-9). The `azgauss` target
/// keeps the 1.2e-6 relative difference in σ of the even centred case (its annular average),
/// 1.7e-6 of the target PSF image's peak: held at 2e-6.
fn check_undersampled_fullk(case: &str) {
    check_target_sigma(case);
    check_metacal_tol(case, "gauss", 1e-6);
    check_metacal_tol(case, "azgauss", 2e-6);
}

#[test]
fn galsim_metacal_undersampled_fullk_odd_centred() {
    check_undersampled_fullk("metacal_undersampled_odd_centred_fullk");
}

#[test]
fn galsim_metacal_undersampled_fullk_odd_offset() {
    check_undersampled_fullk("metacal_undersampled_odd_offset_fullk");
}

#[test]
fn galsim_metacal_undersampled_fullk_even_centred() {
    check_undersampled_fullk("metacal_undersampled_even_centred_fullk");
}

#[test]
fn galsim_metacal_undersampled_fullk_even_offset() {
    check_undersampled_fullk("metacal_undersampled_even_offset_fullk");
}

/// Issue 14's remedy: the undersampled PSF given as a 3× oversampled image with its own
/// Jacobian (the PSF ⊗ native pixel at the fine pixel centres), odd and even fine stamps. The
/// target σ no longer depends on the stamp's parity (0.0939716 for both, to 5e-11 of GalSim's;
/// the native 33- and 32-pixel stamps give 0.0949 and 0.1220). The images agree to 5.2e-6 of
/// the peak (measured: noshear 4.8e-6, 1p 5.2e-6; sums 5e-7 relative below GalSim's), not the
/// 1e-6 of the native cases: the test holds 6e-6. Two parts:
/// * GalSim's k-range truncation (see `check_undersampled`): redrawn with the galaxy
///   interpolant at maxk_threshold 1e-5, GalSim's own noshear image moves by 2.8e-6 of the peak
///   and its sum to 999.99793 (GalSim's default 999.99817); GalSim caps the stamp interpolant
///   at 28.86 rad/″ where shearfarm keeps the Lanczos interpolant's transform out to the
///   oversampled PSF's maxk (44.6);
/// * shearfarm's output grid, sized by the PSF's extent in image pixels (25 here, so the 128
///   grid of a 48-pixel stamp), where it used to follow the 75 fine pixels (192; the images
///   then agreed to 3.4e-6: noshear 3.2e-6, 1p 3.4e-6, 1m 6.9e-7, 2p 1.9e-6, 2m 2.0e-6). The
///   deconvolution of an oversampled PSF image reaches the native pixel's sinc null, whose
///   sharp `1/P` cap gives the operator long tails that wrap on the smaller grid. The smaller
///   grid costs 4.7× less (the 3× oversampled `realsize-0.02` object: 6.6 → 1.4 ms) and moves
///   noiseless ring m by ≤ 4e-5 for hlr ≥ 0.15″ (`docs/science.md`).
fn check_oversampled(case: &str) {
    check_target_sigma(case);
    for target in ["gauss", "azgauss"] {
        check_metacal_tol(case, target, 6e-6);
    }
}

#[test]
fn galsim_metacal_oversampled3_odd() {
    check_oversampled("metacal_oversampled3_odd");
}

#[test]
fn galsim_metacal_oversampled3_even() {
    check_oversampled("metacal_oversampled3_even");
}

// ------------------------------------------------------------------------------------------
// 3. Profile k-values
// ------------------------------------------------------------------------------------------

fn check_kvalues(what: &str, p: &dyn KValue, ks: &[f64], want: &[f64], tol: f64) {
    let mut worst: f64 = 0.0;
    for (&k, &w) in ks.iter().zip(want) {
        let got = p.kvalue(k, 0.0);
        let err = (got.re - w).abs().max(got.im.abs());
        worst = worst.max(err);
        assert!(err <= tol, "{what}: k = {k}: rust {got} galsim {w}");
    }
    println!("GALSIM-REF facts_kvalues {what} max|diff|/flux = {worst:.3e}");
}

#[test]
fn galsim_kvalues_analytic_profiles() {
    let d = load("facts_kvalues");
    let ks = floats(&d["k"]);
    let pairs: [(&str, Profile); 3] = [
        ("gaussian_hlr1", Profile::gaussian_hlr(1.0, 1.0)),
        ("exponential_hlr1", Profile::exponential_hlr(1.0, 1.0)),
        ("moffat_b2p5_fwhm0p9", Profile::moffat_fwhm(2.5, 0.9, 1.0)),
    ];
    for (name, p) in &pairs {
        check_kvalues(
            name,
            p,
            &ks,
            &floats(&d[*name]["kvalue"]),
            TOL_KVALUE_ANALYTIC,
        );
        // Informative only (the renderers are tested on images above): GalSim's sizing.
        println!(
            "GALSIM-REF facts_kvalues {name} maxk rust {:.6} galsim {:.6}; stepk rust {:.6} galsim {:.6}",
            p.maxk(),
            num(&d[*name], "maxk"),
            p.stepk(),
            num(&d[*name], "stepk")
        );
    }
    assert!((pairs[0].1.flux() - 1.0).abs() < 1e-12);
}

#[test]
fn galsim_kvalues_sersic4() {
    let d = load("facts_kvalues");
    let ks = floats(&d["k"]);
    let dev = Profile::devaucouleurs_hlr(1.0, 1.0);
    check_kvalues(
        "devaucouleurs_hlr1",
        &dev,
        &ks,
        &floats(&d["devaucouleurs_hlr1"]["kvalue"]),
        TOL_KVALUE_SERSIC,
    );
    // GalSim's Sersic(n=4) and DeVaucouleurs are the same profile.
    let a = floats(&d["sersic4_hlr1"]["kvalue"]);
    let b = floats(&d["devaucouleurs_hlr1"]["kvalue"]);
    assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12));
}
