//! The bundled font: plotters draws text through ab_glyph, which needs a font registered from
//! bytes (CI machines have no system fonts). DejaVu Sans (Bitstream Vera licence with DejaVu
//! changes in the public domain; `coordinator/assets/DejaVuSans-LICENSE.txt`) is compiled in.

use std::sync::Once;

/// DejaVu Sans 2.37 (TrueType), from the Debian `fonts-dejavu-core` package.
pub static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// The family name every figure uses.
pub const FAMILY: &str = "sans-serif";

/// Registers the bundled font as [`FAMILY`] (once per process; later calls do nothing).
pub fn ensure() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid font (checked by the tests); a failure would only lose text.
        let _ =
            plotters::style::register_font(FAMILY, plotters::style::FontStyle::Normal, DEJAVU_SANS);
    });
}

fn u16_at(b: &[u8], o: usize) -> Option<u16> {
    Some(u16::from_be_bytes([*b.get(o)?, *b.get(o + 1)?]))
}

fn u32_at(b: &[u8], o: usize) -> Option<u32> {
    Some(u32::from_be_bytes([
        *b.get(o)?,
        *b.get(o + 1)?,
        *b.get(o + 2)?,
        *b.get(o + 3)?,
    ]))
}

/// The glyph index of `c` in a TrueType font's Unicode BMP `cmap` (platform 3, encoding 1,
/// format 4); 0 (`.notdef`, drawn as an empty box) when the font has no glyph for it, None when
/// the table cannot be read. Used to check that every character the figures draw exists.
pub fn glyph_index(font: &[u8], c: char) -> Option<u16> {
    let cp = c as u32;
    if cp > 0xFFFF {
        return Some(0);
    }
    let n_tables = u16_at(font, 4)? as usize;
    let cmap = (0..n_tables).find_map(|i| {
        let rec = 12 + 16 * i;
        (font.get(rec..rec + 4)? == b"cmap").then(|| u32_at(font, rec + 8))?
    })? as usize;
    let n_sub = u16_at(font, cmap + 2)? as usize;
    let sub = (0..n_sub).find_map(|i| {
        let rec = cmap + 4 + 8 * i;
        let (pid, eid) = (u16_at(font, rec)?, u16_at(font, rec + 2)?);
        let off = cmap + u32_at(font, rec + 4)? as usize;
        (pid == 3 && eid == 1 && u16_at(font, off)? == 4).then_some(off)
    })?;
    let seg_count = u16_at(font, sub + 6)? as usize / 2;
    let ends = sub + 14;
    let starts = ends + 2 * seg_count + 2;
    let deltas = starts + 2 * seg_count;
    let range_offsets = deltas + 2 * seg_count;
    for i in 0..seg_count {
        let end = u16_at(font, ends + 2 * i)? as u32;
        if end < cp {
            continue;
        }
        let start = u16_at(font, starts + 2 * i)? as u32;
        if start > cp {
            return Some(0);
        }
        let delta = u16_at(font, deltas + 2 * i)?;
        let ro = u16_at(font, range_offsets + 2 * i)? as usize;
        if ro == 0 {
            return Some((cp as u16).wrapping_add(delta));
        }
        let at = range_offsets + 2 * i + ro + 2 * (cp - start) as usize;
        let g = u16_at(font, at)?;
        return Some(if g == 0 { 0 } else { g.wrapping_add(delta) });
    }
    Some(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_font_parses_and_maps_known_characters() {
        // ab_glyph accepts it (register_font would fail otherwise).
        assert!(
            plotters::style::register_font(
                "test-font",
                plotters::style::FontStyle::Normal,
                DEJAVU_SANS
            )
            .is_ok()
        );
        // ASCII and the symbols the figures use exist; a private-use code point does not.
        for c in "Am1 ×²⁴⁻Δ⟨⟩±σβγ".chars() {
            assert!(
                glyph_index(DEJAVU_SANS, c).unwrap() != 0,
                "no glyph for {c:?}"
            );
        }
        assert_eq!(glyph_index(DEJAVU_SANS, '\u{E000}'), Some(0));
        assert_ne!(glyph_index(DEJAVU_SANS, 'A'), glyph_index(DEJAVU_SANS, 'B'));
    }
}
