use super::*;
use crate::jacobian::Jacobian;
use crate::meds::fits::Fits;
use crate::profile::KValue;
use crate::render::draw_fft;
use crate::sim::regions::pixel_of;
use std::path::{Path, PathBuf};

/// The roman_imsim-era pixel id used in Yamamoto's scripts and roman_imsim's seed.
const EXAMPLE_REGION: u64 = 2_285_117;
const EXAMPLE_SEED: u64 = 314;
const EXAMPLE_ROWS: usize = 100;

fn example_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/hlis/example_truth.fits")
}

fn regions() -> [u64; 3] {
    [EXAMPLE_REGION, EXAMPLE_REGION + 1, 1_000_000]
}

/// A galaxy with the given component fractions, otherwise typical.
fn gal(bulge_frac: f64, knot_frac: f64, g: [f64; 2]) -> GalaxyTruth {
    let mut t = GalaxyTruth {
        id: 7,
        ra: 10.0,
        dec: -40.0,
        mag: [23.3, 23.1, 23.0],
        disk_hlr: 0.3,
        bulge_hlr: 0.2,
        bulge_frac,
        knot_frac,
        n_knots: if knot_frac > 0.0 { 25 } else { 0 },
        knot_seed: 0xDEAD_BEEF,
        g,
        t_input: 0.0,
        snr: [30.0, 40.0, 27.0],
        snr_multi: 50.0,
    };
    t.t_input = t.composite_t();
    t
}

/// The statistics the paper quotes, within these tolerances over three seeded regions
/// (region-to-region scatter: ~2 % in the count, ~0.03 mag, a few % in the medians).
#[test]
fn default_model_matches_paper() {
    let spec = PopulationSpec::default();
    let mut all = Vec::new();
    for r in regions() {
        let gals = region_galaxies(&spec, EXAMPLE_SEED, r).unwrap();
        let n = gals.len() as f64;
        assert!(
            (n / PAPER.per_region - 1.0).abs() < 0.1,
            "region {r}: {n} galaxies vs {}",
            PAPER.per_region
        );
        for g in &gals {
            assert_eq!(pixel_of(g.ra, g.dec), r, "galaxy {} outside region", g.id);
            assert!(g.snr_multi >= spec.snr_min);
            g.validate().unwrap();
        }
        all.extend(gals);
    }
    let s = population_stats(&all);
    let table = s.comparison_table(3);
    for i in 0..3 {
        assert!(
            (s.mean_mag[i] - PAPER.mean_mag[i]).abs() < 0.1,
            "mean mag {i}\n{table}"
        );
        assert!(
            (s.median_snr[i] / PAPER.median_snr[i] - 1.0).abs() < 0.08,
            "median S/N {i}\n{table}"
        );
    }
    assert!(
        (s.median_snr_multi / PAPER.median_snr_multi - 1.0).abs() < 0.08,
        "{table}"
    );
    assert!((s.mean_t_hlr / PAPER.mean_t - 1.0).abs() < 0.1, "{table}");
    // roman_imsim's shape noise: σ(e) = 0.27 per component, clipped, as g: ~0.14.
    assert!(s.g_rms > 0.12 && s.g_rms < 0.16, "g rms {}", s.g_rms);
    assert!((s.mean_bulge_frac - 0.5).abs() < 0.03);
    // Knots: (1 − b)(1 − d) with b ~ U(0,1), d ~ U(0.75, 1): mean 0.5 × 0.125.
    assert!((s.mean_knot_frac - 0.0625).abs() < 0.01);
}

#[test]
fn deterministic_in_seed_and_region() {
    let spec = PopulationSpec::default();
    let a = region_galaxies(&spec, 5, EXAMPLE_REGION).unwrap();
    let b = region_galaxies(&spec, 5, EXAMPLE_REGION).unwrap();
    assert_eq!(a, b);
    let c = region_galaxies(&spec, 6, EXAMPLE_REGION).unwrap();
    assert_ne!(a, c);
    let d = region_galaxies(&spec, 5, EXAMPLE_REGION + 1).unwrap();
    assert_ne!(a[0].ra, d[0].ra);
    let ids: std::collections::HashSet<i64> = a.iter().map(|g| g.id).collect();
    assert_eq!(ids.len(), a.len(), "ids are unique");
    // A stricter selection keeps the survivors unchanged (each candidate has its own stream).
    let strict = PopulationSpec {
        snr_min: 40.0,
        ..spec.clone()
    };
    let s = region_galaxies(&strict, 5, EXAMPLE_REGION).unwrap();
    assert!(!s.is_empty() && s.len() < a.len());
    for g in &s {
        assert!(a.contains(g));
    }
}

#[test]
fn spec_validation_and_serde() {
    let spec = PopulationSpec::default();
    spec.validate().unwrap();
    let text = toml::to_string(&spec).unwrap();
    let back: PopulationSpec = toml::from_str(&text).unwrap();
    assert_eq!(back, spec);
    let partial: PopulationSpec = toml::from_str("snr_min = 10.0").unwrap();
    assert_eq!(partial.snr_min, 10.0);
    assert_eq!(partial.count_slope, spec.count_slope);
    assert!(toml::from_str::<PopulationSpec>("snr_mni = 10.0").is_err());
    let bad = PopulationSpec {
        hlr_ref: -1.0,
        ..spec.clone()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("hlr_ref"));
    let bad = PopulationSpec {
        e_clip: 0.8,
        ..spec.clone()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("e_clip"));
    let bad = PopulationSpec {
        mag_faint: 17.0,
        ..spec.clone()
    };
    assert!(region_galaxies(&bad, 1, 5).is_err());
    assert!(region_galaxies(&spec, 1, crate::sim::regions::N_PIXELS).is_err());
}

/// The PSF sizes of the S/N model are the farm's Roman PSF at the centre of SCA 1.
#[test]
fn psf_t_defaults_match_roman_psf() {
    let spec = PopulationSpec::default();
    for (i, b) in HLIS_BANDS.iter().enumerate() {
        let t = 2.0 * crate::roman::RomanPsf::centre(*b, 1).unwrap().sigma2();
        assert!(
            (spec.psf_t[i] / t - 1.0).abs() < 0.01,
            "{b:?}: {} vs {t}",
            spec.psf_t[i]
        );
    }
}

/// The S/N estimate against a hand computation for a round galaxy.
#[test]
fn snr_estimate_known_answer() {
    let spec = PopulationSpec::default();
    let (mag, hlr) = (23.0, 0.3);
    let f = 139.8 * 10f64.powf(-0.4 * (mag - 26.511));
    let s2 = hlr * hlr / (2.0 * std::f64::consts::LN_2) + 0.5 * spec.psf_t[1] + 0.11 * 0.11 / 12.0;
    let npix = 4.0 * std::f64::consts::PI * s2 / (0.11 * 0.11);
    let var = 96.12 + 0.015 * 139.8 + 8.5 * 8.5;
    let want = spec.snr_efficiency[1] * f / (npix * var).sqrt() * 6.16f64.sqrt();
    let got = spec.snr_estimate(1, mag, hlr, [0.0, 0.0]);
    assert!((got / want - 1.0).abs() < 1e-12, "{got} vs {want}");
    // An elongated galaxy of the same area: det C is that of the round one only without PSF.
    let e = spec.snr_estimate(1, mag, hlr, [0.3, 0.0]);
    assert!(
        e < got,
        "elongation spreads the PSF-convolved light: {e} vs {got}"
    );
    // 2.5 mag brighter: 10× the S/N.
    let b = spec.snr_estimate(1, mag - 2.5, hlr, [0.0, 0.0]);
    assert!((b / got - 10.0).abs() < 1e-9);
}

#[test]
fn profile_pure_disk_is_exponential() {
    let g = gal(0.0, 0.0, [0.0, 0.0]);
    let p = g.profile(1, 1000.0);
    assert!((p.total_flux() - 1000.0).abs() < 1e-9);
    assert!((p.half_light_radius().unwrap() - 0.3).abs() < 1e-12);
    let e = Profile::exponential_hlr(0.3, 1000.0);
    for r in [0.0, 0.1, 0.5, 1.2] {
        let (a, b) = (p.xvalue(r, 0.3 * r).unwrap(), e.xvalue(r, 0.3 * r).unwrap());
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
    }
    // Exponential <r²> = 6 r0².
    let r0 = 0.3 / crate::profile::EXP_HLR_PER_R0;
    assert!((g.composite_t() - 6.0 * r0 * r0).abs() < 1e-12);
}

#[test]
fn profile_pure_bulge_is_de_vaucouleurs() {
    let g = gal(1.0, 0.0, [0.0, 0.0]);
    let p = g.profile(0, 500.0);
    assert!((p.total_flux() - 500.0).abs() < 1e-9);
    assert!((p.half_light_radius().unwrap() - 0.2).abs() < 1e-12);
    let d = Profile::devaucouleurs_hlr(0.2, 500.0);
    for r in [0.01, 0.1, 0.5, 2.0] {
        let (a, b) = (p.xvalue(r, 0.0).unwrap(), d.xvalue(r, 0.0).unwrap());
        assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
    }
    // de Vaucouleurs <r²> = Γ(16)/(Γ(8) b⁸) hlr² ≈ 21.68 hlr².
    assert!((g.composite_t() / (0.04 * 21.677) - 1.0).abs() < 1e-3);
}

#[test]
fn knots_conserve_flux_and_are_the_same_in_every_band() {
    let g = gal(0.3, 0.15, [0.1, -0.05]);
    assert!((g.disk_frac() - 0.55).abs() < 1e-12);
    let knots_of = |p: &Profile| -> Vec<[f64; 2]> {
        fn walk(p: &Profile, out: &mut Vec<[f64; 2]>) {
            match p {
                Profile::Knots { positions, .. } => out.extend(positions),
                Profile::Sum(v) => v.iter().for_each(|q| walk(q, out)),
                Profile::Transformed { inner, .. } => walk(inner, out),
                _ => {}
            }
        }
        let mut out = Vec::new();
        walk(p, &mut out);
        out
    };
    let pj = g.profile(0, 800.0);
    let pf = g.profile(2, 300.0);
    assert!((pj.total_flux() - 800.0).abs() < 1e-9);
    assert!((pf.total_flux() - 300.0).abs() < 1e-9);
    assert!((pj.flux() - 800.0).abs() < 1e-9, "k = 0 value is the flux");
    let (kj, kf) = (knots_of(&pj), knots_of(&pf));
    assert_eq!(kj.len(), 25);
    assert_eq!(kj, kf);
    // Another seed moves the knots.
    let mut h = g.clone();
    h.knot_seed += 1;
    assert_ne!(knots_of(&h.profile(0, 800.0)), kj);
}

/// `composite_t` (analytic components + realised knots, sheared) against the second moments of
/// a finely drawn disk + knots galaxy (no bulge: its r⁻ wings need a far larger stamp).
#[test]
fn composite_t_matches_drawn_moments() {
    let g = gal(0.0, 0.2, [0.2, 0.1]);
    let p = g.profile(1, 1.0);
    let psf = Profile::gaussian_sigma(0.01, 1.0);
    let (n, scale) = (512usize, 0.02);
    let c = (n - 1) as f64 / 2.0;
    let jac = Jacobian::from_scale(c, c, scale);
    let comps: [&dyn KValue; 2] = [&p, &psf];
    let img = draw_fft(&comps, n, n, &jac, true).unwrap();
    let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
    for r in 0..n {
        for col in 0..n {
            let w = img.get(r, col);
            s += w;
            su += w * (col as f64 - c) * scale;
            sv += w * (r as f64 - c) * scale;
        }
    }
    let (mu, mv) = (su / s, sv / s);
    let mut t = 0.0;
    for r in 0..n {
        for col in 0..n {
            let (u, v) = ((col as f64 - c) * scale - mu, (r as f64 - c) * scale - mv);
            t += img.get(r, col) * (u * u + v * v);
        }
    }
    t /= s;
    // Subtract the PSF's and the pixel's T.
    let t = t - 2.0 * 0.01 * 0.01 - scale * scale / 6.0;
    assert!(
        (t / g.composite_t() - 1.0).abs() < 0.01,
        "{t} vs {}",
        g.composite_t()
    );
}

fn render_box_flux(p: &Profile, psf: &dyn KValue, side: usize, offset: f64) -> f64 {
    // Drawn on a stamp 4× larger (so nothing wraps into the box), summed over the central box.
    let big = 4 * side;
    let c = (big - 1) as f64 / 2.0 + offset;
    let jac = Jacobian::from_scale(c, c, 0.11);
    let comps: [&dyn KValue; 2] = [p, psf];
    let img = draw_fft(&comps, big, big, &jac, true).unwrap();
    let lo = (big - side) / 2;
    let mut s = 0.0;
    for r in lo..lo + side {
        for col in lo..lo + side {
            s += img.get(r, col);
        }
    }
    s
}

/// Share of the galaxy's light in the centred box of `side`, over a point source's share.
fn relative_share(p: &Profile, psf: &dyn KValue, side: usize, offset: f64) -> f64 {
    let star = Profile::point_source(1.0);
    (render_box_flux(p, psf, side, offset) / p.total_flux())
        / (render_box_flux(&star, psf, side, offset) / psf.flux())
}

#[test]
fn stamp_size_holds_the_flux_fraction() {
    let psf = Profile::moffat_fwhm(3.0, 0.18, 1.0);
    let frac = 0.995;
    for g in [gal(0.0, 0.1, [0.3, 0.1]), gal(0.6, 0.1, [-0.2, 0.2])] {
        let p = g.profile(1, 1000.0).shear(0.02, 0.0);
        for rule in [StampRule::PsfRelative, StampRule::Absolute] {
            let s = try_stamp_size(&p, &psf, 0.11, frac, 256, rule)
                .unwrap()
                .unwrap();
            assert_eq!(s % 2, 0, "even side");
            let held = |side: usize, offset: f64| match rule {
                StampRule::PsfRelative => relative_share(&p, &psf, side, offset),
                StampRule::Absolute => render_box_flux(&p, &psf, side, offset) / 1000.0,
            };
            assert!(held(s, 0.0) >= frac, "{rule:?} side {s}: {}", held(s, 0.0));
            // Half a pixel off centre (either axis), still held.
            let h = held(s, 0.5);
            assert!(h >= frac * (1.0 - 1e-9), "{rule:?} side {s} offset: {h}");
            // Four pixels smaller is not enough.
            let less = held(s - 4, 0.0);
            assert!(less < frac, "{rule:?} side {}: {less}", s - 4);
            // Above `max`: None.
            assert_eq!(try_stamp_size(&p, &psf, 0.11, frac, s - 2, rule), Ok(None));
            assert_eq!(try_stamp_size(&p, &psf, 0.11, frac, s, rule), Ok(Some(s)));
        }
        assert!(stamp_size(&p, &psf, 0.11, frac, 256).is_some());
    }
    // The bulge's wings need far more than a Gaussian of the same hlr (the simple sims' stand-in).
    let bulge = gal(1.0, 0.0, [0.0, 0.0]).profile(1, 1.0);
    let gauss = Profile::gaussian_hlr(0.2, 1.0);
    let sb = stamp_size(&bulge, &psf, 0.11, frac, 256).unwrap();
    let sg = stamp_size(&gauss, &psf, 0.11, frac, 256).unwrap();
    assert!(sb > 4 * sg, "bulge {sb} vs Gaussian {sg}");
    // A large bulge exceeds roman_imsim's 256 pixels.
    let big = Profile::devaucouleurs_hlr(1.5, 1.0);
    assert_eq!(stamp_size(&big, &psf, 0.11, frac, 256), None);
    let rel = StampRule::PsfRelative;
    assert_eq!(try_stamp_size(&big, &psf, 0.11, frac, 256, rel), Ok(None));
    // Bad input is an error from the try_ form, None from the plain one.
    assert!(try_stamp_size(&gauss, &psf, 0.0, frac, 256, rel).is_err());
    assert!(try_stamp_size(&gauss, &psf, 0.11, 1.0, 256, rel).is_err());
    assert_eq!(stamp_size(&gauss, &psf, 0.11, f64::NAN, 256), None);
}

/// With the Roman PSF no stamp up to 256 pixels holds 99.5 % of the convolved flux (its
/// diffraction wings), while the relative rule gives a galaxy the stamp its own light needs.
#[test]
fn stamp_size_with_the_roman_psf() {
    let psf = crate::roman::RomanPsf::centre(Band::H158, 1).unwrap();
    let frac = 0.995;
    let star = Profile::point_source(1.0);
    assert_eq!(stamp_size(&star, &psf, 0.11, frac, 256), Some(2));
    assert_eq!(
        try_stamp_size(&star, &psf, 0.11, frac, 256, StampRule::Absolute),
        Ok(None)
    );
    let p = gal(0.0, 0.1, [0.2, 0.0]).profile(1, 1.0);
    let s = stamp_size(&p, &psf, 0.11, frac, 256).unwrap();
    assert!((8..=64).contains(&s), "side {s}");
    assert!(relative_share(&p, &psf, s, 0.0) >= frac);
    assert!(relative_share(&p, &psf, s - 4, 0.0) < frac);
    // One sizer for many objects gives the same answers as one call each.
    let sizer = StampSizer::new(&psf, 0.11, frac, 256, StampRule::PsfRelative).unwrap();
    for g in region_galaxies(&PopulationSpec::default(), 9, EXAMPLE_REGION)
        .unwrap()
        .iter()
        .take(5)
    {
        let p = g.profile(1, 1.0);
        assert_eq!(
            sizer.size(&p).unwrap(),
            stamp_size(&p, &psf, 0.11, frac, 256)
        );
    }
    // A point source 2″ off centre (a far knot, drawn through the moved star image): the box
    // must reach past it (|u|/p = 18.2 pixels) far enough to hold its PSF as completely as a
    // centred star's, which the exact drawing confirms.
    let far = Profile::point_source(1.0).shift(2.0, 0.0);
    let s = sizer.size(&far).unwrap().unwrap();
    assert!(s > 40, "side {s}");
    let share = relative_share(&far, &psf, s, 0.0);
    assert!(share >= frac * (1.0 - 1e-3), "side {s}: {share}");
    assert!(relative_share(&far, &psf, s - 8, 0.0) < frac, "side {s}");
}

#[test]
fn truth_catalog_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("truth.fits");
    let mut gals = region_galaxies(&PopulationSpec::default(), 3, EXAMPLE_REGION).unwrap();
    gals.truncate(60);
    gals[0].knot_seed = u64::MAX - 5; // the sign bit survives the int64 column
    write_truth_catalog(&path, &gals).unwrap();
    let back = read_truth_catalog(&path).unwrap();
    assert_eq!(back, gals);
    // Gzip-compressed (cfitsio writes and reads `.gz` transparently).
    let gz = d.path().join("truth.fits.gz");
    write_truth_catalog(&gz, &gals).unwrap();
    assert_eq!(read_truth_catalog(&gz).unwrap(), gals);
    // Overwriting works (temporary file + rename).
    write_truth_catalog(&path, &gals[..10]).unwrap();
    assert_eq!(read_truth_catalog(&path).unwrap().len(), 10);
    // An invalid galaxy is not written.
    let mut bad = gals[..3].to_vec();
    bad[2].disk_hlr = -1.0;
    let e = write_truth_catalog(&path, &bad).unwrap_err().to_string();
    assert!(e.contains("row 2") && e.contains("disk_hlr"), "{e}");
}

/// Writes a truth-like table with the given columns (all `1D` except the integer ones).
fn write_table(path: &Path, cols: &[(&str, Vec<f64>)]) {
    let _ = std::fs::remove_file(path);
    let mut f = Fits::create(path).unwrap();
    let ints = ["id", "n_knots", "knot_seed"];
    let spec: Vec<(String, String)> = cols
        .iter()
        .map(|(n, _)| {
            let form = if ints.contains(n) { "1K" } else { "1D" };
            (n.to_string(), form.to_string())
        })
        .collect();
    f.create_table(TRUTH_EXTNAME, &spec, cols[0].1.len() as i64)
        .unwrap();
    for (i, (n, v)) in cols.iter().enumerate() {
        if ints.contains(n) {
            let iv: Vec<i64> = v.iter().map(|x| *x as i64).collect();
            f.write_col_i64(i as i32 + 1, &iv).unwrap();
        } else {
            f.write_col_f64(i as i32 + 1, v).unwrap();
        }
    }
    f.close().unwrap();
}

fn minimal_columns(n: usize) -> Vec<(&'static str, Vec<f64>)> {
    let c = |x: f64| vec![x; n];
    vec![
        ("id", (0..n).map(|i| i as f64).collect()),
        ("ra", c(10.0)),
        ("dec", c(-40.0)),
        ("mag_J129", c(23.3)),
        ("mag_H158", c(23.1)),
        ("mag_F184", c(23.0)),
        ("disk_hlr", c(0.3)),
        ("bulge_hlr", c(0.3)),
        ("bulge_frac", c(0.4)),
        ("knot_frac", c(0.1)),
        ("n_knots", c(25.0)),
        ("knot_seed", c(12345.0)),
        ("g1", c(0.1)),
        ("g2", c(-0.1)),
    ]
}

#[test]
fn truth_catalog_optional_columns_and_bad_input() {
    let d = tempfile::tempdir().unwrap();
    // Only the required columns: t_input is computed, the S/N is NaN.
    let ok = d.path().join("minimal.fits");
    write_table(&ok, &minimal_columns(4));
    let g = read_truth_catalog(&ok).unwrap();
    assert_eq!(g.len(), 4);
    assert!((g[2].t_input - g[2].composite_t()).abs() < 1e-15 && g[2].t_input > 0.0);
    assert!(g[2].snr_multi.is_nan());
    // And the spec can fill the S/N in.
    let mut g2 = g[2].clone();
    PopulationSpec::default().estimate_snr(&mut g2);
    assert!(g2.snr_multi.is_finite() && g2.snr_multi > 0.0);

    // A missing required column names the file and the column.
    let missing = d.path().join("missing.fits");
    let mut cols = minimal_columns(4);
    cols.retain(|c| c.0 != "bulge_frac");
    write_table(&missing, &cols);
    let e = read_truth_catalog(&missing).unwrap_err().to_string();
    assert!(
        e.contains("missing.fits") && e.contains("`bulge_frac`"),
        "{e}"
    );
    // A bad value names the file, the row and the column.
    let badval = d.path().join("badval.fits");
    let mut cols = minimal_columns(5);
    cols[9].1[3] = 0.9; // knot_frac > 1 − bulge_frac
    write_table(&badval, &cols);
    let e = read_truth_catalog(&badval).unwrap_err().to_string();
    assert!(
        e.contains("badval.fits") && e.contains("row 3") && e.contains("knot_frac"),
        "{e}"
    );
    let mut cols = minimal_columns(5);
    cols[12].1[1] = f64::NAN;
    write_table(&badval, &cols);
    let e = read_truth_catalog(&badval).unwrap_err().to_string();
    assert!(e.contains("row 1") && e.contains("g1/g2"), "{e}");
    // Duplicate ids.
    let mut cols = minimal_columns(5);
    cols[0].1[4] = 1.0;
    write_table(&badval, &cols);
    let e = read_truth_catalog(&badval).unwrap_err().to_string();
    assert!(e.contains("row 4") && e.contains("duplicate"), "{e}");
    // Not FITS at all, and no file.
    let junk = d.path().join("junk.fits");
    std::fs::write(&junk, b"SIMPLE? no, this is not a FITS file").unwrap();
    let e = read_truth_catalog(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.fits"), "{e}");
    let e = read_truth_catalog(&d.path().join("absent.fits"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.fits"), "{e}");
    // A truncated catalog (the last bytes cut off).
    let full = d.path().join("full.fits");
    let gals = region_galaxies(&PopulationSpec::default(), 3, EXAMPLE_REGION).unwrap();
    write_truth_catalog(&full, &gals).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let cut = d.path().join("cut.fits");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_truth_catalog(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.fits"), "{e}");
}

/// The committed example is the model's first rows of region 2285117, seed 314. Regenerate
/// after a model change with
/// `cargo test -p shearfarm --lib hlis::population::tests::write_example_catalog -- --ignored`.
#[test]
fn example_catalog_is_the_model() {
    let back = read_truth_catalog(&example_path()).unwrap();
    let mut gals =
        region_galaxies(&PopulationSpec::default(), EXAMPLE_SEED, EXAMPLE_REGION).unwrap();
    gals.truncate(EXAMPLE_ROWS);
    assert_eq!(
        back, gals,
        "shared/data/hlis/example_truth.fits is stale: regenerate it (see this test's docs)"
    );
}

#[test]
#[ignore]
fn write_example_catalog() {
    let mut gals =
        region_galaxies(&PopulationSpec::default(), EXAMPLE_SEED, EXAMPLE_REGION).unwrap();
    gals.truncate(EXAMPLE_ROWS);
    std::fs::create_dir_all(example_path().parent().unwrap()).unwrap();
    write_truth_catalog(&example_path(), &gals).unwrap();
}

/// The report's numbers over `HLIS_REGIONS` regions (default 20) of seed 314; with
/// `HLIS_STAMPS=n` also the stamp sizes of n galaxies (H158, Roman PSF of SCA 1) and the share
/// above 256 pixels.
/// `cargo test --release -p shearfarm --lib hlis::population::tests::report_numbers --
/// --ignored --nocapture`
#[test]
#[ignore]
fn report_numbers() {
    let spec = PopulationSpec::default();
    let n: usize = std::env::var("HLIS_REGIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let mut all = Vec::new();
    for r in 0..n as u64 {
        all.extend(region_galaxies(&spec, EXAMPLE_SEED, EXAMPLE_REGION + r).unwrap());
    }
    let s = population_stats(&all);
    println!("{}", s.comparison_table(n));
    println!("{}", s.histogram_text());
    let n_stamps: usize = std::env::var("HLIS_STAMPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    if n_stamps > 0 {
        let psf = crate::roman::RomanPsf::centre(Band::H158, 1).unwrap();
        let sizer = StampSizer::new(
            &psf,
            0.11,
            spec.stamp_flux_fraction,
            spec.stamp_max,
            StampRule::PsfRelative,
        )
        .unwrap();
        let mut sizes = Vec::new();
        let mut dropped = 0;
        let t0 = std::time::Instant::now();
        // Every 7th galaxy: a sample spread over the regions.
        for g in all.iter().step_by(7).take(n_stamps) {
            let p = g.profile(1, 1.0).shear(0.02, 0.0);
            match sizer.size(&p).unwrap() {
                Some(s) => sizes.push(s as f64),
                None => dropped += 1,
            }
        }
        let dt = t0.elapsed().as_secs_f64();
        let h = Histogram::new(sizes.iter().copied(), 0.0, 256.0, 16);
        let m = sizes.len() + dropped;
        println!(
            "stamps (H158, Roman PSF SCA 1, {} of flux, {m} galaxies): {dropped} ({:.1} %) above \
             {} px; sides in bins of 16 px {:?}, below 32 px: {}; {:.1} ms per galaxy",
            spec.stamp_flux_fraction,
            100.0 * dropped as f64 / m as f64,
            spec.stamp_max,
            h.counts,
            sizes.iter().filter(|&&s| s < 32.0).count(),
            1e3 * dt / m as f64
        );
    }
}

/// The point-source box fractions of the Roman PSF quoted in the `stamp` module docs:
/// `cargo test -p shearfarm --lib hlis::population::tests::roman_psf_box_fractions --
/// --ignored --nocapture`.
#[test]
#[ignore]
fn roman_psf_box_fractions() {
    for b in HLIS_BANDS {
        let psf = crate::roman::RomanPsf::centre(b, 1).unwrap();
        let n = 513;
        let c = 256.0;
        let jac = Jacobian::from_scale(c, c, 0.11);
        let pt = Profile::point_source(1.0);
        let comps: [&dyn KValue; 2] = [&pt, &psf];
        let img = draw_fft(&comps, n, n, &jac, true).unwrap();
        let mut out = Vec::new();
        for side in [17usize, 33, 65, 129, 257, 513] {
            let lo = (n - side) / 2;
            let mut s = 0.0;
            for r in lo..lo + side {
                for col in lo..lo + side {
                    s += img.get(r, col);
                }
            }
            out.push((side, s));
        }
        println!("{b:?} flux {} {:?} total {}", psf.flux(), out, img.sum());
    }
}
