//! The canonical binary encoding of a [`ShapeRow`] and the row digest.
//!
//! Every row has a fixed-size little-endian encoding of [`ROW_BYTES`] bytes ([`encode_row`],
//! [`decode_row`]). Floats are stored as their IEEE-754 bit patterns, so the encoding is exact
//! (NaN payloads included) and decoding an encoding gives back the same row bit for bit.
//!
//! Layout (offsets in bytes): region u64 (0), realisation u8 (8), object u32 (9), variant u16
//! (13), ring_twin u8 0/1 (15), stamp u16 (16); then for each metacal type in
//! [`MetacalType::ALL`](shearfarm::MetacalType::ALL) order, 112 bytes: g1, g2, g_cov11,
//! g_cov12, g_cov22, T, T_err, flux, flux_err, s2n, psf_g1, psf_g2, psf_T (13 × f64), n_iter
//! u32, flags u32; then the truth, 56 bytes: mag, hlr, g1, g2, offset_row, offset_col, flux
//! (7 × f64). Total 18 + 5·112 + 56 = 634 bytes.
//!
//! The **row digest** of a sequence of rows is CRC-32 (IEEE, as `crc32fast`) of the
//! concatenated encodings, in order. Workers send it in the upload trailer; the coordinator
//! recomputes it over what it received and stores it in the row file header.

use shearfarm::row::{ShapeMeasurement, ShapeRow, Truth};

/// Bytes of one encoded row.
pub const ROW_BYTES: usize = 18 + 5 * MEAS_BYTES + 7 * 8;
const MEAS_BYTES: usize = 13 * 8 + 4 + 4;

/// Encodes one row into its canonical little-endian form.
pub fn encode_row(row: &ShapeRow, out: &mut [u8; ROW_BYTES]) {
    let mut w = Writer { buf: out, pos: 0 };
    w.put(&row.region.to_le_bytes());
    w.put(&[row.realisation]);
    w.put(&row.object.to_le_bytes());
    w.put(&row.variant.to_le_bytes());
    w.put(&[row.ring_twin as u8]);
    w.put(&row.stamp.to_le_bytes());
    for m in &row.mcal {
        for x in [
            m.g[0], m.g[1], m.g_cov[0], m.g_cov[1], m.g_cov[2], m.t, m.t_err, m.flux, m.flux_err,
            m.s2n, m.psf_g[0], m.psf_g[1], m.psf_t,
        ] {
            w.put(&x.to_bits().to_le_bytes());
        }
        w.put(&m.n_iter.to_le_bytes());
        w.put(&m.flags.to_le_bytes());
    }
    let t = &row.truth;
    for x in [
        t.mag,
        t.hlr,
        t.g[0],
        t.g[1],
        t.offset[0],
        t.offset[1],
        t.flux,
    ] {
        w.put(&x.to_bits().to_le_bytes());
    }
    debug_assert_eq!(w.pos, ROW_BYTES);
}

/// Decodes one canonical row. Returns `None` when `ring_twin` is neither 0 nor 1 (the only
/// invalid byte pattern).
pub fn decode_row(buf: &[u8; ROW_BYTES]) -> Option<ShapeRow> {
    let mut r = Reader { buf, pos: 0 };
    let region = u64::from_le_bytes(r.take());
    let realisation = r.take::<1>()[0];
    let object = u32::from_le_bytes(r.take());
    let variant = u16::from_le_bytes(r.take());
    let ring_twin = match r.take::<1>()[0] {
        0 => false,
        1 => true,
        _ => return None,
    };
    let stamp = u16::from_le_bytes(r.take());
    let mut mcal = [ShapeMeasurement::default(); 5];
    for m in &mut mcal {
        let mut f = [0.0; 13];
        for x in &mut f {
            *x = r.f64();
        }
        m.g = [f[0], f[1]];
        m.g_cov = [f[2], f[3], f[4]];
        m.t = f[5];
        m.t_err = f[6];
        m.flux = f[7];
        m.flux_err = f[8];
        m.s2n = f[9];
        m.psf_g = [f[10], f[11]];
        m.psf_t = f[12];
        m.n_iter = u32::from_le_bytes(r.take());
        m.flags = u32::from_le_bytes(r.take());
    }
    let mut f = [0.0; 7];
    for x in &mut f {
        *x = r.f64();
    }
    let truth = Truth {
        mag: f[0],
        hlr: f[1],
        g: [f[2], f[3]],
        offset: [f[4], f[5]],
        flux: f[6],
    };
    Some(ShapeRow {
        region,
        realisation,
        object,
        variant,
        ring_twin,
        stamp,
        mcal,
        truth,
    })
}

/// Streaming row digest: CRC-32 over the canonical encodings of the rows fed, in order.
#[derive(Clone, Default)]
pub struct RowDigest {
    hasher: crc32fast::Hasher,
    count: u64,
}

impl RowDigest {
    /// An empty digest.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one row.
    pub fn update(&mut self, row: &ShapeRow) {
        let mut buf = [0u8; ROW_BYTES];
        encode_row(row, &mut buf);
        self.update_encoded(&buf);
    }

    /// Feeds one already-encoded row (same result as [`update`](Self::update) on its decoding).
    pub fn update_encoded(&mut self, encoded: &[u8; ROW_BYTES]) {
        self.hasher.update(encoded);
        self.count += 1;
    }

    /// Rows fed so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The digest of the rows fed so far.
    pub fn finish(&self) -> u32 {
        self.hasher.clone().finalize()
    }
}

/// The row digest of a slice of rows.
pub fn digest_rows(rows: &[ShapeRow]) -> u32 {
    let mut d = RowDigest::new();
    for r in rows {
        d.update(r);
    }
    d.finish()
}

struct Writer<'a> {
    buf: &'a mut [u8; ROW_BYTES],
    pos: usize,
}

impl Writer<'_> {
    #[inline]
    fn put(&mut self, b: &[u8]) {
        self.buf[self.pos..self.pos + b.len()].copy_from_slice(b);
        self.pos += b.len();
    }
}

struct Reader<'a> {
    buf: &'a [u8; ROW_BYTES],
    pos: usize,
}

impl Reader<'_> {
    #[inline]
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.buf[self.pos..self.pos + N]);
        self.pos += N;
        a
    }

    #[inline]
    fn f64(&mut self) -> f64 {
        f64::from_bits(u64::from_le_bytes(self.take()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::sample_row;

    #[test]
    fn encode_decode_is_exact() {
        let mut row = sample_row(7, 3, 11, 1);
        row.truth.mag = f64::NAN;
        let mut buf = [0u8; ROW_BYTES];
        encode_row(&row, &mut buf);
        let back = decode_row(&buf).unwrap();
        let mut buf2 = [0u8; ROW_BYTES];
        encode_row(&back, &mut buf2);
        assert_eq!(buf, buf2);
        assert!(back.truth.mag.is_nan());
        assert_eq!(back.mcal, row.mcal);
        assert_eq!(
            (back.region, back.realisation, back.object, back.variant),
            (7, 3, 11, 1)
        );
    }

    #[test]
    fn layout_offsets() {
        let row = sample_row(0x0102_0304_0506_0708, 2, 0x0a0b_0c0d, 0x0e0f);
        let mut buf = [0u8; ROW_BYTES];
        encode_row(&row, &mut buf);
        assert_eq!(ROW_BYTES, 634);
        assert_eq!(&buf[0..8], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(buf[8], 2);
        assert_eq!(&buf[9..13], &[0x0d, 0x0c, 0x0b, 0x0a]);
        assert_eq!(&buf[13..15], &[0x0f, 0x0e]);
        // first float: noshear g1
        assert_eq!(
            f64::from_le_bytes(buf[18..26].try_into().unwrap()),
            row.mcal[0].g[0]
        );
        // truth flux is last
        assert_eq!(
            f64::from_le_bytes(buf[626..634].try_into().unwrap()),
            row.truth.flux
        );
    }

    #[test]
    fn bad_bool_is_rejected() {
        let mut buf = [0u8; ROW_BYTES];
        encode_row(&sample_row(1, 0, 0, 0), &mut buf);
        buf[15] = 2;
        assert!(decode_row(&buf).is_none());
    }

    #[test]
    fn digest_is_crc32_of_encodings_and_order_sensitive() {
        let a = sample_row(1, 0, 0, 0);
        let b = sample_row(1, 0, 1, 0);
        let (mut ea, mut eb) = ([0u8; ROW_BYTES], [0u8; ROW_BYTES]);
        encode_row(&a, &mut ea);
        encode_row(&b, &mut eb);
        let mut cat = ea.to_vec();
        cat.extend_from_slice(&eb);
        assert_eq!(digest_rows(&[a, b]), crc32fast::hash(&cat));
        assert_ne!(digest_rows(&[a, b]), digest_rows(&[b, a]));
        // CRC-32/IEEE check value: crc32("123456789") = 0xCBF43926.
        assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
        assert_eq!(RowDigest::new().finish(), 0);
    }
}
