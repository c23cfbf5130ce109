//! Round trip of the FITS catalog through the fitsio crate (cfitsio), atomicity, docs.

use super::*;
use crate::row::{ShapeMeasurement, Truth};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "shearfarm-catalog-{}-{}",
        std::process::id(),
        TMP_SEQ.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn meta() -> CatalogMeta {
    CatalogMeta {
        campaign: "rt".into(),
        seed: u64::MAX - 3,
        shear_step: 0.01,
        source: "simulation".into(),
        variants: vec![("basic-0.02".into(), 0.02), ("other".into(), 0.05)],
    }
}

/// Distinct, exactly representable values for every field of row `k`.
pub(crate) fn row(k: u32) -> ShapeRow {
    let x = k as f64;
    let mut mcal = [ShapeMeasurement::default(); 5];
    for (t, m) in mcal.iter_mut().enumerate() {
        let b = x + t as f64 / 8.0;
        *m = ShapeMeasurement {
            g: [b * 1e-3, -b * 2e-3],
            g_cov: [b + 0.5, b + 0.25, b + 0.125],
            t: b + 1.0,
            t_err: b + 2.0,
            flux: b + 3.0,
            flux_err: b + 4.0,
            s2n: b + 5.0,
            psf_g: [b + 6.0, b + 7.0],
            psf_t: b + 8.0,
            n_iter: k + t as u32,
            flags: if k.is_multiple_of(3) { 1 << t } else { 0 },
        };
    }
    ShapeRow {
        region: 3_000_000 + k as u64,
        realisation: (k % 4) as u8,
        object: u32::MAX - k,
        variant: (k % 2) as u16,
        ring_twin: k % 2 == 1,
        stamp: 32 + k as u16 % 100,
        mcal,
        truth: Truth {
            mag: 20.0 + x / 4.0,
            hlr: 0.5 + x,
            g: [x / 16.0, -x / 32.0],
            offset: [0.25, -0.5 + x],
            flux: 1e4 + x,
        },
    }
}

#[test]
fn round_trip_every_column_exact_across_chunks() {
    let path = scratch("cat.fits");
    let rows: Vec<ShapeRow> = (0..(CHUNK_ROWS as u32 + 7)).map(row).collect();
    let n = write_catalog(&path, &meta(), &rows).unwrap();
    assert_eq!(n, rows.len() as u64);
    let mut f = FitsFile::open(&path).unwrap();
    let hdu = f.hdu(EXTNAME).unwrap();
    let cols = columns();
    for c in &cols {
        let mut expect = Vec::new();
        for r in &rows {
            c.values(r, &meta(), &mut expect);
        }
        let got: Vec<f64> = match c.kind {
            Kind::F64 => hdu.read_col::<f64>(&mut f, &c.name).unwrap(),
            Kind::I64 => hdu
                .read_col::<i64>(&mut f, &c.name)
                .unwrap()
                .into_iter()
                .map(|v| v as f64)
                .collect(),
            Kind::I32 | Kind::I16 | Kind::U8 => hdu
                .read_col::<i32>(&mut f, &c.name)
                .unwrap()
                .into_iter()
                .map(|v| v as f64)
                .collect(),
        };
        assert_eq!(got.len(), expect.len(), "{}", c.name);
        for (i, (g, e)) in got.iter().zip(&expect).enumerate() {
            assert!(
                g == e || (g.is_nan() && e.is_nan()),
                "{} elem {i}: {g} vs {e}",
                c.name
            );
        }
    }
    // Spot checks against the row fields themselves (not only the getters).
    let g1p: Vec<f64> = hdu.read_col(&mut f, "mcal_g_1p").unwrap();
    assert_eq!(g1p[2 * 5], rows[5].mcal[1].g[0]);
    assert_eq!(g1p[2 * 5 + 1], rows[5].mcal[1].g[1]);
    let cov: Vec<f64> = hdu.read_col(&mut f, "mcal_g_cov_2m").unwrap();
    assert_eq!(
        &cov[4 * 9..4 * 9 + 4],
        &[
            rows[9].mcal[4].g_cov[0],
            rows[9].mcal[4].g_cov[1],
            rows[9].mcal[4].g_cov[1],
            rows[9].mcal[4].g_cov[2]
        ]
    );
    let obj: Vec<i64> = hdu.read_col(&mut f, "object").unwrap();
    assert_eq!(obj[8000], (u32::MAX - 8000) as i64);
    let shear: Vec<f64> = hdu.read_col(&mut f, "shear").unwrap();
    // row 3: realisation 3 (0, −g), variant 1 (|g| = 0.05).
    assert_eq!(&shear[6..8], &[0.0, -0.05]);
    let flags: Vec<i32> = hdu.read_col(&mut f, "flags").unwrap();
    assert_eq!(flags[3], 0b11111);
    assert_eq!(flags[4], 0);
    // Header: units, descriptions, campaign keys.
    for (i, c) in cols.iter().enumerate() {
        let unit = hdu.read_key::<String>(&mut f, &format!("TUNIT{}", i + 1));
        if c.unit.is_empty() {
            assert!(unit.is_err(), "{} has a unit", c.name);
        } else {
            assert_eq!(unit.unwrap(), c.unit, "{}", c.name);
        }
        let ttype = hdu
            .read_key::<fitsio::HeaderValue<String>>(&mut f, &format!("TTYPE{}", i + 1))
            .unwrap();
        assert_eq!(ttype.value, c.name);
        assert_eq!(ttype.comment.as_deref(), Some(c.doc.as_str()));
    }
    assert_eq!(
        hdu.read_key::<String>(&mut f, "SEED").unwrap(),
        (u64::MAX - 3).to_string()
    );
    assert_eq!(hdu.read_key::<f64>(&mut f, "MCALSTEP").unwrap(), 0.01);
    assert_eq!(hdu.read_key::<String>(&mut f, "VNAME1").unwrap(), "other");
    assert_eq!(hdu.read_key::<f64>(&mut f, "VSHEAR0").unwrap(), 0.02);
    assert_eq!(
        hdu.read_key::<String>(&mut f, "FLAGBIT11").unwrap(),
        "BAD_INPUT"
    );
    assert_eq!(
        hdu.read_key::<i64>(&mut f, "NAXIS2").unwrap(),
        rows.len() as i64
    );
    // The row width the report's Table 6 sizes catalogs with.
    assert_eq!(
        hdu.read_key::<i64>(&mut f, "NAXIS1").unwrap(),
        row_bytes() as i64
    );
    drop(f);
    // And the whole rows back through the reader.
    let back = read_catalog(&path).unwrap();
    assert_eq!(back.len(), rows.len());
    for (a, b) in back.iter().zip(&rows) {
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
}

#[test]
fn unfinished_writer_leaves_nothing_and_finish_replaces_atomically() {
    let path = scratch("c.fits");
    let dir = path.parent().unwrap().to_owned();
    std::fs::write(&path, b"old").unwrap();
    {
        let mut w = CatalogWriter::create(&path, &meta()).unwrap();
        for k in 0..10 {
            w.push(&row(k)).unwrap();
        }
        // dropped without finish
    }
    assert_eq!(std::fs::read(&path).unwrap(), b"old");
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "temporary left behind"
    );
    let n = write_catalog(&path, &meta(), &[row(1), row(2)]).unwrap();
    assert_eq!(n, 2);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    let mut f = FitsFile::open(&path).unwrap();
    let hdu = f.hdu(EXTNAME).unwrap();
    assert_eq!(
        hdu.read_col::<i64>(&mut f, "region").unwrap(),
        vec![3_000_001, 3_000_002]
    );
    drop(f);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unknown_numbers_leave_their_keywords_out() {
    let path = scratch("u.fits");
    let mut m = meta();
    m.shear_step = f64::NAN;
    m.variants[1].1 = f64::NAN;
    write_catalog(&path, &m, &[row(3)]).unwrap();
    let mut f = FitsFile::open(&path).unwrap();
    let hdu = f.hdu(EXTNAME).unwrap();
    assert!(hdu.read_key::<f64>(&mut f, "MCALSTEP").is_err());
    assert!(hdu.read_key::<f64>(&mut f, "VSHEAR1").is_err());
    assert_eq!(hdu.read_key::<f64>(&mut f, "VSHEAR0").unwrap(), 0.02);
    assert_eq!(hdu.read_key::<String>(&mut f, "VNAME1").unwrap(), "other");
    // row 3 is variant 1: its applied shear is unknown.
    let shear: Vec<f64> = hdu.read_col(&mut f, "shear").unwrap();
    assert!(shear[0].is_nan() && shear[1].is_nan());
    drop(f);
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
}

#[test]
fn empty_catalog_and_gzip() {
    let path = scratch("e.fits.gz");
    assert_eq!(write_catalog(&path, &meta(), &[]).unwrap(), 0);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..2], &[0x1f, 0x8b], "gzip magic");
    let mut f = FitsFile::open(&path).unwrap();
    let hdu = f.hdu(EXTNAME).unwrap();
    assert_eq!(hdu.read_key::<i64>(&mut f, "NAXIS2").unwrap(), 0);
    drop(f);
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
}

#[test]
fn bad_metadata_is_an_error_naming_the_file() {
    let path = scratch("b.fits");
    let mut m = meta();
    m.variants[0].0 = "it's".into();
    let e = CatalogWriter::create(&path, &m).unwrap_err();
    assert!(e.to_string().contains("it's"), "{e}");
    assert_eq!(
        std::fs::read_dir(path.parent().unwrap()).unwrap().count(),
        0
    );
    std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
}

#[test]
fn module_docs_list_every_column() {
    let src = include_str!("catalog.rs");
    let doc: String = src
        .lines()
        .filter(|l| l.starts_with("//!"))
        .collect::<Vec<_>>()
        .join("\n");
    for c in columns() {
        let generic = MetacalType::ALL.iter().fold(c.name.clone(), |n, t| {
            n.replace(&format!("_{}", t.name()), "_{t}")
        });
        assert!(
            doc.contains(&format!("`{generic}`")),
            "{} not documented",
            c.name
        );
        if !c.unit.is_empty() {
            let line = doc
                .lines()
                .find(|l| l.contains(&format!("| `{generic}` |")))
                .unwrap();
            assert!(
                line.contains(c.unit),
                "{}: unit {} not in docs",
                c.name,
                c.unit
            );
        }
    }
}
