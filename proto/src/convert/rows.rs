//! Shape rows: `[ShapeRow]` ↔ columnar [`pb::RowBatch`].
//!
//! Every repeated field of a batch has one entry per row; [`batch_to_rows`] checks all lengths
//! and ranges and names the offending column. Values are carried exactly (f64 → `double`).

use crate::ProtoError;
use crate::pb;
use shearfarm::row::{ShapeMeasurement, ShapeRow, Truth};

fn meas_columns(rows: &[ShapeRow], t: usize) -> pb::MeasurementColumns {
    let n = rows.len();
    let mut c = pb::MeasurementColumns {
        g1: Vec::with_capacity(n),
        g2: Vec::with_capacity(n),
        g_cov11: Vec::with_capacity(n),
        g_cov12: Vec::with_capacity(n),
        g_cov22: Vec::with_capacity(n),
        t: Vec::with_capacity(n),
        t_err: Vec::with_capacity(n),
        flux: Vec::with_capacity(n),
        flux_err: Vec::with_capacity(n),
        s2n: Vec::with_capacity(n),
        psf_g1: Vec::with_capacity(n),
        psf_g2: Vec::with_capacity(n),
        psf_t: Vec::with_capacity(n),
        n_iter: Vec::with_capacity(n),
        flags: Vec::with_capacity(n),
    };
    for r in rows {
        let m = &r.mcal[t];
        c.g1.push(m.g[0]);
        c.g2.push(m.g[1]);
        c.g_cov11.push(m.g_cov[0]);
        c.g_cov12.push(m.g_cov[1]);
        c.g_cov22.push(m.g_cov[2]);
        c.t.push(m.t);
        c.t_err.push(m.t_err);
        c.flux.push(m.flux);
        c.flux_err.push(m.flux_err);
        c.s2n.push(m.s2n);
        c.psf_g1.push(m.psf_g[0]);
        c.psf_g2.push(m.psf_g[1]);
        c.psf_t.push(m.psf_t);
        c.n_iter.push(m.n_iter);
        c.flags.push(m.flags);
    }
    c
}

/// Packs rows into one columnar batch.
pub fn rows_to_batch(rows: &[ShapeRow]) -> pb::RowBatch {
    let truth = pb::TruthColumns {
        mag: rows.iter().map(|r| r.truth.mag).collect(),
        hlr: rows.iter().map(|r| r.truth.hlr).collect(),
        g1: rows.iter().map(|r| r.truth.g[0]).collect(),
        g2: rows.iter().map(|r| r.truth.g[1]).collect(),
        offset_row: rows.iter().map(|r| r.truth.offset[0]).collect(),
        offset_col: rows.iter().map(|r| r.truth.offset[1]).collect(),
        flux: rows.iter().map(|r| r.truth.flux).collect(),
    };
    pb::RowBatch {
        region: rows.iter().map(|r| r.region).collect(),
        realisation: rows.iter().map(|r| r.realisation as u32).collect(),
        object: rows.iter().map(|r| r.object).collect(),
        variant: rows.iter().map(|r| r.variant as u32).collect(),
        ring_twin: rows.iter().map(|r| r.ring_twin).collect(),
        stamp: rows.iter().map(|r| r.stamp as u32).collect(),
        noshear: Some(meas_columns(rows, 0)),
        p1: Some(meas_columns(rows, 1)),
        m1: Some(meas_columns(rows, 2)),
        p2: Some(meas_columns(rows, 3)),
        m2: Some(meas_columns(rows, 4)),
        truth: Some(truth),
    }
}

/// Number of rows in a batch (the length of its `region` column).
pub fn batch_len(batch: &pb::RowBatch) -> usize {
    batch.region.len()
}

fn check<T>(col: &[T], n: usize, name: impl FnOnce() -> String) -> Result<(), ProtoError> {
    if col.len() == n {
        Ok(())
    } else {
        Err(ProtoError::ColumnLength {
            field: name(),
            expected: n,
            actual: col.len(),
        })
    }
}

const TYPE_NAMES: [&str; 5] = ["noshear", "p1", "m1", "p2", "m2"];

fn check_meas(c: &pb::MeasurementColumns, n: usize, ty: &str) -> Result<(), ProtoError> {
    let f = |col: &str| format!("{ty}.{col}");
    for (name, col) in [
        ("g1", &c.g1),
        ("g2", &c.g2),
        ("g_cov11", &c.g_cov11),
        ("g_cov12", &c.g_cov12),
        ("g_cov22", &c.g_cov22),
        ("t", &c.t),
        ("t_err", &c.t_err),
        ("flux", &c.flux),
        ("flux_err", &c.flux_err),
        ("s2n", &c.s2n),
        ("psf_g1", &c.psf_g1),
        ("psf_g2", &c.psf_g2),
        ("psf_t", &c.psf_t),
    ] {
        check(col, n, || f(name))?;
    }
    check(&c.n_iter, n, || f("n_iter"))?;
    check(&c.flags, n, || f("flags"))
}

/// Unpacks a columnar batch into rows, appending to `out`.
///
/// # Errors
/// [`ProtoError::ColumnLength`] when a column's length differs from `region`'s,
/// [`ProtoError::Missing`] for an absent per-type or truth block, [`ProtoError::OutOfRange`]
/// for a realisation, variant or stamp that does not fit its domain type. On error nothing is
/// appended.
pub fn batch_to_rows(batch: &pb::RowBatch, out: &mut Vec<ShapeRow>) -> Result<(), ProtoError> {
    let n = batch.region.len();
    check(&batch.realisation, n, || "realisation".into())?;
    check(&batch.object, n, || "object".into())?;
    check(&batch.variant, n, || "variant".into())?;
    check(&batch.ring_twin, n, || "ring_twin".into())?;
    check(&batch.stamp, n, || "stamp".into())?;
    let types = [&batch.noshear, &batch.p1, &batch.m1, &batch.p2, &batch.m2];
    const MISSING: [&str; 5] = [
        "batch.noshear",
        "batch.p1",
        "batch.m1",
        "batch.p2",
        "batch.m2",
    ];
    let mut cols = Vec::with_capacity(5);
    for (i, t) in types.iter().enumerate() {
        let c = t
            .as_ref()
            .ok_or(ProtoError::Missing { field: MISSING[i] })?;
        check_meas(c, n, TYPE_NAMES[i])?;
        cols.push(c);
    }
    let tr = batch.truth.as_ref().ok_or(ProtoError::Missing {
        field: "batch.truth",
    })?;
    for (name, col) in [
        ("mag", &tr.mag),
        ("hlr", &tr.hlr),
        ("g1", &tr.g1),
        ("g2", &tr.g2),
        ("offset_row", &tr.offset_row),
        ("offset_col", &tr.offset_col),
        ("flux", &tr.flux),
    ] {
        check(col, n, || format!("truth.{name}"))?;
    }
    for i in 0..n {
        if batch.realisation[i] > u8::MAX as u32 {
            return Err(ProtoError::OutOfRange {
                field: "realisation",
                value: batch.realisation[i] as u64,
            });
        }
        if batch.variant[i] > u16::MAX as u32 {
            return Err(ProtoError::OutOfRange {
                field: "variant",
                value: batch.variant[i] as u64,
            });
        }
        if batch.stamp[i] > u16::MAX as u32 {
            return Err(ProtoError::OutOfRange {
                field: "stamp",
                value: batch.stamp[i] as u64,
            });
        }
    }
    out.reserve(n);
    for i in 0..n {
        let mut mcal = [ShapeMeasurement::default(); 5];
        for (m, c) in mcal.iter_mut().zip(&cols) {
            *m = ShapeMeasurement {
                g: [c.g1[i], c.g2[i]],
                g_cov: [c.g_cov11[i], c.g_cov12[i], c.g_cov22[i]],
                t: c.t[i],
                t_err: c.t_err[i],
                flux: c.flux[i],
                flux_err: c.flux_err[i],
                s2n: c.s2n[i],
                psf_g: [c.psf_g1[i], c.psf_g2[i]],
                psf_t: c.psf_t[i],
                n_iter: c.n_iter[i],
                flags: c.flags[i],
            };
        }
        out.push(ShapeRow {
            region: batch.region[i],
            realisation: batch.realisation[i] as u8,
            object: batch.object[i],
            variant: batch.variant[i] as u16,
            ring_twin: batch.ring_twin[i],
            stamp: batch.stamp[i] as u16,
            mcal,
            truth: Truth {
                mag: tr.mag[i],
                hlr: tr.hlr[i],
                g: [tr.g1[i], tr.g2[i]],
                offset: [tr.offset_row[i], tr.offset_col[i]],
                flux: tr.flux[i],
            },
        });
    }
    Ok(())
}

/// The first non-finite measured value of a row, as `(metacal type index, field name)`, or
/// `None` when all are finite. Measurements with flags set are exempt (a failed fit may carry
/// NaN), and so is the truth (NaN for real data).
pub fn first_nonfinite(r: &ShapeRow) -> Option<(usize, &'static str)> {
    for (i, m) in r.mcal.iter().enumerate() {
        if m.flags != 0 {
            continue;
        }
        let fields = [
            ("g1", m.g[0]),
            ("g2", m.g[1]),
            ("g_cov11", m.g_cov[0]),
            ("g_cov12", m.g_cov[1]),
            ("g_cov22", m.g_cov[2]),
            ("t", m.t),
            ("t_err", m.t_err),
            ("flux", m.flux),
            ("flux_err", m.flux_err),
            ("s2n", m.s2n),
            ("psf_g1", m.psf_g[0]),
            ("psf_g2", m.psf_g[1]),
            ("psf_t", m.psf_t),
        ];
        if let Some((name, _)) = fields.iter().find(|(_, x)| !x.is_finite()) {
            return Some((i, name));
        }
    }
    None
}

/// Whether every value of the unflagged measurements of a row is finite (see
/// [`first_nonfinite`]).
pub fn row_is_finite(r: &ShapeRow) -> bool {
    first_nonfinite(r).is_none()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::digest::digest_rows;
    use crate::testing::sample_row;
    use prost::Message;

    fn rows() -> Vec<ShapeRow> {
        (0..17)
            .map(|i| sample_row(5, 1, i, (i % 2) as u16))
            .collect()
    }

    #[test]
    fn round_trip_through_bytes_is_exact() {
        let rows = rows();
        let batch = rows_to_batch(&rows);
        let bytes = batch.encode_to_vec();
        let decoded = pb::RowBatch::decode(bytes.as_slice()).unwrap();
        let mut back = Vec::new();
        batch_to_rows(&decoded, &mut back).unwrap();
        assert_eq!(back, rows);
        assert_eq!(digest_rows(&back), digest_rows(&rows));
        // Packed columnar encoding: about the canonical 634 bytes per row, plus small overhead.
        assert!(bytes.len() < rows.len() * 700, "{} bytes", bytes.len());
    }

    #[test]
    fn short_column_is_named_and_nothing_appended() {
        let mut batch = rows_to_batch(&rows());
        batch.p2.as_mut().unwrap().flux_err.pop();
        let mut out = Vec::new();
        let e = batch_to_rows(&batch, &mut out).unwrap_err();
        assert!(e.to_string().contains("p2.flux_err"), "{e}");
        assert!(out.is_empty());
        let mut batch = rows_to_batch(&rows());
        batch.truth = None;
        assert!(matches!(
            batch_to_rows(&batch, &mut out),
            Err(ProtoError::Missing {
                field: "batch.truth"
            })
        ));
        let mut batch = rows_to_batch(&rows());
        batch.variant[3] = 70000;
        assert!(matches!(
            batch_to_rows(&batch, &mut out),
            Err(ProtoError::OutOfRange {
                field: "variant",
                ..
            })
        ));
        assert!(out.is_empty());
    }

    #[test]
    fn finiteness() {
        let mut r = sample_row(1, 0, 0, 0);
        assert!(row_is_finite(&r));
        r.truth.mag = f64::NAN;
        assert!(row_is_finite(&r));
        r.mcal[3].g_cov[1] = f64::INFINITY;
        assert!(!row_is_finite(&r));
        assert_eq!(first_nonfinite(&r), Some((3, "g_cov12")));
        // A flagged measurement may carry non-finite values.
        r.mcal[3].flags = shearfarm::row::flags::GAL_FAILURE;
        assert!(row_is_finite(&r));
    }
}
