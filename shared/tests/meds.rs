//! MEDS reader and writer.
//!
//! Reference data: `shared/tests/data/meds/*` written by `scripts/make_meds.py` (GalSim stamps,
//! Python `fitsio` files following the MEDS spec) with the sidecar `meds.json` of what it
//! wrote. Pixel values are compared exactly (float32 → float64 is exact), pixel sums to
//! 1e-12 relative (summation order), Jacobians and centres exactly.

use serde_json::Value;
use shearfarm::jacobian::Jacobian;
use shearfarm::meds::{
    CutoutIn, CutoutKind, MedsFile, MedsObjectIn, MedsVariant, PsfSource, PsfWeight, ReadOptions,
    WriteOptions, flags, write_meds,
};
use shearfarm::{Image, Observation, PsfObs, SfRng};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/meds")
        .join(name)
}

fn sidecar() -> Value {
    let s = std::fs::read_to_string(data("meds.json")).unwrap();
    serde_json::from_str(&s).unwrap()
}

/// A fresh scratch directory per test (removed by the test when it passes).
fn scratch_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("shearfarm-meds-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// Equal to 4 ulp: serde_json's float parsing is not always correctly rounded.
fn same(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 4.0 * f64::EPSILON * b.abs()
}

fn same_jac(a: &Jacobian, b: &Jacobian) -> bool {
    same(a.row0, b.row0)
        && same(a.col0, b.col0)
        && same(a.dvdrow, b.dvdrow)
        && same(a.dvdcol, b.dvdcol)
        && same(a.dudrow, b.dudrow)
        && same(a.dudcol, b.dudcol)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

/// Checks every object and cutout of `m` against the sidecar entry `side`.
fn check_against_sidecar(m: &MedsFile, side: &Value, zero_offset_shift: f64) {
    let objs = side["objects"].as_array().unwrap();
    assert_eq!(m.n_objects(), objs.len());
    for (i, o) in objs.iter().enumerate() {
        assert_eq!(m.id(i), o["id"].as_i64().unwrap(), "id of object {i}");
        assert_eq!(m.ncutout(i), o["ncutout"].as_u64().unwrap() as usize);
        assert_eq!(m.box_size(i), o["box_size"].as_u64().unwrap() as usize);
        for c in o["cutouts"].as_array().unwrap() {
            let j = c["icut"].as_u64().unwrap() as usize;
            let info = m.cutout_info(i, j).unwrap();
            let want = Jacobian::new(
                f(&c["cutout_row"]),
                f(&c["cutout_col"]),
                f(&c["dvdrow"]),
                f(&c["dvdcol"]),
                f(&c["dudrow"]),
                f(&c["dudcol"]),
            );
            assert!(
                same_jac(&info.jacobian, &want),
                "Jacobian of object {i} cutout {j}"
            );
            assert_eq!(info.file_id, c["file_id"].as_i64().unwrap());
            assert_eq!(info.start_row, c["start_row"].as_i64().unwrap());
            assert!(same(info.orig_row, f(&c["orig_row"]) - zero_offset_shift));
            assert!(same(info.orig_col, f(&c["orig_col"]) - zero_offset_shift));
            assert_eq!(
                info.orig_start_row,
                c["orig_start_row"].as_i64().unwrap() - zero_offset_shift as i64
            );
            let img = m.read_cutout(i, j, CutoutKind::Image).unwrap();
            assert!(
                close(img.sum(), f(&c["image_sum"]), 1e-12),
                "image sum {i} {j}"
            );
            for p in c["image_pixels"].as_array().unwrap() {
                let (r, cc) = (
                    p[0].as_u64().unwrap() as usize,
                    p[1].as_u64().unwrap() as usize,
                );
                assert!(
                    same(img.get(r, cc), f(&p[2])),
                    "pixel ({r}, {cc}) of {i} {j}"
                );
            }
            let w = m.read_cutout(i, j, CutoutKind::Weight).unwrap();
            assert!(close(w.sum(), f(&c["weight_sum"]), 1e-12));
            assert_eq!(w.get(0, 0), f(&c["weight_00"]));
            if m.has_cutouts(CutoutKind::Noise) {
                let n = m.read_cutout(i, j, CutoutKind::Noise).unwrap();
                assert!(close(n.sum(), f(&c["noise_sum"]), 1e-12));
                let s = m.read_cutout(i, j, CutoutKind::Seg).unwrap();
                assert_eq!(s.sum(), f(&c["seg_sum"]));
                let b = m.read_cutout(i, j, CutoutKind::Bmask).unwrap();
                assert_eq!(b.sum(), f(&c["bmask_sum"]));
            }
            if m.has_psf() {
                let shape = c["psf_shape"].as_array().unwrap();
                let shape = (
                    shape[0].as_u64().unwrap() as usize,
                    shape[1].as_u64().unwrap() as usize,
                );
                assert_eq!(info.psf_shape, Some(shape));
                let (pr, pc) = info.psf_center.unwrap();
                assert!(same(pr, f(&c["psf_cutout_row"])) && same(pc, f(&c["psf_cutout_col"])));
            }
            // The Jacobian convention against GalSim: sky offset of (Δrow, Δcol) = (2, 3).
            let (v, u) = info
                .jacobian
                .vu(info.jacobian.row0 + 2.0, info.jacobian.col0 + 3.0);
            let uv = c["uv_at_offset"].as_array().unwrap();
            if info.jacobian.det() != 0.0 {
                assert!((u - f(&uv[0])).abs() < 1e-12 && (v - f(&uv[1])).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn standard_file_matches_what_the_script_wrote_fits_gz_fz() {
    let side = sidecar();
    for name in ["standard.fits", "standard.fits.gz", "standard.fits.fz"] {
        let m = MedsFile::open(&data(name)).unwrap();
        assert_eq!(m.variant(), MedsVariant::Standard, "{name}");
        assert_eq!(m.max_cutouts(), 3);
        assert_eq!(m.metadata().get_f64("magzp_ref"), Some(30.0));
        assert_eq!(m.metadata().get_str("medsconf"), Some("shearfarm-test"));
        let ii = m.image_info();
        assert_eq!(ii.len(), 3);
        assert_eq!(ii[1].image_path, "se_01.fits");
        assert_eq!(ii[2].image_id, 502);
        assert_eq!(ii[2].magzp, 29.8f32 as f64);
        assert_eq!(ii[0].position_offset, 1.0);
        check_against_sidecar(&m, &side["standard"], 0.0);
    }
}

#[test]
fn read_object_builds_observations_with_psf_and_noise() {
    let side = sidecar();
    let m = MedsFile::open(&data("standard.fits.fz")).unwrap();
    for (i, o) in side["standard"]["objects"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let obj = m.read_object(i, &ReadOptions::default()).unwrap();
        let nc = o["ncutout"].as_u64().unwrap() as usize;
        assert_eq!(obj.flags, 0);
        assert_eq!(obj.id, o["id"].as_i64().unwrap());
        assert_eq!(obj.obs.len(), nc - 1, "coadd skipped");
        for (k, ob) in obj.obs.iter().enumerate() {
            let c = &o["cutouts"][k + 1];
            assert_eq!(obj.cutouts[k].icut, k + 1);
            assert_eq!(obj.cutouts[k].obs_index, Some(k));
            assert!(same(ob.jacobian.row0, f(&c["cutout_row"])));
            assert!(same(ob.jacobian.dudrow, f(&c["dudrow"])));
            assert!(close(ob.image.sum(), f(&c["image_sum"]), 1e-12));
            assert!(close(
                ob.noise.as_ref().unwrap().sum(),
                f(&c["noise_sum"]),
                1e-12
            ));
            assert_eq!(
                ob.bmask
                    .as_ref()
                    .unwrap()
                    .iter()
                    .map(|&b| b as i64)
                    .sum::<i64>(),
                c["bmask_sum"].as_i64().unwrap()
            );
            let p = &ob.psf;
            let shape = c["psf_shape"].as_array().unwrap();
            assert_eq!(
                p.image.shape(),
                (
                    shape[0].as_u64().unwrap() as usize,
                    shape[1].as_u64().unwrap() as usize
                )
            );
            assert!(close(p.image.sum(), f(&c["psf_sum"]), 1e-12));
            let (nr, nc) = p.image.shape();
            assert!(same(p.image.get(nr / 2, nc / 2), f(&c["psf_center_value"])));
            // PSF Jacobian: the cutout's derivatives about psf_cutout_row/col (ngmix).
            assert_eq!(
                p.jacobian,
                ob.jacobian
                    .with_center(f(&c["psf_cutout_row"]), f(&c["psf_cutout_col"]))
            );
            assert_eq!(p.weight.get(0, 0), 1.0);
        }
        let with_coadd = ReadOptions {
            use_coadd: true,
            use_noise: false,
            psf_weight: PsfWeight::NgmixMaxOver1000,
            ..ReadOptions::default()
        };
        let all = m.read_object(i, &with_coadd).unwrap();
        assert_eq!(all.obs.len(), nc);
        assert!(all.obs[0].noise.is_none());
        let s = all.obs[0].psf.image.max() / 1000.0;
        assert_eq!(all.obs[0].psf.weight.get(1, 1), 1.0 / (s * s));
    }
}

#[test]
fn psf_box_size_layout() {
    let side = sidecar();
    let m = MedsFile::open(&data("psfbox.fits")).unwrap();
    check_against_sidecar(&m, &side["psfbox"], 0.0);
    let obj = m.read_object(1, &ReadOptions::default()).unwrap();
    assert_eq!(obj.flags, 0);
    assert_eq!(obj.obs.len(), 2);
    assert_eq!(obj.obs[0].psf.image.shape(), (13, 13));
    assert_eq!(
        (obj.obs[0].psf.jacobian.row0, obj.obs[0].psf.jacobian.col0),
        (6.0, 6.0)
    );
}

#[test]
fn roman_imsim_variant() {
    let side = sidecar();
    let s = &side["roman"];
    let m = MedsFile::open(&data("roman.fits")).unwrap();
    assert_eq!(m.variant(), MedsVariant::RomanImsim);
    assert!(!m.has_psf());
    assert_eq!(m.number(1), Some(4343));
    assert_eq!(m.image_info()[0].image_path, "generated_by_galsim");
    // orig_* are 1-offset in the file: the reader reports zero-offset values.
    check_against_sidecar(&m, s, 1.0);
    // Without a PSF source every cutout is flagged.
    let obj = m.read_object(0, &ReadOptions::default()).unwrap();
    assert!(obj.obs.is_empty());
    assert_eq!(obj.flags, flags::PSF_MISSING | flags::NO_CUTOUTS);
    // With a model, called with the cutout's sca; the coadd slot is never used.
    let seen = Arc::new(Mutex::new(Vec::new()));
    let seen2 = seen.clone();
    let model = move |c: &shearfarm::meds::CutoutInfo| {
        seen2.lock().unwrap().push((c.sca, c.dither));
        let img = Image::from_fn(9, 9, |r, q| {
            (-((r as f64 - 4.0).powi(2) + (q as f64 - 4.0).powi(2)) / 4.0).exp()
        });
        Ok(PsfObs::new(img, 1.0, c.jacobian.with_center(4.0, 4.0)))
    };
    let opts = ReadOptions {
        use_coadd: true,
        psf: PsfSource::Model(Arc::new(model)),
        ..ReadOptions::default()
    };
    for i in 0..2 {
        let obj = m.read_object(i, &opts).unwrap();
        assert_eq!(obj.flags, 0);
        assert_eq!(obj.obs.len(), 2);
        let c = &s["objects"][i]["cutouts"][1];
        assert!(same(
            obj.obs[0].image.get(0, 0),
            f(&c["image_pixels"][0][2])
        ));
    }
    let want: Vec<_> = (0..2)
        .flat_map(|i| (1..3).map(move |j| (i, j)))
        .map(|(i, j)| (s["sca"][i][j].as_i64(), s["dither"][i][j].as_i64()))
        .collect();
    assert_eq!(*seen.lock().unwrap(), want);
}

#[test]
fn bad_cutouts_are_flags() {
    let m = MedsFile::open(&data("bad.fits")).unwrap();
    let o = ReadOptions::default();
    let r0 = m.read_object(0, &o).unwrap();
    assert_eq!(r0.cutouts[0].flags, flags::NONFINITE_PIXELS);
    assert_eq!(r0.obs.len(), 1);
    assert_eq!(r0.flags, flags::NONFINITE_PIXELS);
    let r1 = m.read_object(1, &o).unwrap();
    assert_eq!(r1.cutouts[1].flags, flags::ZERO_WEIGHT);
    assert_eq!(r1.obs.len(), 1);
    let r2 = m.read_object(2, &o).unwrap();
    assert_eq!(m.ncutout(2), 0);
    assert!(r2.obs.is_empty() && r2.cutouts.is_empty());
    assert_eq!(r2.flags, flags::NO_CUTOUTS);
    let r3 = m.read_object(3, &o).unwrap();
    assert_eq!(r3.cutouts[1].flags, flags::PSF_SIZE_MISMATCH);
    assert_eq!(r3.obs.len(), 1);
    // Out of range: an error naming file, HDU and row.
    let e = m.read_object(9, &o).unwrap_err().to_string();
    assert!(
        e.contains("bad.fits") && e.contains("object_data") && e.contains("row 9"),
        "{e}"
    );
    let e = m
        .read_cutout(2, 5, CutoutKind::Image)
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 2"), "{e}");
}

#[test]
fn missing_hdus_wrong_dtypes_and_non_fits_are_errors() {
    let m = MedsFile::open(&data("noweight.fits")).unwrap();
    assert!(m.read_cutout(0, 1, CutoutKind::Image).is_ok());
    let e = m
        .read_object(0, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("noweight.fits") && e.contains("weight_cutouts") && e.contains("row 0"),
        "{e}"
    );
    assert!(
        m.read_cutout(0, 1, CutoutKind::Seg)
            .unwrap_err()
            .to_string()
            .contains("seg_cutouts")
    );

    let e = MedsFile::open(&data("stringid.fits"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stringid.fits") && e.contains("object_data") && e.contains("`id`"),
        "{e}"
    );

    let e = MedsFile::open(&data("meds.json")).unwrap_err().to_string();
    assert!(e.contains("meds.json"), "{e}");
    let e = MedsFile::open(&data("does-not-exist.fits"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("does-not-exist.fits"), "{e}");
}

fn random_image(rng: &mut SfRng, nr: usize, nc: usize, scale: f64) -> Image {
    Image::from_fn(nr, nc, |_, _| scale * rng.normal())
}

/// Objects with random pixels, masks, noise, non-square PSFs and distinct Jacobians.
fn random_objects(rng: &mut SfRng) -> Vec<MedsObjectIn> {
    (0..4)
        .map(|i| {
            let b = 8 + 2 * i;
            let ncut = 1 + i % 3;
            let cutouts = (0..ncut)
                .map(|j| {
                    let jac = Jacobian::new(
                        rng.uniform_range(3.0, 5.0),
                        rng.uniform_range(3.0, 5.0),
                        0.11 + 0.01 * rng.normal(),
                        0.01 * rng.normal(),
                        0.01 * rng.normal(),
                        -0.11 + 0.01 * rng.normal(),
                    );
                    let (pr, pc) = (5 + j, 7);
                    let psf = PsfObs::new(
                        Image::from_fn(pr, pc, |_, _| rng.uniform()),
                        1.0,
                        jac.with_center(rng.uniform_range(1.0, 3.0), 3.0),
                    );
                    CutoutIn {
                        image: random_image(rng, b, b, 10.0),
                        weight: Image::from_fn(b, b, |_, _| rng.uniform()),
                        noise: (i != 1).then(|| random_image(rng, b, b, 1.0)),
                        bmask: Some((0..b * b).map(|_| rng.next_u64() as u32).collect()),
                        seg: (i == 2).then(|| (0..b * b).map(|k| k as i32 - 7).collect()),
                        jacobian: jac,
                        psf: Some(psf),
                        file_id: j as i64,
                        orig_start: (100 * i as i64, 7 * j as i64),
                    }
                })
                .collect();
            MedsObjectIn {
                id: 10 * i as i64 + 3,
                ra: 1.5 + i as f64,
                dec: -0.5 * i as f64,
                cutouts,
            }
        })
        .collect()
}

#[test]
fn writer_round_trip_is_exact_plain_and_compressed() {
    let mut rng = SfRng::from_seed(5);
    let objs = random_objects(&mut rng);
    let dir = scratch_dir("round-trip");
    for compress in [false, true] {
        let path = dir.join(if compress { "rt.fits.fz" } else { "rt.fits" });
        let mut opts = WriteOptions {
            compress,
            ..WriteOptions::default()
        };
        opts.metadata
            .values
            .insert("magzp_ref".into(), shearfarm::meds::MetaValue::Float(30.0));
        write_meds(&path, &objs, &opts).unwrap();
        let m = MedsFile::open(&path).unwrap();
        assert_eq!(m.n_objects(), objs.len());
        assert_eq!(m.metadata().get_f64("magzp_ref"), Some(30.0));
        assert_eq!(m.metadata().get_str("meds_fmt_version"), Some("0.9.1"));
        assert_eq!(m.image_info().len(), 3);
        let all = ReadOptions {
            use_coadd: true,
            ..ReadOptions::default()
        };
        for (i, o) in objs.iter().enumerate() {
            assert_eq!(m.id(i), o.id);
            assert_eq!(m.ra_dec(i), Some((o.ra, o.dec)));
            assert_eq!(m.ncutout(i), o.cutouts.len());
            let r = m.read_object(i, &all).unwrap();
            assert_eq!(r.flags, 0);
            for (j, (c, ob)) in o.cutouts.iter().zip(&r.obs).enumerate() {
                assert_eq!(ob.image, c.image);
                assert_eq!(ob.weight, c.weight);
                assert_eq!(ob.jacobian, c.jacobian);
                assert_eq!(ob.bmask, c.bmask);
                assert_eq!(ob.psf, *c.psf.as_ref().unwrap());
                let info = &r.cutouts[j];
                assert_eq!(info.file_id, c.file_id);
                assert_eq!((info.orig_start_row, info.orig_start_col), c.orig_start);
                assert_eq!(info.orig_row, c.orig_start.0 as f64 + c.jacobian.row0);
                // Noise is written when any cutout has it: zeros where this one had none.
                let zeros = Image::zeros(c.image.nrow(), c.image.ncol());
                assert_eq!(
                    ob.noise.as_ref().unwrap(),
                    c.noise.as_ref().unwrap_or(&zeros)
                );
                let seg = m.read_cutout(i, j, CutoutKind::Seg).unwrap();
                let want: Vec<f64> = c.seg.as_ref().map_or(vec![0.0; seg.data().len()], |s| {
                    s.iter().map(|&x| x as f64).collect()
                });
                assert_eq!(seg.data(), &want[..]);
            }
        }
        // Float32 output rounds pixels to f32 (and nothing else).
        let p32 = dir.join("rt32.fits");
        write_meds(
            &p32,
            &objs,
            &WriteOptions {
                float64: false,
                ..WriteOptions::default()
            },
        )
        .unwrap();
        let r = MedsFile::open(&p32).unwrap().read_object(0, &all).unwrap();
        let want: Vec<f64> = objs[0].cutouts[0]
            .image
            .data()
            .iter()
            .map(|&x| x as f32 as f64)
            .collect();
        assert_eq!(r.obs[0].image.data(), &want[..]);
        assert_eq!(r.obs[0].jacobian, objs[0].cutouts[0].jacobian);
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn writer_rejects_bad_input_and_leaves_no_file() {
    let mut rng = SfRng::from_seed(6);
    let mut objs = random_objects(&mut rng);
    objs[2].cutouts[1].image = Image::zeros(3, 4);
    let dir = scratch_dir("rejected");
    let path = dir.join("rejected.fits");
    let e = write_meds(&path, &objs, &WriteOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("rejected.fits") && e.contains("object_data") && e.contains("row 2"),
        "{e}"
    );
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        0,
        "no temporary file left"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// The measurement of objects read from a file written by `write_meds` equals the in-process
/// measurement of the same rendered objects, bit for bit (same pixels, same RNG key).
#[test]
fn measurement_from_written_file_equals_in_process() {
    use shearfarm::MultiBandObsList;
    use shearfarm::measure::{MeasureConfig, measure_object};
    use shearfarm::rng::Purpose;
    let spec = shearfarm::sim::SimSpec::default();
    let (seed, region, real) = (77u64, 1234u64, 2u8);
    let rendered: Vec<Observation> = (0..3)
        .map(|k| {
            shearfarm::job::render_object(&spec, seed, region, real, k)
                .unwrap()
                .0
        })
        .collect();
    let objs: Vec<MedsObjectIn> = rendered
        .iter()
        .enumerate()
        .map(|(k, o)| MedsObjectIn::from_epochs(k as i64, 0.0, 0.0, std::slice::from_ref(o)))
        .collect();
    let dir = scratch_dir("rendered");
    let path = dir.join("rendered.fits");
    write_meds(&path, &objs, &WriteOptions::default()).unwrap();
    let m = MedsFile::open(&path).unwrap();
    let cfg = MeasureConfig::default();
    for (k, o) in rendered.iter().enumerate() {
        let read = m.read_object(k, &ReadOptions::default()).unwrap();
        assert_eq!(read.flags, 0);
        assert_eq!(read.obs.len(), 1);
        assert_eq!(read.obs[0], *o, "observation {k} round trip");
        let key = [region, k as u64, 0];
        let mut r1 = SfRng::for_key(seed, Purpose::MetacalNoise, &key);
        let mut r2 = SfRng::for_key(seed, Purpose::MetacalNoise, &key);
        let a = measure_object(&MultiBandObsList::single(o.clone()), &cfg, &mut r1);
        let b = measure_object(
            &MultiBandObsList {
                bands: vec![read.obs],
            },
            &cfg,
            &mut r2,
        );
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "object {k}");
        assert_eq!(a[0].flags, 0, "the measurement itself succeeded");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

/// Damaged copies of the small test files (random truncations and byte flips, seeded) are
/// opened and fully read: errors are fine, panics are not.
#[test]
fn fuzzed_files_never_panic() {
    let mut rng = SfRng::from_seed(2026);
    let sources: Vec<Vec<u8>> = [
        "standard.fits",
        "standard.fits.fz",
        "standard.fits.gz",
        "roman.fits",
    ]
    .iter()
    .map(|n| std::fs::read(data(n)).unwrap())
    .collect();
    let dir = scratch_dir("fuzz");
    let path = dir.join("fuzz.fits");
    let opts = [
        ReadOptions::default(),
        ReadOptions {
            use_coadd: true,
            ..ReadOptions::default()
        },
    ];
    let (mut opened, mut failed_open) = (0, 0);
    for trial in 0..200 {
        let src = &sources[trial % sources.len()];
        let mut bytes = src.clone();
        let u = rng.uniform();
        if u < 0.3 {
            bytes.truncate(rng.below(src.len() as u64) as usize);
        } else if u < 0.6 {
            // Plausible but wrong header values: change digits in the first header blocks
            // (NAXISn, TFORMn, repeats, PCOUNT...).
            let head = bytes.len().min(8 * 2880);
            let digits: Vec<usize> = (0..head).filter(|&k| bytes[k].is_ascii_digit()).collect();
            for _ in 0..1 + rng.below(3) {
                let at = digits[rng.below(digits.len() as u64) as usize];
                bytes[at] = b'0' + rng.below(10) as u8;
            }
        } else {
            for _ in 0..1 + rng.below(16) {
                let at = rng.below(bytes.len() as u64) as usize;
                bytes[at] = rng.next_u64() as u8;
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        let result =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                match MedsFile::open(&path) {
                    Ok(m) => {
                        for i in 0..m.n_objects().min(50) {
                            for o in &opts {
                                let _ = m.read_object(i, o);
                            }
                            for j in 0..m.max_cutouts().min(8) {
                                for k in CutoutKind::ALL {
                                    let _ = m.read_cutout(i, j, k);
                                }
                            }
                        }
                        true
                    }
                    Err(e) => {
                        assert!(e.to_string().contains("fuzz.fits"), "{e}");
                        false
                    }
                }
            }));
        match result {
            Ok(true) => opened += 1,
            Ok(false) => failed_open += 1,
            Err(_) => panic!("trial {trial} panicked"),
        }
    }
    // Both outcomes occur, so the damage reached the reader (the test cannot pass vacuously).
    assert!(
        opened > 10 && failed_open > 10,
        "opened {opened}, failed {failed_open}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// `MedsFile` is `Send + Sync`: concurrent reads from threads give the sequential results.
#[test]
fn concurrent_reads_equal_sequential() {
    fn send_sync<T: Send + Sync>(_: &T) {}
    let m = MedsFile::open(&data("standard.fits.fz")).unwrap();
    send_sync(&m);
    let o = ReadOptions::default();
    let seq: Vec<_> = (0..m.n_objects())
        .map(|i| m.read_object(i, &o).unwrap().obs)
        .collect();
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|t| {
                let (m, o) = (&m, &o);
                s.spawn(move || {
                    (0..12)
                        .map(|k| (k + t) % m.n_objects())
                        .map(|i| (i, m.read_object(i, o).unwrap().obs))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in hs {
            for (i, obs) in h.join().unwrap() {
                assert_eq!(obs, seq[i]);
            }
        }
    });
}

/// A file from `write_meds` read back by Python `fitsio` following the MEDS conventions
/// (start_row slices of the 1-d cutout HDUs, psf_row_size/psf_col_size/psf_start_row, index 0 =
/// coadd), plain and tile-compressed. Skipped, with a note, when `python3` with `fitsio` is not
/// available.
#[test]
fn written_file_reads_in_python_fitsio() {
    let mut rng = SfRng::from_seed(8);
    let objs = random_objects(&mut rng);
    let dir = scratch_dir("python");
    let paths: Vec<String> = [("py.fits", false), ("py.fits.fz", true)]
        .iter()
        .map(|&(name, compress)| {
            let path = dir.join(name);
            let opts = WriteOptions {
                compress,
                ..WriteOptions::default()
            };
            write_meds(&path, &objs, &opts).unwrap();
            path.to_str().unwrap().to_string()
        })
        .collect();
    let (i, j) = (2, 1);
    let c = &objs[i].cutouts[j];
    let script = format!(
        r#"
try:
    import fitsio
except ImportError:
    print("skip")
    raise SystemExit(0)
def check(path):
    with fitsio.FITS(path) as f:
        od = f["object_data"].read()
        assert list(od["id"]) == {ids:?}, od["id"]
        i, j = {i}, {j}
        b = od["box_size"][i]
        s = od["start_row"][i, j]
        im = f["image_cutouts"][s:s + b * b].reshape(b, b)
        assert im[1, 2] == {p12:?}, im[1, 2]
        assert od["cutout_row"][i, j] == {row0:?} and od["dudcol"][i, j] == {dudcol:?}
        pr, pc, ps = od["psf_row_size"][i, j], od["psf_col_size"][i, j], od["psf_start_row"][i, j]
        psf = f["psf"][ps:ps + pr * pc].reshape(pr, pc)
        assert (pr, pc) == {pshape:?} and psf[0, 1] == {psf01:?}
        assert f["metadata"].read()["meds_fmt_version"][0].strip() in (b"0.9.1", "0.9.1")
for p in {paths:?}:
    check(p)
print("ok")
"#,
        ids = objs.iter().map(|o| o.id).collect::<Vec<_>>(),
        p12 = c.image.get(1, 2),
        row0 = c.jacobian.row0,
        dudcol = c.jacobian.dudcol,
        pshape = c.psf.as_ref().unwrap().image.shape(),
        psf01 = c.psf.as_ref().unwrap().image.get(0, 1),
    );
    let Ok(out) = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
    else {
        eprintln!("skipped: python3 not available");
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    if stdout.contains("skip") {
        eprintln!("skipped: Python fitsio not installed");
    } else {
        assert!(
            out.status.success() && stdout.contains("ok"),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}

/// Each per-cutout problem gives its flag (and only its flag), the good cutout survives.
#[test]
fn each_cutout_problem_has_its_flag() {
    let mut rng = SfRng::from_seed(9);
    let base = random_objects(&mut rng)[2].cutouts[0].clone(); // 12×12, PSF 5×7
    let with = |f: &dyn Fn(&mut CutoutIn)| {
        let mut c = base.clone();
        f(&mut c);
        c
    };
    let cutouts = vec![
        base.clone(), // coadd slot
        base.clone(), // good
        with(&|c| c.weight.set(2, 3, -1.0)),
        with(&|c| c.noise.as_mut().unwrap().set(0, 0, f64::NAN)),
        with(&|c| c.psf.as_mut().unwrap().image = Image::zeros(5, 7)),
        with(&|c| c.psf = None),
        with(&|c| {
            c.jacobian = Jacobian::new(4.0, 4.0, 0.0, 0.0, 0.0, 0.0);
            c.psf.as_mut().unwrap().jacobian = c.jacobian.with_center(2.0, 3.0);
        }),
    ];
    let want = [
        0,
        flags::NEGATIVE_WEIGHT,
        flags::NONFINITE_PIXELS,
        flags::PSF_BAD,
        flags::PSF_MISSING,
        flags::BAD_JACOBIAN,
    ];
    let obj = MedsObjectIn {
        id: 1,
        ra: 0.0,
        dec: 0.0,
        cutouts,
    };
    let dir = scratch_dir("flags");
    let path = dir.join("flags.fits");
    write_meds(&path, &[obj], &WriteOptions::default()).unwrap();
    let m = MedsFile::open(&path).unwrap();
    let r = m.read_object(0, &ReadOptions::default()).unwrap();
    let got: Vec<u32> = r.cutouts.iter().map(|c| c.flags).collect();
    assert_eq!(got, want);
    assert_eq!(r.obs.len(), 1);
    assert_eq!(r.cutouts[0].obs_index, Some(0));
    assert_eq!(r.flags, want.iter().fold(0, |a, b| a | b));
    // A failing PSF model flags every cutout it is asked for.
    let failing = ReadOptions {
        psf: PsfSource::Model(Arc::new(|_: &shearfarm::meds::CutoutInfo| {
            Err(shearfarm::Error::InvalidInput("no PSF here".into()))
        })),
        ..ReadOptions::default()
    };
    let r = m.read_object(0, &failing).unwrap();
    assert_eq!(r.cutouts[0].flags, flags::PSF_MODEL_FAILED);
    assert!(r.obs.is_empty() && r.flags & flags::NO_CUTOUTS != 0);
    std::fs::remove_dir_all(dir).unwrap();
}
