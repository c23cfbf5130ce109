//! Tests of the simulation model: presets, TOML, objects, regions, the stamp rule.

use super::regions::{
    N_PIXELS, PIXEL_AREA_DEG2, angular_distance_deg, pixel_center, pixel_of, position_in_pixel,
};
use super::stamp::{erf, erfc, gaussian_box_fraction, object_covariance, stamp_size};
use super::*;
use crate::rng::SfRng;

#[test]
fn presets_validate_and_differ_as_in_table_3() {
    for name in PRESETS {
        let p = preset(name).unwrap_or_else(|| panic!("{name}"));
        p.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        if *name == "realsize-0.02" {
            // basic-0.02 with a size per object and a 3× oversampled PSF image (issue 14)
            assert_eq!(p.galaxy, GalaxyModel::Gaussian { hlr: 0.28 });
            assert_eq!(p.size, Some(SizeDist::roman_wl()));
            assert_eq!(p.psf_oversample, 3);
            assert_eq!(
                SimSpec {
                    galaxy: GalaxyModel::Gaussian { hlr: 1.0 },
                    size: None,
                    psf_oversample: 1,
                    ..p.clone()
                },
                SimSpec::default()
            );
            continue;
        }
        assert_eq!(p.size, None, "{name}");
        assert_eq!(p.galaxy, GalaxyModel::Gaussian { hlr: 1.0 });
        if *name != "romanpsf-0.02" {
            assert_eq!(p.psf, PsfModel::Gaussian { hlr: 0.089 });
        }
        assert_eq!(
            (p.pixel_scale, p.band, p.exptime),
            (0.11, Band::H158, 139.8)
        );
    }
    assert_eq!(preset("basic-0.05").unwrap().shear, 0.05);
    assert_eq!(preset("basic-0.1").unwrap().shear, 0.1);
    assert_eq!(
        preset("doublesky-0.02").unwrap().sky_level,
        2.0 * preset("basic-0.02").unwrap().sky_level
    );
    assert!(preset("basic-0.03").is_none());
    // The faint limit of the stand-in magnitudes keeps the optimal S/N near 10 (as documented
    // on MagnitudeDist): F(23.5) = 10^(−0.4·(23.5 − 15.074))·37570·139.8 = 2238 e⁻.
    let b = preset("basic-0.02").unwrap();
    let f = b.flux_of(23.5);
    assert!((f / 2238.0 - 1.0).abs() < 1e-3, "{f}");
    let snr = b.optimal_snr(f).unwrap();
    assert!((9.0..11.0).contains(&snr), "{snr}");
    let d = preset("doublesky-0.02").unwrap();
    assert!((d.optimal_snr(f).unwrap() * 2f64.sqrt() / snr - 1.0).abs() < 1e-12);
    assert!((preset("basic-0.02").unwrap().sky_per_pixel() - 69.143_756).abs() < 1e-5);
}

#[test]
fn validation_names_the_field() {
    let field = |s: SimSpec| match s.validate() {
        Err(Error::Config { field, .. }) => field,
        other => panic!("expected a config error, got {other:?}"),
    };
    let b = SimSpec::default();
    assert_eq!(
        field(SimSpec {
            psf: PsfModel::Gaussian { hlr: -1.0 },
            ..b.clone()
        }),
        "sim.psf.hlr"
    );
    assert_eq!(
        field(SimSpec {
            psf: PsfModel::Moffat {
                beta: 0.5,
                fwhm: 0.2
            },
            ..b.clone()
        }),
        "sim.psf.beta"
    );
    assert_eq!(
        field(SimSpec {
            shear: 0.0,
            ..b.clone()
        }),
        "sim.shear"
    );
    assert_eq!(
        field(SimSpec {
            pixel_scale: f64::NAN,
            ..b.clone()
        }),
        "sim.pixel_scale"
    );
    assert_eq!(
        field(SimSpec {
            stamp_max: 500,
            ..b.clone()
        }),
        "sim.stamp_max"
    );
    assert_eq!(
        field(SimSpec {
            max_offset: 0.7,
            ..b.clone()
        }),
        "sim.max_offset"
    );
    assert_eq!(
        field(SimSpec {
            galaxy: GalaxyModel::Exponential { hlr: 0.0 },
            ..b.clone()
        }),
        "sim.galaxy.hlr"
    );
    let roman = |sca: u8, sca_pos: Option<[f64; 2]>, rotation_deg: f64| SimSpec {
        psf: PsfModel::Roman {
            band: None,
            sca,
            sca_pos,
            rotation_deg,
        },
        ..b.clone()
    };
    assert!(roman(1, None, 0.0).validate().is_ok());
    assert_eq!(field(roman(0, None, 0.0)), "sim.psf.sca");
    assert_eq!(field(roman(19, None, 0.0)), "sim.psf.sca");
    assert_eq!(
        field(roman(2, Some([f64::NAN, 1.0]), 0.0)),
        "sim.psf.sca_pos"
    );
    assert_eq!(field(roman(2, None, f64::INFINITY)), "sim.psf.rotation_deg");
    // An unvalidated bad SCA is an error, not a panic, where the PSF is built.
    assert!(stamp::psf_sigma2(&roman(0, None, 0.0).psf, Band::H158).is_err());
}

#[test]
fn romanpsf_preset_is_basic_with_the_roman_psf() {
    // Paper Table 3, last row: basic-0.02 with the Roman H158 PSF (SCA 1, centre, not rotated).
    let r = preset("romanpsf-0.02").unwrap();
    let b = preset("basic-0.02").unwrap();
    assert_eq!(
        r.psf,
        PsfModel::Roman {
            band: None,
            sca: 1,
            sca_pos: None,
            rotation_deg: 0.0
        }
    );
    // ... with its PSF image 2× oversampled (issue 14: the native 65² stamp's truncation)
    // over 257 native pixels (99.5 % of the flux).
    assert_eq!(r.psf_oversample, 2);
    assert_eq!(r.psf_extent, Some(257));
    assert_eq!(
        SimSpec {
            psf: b.psf.clone(),
            psf_oversample: 1,
            psf_extent: None,
            ..r.clone()
        },
        b
    );
    r.validate().unwrap();
    // The stamp rule's PSF σ² is the Roman PSF's adaptive one (H158 σ ≈ 0.052″), and the
    // optimal S/N is then slightly above basic-0.02's (σ_PSF 0.0756″ there).
    let s2 = stamp::psf_sigma2(&r.psf, r.band).unwrap();
    assert!(
        (0.045f64.powi(2)..0.06f64.powi(2)).contains(&s2),
        "{}",
        s2.sqrt()
    );
    let f = r.flux_of(22.0);
    let ratio = r.optimal_snr(f).unwrap() / b.optimal_snr(f).unwrap();
    assert!((ratio - 1.0).abs() < 0.01, "{ratio}");
}

#[test]
fn toml_round_trip_and_override() {
    for name in PRESETS {
        let p = preset(name).unwrap();
        let text = toml::to_string(&p).unwrap();
        let back: SimSpec = toml::from_str(&text).unwrap();
        assert_eq!(p, back, "{name}:\n{text}");
    }
    // Optional fields and the Roman variant survive a round trip too.
    let odd = SimSpec {
        stamp_override: Some(48),
        psf: PsfModel::Roman {
            band: Some(Band::J129),
            sca: 7,
            sca_pos: Some([100.5, 3000.0]),
            rotation_deg: 30.0,
        },
        galaxy: GalaxyModel::BulgeDiskKnots {
            disk_hlr: 0.5,
            bulge_hlr: 0.2,
            bulge_frac: 0.3,
            knot_frac: 0.1,
            n_knots: 10,
        },
        magnitudes: MagnitudeDist::Fixed { mag: 22.0 },
        ..SimSpec::default()
    };
    let json = serde_json::to_string(&odd).unwrap(); // jobs may travel as JSON
    assert_eq!(
        odd,
        serde_json::from_str::<SimSpec>(&json).unwrap(),
        "{json}"
    );
    let text = toml::to_string(&odd).unwrap();
    assert_eq!(odd, toml::from_str::<SimSpec>(&text).unwrap(), "{text}");
    // A campaign overriding one field of a preset.
    let over: toml::Table = toml::from_str("stamp_override = 64\n[psf]\nhlr = 0.1\n").unwrap();
    let s = preset("doublesky-0.02")
        .unwrap()
        .with_overrides(&over)
        .unwrap();
    assert_eq!(s.stamp_override, Some(64));
    assert_eq!(s.psf, PsfModel::Gaussian { hlr: 0.1 });
    assert_eq!(s.sky_level, 11428.72);
    // Changing a model's kind replaces the table.
    let over: toml::Table =
        toml::from_str("psf = { kind = \"moffat\", beta = 3.5, fwhm = 0.2 }").unwrap();
    let s = SimSpec::default().with_overrides(&over).unwrap();
    assert_eq!(
        s.psf,
        PsfModel::Moffat {
            beta: 3.5,
            fwhm: 0.2
        }
    );
    // A partial spec parses with the defaults, unknown fields are refused.
    let s = SimSpec::from_toml("shear = 0.05\nring = true").unwrap();
    assert_eq!((s.shear, s.ring, s.sky_level), (0.05, true, 5714.36));
    assert!(SimSpec::from_toml("sheer = 0.05").is_err());
    let bad: toml::Table = toml::from_str("[psf]\nwidth = 1.0").unwrap();
    assert!(SimSpec::default().with_overrides(&bad).is_err());
    let bad: toml::Table = toml::from_str("max_offset = 3.0").unwrap();
    assert!(
        matches!(SimSpec::default().with_overrides(&bad), Err(Error::Config { field, .. }) if field == "sim.max_offset")
    );
}

#[test]
fn object_draws_are_deterministic_and_independent() {
    let spec = SimSpec::default();
    let region = regions_near(52.0, -28.0, 1)[0];
    let a = object_truth(&spec, 17, region, 5);
    assert_eq!(a, object_truth(&spec, 17, region, 5));
    let b = object_truth(&spec, 17, region, 6);
    let c = object_truth(&spec, 18, region, 5);
    assert_ne!(a.g, b.g);
    assert_ne!(a.g, c.g);
    assert_ne!(a.mag, b.mag);
    assert_eq!(pixel_of(a.lon_deg, a.lat_deg), region);
    assert!((a.flux - spec.flux_of(a.mag)).abs() < 1e-9 * a.flux);
    assert!(a.offset.iter().all(|o| o.abs() <= 0.5) && a.stamp.is_multiple_of(32));
    // The draws do not depend on the shear (the four realisations share them).
    let other = SimSpec {
        shear: 0.1,
        ..spec.clone()
    };
    let d = object_truth(&other, 17, region, 5);
    assert_eq!(
        (a.g, a.mag, a.offset, a.lon_deg),
        (d.g, d.mag, d.offset, d.lon_deg)
    );
    // Correlation of g1 between neighbouring indices is consistent with zero (5σ, n = 4000).
    let gs: Vec<f64> = (0..4001)
        .map(|i| object_truth(&spec, 3, region, i).g[0])
        .collect();
    let r: f64 = gs.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (4000.0 * 0.267f64.powi(2));
    assert!(r.abs() < 5.0 / 4000f64.sqrt(), "lag-1 correlation {r}");
}

/// `realsize-0.02`: log-normal sizes (median 0.28″, σ_ln 0.35, clamped to [0.1″, 1″]) give the
/// Roman weak-lensing sample's mean T ≈ 0.15 arcsec² (Gaussian T = 2σ², σ = hlr / 1.1774): the
/// sample median within 3 % and the mean T within 5 % of the distribution's (0.145 before the
/// clamp, which moves it by < 0.5 %), on 4000 objects. The size comes from its own stream: the
/// other draws equal basic-0.02's, ring twins share a size, and the stamp follows it (smaller
/// stamps than basic-0.02's 1″ galaxies). A bad distribution names its field.
#[test]
fn realsize_objects_have_the_roman_weak_lensing_sizes() {
    let spec = preset("realsize-0.02").unwrap();
    let basic = preset("basic-0.02").unwrap();
    let region = regions_near(52.0, -28.0, 1)[0];
    let n = 4000;
    let ts: Vec<_> = (0..n).map(|i| object_truth(&spec, 5, region, i)).collect();
    let mut h: Vec<f64> = ts.iter().map(|t| t.hlr).collect();
    h.sort_by(f64::total_cmp);
    assert!(
        (h[n as usize / 2] / 0.28 - 1.0).abs() < 0.03,
        "median {}",
        h[n as usize / 2]
    );
    assert!(h[0] >= 0.1 && h[n as usize - 1] <= 1.0);
    let t_of = |hlr: f64| 2.0 * (hlr / 1.177_410_022_515_474_7).powi(2);
    let mean_t = h.iter().map(|&x| t_of(x)).sum::<f64>() / n as f64;
    let want = t_of(0.28) * (2.0 * 0.35f64 * 0.35).exp();
    assert!((want - 0.145).abs() < 1e-3, "{want}");
    assert!(
        (mean_t / want - 1.0).abs() < 0.05,
        "mean T {mean_t} vs {want}"
    );
    let mut stamps: Vec<usize> = ts.iter().map(|t| t.stamp).collect();
    stamps.sort();
    eprintln!(
        "realsize stamps: median {}, 90th percentile {}, largest {}",
        stamps[n as usize / 2],
        stamps[9 * n as usize / 10],
        stamps[n as usize - 1]
    );
    assert!(
        stamps[n as usize / 2] <= 64,
        "median stamp {}",
        stamps[n as usize / 2]
    );
    let b = object_truth(&basic, 5, region, 7);
    let r = &ts[7];
    assert_eq!((b.g, b.mag, b.offset), (r.g, r.mag, r.offset));
    assert!(r.stamp < b.stamp, "{} vs {}", r.stamp, b.stamp);
    let ring = SimSpec {
        ring: true,
        ..spec.clone()
    };
    assert_eq!(
        object_truth(&ring, 5, region, 10).hlr,
        object_truth(&ring, 5, region, 11).hlr
    );
    let bad = SimSpec {
        size: Some(SizeDist {
            min_hlr: 0.5,
            ..SizeDist::roman_wl()
        }),
        ..spec.clone()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("sim.size"));
}

#[test]
fn ring_twins_are_rotated_copies() {
    let spec = SimSpec {
        ring: true,
        ..SimSpec::default()
    };
    let region = regions_near(10.0, 10.0, 1)[0];
    let p = object_truth(&spec, 1, region, 8);
    let t = object_truth(&spec, 1, region, 9);
    assert_eq!(t.g, [-p.g[0], -p.g[1]]);
    assert_eq!(
        (t.mag, t.offset, t.lon_deg, t.knots_index),
        (p.mag, p.offset, p.lon_deg, 8)
    );
    assert!(t.ring_twin && !p.ring_twin && t.rotation == std::f64::consts::FRAC_PI_2);
    assert_ne!(t.noise_rng(1).next_u64(), p.noise_rng(1).next_u64());
    assert_eq!(t.knots_rng(1).next_u64(), p.knots_rng(1).next_u64());
    // Without rings, object 9 is its own galaxy.
    assert_ne!(object_truth(&SimSpec::default(), 1, region, 9).g, t.g);
}

#[test]
fn ellipticity_sigma_and_truncation() {
    let d = EllipticityDist::default();
    assert!(
        (d.truncated_sigma() - 0.2671).abs() < 2e-4,
        "{}",
        d.truncated_sigma()
    );
    let mut rng = SfRng::from_seed(8);
    let n = 40_000;
    let (mut s1, mut s2, mut mx) = (0.0, 0.0, 0.0f64);
    for _ in 0..n {
        let g = object::draw_ellipticity(&d, &mut rng);
        s1 += g[0] * g[0];
        s2 += g[1] * g[1];
        mx = mx.max(g[0].hypot(g[1]));
    }
    let want = d.truncated_sigma();
    // sd of a sample σ ≈ σ·√(κ/(4n)) with κ ≈ 2 (near-Gaussian): 0.35 % → 5σ ≈ 1.8 %.
    for s in [s1, s2] {
        let sig = (s / n as f64).sqrt();
        assert!((sig / want - 1.0).abs() < 0.018, "σ {sig} vs {want}");
    }
    assert!(mx < 0.9);
}

#[test]
fn magnitudes_follow_the_power_law() {
    // Mean of a truncated exponential in m with rate a = 0.3 ln 10 on [20, 23.5]:
    // max − 1/a + Δ/(e^{aΔ} − 1) = 22.395; sd ≈ 0.85, n = 20 000 → 5σ = 0.03.
    let d = MagnitudeDist::PowerLaw {
        min: 20.0,
        max: 23.5,
        slope: 0.3,
    };
    let a = 0.3 * std::f64::consts::LN_10;
    let want = 23.5 - 1.0 / a + 3.5 / ((a * 3.5).exp() - 1.0);
    let mut rng = SfRng::from_seed(4);
    let ms: Vec<f64> = (0..20_000)
        .map(|_| object::draw_magnitude(&d, &mut rng))
        .collect();
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    assert!((mean - want).abs() < 0.03, "{mean} vs {want}");
    assert!(ms.iter().all(|m| (20.0..23.5).contains(m)));
    assert_eq!(
        object::draw_magnitude(&MagnitudeDist::Fixed { mag: 21.0 }, &mut rng),
        21.0
    );
}

#[test]
fn regions_near_are_distinct_and_sorted_by_distance() {
    for &(lon, lat) in &[(52.0, -28.0), (0.0, 0.0), (359.9, 89.9), (45.0, 41.8)] {
        let r = regions_near(lon, lat, 480);
        assert_eq!(r.len(), 480);
        let mut s = r.clone();
        s.sort();
        s.dedup();
        assert_eq!(s.len(), 480, "duplicates at ({lon}, {lat})");
        let d: Vec<f64> = r
            .iter()
            .map(|&h| angular_distance_deg((lon, lat), pixel_center(h)))
            .collect();
        assert!(d.windows(2).all(|w| w[0] <= w[1]));
        // The pixel holding the centre is among the nearest centres (not always the first one
        // near the poles, where pixels are not centrally symmetric).
        assert!(r[..4].contains(&pixel_of(lon, lat)));
        // Compact: 480 pixels of 0.0131 deg² fill a cap of radius √(480·A/π) ≈ 1.42°.
        let cap = (480.0 * PIXEL_AREA_DEG2 / std::f64::consts::PI).sqrt();
        assert!(d[479] < cap * 1.15, "farthest {} vs cap {cap}", d[479]);
        // Every pixel not chosen among the neighbours of the farthest is at least as far.
        let farthest = d[479];
        for h in super::regions::tests_neighbours(r[479]) {
            if !r.contains(&h) {
                assert!(angular_distance_deg((lon, lat), pixel_center(h)) >= farthest);
            }
        }
    }
    assert_eq!(regions_near(1.0, 1.0, 5), regions_near(1.0, 1.0, 5));
    assert!(regions_near(1.0, 1.0, 0).is_empty());
    assert!(regions_near(1.0, 1.0, 3).iter().all(|&h| h < N_PIXELS));
    // A bad region is an error for the worker and NaN (not a panic) deeper down.
    assert!(super::check_region(N_PIXELS).is_err() && super::check_region(N_PIXELS - 1).is_ok());
    assert!(pixel_center(N_PIXELS).0.is_nan());
    assert!(
        object_truth(&SimSpec::default(), 1, N_PIXELS, 0)
            .lon_deg
            .is_nan()
    );
}

#[test]
fn positions_fall_inside_their_pixel_uniformly() {
    let mut rng = SfRng::from_seed(12);
    // An equatorial, a polar-cap and a boundary pixel: all positions inside, and the 16 depth-11
    // descendants (equal areas) equally populated: χ² with 15 dof below 45 (p ≈ 1e-4).
    for &(lon, lat) in &[(10.0, 0.0), (200.0, 80.0), (45.0, 41.81), (0.0, -89.99)] {
        let pix = pixel_of(lon, lat);
        let n = 16_000;
        let mut counts = [0u32; 16];
        for _ in 0..n {
            let (l, b) = position_in_pixel(&mut rng, pix);
            assert_eq!(pixel_of(l, b), pix, "({l}, {b}) not in {pix}");
            let sub = cdshealpix::nested::hash(
                11,
                l.to_radians().rem_euclid(std::f64::consts::TAU),
                b.to_radians(),
            );
            assert_eq!(sub >> 4, pix);
            counts[(sub & 15) as usize] += 1;
        }
        let e = n as f64 / 16.0;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 45.0, "χ² {chi2} {counts:?} at ({lon}, {lat})");
    }
}

#[test]
fn erf_known_values() {
    // Reference values: Python math.erf / math.erfc (C library, correctly rounded to ~1 ulp).
    for (x, want) in [
        (0.5, 0.520_499_877_813_046_5),
        (1.0, 0.842_700_792_949_714_9),
        (2.0, 0.995_322_265_018_952_7),
    ] {
        assert!((erf(x) - want).abs() < 1e-14, "erf({x}) = {}", erf(x));
        assert!((erf(-x) + want).abs() < 1e-14);
    }
    for (x, want) in [
        (2.4, 6.885_138_966_450_789e-4),
        (2.6, 2.360_344_165_293_490_8e-4),
        (3.0, 2.209_049_699_858_543_8e-5),
        (5.0, 1.537_459_794_428_035_1e-12),
    ] {
        assert!(
            (erfc(x) / want - 1.0).abs() < 1e-11,
            "erfc({x}) = {}",
            erfc(x)
        );
    }
}

/// Direct 2-d midpoint integral of a Gaussian over a box (independent of the 1-d quadrature).
fn direct_box_fraction(cov: [[f64; 2]; 2], half: f64, centre: (f64, f64), n: usize) -> f64 {
    let det = cov[0][0] * cov[1][1] - cov[0][1] * cov[1][0];
    let (iuu, iuv, ivv) = (cov[1][1] / det, -cov[0][1] / det, cov[0][0] / det);
    let h = 2.0 * half / n as f64;
    let mut acc = 0.0;
    for i in 0..n {
        let u = -half + (i as f64 + 0.5) * h - centre.0;
        for j in 0..n {
            let v = -half + (j as f64 + 0.5) * h - centre.1;
            acc += (-0.5 * (iuu * u * u + 2.0 * iuv * u * v + ivv * v * v)).exp();
        }
    }
    acc * h * h / (2.0 * std::f64::consts::PI * det.sqrt())
}

#[test]
fn box_fraction_matches_analytic_and_direct_integral() {
    // Round Gaussian: F = erf(L/(σ√2))² (tolerance: the fast erfc's 1.2e-7).
    let s2 = 0.7f64;
    let f = gaussian_box_fraction([[s2, 0.0], [0.0, s2]], 1.3, (0.0, 0.0));
    let want = erf(1.3 / (2.0 * s2).sqrt()).powi(2);
    assert!((f - want).abs() < 3e-7, "{f} vs {want}");
    // Elliptical, correlated, offset: against a 1200² midpoint sum (error ~1e-7).
    let cov = [[0.9, 0.35], [0.35, 0.4]];
    let f = gaussian_box_fraction(cov, 1.5, (0.2, -0.1));
    let d = direct_box_fraction(cov, 1.5, (0.2, -0.1), 1200);
    assert!((f - d).abs() < 1e-6, "{f} vs direct {d}");
}

#[test]
fn stamp_rule_holds_the_sheared_flux_and_grows_with_elongation() {
    // The paper's 99.5 % rule (the default is the stricter 99.99 %, checked at the end).
    let spec = SimSpec {
        stamp_flux_fraction: 0.995,
        ..SimSpec::default()
    };
    let applied: Vec<(f64, f64)> = (0..4)
        .map(|r| crate::job::realisation_shear(r, spec.shear))
        .collect();
    // Round hlr-1″ Gaussian: σ_tot ≈ 7.75 px, 99.5 % needs a ±3.02σ box ≈ 47 px → 64.
    let round = stamp_size(&spec, [0.0, 0.0], [0.0, 0.0], &applied).unwrap();
    // Elongated along the column (u) axis, g1 = +0.5: σ_u = σ·1.5/√0.75 ≈ 13.4 px → 96.
    let long = stamp_size(&spec, [0.5, 0.0], [0.0, 0.0], &applied).unwrap();
    // Along the diagonal the box extent is smaller than along an axis.
    let diag = stamp_size(&spec, [0.0, 0.5], [0.0, 0.0], &applied).unwrap();
    assert_eq!((round, long), (64, 96));
    assert!(round < long && diag <= long);
    // The chosen stamp holds ≥ 99.5 % of the flux in every realisation (direct integral), and
    // one size smaller would not (for the elongated case).
    let offset = [0.37, -0.45];
    let n = stamp_size(&spec, [0.5, 0.0], offset, &applied).unwrap();
    let p = spec.pixel_scale;
    let c = (offset[1] * p, offset[0] * p);
    let mut worst = 1.0f64;
    for &a in &applied {
        let cov = object_covariance(&spec, [0.5, 0.0], a).unwrap();
        worst = worst.min(direct_box_fraction(cov, 0.5 * n as f64 * p, c, 800));
        assert!(gaussian_box_fraction(cov, 0.5 * (n - 32) as f64 * p, c) < 0.995 || n == 32);
    }
    assert!(worst >= 0.995, "stamp {n}: worst fraction {worst}");
    // The default 99.99 % rule never gives a smaller stamp, and a larger one when elongated.
    let strict = SimSpec::default();
    let n_strict = stamp_size(&strict, [0.5, 0.0], offset, &applied).unwrap();
    assert!(n_strict > n, "strict {n_strict} vs paper {n}");
    // The override wins; the cap holds.
    let forced = SimSpec {
        stamp_override: Some(48),
        ..spec.clone()
    };
    assert_eq!(
        stamp_size(&forced, [0.5, 0.0], offset, &applied).unwrap(),
        48
    );
    let capped = SimSpec {
        stamp_max: 64,
        ..spec.clone()
    };
    assert_eq!(
        stamp_size(&capped, [0.8, 0.0], offset, &applied).unwrap(),
        64
    );
}

/// Timing of `object_truth` (prints, asserts nothing about speed):
/// `cargo test -p shearfarm --lib sim::tests::timing_object_truth -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_object_truth() {
    let spec = SimSpec::default();
    let region = regions_near(52.0, -28.0, 1)[0];
    let n = 20_000;
    let t0 = std::time::Instant::now();
    let s: usize = (0..n)
        .map(|i| object_truth(&spec, 1, region, i).stamp)
        .sum();
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "object_truth: {:.2} µs per object (mean stamp {:.1} px)",
        dt * 1e6 / n as f64,
        s as f64 / n as f64
    );
}
