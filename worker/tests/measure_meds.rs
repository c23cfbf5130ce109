//! `measure-meds` through its library entry point: a MEDS file written from in-process renders
//! is measured exactly as the in-process simulation measures the same objects; a file with
//! `noise_cutouts` uses them for noise symmetrisation; bad objects become flags.

use clap::Parser;
use shearfarm::job::{JobSpec, VariantSpec, render_object};
use shearfarm::measure::MeasureConfig;
use shearfarm::meds::{MedsObjectIn, WriteOptions, write_meds};
use shearfarm::{MultiBandObsList, ShapeRow};
use shearfarm_worker::meds_cmd::{MeasureMedsArgs, measure_file};
use std::path::Path;

const SEED: u64 = 99;

/// A scratch directory removed on drop (the worker has no tempfile dev-dependency).
struct Scratch(std::path::PathBuf);

impl Scratch {
    fn new() -> Self {
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let p = std::env::temp_dir().join(format!("sf-measure-meds-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        Scratch(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
const REGION: u64 = 321;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    a: MeasureMedsArgs,
}

fn sim() -> shearfarm::sim::SimSpec {
    let mut s = shearfarm::sim::preset("basic-0.02").unwrap();
    s.stamp_override = Some(32);
    s
}

fn args(file: &Path, out: &Path, extra: &[&str]) -> MeasureMedsArgs {
    let mut v = vec![
        "measure-meds".to_string(),
        file.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--seed".into(),
        SEED.to_string(),
        "--region".into(),
        REGION.to_string(),
        "--threads".into(),
        "2".into(),
        "--quiet".into(),
    ];
    v.extend(extra.iter().map(|s| s.to_string()));
    Cli::try_parse_from(v).expect("arguments parse").a
}

fn digest(r: &ShapeRow) -> u32 {
    shearfarm_proto::digest::digest_rows(std::slice::from_ref(r))
}

#[test]
fn measures_a_file_like_the_in_process_simulation() {
    let d = Scratch::new();
    let file = d.path().join("sim_321.fits");
    let n = 6u32;
    let objs: Vec<MedsObjectIn> = (0..n)
        .map(|i| {
            let (obs, _) = render_object(&sim(), SEED, REGION, 0, i).unwrap();
            MedsObjectIn::from_epochs(i as i64, 0.0, 0.0, &[obs])
        })
        .collect();
    write_meds(&file, &objs, &WriteOptions::default()).unwrap();
    let out = d.path().join("cat.fits");
    let s = measure_file(&args(&file, &out, &[])).unwrap();
    assert_eq!((s.objects, s.flagged), (n as u64, 0));
    assert!(s.r11 > 0.2 && s.r11 < 1.2, "R11 {}", s.r11);
    let rows = shearfarm::catalog::read_catalog(&out).unwrap();
    let spec = JobSpec {
        campaign_seed: SEED,
        region: REGION,
        realisation: 0,
        n_objects: n,
        variants: vec![VariantSpec {
            name: "v".into(),
            sim: sim(),
            measure: MeasureConfig::default(),
        }],
        meds: None,
    };
    for (i, r) in rows.iter().enumerate() {
        let mut e = shearfarm::job::measure_object(&spec, 0, i as u32);
        // Rows from files carry no truth or ring flag.
        e.truth = shearfarm::job_meds::unknown_truth();
        e.ring_twin = false;
        assert_eq!(digest(r), digest(&e), "object {i}: {r:?}\nvs\n{e:?}");
    }
    // A sub-range, and the admom preset.
    let out2 = d.path().join("cat2.fits");
    let s2 = measure_file(&args(
        &file,
        &out2,
        &["--objects", "2..4", "--variant-preset", "admom"],
    ))
    .unwrap();
    assert_eq!(s2.objects, 2);
    let rows2 = shearfarm::catalog::read_catalog(&out2).unwrap();
    assert_eq!(
        rows2.iter().map(|r| r.object).collect::<Vec<_>>(),
        vec![2, 3]
    );
    assert_ne!(
        rows2[0].mcal[0].g, rows[2].mcal[0].g,
        "admom differs from the LM fit"
    );
    assert!(measure_file(&args(&file, &out2, &["--objects", "3..9"])).is_err());
    assert!(measure_file(&args(&file, &out2, &["--variant-preset", "nope"])).is_err());
}

#[test]
fn noise_cutouts_are_used_for_noise_symmetrisation() {
    let d = Scratch::new();
    let file = d.path().join("noisy.fits");
    let (mut obs, _) = render_object(&sim(), SEED, REGION, 0, 0).unwrap();
    // A noise image with the image's statistics, from its own seeded stream.
    let sky_sigma = (1.0 / obs.weight.data()[0]).sqrt();
    let mut rng = shearfarm::SfRng::for_key(5, shearfarm::Purpose::Other, &[1]);
    let (nr, nc) = obs.image.shape();
    let mut noise = shearfarm::Image::zeros(nr, nc);
    for p in noise.data_mut() {
        *p = sky_sigma * rng.normal();
    }
    obs.noise = Some(noise);
    write_meds(
        &file,
        &[MedsObjectIn::from_epochs(
            0,
            0.0,
            0.0,
            std::slice::from_ref(&obs),
        )],
        &WriteOptions::default(),
    )
    .unwrap();
    let out = d.path().join("cat.fits");
    measure_file(&args(&file, &out, &[])).unwrap();
    let row = shearfarm::catalog::read_catalog(&out).unwrap()[0];
    let cfg = MeasureConfig::default();
    let measure = |o: &shearfarm::Observation| {
        let mut rng = shearfarm::job_meds::metacal_rng(SEED, REGION, 0, 0);
        shearfarm::measure::measure_object(&MultiBandObsList::single(o.clone()), &cfg, &mut rng)
    };
    let with_noise = measure(&obs);
    assert_eq!(row.mcal, with_noise, "the file's noise image was not used");
    let mut without = obs.clone();
    without.noise = None;
    assert_ne!(row.mcal[0].g, measure(&without)[0].g);
}

#[test]
fn unreadable_file_is_an_error_naming_it() {
    let d = Scratch::new();
    let file = d.path().join("broken.fits");
    std::fs::write(&file, b"SIMPLE  =                    T").unwrap();
    let out = d.path().join("cat.fits");
    let e = measure_file(&args(&file, &out, &[])).unwrap_err();
    assert!(format!("{e:#}").contains("broken.fits"), "{e:#}");
    assert!(!out.exists());
}

/// A coadd-only file (every object has one cutout, at index 0): every object is flagged
/// `BAD_INPUT | NO_EPOCH_CUTOUTS`, the summary counts the bits, keeps the first reasons (file,
/// row, cause) and suggests `--use-coadd`; with `--use-coadd` the objects are measured.
#[test]
fn coadd_only_file_says_why_and_suggests_use_coadd() {
    use shearfarm::meds::CutoutIn;
    use shearfarm::row::flags::{BAD_INPUT, NO_EPOCH_CUTOUTS};
    let d = Scratch::new();
    let file = d.path().join("coadd_only.fits");
    let n = 4u32;
    let objs: Vec<MedsObjectIn> = (0..n)
        .map(|i| {
            let (obs, _) = render_object(&sim(), SEED, REGION, 0, i).unwrap();
            MedsObjectIn {
                id: i as i64,
                ra: 0.0,
                dec: 0.0,
                cutouts: vec![CutoutIn::from_obs(&obs, 0)],
            }
        })
        .collect();
    write_meds(&file, &objs, &WriteOptions::default()).unwrap();
    let out = d.path().join("cat.fits");
    let s = measure_file(&args(&file, &out, &[])).unwrap();
    assert_eq!((s.objects, s.flagged), (n as u64, n as u64));
    let bit = |b: u32| s.tally.by_bit[b.trailing_zeros() as usize];
    assert_eq!(
        (bit(BAD_INPUT), bit(NO_EPOCH_CUTOUTS)),
        (n as u64, n as u64)
    );
    assert!(s.tally.no_epoch_cutouts());
    let report = shearfarm_worker::meds_cmd::flag_report(&s.tally).join("\n");
    assert!(
        report.contains("BAD_INPUT 4") && report.contains("NO_EPOCH_CUTOUTS 4"),
        "{report}"
    );
    assert!(
        report.contains("coadd_only.fits row 0 (id 0): ncutout = 1"),
        "{report}"
    );
    assert!(report.contains("rerun with --use-coadd"), "{report}");
    assert_eq!(s.tally.reasons.len(), n as usize);

    let s = measure_file(&args(&file, &out, &["--use-coadd"])).unwrap();
    assert_eq!((s.objects, s.flagged), (n as u64, 0));
    assert!(shearfarm_worker::meds_cmd::flag_report(&s.tally).is_empty());
}
