//! Writing a simulated job's region as MEDS files (the worker's `--write-meds DIR`): one
//! standard MEDS file per (variant, shear set, region), laid out so that a MEDS campaign
//! (`[source] kind = "meds"`) can read the directory back:
//! `DIR/<variant>/<set>/<region>.fits`, with `<set>` named like the paper's shear sets —
//! `g1002`, `g1n002`, `g2002`, `g2n002` for realisations 0–3 at shear 0.02 (`g1005`… at 0.05,
//! `g1010`… at 0.1). Object `i` of the region has MEDS `id` = i; the cutouts are exactly what
//! [`crate::job::render_object`] rendered (image with its noise, weight, PSF image, Jacobian),
//! written as float64 so the round trip is exact.

use super::{MedsObjectIn, WriteOptions, write_meds};
use crate::error::Result;
use crate::job::{JobSpec, render_object};
use std::path::{Path, PathBuf};

/// The paper-style name of the shear set of `realisation` (0..4) at shear `g`: `g1002` is
/// g1 = +0.02, `g1n002` g1 = −0.02, `g2002`, `g2n002` likewise for g2.
pub fn shear_set_name(realisation: u8, g: f64) -> String {
    let (comp, neg) = match realisation {
        0 => (1, false),
        1 => (1, true),
        2 => (2, false),
        _ => (2, true),
    };
    let code = (g * 100.0).round() as i64;
    format!("g{comp}{}{code:03}", if neg { "n" } else { "" })
}

/// The file [`write_region`] writes for `variant` of `spec`.
pub fn region_path(dir: &Path, spec: &JobSpec, variant: usize) -> PathBuf {
    let v = &spec.variants[variant];
    dir.join(&v.name)
        .join(shear_set_name(spec.realisation, v.sim.shear))
        .join(format!("{}.fits", spec.region))
}

/// The file of `band` that [`write_region`] writes for a realistic HLIS variant:
/// `DIR/<variant>/<set>/fiducial_<band>_<region>.fits`, one file per band as roman_imsim wrote
/// (read back with `pattern = "fiducial_{band}_{region}.fits"` and the bands in `[source]`).
pub fn hlis_region_path(
    dir: &Path,
    spec: &JobSpec,
    variant: usize,
    band: crate::render::Band,
) -> PathBuf {
    let v = &spec.variants[variant];
    dir.join(&v.name)
        .join(shear_set_name(spec.realisation, v.sim.shear))
        .join(format!("fiducial_{band:?}_{}.fits", spec.region))
}

/// Renders every object of `variant` of a simulated job and writes it as MEDS (atomically:
/// temporary file + rename); returns the paths. The simple sims give one file
/// ([`region_path`]); a realistic HLIS variant one file per band ([`hlis_region_path`]) with
/// every epoch's cutout, PSF, Jacobian, weight, bit mask and noise image. Objects that fail to
/// render (or that a band does not see) are left out (their ids are then missing, which a MEDS
/// campaign flags).
///
/// # Errors
/// Creating the directory or writing a file (the error names the file).
pub fn write_region(spec: &JobSpec, variant: usize, dir: &Path) -> Result<Vec<PathBuf>> {
    let v = &spec.variants[variant];
    if let Some(h) = &v.sim.hlis {
        return write_hlis_region(spec, variant, h, dir);
    }
    let path = region_path(dir, spec, variant);
    create_parent(&path)?;
    let (ra, dec) = crate::sim::regions::pixel_center(spec.region);
    let objects: Vec<MedsObjectIn> = (0..spec.n_objects)
        .filter_map(|i| {
            render_object(&v.sim, spec.campaign_seed, spec.region, spec.realisation, i)
                .ok()
                .map(|(obs, _)| MedsObjectIn::from_epochs(i as i64, ra, dec, &[obs]))
        })
        .collect();
    write_meds(&path, &objects, &WriteOptions::default())?;
    Ok(vec![path])
}

fn write_hlis_region(
    spec: &JobSpec,
    variant: usize,
    h: &crate::hlis::sim::HlisSpec,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    let v = &spec.variants[variant];
    // Each epoch's PSF image is the one the simulation measures with: oversampled by
    // `psf_oversample` (2 in the preset), with its own Jacobian in the psf_dudrow... columns,
    // so the MEDS job source measures these files to the same rows. Python MEDS readers that
    // ignore those columns take such a PSF as being on the cutout's grid; files for them are
    // written with `psf_oversample = 1` (native PSF images, no extra columns).
    let mut per_band: Vec<Vec<MedsObjectIn>> = vec![Vec::new(); h.bands.len()];
    let data = crate::hlis::sim::region_data(
        h,
        spec.campaign_seed,
        spec.region,
        crate::hlis::sim::galaxies_needed(&v.sim, spec.n_objects),
    )?;
    for i in 0..spec.n_objects {
        let Ok(Ok(o)) = crate::hlis::sim::render_hlis_object(
            &v.sim,
            h,
            spec.campaign_seed,
            spec.region,
            spec.realisation,
            i,
            spec.n_objects,
        ) else {
            continue;
        };
        let gi = if v.sim.ring { i / 2 } else { i } as usize;
        let g = &data.galaxies[gi];
        for (k, band) in o.bands.iter().enumerate() {
            let b = h
                .bands
                .iter()
                .position(|x| x == band)
                .expect("a band of the spec");
            let mut obj = MedsObjectIn::from_epochs(i as i64, g.ra, g.dec, &o.obs.bands[k]);
            // file_id = the visit (image_info row visit + 1; row 0 is the coadd slot).
            for (c, e) in obj.cutouts.iter_mut().skip(1).zip(&o.epochs[k]) {
                c.file_id = e.visit as i64 + 1;
            }
            per_band[b].push(obj);
        }
    }
    let mut paths = Vec::new();
    for (b, objects) in h.bands.iter().zip(per_band) {
        let path = hlis_region_path(dir, spec, variant, *b);
        create_parent(&path)?;
        write_meds(&path, &objects, &WriteOptions::default())?;
        paths.push(path);
    }
    Ok(paths)
}

fn create_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| crate::Error::File {
            path: parent.to_owned(),
            hdu: None,
            row: None,
            message: format!("cannot create the directory: {e}"),
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::VariantSpec;
    use crate::meds::{CutoutKind, MedsFile};

    #[test]
    fn set_names_follow_the_paper() {
        assert_eq!(shear_set_name(0, 0.02), "g1002");
        assert_eq!(shear_set_name(1, 0.02), "g1n002");
        assert_eq!(shear_set_name(2, 0.02), "g2002");
        assert_eq!(shear_set_name(3, 0.02), "g2n002");
        assert_eq!(shear_set_name(0, 0.1), "g1010");
    }

    /// The written file holds exactly the rendered pixels (float64), with ids 0..n.
    #[test]
    fn written_region_reads_back_exactly() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        let spec = job(&sim, 5, 1234, 3, 3, "b");
        let d = tempfile_dir().join("native");
        let p = write_region(&spec, 0, &d).unwrap().remove(0);
        assert!(p.ends_with("b/g2n002/1234.fits"), "{}", p.display());
        let f = MedsFile::open(&p).unwrap();
        assert_eq!(f.n_objects(), 3);
        for i in 0..3 {
            assert_eq!(f.id(i), i as i64);
            let (obs, _) = render_object(&sim, 5, 1234, 3, i as u32).unwrap();
            let im = f.read_cutout(i, 1, CutoutKind::Image).unwrap();
            assert_eq!(im.data(), obs.image.data());
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A simulation measured with an oversampled PSF image: the file keeps that PSF's own
    /// Jacobian (psf_dudrow... columns), so the observation read back is the rendered one —
    /// image, weight, PSF image and PSF Jacobian. Before the columns existed the reader gave
    /// the oversampled image the cutout's (native) Jacobian: a PSF twice its size.
    #[test]
    fn an_oversampled_psf_reads_back_with_its_own_jacobian() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        sim.psf_oversample = 2;
        let spec = job(&sim, 5, 1234, 0, 2, "os");
        let d = tempfile_dir().join("os");
        let p = write_region(&spec, 0, &d).unwrap().remove(0);
        let f = MedsFile::open(&p).unwrap();
        for i in 0..2 {
            let (obs, _) = render_object(&sim, 5, 1234, 0, i as u32).unwrap();
            let pj = obs.psf.jacobian;
            assert!(
                (pj.dudcol - obs.jacobian.dudcol / 2.0).abs() < 1e-15,
                "{pj:?}"
            );
            let m = f
                .read_object(i, &crate::meds::ReadOptions::default())
                .unwrap();
            assert_eq!(m.flags, 0);
            let got = &m.obs[0];
            assert_eq!(got.image.data(), obs.image.data());
            assert_eq!(got.psf.image.data(), obs.psf.image.data());
            assert_eq!(got.psf.jacobian, pj, "object {i}");
            assert_eq!(got.jacobian, obs.jacobian);
        }
        // A native-PSF file has no such columns (what other MEDS readers expect).
        let mut native = spec.clone();
        native.variants[0].sim.psf_oversample = 1;
        native.variants[0].name = "native".into();
        let p = write_region(&native, 0, &d).unwrap().remove(0);
        let f = MedsFile::open(&p).unwrap();
        let m = f
            .read_object(0, &crate::meds::ReadOptions::default())
            .unwrap();
        assert!(m.cutouts.iter().all(|c| c.psf_derivs.is_none()));
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A realistic HLIS region: one file per band, every epoch a cutout (after the coadd
    /// slot) holding exactly the rendered pixels, weight, noise and mask, with the epoch's
    /// PSF image.
    #[test]
    fn hlis_region_writes_one_file_per_band_with_every_epoch() {
        let mut sim = crate::sim::preset("roman-hlis").unwrap();
        {
            let h = sim.hlis.as_mut().unwrap();
            h.bands = vec![crate::render::Band::H158, crate::render::Band::F184];
            h.exposures.visits = 2;
        }
        let region = crate::sim::regions::pixel_of(53.0, -28.0);
        let spec = job(&sim, 9, region, 1, 3, "h");
        let d = tempfile_dir().join("hlis");
        let paths = write_region(&spec, 0, &d).unwrap();
        assert_eq!(paths.len(), 2);
        assert!(paths[0].ends_with(format!("h/g1n002/fiducial_H158_{region}.fits")));
        let h = sim.hlis.as_ref().unwrap();
        for (b, path) in paths.iter().enumerate() {
            let f = MedsFile::open(path).unwrap();
            let mut seen = 0;
            for i in 0..3u32 {
                let o = crate::hlis::sim::render_hlis_object(&sim, h, 9, region, 1, i, 3)
                    .unwrap()
                    .unwrap();
                let Some(k) = o.bands.iter().position(|x| *x == h.bands[b]) else {
                    continue;
                };
                let row = (0..f.n_objects()).find(|&r| f.id(r) == i as i64).unwrap();
                let epochs = &o.obs.bands[k];
                for (e, ob) in epochs.iter().enumerate() {
                    let im = f.read_cutout(row, e + 1, CutoutKind::Image).unwrap();
                    assert_eq!(im.data(), ob.image.data());
                    let nz = f.read_cutout(row, e + 1, CutoutKind::Noise).unwrap();
                    assert_eq!(Some(nz.data()), ob.noise.as_ref().map(|n| n.data()));
                }
                seen += 1;
            }
            assert!(seen > 0);
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// Issue 15's acceptance: a realistic HLIS region written as MEDS measures to the same
    /// rows through the MEDS reader as the direct path (same pixels, weights, noise images,
    /// oversampled PSFs with their Jacobians, same metacal noise stream), bit for bit in every
    /// measured field. Small (one band, two visits, two objects) because it runs unoptimised.
    #[test]
    fn an_hlis_region_measures_to_the_same_rows_through_meds() {
        let mut sim = crate::sim::preset("roman-hlis").unwrap();
        {
            let h = sim.hlis.as_mut().unwrap();
            h.bands = vec![crate::render::Band::H158];
            h.exposures.visits = 2;
            assert_eq!(
                h.psf_oversample, 2,
                "the preset measures with oversampled PSFs"
            );
        }
        let region = crate::sim::regions::pixel_of(53.0, -28.0);
        let spec = job(&sim, 11, region, 2, 2, "h");
        let d = tempfile_dir().join("hlis-rows");
        let paths = write_region(&spec, 0, &d).unwrap();
        let f = MedsFile::open(&paths[0]).unwrap();
        let cfg = &spec.variants[0].measure;
        let mut compared = 0;
        for i in 0..2u32 {
            let direct = crate::job::measure_object(&spec, 0, i);
            let Some(row) = (0..f.n_objects()).find(|&r| f.id(r) == i as i64) else {
                continue;
            };
            let m = f
                .read_object(row, &crate::meds::ReadOptions::default())
                .unwrap();
            assert_eq!(m.flags, 0, "object {i}: {m:?}");
            assert!(m.cutouts.iter().skip(1).all(|c| c.psf_derivs.is_some()));
            let mb = crate::MultiBandObsList { bands: vec![m.obs] };
            let via = crate::job_meds::measure_read_object(
                Ok((mb, direct.stamp)),
                cfg,
                11,
                region,
                2,
                i,
                0,
            );
            assert_eq!(via.mcal, direct.mcal, "object {i}");
            if direct
                .mcal
                .iter()
                .all(|m| m.flags == 0 && m.g[0].is_finite())
            {
                compared += 1;
            }
        }
        assert!(compared > 0, "no measured (unflagged) object to compare");
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A one-variant job of `n` objects.
    fn job(
        sim: &crate::sim::SimSpec,
        seed: u64,
        region: u64,
        realisation: u8,
        n: u32,
        name: &str,
    ) -> JobSpec {
        JobSpec {
            campaign_seed: seed,
            region,
            realisation,
            n_objects: n,
            variants: vec![VariantSpec {
                name: name.into(),
                sim: sim.clone(),
                measure: Default::default(),
            }],
            meds: None,
        }
    }

    fn tempfile_dir() -> PathBuf {
        // No brackets or parentheses: cfitsio reads them as extended-filename syntax.
        let d = std::env::temp_dir().join(format!("sf-meds-region-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
