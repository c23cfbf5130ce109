//! Per-object agreement of the default measurement with converged ngmix (issue 13).
//!
//! Reference data: `shared/tests/data/meds/ngmix_cmp.fits` and `ngmix_cmp.json`, written by
//! `scripts/ngmix_reference.py` (GalSim-rendered exponential galaxies, a well-sampled Moffat
//! PSF of 3.3 pixels FWHM, a 30°-rotated WCS, a noise image per cutout; ngmix 2.4.2 metacal
//! `psf='gauss'`, step 0.01, fixnoise with the noise image, one-Gaussian PSF fit and `gauss`
//! galaxy fit with shearfarm's default priors, LM at ftol = xtol = 1e-12). Here the same file is
//! read through the MEDS job reader (the noise cutouts become `obs.noise`, which the default
//! `metacal.use_noise_image = true` uses) and measured with `MeasureConfig::default()`.
//!
//! Checked: median over objects and the five types of |Δg| (both components) ≤ 1e-5, and the
//! mean over objects of ΔR11/R11 and ΔR22/R22 within 1e-4, R from each object's own 1p/1m and
//! 2p/2m fits. Run `cargo test -p shearfarm --test ngmix_agreement -- --nocapture` for the
//! `NGMIX-CMP` figures.
//!
//! Measured (30 objects, 64×64 stamps): median |Δg| 1.2e-6, max 2.2e-5; mean ΔR11/R11
//! +1.2e-5, ΔR22/R22 −2.7e-6 (worst single object 1.6e-4, 4.1e-4); T within 7.6e-5, flux
//! within 2.6e-5, PSF T within 1.2e-7 (target vs ngmix's PSF fit). With 40 objects on 32×32
//! (48×48) stamps (`--box`, `--nobj` of the script, test `other_file`): median 1.3e-6 (1.2e-6),
//! mean ΔR/R +4.5e-5/−6.9e-5 (−2.9e-6/−5.7e-6).
//!
//! Where the difference comes from (a diagnostic run, not kept: shearfarm's metacal images
//! fitted by ngmix): the metacal images account for a median |Δg| of 6e-8 (max 4e-7); the
//! rest is the fit's objective. shearfarm cuts the model at χ² < 25 (ngmix 2.4.1), ngmix HEAD
//! apodises it over 20 < χ² < 25: with the window replaced by the hard cut in a scratch copy of
//! ngmix, the fit part falls from a median 1.9e-6 to 2e-7. The largest entry (object 24, 2p,
//! Δg1 2.2e-5) is a fit whose χ² is not smooth under the hard cut: shearfarm's `tight` fit of it
//! takes 50–75 evaluations (11 for the other types) and its g1 moves by 1.1e-5 with the guess
//! (seeds 1–8); hard-cut ngmix scatters by 1e-5 too, apodised ngmix by < 1e-7.

use serde_json::Value;
use shearfarm::job_meds::{MedsJob, MedsJobReader, MedsPsf};
use shearfarm::measure::MeasureConfig;
use std::path::{Path, PathBuf};

const TYPES: [&str; 5] = ["noshear", "1p", "1m", "2p", "2m"];
const STEP: f64 = 0.01;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/meds")
        .join(name)
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number in ngmix_cmp.json")
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One object's five (g1, g2, T, flux) from either side.
type Meas = [[f64; 4]; 5];

fn responses(m: &Meas) -> (f64, f64) {
    (
        (m[1][0] - m[2][0]) / (2.0 * STEP),
        (m[3][1] - m[4][1]) / (2.0 * STEP),
    )
}

/// What one configuration gives against the reference.
#[derive(Debug)]
struct Figures {
    objects: usize,
    /// Objects (or types) flagged by either side (left out of the figures).
    flagged: usize,
    median_dg: f64,
    max_dg: f64,
    max_dg_per_type: [f64; 5],
    mean_dr11: f64,
    mean_dr22: f64,
    worst_dr11: f64,
    worst_dr22: f64,
    worst_rel_t: f64,
    worst_rel_flux: f64,
    worst_rel_psf_t: f64,
}

impl Figures {
    fn print(&self, label: &str) {
        eprintln!(
            "NGMIX-CMP [{label}] objects {} flagged {} median|dg| {:.3e} max|dg| {:.3e}",
            self.objects, self.flagged, self.median_dg, self.max_dg
        );
        let p = &self.max_dg_per_type;
        eprintln!(
            "NGMIX-CMP [{label}] max|dg| per type noshear {:.3e} 1p {:.3e} 1m {:.3e} 2p {:.3e} 2m {:.3e}",
            p[0], p[1], p[2], p[3], p[4]
        );
        eprintln!(
            "NGMIX-CMP [{label}] mean dR11/R11 {:+.3e} dR22/R22 {:+.3e} (worst object {:.3e} {:.3e})",
            self.mean_dr11, self.mean_dr22, self.worst_dr11, self.worst_dr22
        );
        eprintln!(
            "NGMIX-CMP [{label}] worst rel dT {:.3e} dflux {:.3e} dT_psf {:.3e}",
            self.worst_rel_t, self.worst_rel_flux, self.worst_rel_psf_t
        );
    }
}

/// Measures every object of `fits` with `cfg` through the MEDS job reader and compares with
/// the ngmix results of `json`.
fn compare(fits: &Path, json: &Path, cfg: &MeasureConfig) -> Figures {
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let job = MedsJob {
        files: vec![fits.to_owned()],
        psf: MedsPsf::FromFile,
        use_coadd: false,
    };
    let reader = MedsJobReader::open(&job).expect("open the MEDS file");
    let objs = reference["objects"].as_array().unwrap();
    assert_eq!(reader.n_rows(), objs.len(), "objects in file and JSON");

    let (mut dg, mut dr11, mut dr22) = (Vec::new(), Vec::new(), Vec::new());
    let (mut worst_t, mut worst_flux, mut worst_psf_t) = (0.0f64, 0.0f64, 0.0f64);
    let mut per_type = [0.0f64; 5];
    let mut flagged = 0;
    for (row, o) in objs.iter().enumerate() {
        let id = o["id"].as_u64().unwrap() as u32;
        assert_eq!(reader.id_of_row(row), id as i64);
        // the noise cutouts must be read: the reader attaches them as obs.noise
        let (mb, _) = reader.read_id(id).expect("read");
        assert!(
            mb.iter().all(|ob| ob.noise.is_some()),
            "object {id}: no noise image"
        );
        let r = reader.measure_row(row, cfg, 1, 0, 0, 0);
        if r.flags() != 0 || TYPES.iter().any(|t| o[*t]["flags"].as_u64() != Some(0)) {
            flagged += 1;
            continue;
        }
        let mut ours: Meas = [[0.0; 4]; 5];
        let mut theirs: Meas = [[0.0; 4]; 5];
        for (t, name) in TYPES.iter().enumerate() {
            let n = &o[*name];
            let m = &r.mcal[t];
            ours[t] = [m.g[0], m.g[1], m.t, m.flux];
            theirs[t] = [f(&n["g"][0]), f(&n["g"][1]), f(&n["T"]), f(&n["flux"])];
            for k in 0..2 {
                let d = (ours[t][k] - theirs[t][k]).abs();
                dg.push(d);
                per_type[t] = per_type[t].max(d);
            }
            worst_t = worst_t.max((ours[t][2] / theirs[t][2] - 1.0).abs());
            worst_flux = worst_flux.max((ours[t][3] / theirs[t][3] - 1.0).abs());
            worst_psf_t = worst_psf_t.max((m.psf_t / f(&n["psf_T"]) - 1.0).abs());
        }
        let (a11, a22) = responses(&ours);
        let (b11, b22) = responses(&theirs);
        dr11.push(a11 / b11 - 1.0);
        dr22.push(a22 / b22 - 1.0);
    }
    assert!(!dr11.is_empty(), "every object flagged");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let worst = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let max_dg = worst(&dg);
    Figures {
        objects: objs.len(),
        flagged,
        median_dg: median(&mut dg),
        max_dg,
        max_dg_per_type: per_type,
        mean_dr11: mean(&dr11),
        mean_dr22: mean(&dr22),
        worst_dr11: worst(&dr11),
        worst_dr22: worst(&dr22),
        worst_rel_t: worst_t,
        worst_rel_flux: worst_flux,
        worst_rel_psf_t: worst_psf_t,
    }
}

#[test]
fn default_measurement_agrees_with_converged_ngmix_per_object() {
    let json = data("ngmix_cmp.json");
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    eprintln!("NGMIX-CMP reference versions {}", reference["versions"]);
    let fig = compare(&data("ngmix_cmp.fits"), &json, &MeasureConfig::default());
    fig.print("default");
    assert_eq!(fig.flagged, 0, "flagged objects");
    assert!(
        fig.median_dg <= 1e-5,
        "median |Δg| = {:e} > 1e-5",
        fig.median_dg
    );
    assert!(
        fig.mean_dr11.abs() <= 1e-4,
        "mean ΔR11/R11 = {:e}",
        fig.mean_dr11
    );
    assert!(
        fig.mean_dr22.abs() <= 1e-4,
        "mean ΔR22/R22 = {:e}",
        fig.mean_dr22
    );
}

/// The comparison can fail: measuring the same file without the noise image (a simulated
/// noise field instead), or stopping the LM at ngmix's default tolerances instead of
/// converging, moves the figures far beyond the bounds above.
#[test]
fn the_comparison_resolves_noise_and_convergence() {
    let (fits, json) = (data("ngmix_cmp.fits"), data("ngmix_cmp.json"));
    let mut no_noise_image = MeasureConfig::default();
    no_noise_image.metacal.use_noise_image = false;
    let fig = compare(&fits, &json, &no_noise_image);
    fig.print("use_noise_image=false");
    let loose = MeasureConfig {
        convergence: shearfarm::fit::Convergence::Minpack,
        lm_tol: 1e-5,
        ..MeasureConfig::default()
    };
    let fig2 = compare(&fits, &json, &loose);
    fig2.print("minpack tol 1e-5");
    // measured: median |Δg| 1.8e-2 without the noise image; at MINPACK tolerance 1e-5 median
    // |Δg| 2.1e-5 and mean ΔR11/R11, ΔR22/R22 = +2.7e-4, −4.5e-4
    assert!(fig.median_dg > 1e-3, "{fig:?}");
    assert!(
        fig2.median_dg > 1e-5 || fig2.mean_dr11.abs().max(fig2.mean_dr22.abs()) > 1e-4,
        "{fig2:?}"
    );
}

/// Issue 14: the same on an undersampled PSF, a round Gaussian of 1.6 pixels FWHM (0.176″ on
/// 0.11″ pixels) on an odd 25-pixel PSF stamp, no WCS rotation, 48×48 stamps
/// (`ngmix_cmp_undersampled.{fits,json}`, command in `scripts/ngmix_reference.py`). The first
/// wave's response offset on such a PSF (ΔR11/R11 ≈ −2e-4, ΔR22/R22 ≈ +4e-4 against converged
/// ngmix) is not there with the converged default fits; at MINPACK's 1e-5 tolerances an offset
/// of that size is (measured: median |Δg| 1.6e-5, mean ΔR11/R11 −5.1e-4, ΔR22/R22 +1.1e-4).
/// Measured: median |Δg| 9.5e-7, mean ΔR11/R11 −1.4e-6, ΔR22/R22 −1.1e-5 (worst object
/// 1.5e-4, 1.0e-4). With a 32-pixel (even) PSF stamp and with a 30° rotated WCS (files not
/// committed, `other_file`): median |Δg| 6–8e-7, mean |ΔR/R| ≤ 4.1e-5 in all four
/// combinations on 64×64 stamps.
#[test]
fn undersampled_gaussian_psf_agrees_with_converged_ngmix() {
    let (fits, json) = (
        data("ngmix_cmp_undersampled.fits"),
        data("ngmix_cmp_undersampled.json"),
    );
    let fig = compare(&fits, &json, &MeasureConfig::default());
    fig.print("undersampled default");
    assert_eq!(fig.flagged, 0, "flagged objects");
    assert!(fig.median_dg <= 1e-5, "{fig:?}");
    assert!(fig.mean_dr11.abs() <= 1e-4, "{fig:?}");
    assert!(fig.mean_dr22.abs() <= 1e-4, "{fig:?}");
    let loose = MeasureConfig {
        convergence: shearfarm::fit::Convergence::Minpack,
        lm_tol: 1e-5,
        ..MeasureConfig::default()
    };
    let fig2 = compare(&fits, &json, &loose);
    fig2.print("undersampled minpack tol 1e-5");
    assert!(
        fig2.median_dg > 1e-5 || fig2.mean_dr11.abs().max(fig2.mean_dr22.abs()) > 1e-4,
        "{fig2:?}"
    );
}

/// The same comparison on another file pair, e.g. one written by a modified copy of
/// `scripts/ngmix_reference.py`:
/// `NGMIX_CMP_FITS=/tmp/x.fits NGMIX_CMP_JSON=/tmp/x.json cargo test -p shearfarm --test
/// ngmix_agreement other_file -- --ignored --nocapture`.
#[test]
#[ignore]
fn other_file() {
    let fits = std::env::var("NGMIX_CMP_FITS").expect("NGMIX_CMP_FITS");
    let json = std::env::var("NGMIX_CMP_JSON").expect("NGMIX_CMP_JSON");
    compare(fits.as_ref(), json.as_ref(), &MeasureConfig::default()).print(&fits);
}
