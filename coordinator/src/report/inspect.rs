//! `inspect`: one object re-rendered from the campaign of an output directory, its PSF and the
//! five metacal images drawn as one figure (paper Fig. 3 style: titles and a colour bar per
//! panel), and its measured shapes.
//!
//! The object is rendered with [`shearfarm::job::render_object`] and metacalibrated with
//! [`shearfarm::metacal::metacal`] using the same noise stream as the worker, and the row is
//! recomputed with [`shearfarm::job::measure_object`]; when the output directory holds the
//! job's row file the recomputed row is compared with the stored one.

use super::font::ensure;
use super::plots::{DrawResult, Figure, fmt_sig, text};
use super::{Formats, ReportError, Result};
use crate::outputs::CampaignRecord;
use plotters::coord::Shift;
use plotters::prelude::*;
use shearfarm::image::Image;
use shearfarm::job::JobSpec;
use shearfarm::row::{MetacalType, ShapeRow};
use shearfarm_proto::JobKey;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What to inspect.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectRef {
    /// Region id (a region of the campaign).
    pub region: u64,
    /// Object index in the region.
    pub object: u32,
    /// Variant name (None: the first variant).
    pub variant: Option<String>,
    /// Shear realisation 0..4.
    pub realisation: u8,
}

/// One object, re-rendered and measured.
#[derive(Clone, Debug)]
pub struct Inspection {
    /// Variant name.
    pub variant: String,
    /// Variant index.
    pub variant_index: usize,
    /// The object.
    pub what: ObjectRef,
    /// The rendered stamp (electrons, with noise).
    pub stamp: Image,
    /// The PSF image of the observation.
    pub psf: Image,
    /// The five metacal images (noshear, 1p, 1m, 2p, 2m).
    pub mcal: [Image; 5],
    /// σ of the reconvolution Gaussian, arcsec.
    pub target_sigma: f64,
    /// Metacal step of the variant.
    pub step: f64,
    /// The recomputed row.
    pub row: ShapeRow,
    /// The stored row of the output directory, when found.
    pub stored: Option<ShapeRow>,
}

/// Re-renders and measures an object of `record`; `rows_dir` (optional) is searched for the
/// stored row.
///
/// # Errors
/// [`ReportError::Invalid`] for an unknown variant, a region not in the campaign, an object or
/// realisation out of range, or a spec this build cannot render; row-file errors.
pub fn inspect_object(
    record: &CampaignRecord,
    what: &ObjectRef,
    rows_dir: Option<&Path>,
) -> Result<Inspection> {
    let vi = match &what.variant {
        Some(n) => record
            .variants
            .iter()
            .position(|v| &v.name == n)
            .ok_or_else(|| {
                ReportError::Invalid(format!(
                    "--variant: no variant `{n}` in the campaign (variants: {})",
                    record
                        .variants
                        .iter()
                        .map(|v| v.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?,
        None => 0,
    };
    let v = record
        .variants
        .get(vi)
        .ok_or_else(|| ReportError::Invalid("the campaign has no variants".into()))?;
    if !record.regions.contains(&what.region) {
        let few: Vec<String> = record
            .regions
            .iter()
            .take(8)
            .map(|r| r.to_string())
            .collect();
        return Err(ReportError::Invalid(format!(
            "--region {}: not a region of the campaign ({} regions: {}{})",
            what.region,
            record.regions.len(),
            few.join(", "),
            if record.regions.len() > 8 {
                ", ..."
            } else {
                ""
            }
        )));
    }
    if what.object >= record.objects_per_region {
        return Err(ReportError::Invalid(format!(
            "--object {}: the campaign has {} objects per region (0..{})",
            what.object, record.objects_per_region, record.objects_per_region
        )));
    }
    if what.realisation >= record.realisations {
        return Err(ReportError::Invalid(format!(
            "--realisation {}: the campaign has {} realisations (0..{})",
            what.realisation, record.realisations, record.realisations
        )));
    }
    let render_err = |e: shearfarm::Error| {
        ReportError::Invalid(format!(
            "cannot render object {} of region {} for variant `{}`: {e}",
            what.object, what.region, v.name
        ))
    };
    let (obs, _truth) = shearfarm::job::render_object(
        &v.sim,
        record.seed,
        what.region,
        what.realisation,
        what.object,
    )
    .map_err(render_err)?;
    // The worker's metacal noise stream (see shearfarm::job::measure_object).
    let mut rng = shearfarm::job_meds::metacal_rng(record.seed, what.region, what.object, vi);
    let mc = shearfarm::metacal::metacal(&obs, &v.measure.metacal, &mut rng).map_err(|e| {
        ReportError::Invalid(format!(
            "metacal of object {} of region {} failed: {e}",
            what.object, what.region
        ))
    })?;
    let spec = JobSpec {
        campaign_seed: record.seed,
        region: what.region,
        realisation: what.realisation,
        n_objects: record.objects_per_region,
        variants: record.variants.clone(),
        meds: None,
    };
    let row = shearfarm::job::measure_object(&spec, vi, what.object);
    let mut stored = None;
    if let Some(dir) = rows_dir {
        let path = crate::rowfile::path_for(
            dir,
            JobKey {
                region: what.region,
                realisation: what.realisation,
            },
        );
        if path.exists() {
            crate::rowfile::for_each_row(&path, |r| {
                if r.object == what.object && r.variant as usize == vi {
                    stored = Some(r);
                }
            })?;
        }
    }
    let [m0, m1, m2, m3, m4] = mc.obs;
    Ok(Inspection {
        variant: v.name.clone(),
        variant_index: vi,
        what: what.clone(),
        stamp: obs.image.clone(),
        psf: obs.psf.image.clone(),
        mcal: [m0.image, m1.image, m2.image, m3.image, m4.image],
        target_sigma: mc.target_sigma,
        step: v.measure.step(),
        row,
        stored,
    })
}

/// The measured shapes as text (one line per metacal type, the response, the truth, and
/// whether the stored row matches).
pub fn format_inspection(i: &Inspection) -> String {
    let mut o = String::new();
    let r = &i.row;
    let _ = writeln!(
        o,
        "variant `{}`, region {}, object {}, realisation {} ({}x{} stamp{})",
        i.variant,
        i.what.region,
        i.what.object,
        i.what.realisation,
        r.stamp,
        r.stamp,
        if r.ring_twin { ", ring twin" } else { "" }
    );
    let t = &r.truth;
    let _ = writeln!(
        o,
        "truth: mag {:.3}, hlr {:.3}\", flux {:.1} e-, intrinsic g ({:+.4}, {:+.4}), offset ({:+.3}, {:+.3}) px",
        t.mag, t.hlr, t.flux, t.g[0], t.g[1], t.offset[0], t.offset[1]
    );
    let _ = writeln!(o, "metacal target sigma {:.4}\"", i.target_sigma);
    let _ = writeln!(
        o,
        "type     g1         g2         T [\"²]    S/N      flags"
    );
    for ty in MetacalType::ALL {
        let m = r.get(ty);
        let _ = writeln!(
            o,
            "{:<8} {:+.6} {:+.6} {:9.5} {:8.2} {}",
            ty.name(),
            m.g[0],
            m.g[1],
            m.t,
            m.s2n,
            shearfarm::row::flags::describe(m.flags)
        );
    }
    let d =
        |a: MetacalType, b: MetacalType, c: usize| (r.get(a).g[c] - r.get(b).g[c]) / (2.0 * i.step);
    let _ = writeln!(
        o,
        "response R11 {:.4}, R22 {:.4} (step {})",
        d(MetacalType::P1, MetacalType::M1, 0),
        d(MetacalType::P2, MetacalType::M2, 1),
        i.step
    );
    match &i.stored {
        Some(s) if s == r => o.push_str("recomputed row matches the stored row bit for bit\n"),
        Some(_) => {
            o.push_str("recomputed row DIFFERS from the stored row (different code or campaign?)\n")
        }
        None => o.push_str("stored row not found (no row file for this job)\n"),
    }
    o
}

/// A perceptually uniform colour map (viridis, 9 anchors, linear between them).
fn viridis(t: f64) -> RGBColor {
    const A: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let p = t * (A.len() - 1) as f64;
    let i = (p.floor() as usize).min(A.len() - 2);
    let f = p - i as f64;
    let lerp = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * f).round() as u8;
    RGBColor(
        lerp(A[i].0, A[i + 1].0),
        lerp(A[i].1, A[i + 1].1),
        lerp(A[i].2, A[i + 1].2),
    )
}

/// The figure of an inspection: 2 × 4 panels (stamp, PSF, five metacal images, text).
pub struct InspectFigure<'a>(pub &'a Inspection);

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    img: &Image,
) -> DrawResult<DB> {
    let (nr, nc) = img.shape();
    let (lo, hi) = img
        .data()
        .iter()
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        (lo - 1.0, lo + 1.0)
    };
    let (w, _) = area.dim_in_pixel();
    let (left, bar) = area.split_horizontally(w.saturating_sub(85));
    let mut chart = ChartBuilder::on(&left)
        .caption(title, text(15))
        .margin(6)
        .x_label_area_size(22)
        .y_label_area_size(32)
        .build_cartesian_2d(0.0..nc as f64, 0.0..nr as f64)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style(text(11))
        .x_labels(5)
        .y_labels(5)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()?;
    // Row 0 at the bottom (FITS orientation).
    chart.draw_series((0..nr).flat_map(|r| {
        (0..nc).map(move |c| {
            let v = img.get(r, c);
            Rectangle::new(
                [(c as f64, r as f64), (c as f64 + 1.0, r as f64 + 1.0)],
                viridis((v - lo) / (hi - lo)).filled(),
            )
        })
    }))?;
    // Colour bar with its scale.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(28)
        .margin_bottom(28)
        .margin_right(4)
        .y_label_area_size(0)
        .right_y_label_area_size(56)
        .build_cartesian_2d(0.0..1.0, lo..hi)?
        .set_secondary_coord(0.0..1.0, lo..hi);
    cb.configure_secondary_axes()
        .label_style(text(11))
        .y_labels(5)
        .y_label_formatter(&|y| fmt_sig(*y))
        .draw()?;
    let nstep = 64;
    cb.draw_series((0..nstep).map(|k| {
        let a = lo + (hi - lo) * k as f64 / nstep as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / nstep as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            viridis(k as f64 / (nstep - 1) as f64).filled(),
        )
    }))?;
    Ok(())
}

impl Figure for InspectFigure<'_> {
    fn size(&self) -> (u32, u32) {
        // Cells of 440 × 380: the image area inside each is close to square.
        (1760, 795)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let i = self.0;
        let titled = root.titled(
            &format!(
                "{}: region {}, object {}, realisation {}",
                i.variant, i.what.region, i.what.object, i.what.realisation
            ),
            text(22),
        )?;
        let cells = titled.split_evenly((2, 4));
        panel(&cells[0], "image (electrons)", &i.stamp)?;
        let (psf, psf_title) = crop_centre(&i.psf, 17);
        panel(&cells[1], &psf_title, &psf)?;
        for (k, ty) in MetacalType::ALL.into_iter().enumerate() {
            let m = i.row.get(ty);
            let title = format!("{}  g=({:+.4}, {:+.4})", ty.name(), m.g[0], m.g[1]);
            panel(&cells[2 + k], &title, &i.mcal[k])?;
        }
        let area = &cells[7];
        let r = &i.row;
        let t = &r.truth;
        let mut lines = vec![
            format!(
                "stamp {0}×{0} px, mag {1:.2}, hlr {2:.3}\"",
                r.stamp, t.mag, t.hlr
            ),
            format!(
                "flux {:.0} e⁻, intrinsic g ({:+.4}, {:+.4})",
                t.flux, t.g[0], t.g[1]
            ),
            format!(
                "offset ({:+.3}, {:+.3}) px, target σ {:.4}\"",
                t.offset[0], t.offset[1], i.target_sigma
            ),
        ];
        for ty in MetacalType::ALL {
            let m = r.get(ty);
            lines.push(format!(
                "{}: T = {}, S/N = {}, flags {}",
                ty.name(),
                fmt_sig(m.t),
                fmt_sig(m.s2n),
                shearfarm::row::flags::describe(m.flags)
            ));
        }
        let d = |a: MetacalType, b: MetacalType, c: usize| {
            (r.get(a).g[c] - r.get(b).g[c]) / (2.0 * i.step)
        };
        lines.push(format!(
            "R11 {:.4}, R22 {:.4} (step {})",
            d(MetacalType::P1, MetacalType::M1, 0),
            d(MetacalType::P2, MetacalType::M2, 1),
            i.step
        ));
        lines.push(match &i.stored {
            Some(s) if s == r => "matches the stored row bit for bit".into(),
            Some(_) => "DIFFERS from the stored row".into(),
            None => "no stored row to compare".into(),
        });
        for (k, line) in lines.into_iter().enumerate() {
            area.draw(&Text::new(line, (12, 30 + 24 * k as i32), text(14)))?;
        }
        Ok(())
    }
}

/// The central `n × n` pixels of an image (the whole image when smaller), and a title.
fn crop_centre(img: &Image, n: usize) -> (Image, String) {
    let (nr, nc) = img.shape();
    if nr <= n || nc <= n {
        return (img.clone(), format!("PSF ({nr}×{nc} px)"));
    }
    let (r0, c0) = ((nr - n) / 2, (nc - n) / 2);
    let out = Image::from_fn(n, n, |r, c| img.get(r0 + r, c0 + c));
    (out, format!("PSF (central {n}×{n} of {nr}×{nc} px)"))
}

/// Writes the inspection figure as `<dest>/inspect-<variant>-r<region>-o<object>-k<real>.png`
/// (and `.svg` when asked); returns the files.
///
/// # Errors
/// [`ReportError::Draw`], [`ReportError::Write`].
pub fn write_inspection(i: &Inspection, dest: &Path, formats: Formats) -> Result<Vec<PathBuf>> {
    ensure();
    std::fs::create_dir_all(dest).map_err(|source| ReportError::Write {
        path: dest.to_owned(),
        source,
    })?;
    let stem = format!(
        "inspect-{}-r{}-o{}-k{}",
        i.variant.replace(['/', ' '], "_"),
        i.what.region,
        i.what.object,
        i.what.realisation
    );
    super::plots::save(&InspectFigure(i), dest, &stem, formats)
}
