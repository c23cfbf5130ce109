//! The campaign's `[source]` table: measure existing MEDS files instead of simulating.
//!
//! ```toml
//! [source]
//! kind = "meds"
//! # Base directory (on a filesystem the workers share); the shear sets are subdirectories.
//! root = "/data/roman_H158"
//! # One directory per shear realisation 0..3: (+g,0), (-g,0), (0,+g), (0,-g) (paper naming).
//! sets = ["g1002", "g1n002", "g2002", "g2n002"]
//! # Files per region: a pattern with `{region}` (the region id, digits) and, with several
//! # bands, `{band}`; `*` and `?` match as in a shell glob. Matched in the first set's
//! # directory; the same names must exist in every set.
//! pattern = "fiducial_{band}_{region}.fits*"
//! # ... or an explicit list of names (with `{band}`); the region id is the last run of
//! # digits of the name (outside `{band}`).
//! # files = ["fiducial_{band}_2285117.fits.gz"]
//! bands = ["H158"]
//! # Applied shear magnitude of the sets (the estimator's Δg = 2 × shear).
//! shear = 0.02
//! # PSF: "from-file" (the `psf` HDU) or "roman" (built-in model by the `sca` column).
//! psf = "from-file"
//! # Measure cutout 0 (the coadd) instead of the single-epoch cutouts.
//! use_coadd = false
//! # Id space 0..n_objects of every job (default: 1 + the largest `id` of all files, which
//! # the coordinator then reads at start).
//! # n_objects = 1900
//! ```
//!
//! The variants' simulation specs are ignored except for `shear`, which is set to
//! `source.shear`; a variant may then omit `preset`/`sim`. See [`crate::job_meds`] for
//! how object ids become rows.

use super::CampaignError;
use super::invalid;
use crate::job::JobKey;
use crate::job_meds::{MedsJob, MedsPsf};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What a campaign measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceKind {
    /// Existing MEDS files.
    Meds,
}

/// The `[source]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSettings {
    /// `"meds"`.
    pub kind: SourceKind,
    /// Base directory of the shear-set directories.
    #[serde(default)]
    pub root: PathBuf,
    /// Shear-set directories, one per realisation 0..3.
    #[serde(default = "default_sets")]
    pub sets: Vec<String>,
    /// File-name pattern with `{region}` (and `{band}`), `*`/`?` wildcards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pattern: Option<String>,
    /// Explicit file names (with `{band}`), relative to each set directory.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub files: Option<Vec<String>>,
    /// Bands, one file per region per band.
    #[serde(default = "default_bands")]
    pub bands: Vec<String>,
    /// Applied shear magnitude.
    pub shear: f64,
    /// PSF source.
    #[serde(default)]
    pub psf: MedsPsf,
    /// Measure the coadd cutout instead of the single-epoch cutouts.
    #[serde(default)]
    pub use_coadd: bool,
    /// Id space of every job (default: 1 + the largest id found in the files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_objects: Option<u32>,
}

fn default_sets() -> Vec<String> {
    ["g1002", "g1n002", "g2002", "g2n002"]
        .map(String::from)
        .to_vec()
}

fn default_bands() -> Vec<String> {
    vec!["H158".into()]
}

/// The resolved MEDS files of a campaign.
#[derive(Clone, Debug, PartialEq)]
pub struct MedsLayout {
    /// Region → set (realisation) → band → file.
    pub files: BTreeMap<u64, Vec<Vec<PathBuf>>>,
    /// Id space of every job.
    pub n_objects: u32,
    /// PSF source.
    pub psf: MedsPsf,
    /// Coadd or single-epoch cutouts.
    pub use_coadd: bool,
}

impl MedsLayout {
    /// Region ids, ascending.
    pub fn regions(&self) -> Vec<u64> {
        self.files.keys().copied().collect()
    }

    /// The MEDS part of a job (None for a key outside the layout).
    pub fn job(&self, key: JobKey) -> Option<MedsJob> {
        let sets = self.files.get(&key.region)?;
        Some(MedsJob {
            files: sets.get(key.realisation as usize)?.clone(),
            psf: self.psf,
            use_coadd: self.use_coadd,
        })
    }
}

/// Shell-style match of `name` against `pat` (`*`, `?`); `{region}` matches one or more
/// digits, whose value is returned (0 if the pattern has no `{region}`).
fn match_pattern(pat: &str, name: &str) -> Option<Option<u64>> {
    fn go(p: &[char], n: &[char], region: &mut Option<u64>) -> bool {
        const TOKEN: [char; 8] = ['{', 'r', 'e', 'g', 'i', 'o', 'n', '}'];
        if p.is_empty() {
            return n.is_empty();
        }
        if p.starts_with(&TOKEN) {
            let digits = n.iter().take_while(|c| c.is_ascii_digit()).count();
            // Longest digit run first, then shorter ones (a digit may follow in the pattern).
            for k in (1..=digits).rev() {
                let s: String = n[..k].iter().collect();
                let saved = *region;
                *region = s.parse().ok();
                if region.is_some() && go(&p[TOKEN.len()..], &n[k..], region) {
                    return true;
                }
                *region = saved;
            }
            return false;
        }
        match p[0] {
            '*' => (0..=n.len()).any(|k| go(&p[1..], &n[k..], region)),
            '?' => !n.is_empty() && go(&p[1..], &n[1..], region),
            c => !n.is_empty() && n[0] == c && go(&p[1..], &n[1..], region),
        }
    }
    let p: Vec<char> = pat.chars().collect();
    let n: Vec<char> = name.chars().collect();
    let mut region = None;
    go(&p, &n, &mut region).then_some(region)
}

/// The last run of ASCII digits of `s`.
fn last_digits(s: &str) -> Option<u64> {
    let b = s.as_bytes();
    let end = b.iter().rposition(u8::is_ascii_digit)? + 1;
    let start = b[..end]
        .iter()
        .rposition(|c| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    s[start..end].parse().ok()
}

impl SourceSettings {
    /// Validates the table and finds the files; errors name the field (`source.sets[2]`...)
    /// and, for a missing or unreadable file, its path.
    pub fn resolve(&self, realisations: u8) -> Result<MedsLayout, CampaignError> {
        if self.sets.len() != 4 {
            return Err(invalid(
                "source.sets",
                format!(
                    "needs 4 directories (realisations 0..3), got {}",
                    self.sets.len()
                ),
            ));
        }
        for (i, s) in self.sets.iter().enumerate() {
            if s.trim().is_empty() || self.sets[..i].contains(s) {
                return Err(invalid(
                    format!("source.sets[{i}]"),
                    format!("empty or repeated directory `{s}`"),
                ));
            }
        }
        if !(self.shear.is_finite() && self.shear > 0.0 && self.shear < 1.0) {
            return Err(invalid(
                "source.shear",
                format!("{} must be in (0, 1)", self.shear),
            ));
        }
        if self.bands.is_empty() {
            return Err(invalid("source.bands", "must not be empty"));
        }
        for (i, b) in self.bands.iter().enumerate() {
            if b.trim().is_empty() || self.bands[..i].contains(b) {
                return Err(invalid(
                    format!("source.bands[{i}]"),
                    format!("empty or repeated band `{b}`"),
                ));
            }
        }
        let needs_band = self.bands.len() > 1;
        // region → band → file name
        let mut names: BTreeMap<u64, Vec<String>> = BTreeMap::new();
        match (&self.pattern, &self.files) {
            (Some(_), Some(_)) | (None, None) => {
                return Err(invalid(
                    "source.pattern",
                    "give exactly one of `pattern` and `files`",
                ));
            }
            (Some(pat), None) => {
                if !pat.contains("{region}") {
                    return Err(invalid("source.pattern", "must contain `{region}`"));
                }
                if needs_band && !pat.contains("{band}") {
                    return Err(invalid(
                        "source.pattern",
                        "must contain `{band}` with several bands",
                    ));
                }
                let dir = self.root.join(&self.sets[0]);
                let entries = std::fs::read_dir(&dir)
                    .map_err(|e| invalid("source.sets[0]", format!("{}: {e}", dir.display())))?;
                let listed: Vec<String> = entries
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect();
                for (bi, band) in self.bands.iter().enumerate() {
                    let p = pat.replace("{band}", band);
                    for n in &listed {
                        if let Some(Some(region)) = match_pattern(&p, n) {
                            let slot = names
                                .entry(region)
                                .or_insert_with(|| vec![String::new(); self.bands.len()]);
                            if !slot[bi].is_empty() {
                                return Err(invalid(
                                    "source.pattern",
                                    format!(
                                        "region {region} band {band}: two files match ({} and {n})",
                                        slot[bi]
                                    ),
                                ));
                            }
                            slot[bi] = n.clone();
                        }
                    }
                }
                if names.is_empty() {
                    return Err(invalid(
                        "source.pattern",
                        format!("no file in {} matches `{pat}`", dir.display()),
                    ));
                }
                for (region, b) in &names {
                    if let Some(bi) = b.iter().position(String::is_empty) {
                        return Err(invalid(
                            "source.pattern",
                            format!("region {region}: no file for band {}", self.bands[bi]),
                        ));
                    }
                }
            }
            (None, Some(list)) => {
                if list.is_empty() {
                    return Err(invalid("source.files", "must not be empty"));
                }
                for (i, n) in list.iter().enumerate() {
                    let field = format!("source.files[{i}]");
                    if needs_band && !n.contains("{band}") {
                        return Err(invalid(field, "must contain `{band}` with several bands"));
                    }
                    let region = last_digits(&n.replace("{band}", "")).ok_or_else(|| {
                        invalid(field.clone(), format!("no region id (digits) in `{n}`"))
                    })?;
                    let per_band = self.bands.iter().map(|b| n.replace("{band}", b)).collect();
                    if names.insert(region, per_band).is_some() {
                        return Err(invalid(field, format!("region {region} listed twice")));
                    }
                }
            }
        }
        let mut files = BTreeMap::new();
        let mut max_id: Option<u64> = None;
        let mut max_rows = 0usize;
        for (&region, per_band) in &names {
            let mut sets = Vec::new();
            for (si, set) in self.sets.iter().enumerate() {
                let mut bands = Vec::new();
                for n in per_band {
                    let p = self.root.join(set).join(n);
                    if !p.is_file() {
                        return Err(invalid(
                            format!("source.sets[{si}]"),
                            format!("region {region}: {} does not exist", p.display()),
                        ));
                    }
                    if self.n_objects.is_none() && si < realisations as usize {
                        let ids = crate::job_meds::read_ids(&p)
                            .map_err(|e| invalid(format!("source.sets[{si}]"), e.to_string()))?;
                        crate::job_meds::MedsJob::index_of_id(&p, &ids)
                            .map_err(|e| invalid(format!("source.sets[{si}]"), e.to_string()))?;
                        max_rows = max_rows.max(ids.len());
                        if let Some(&m) = ids.iter().max() {
                            max_id = Some(max_id.map_or(m as u64, |x| x.max(m as u64)));
                        }
                    }
                    bands.push(p);
                }
                sets.push(bands);
            }
            files.insert(region, sets);
        }
        let n_objects = match self.n_objects {
            Some(0) => return Err(invalid("source.n_objects", "must be at least 1")),
            Some(n) => n,
            None => match max_id {
                None => return Err(invalid("source", "the MEDS files hold no objects")),
                Some(m) if m >= u32::MAX as u64 => {
                    return Err(invalid("source", format!("largest id {m} ≥ 2^32 − 1")));
                }
                Some(m) if m > 16 * max_rows as u64 + 1024 => {
                    return Err(invalid(
                        "source.n_objects",
                        format!(
                            "ids up to {m} but at most {max_rows} objects per file: every job \
                             would enumerate {} ids; renumber the ids or set n_objects",
                            m + 1
                        ),
                    ));
                }
                Some(m) => m as u32 + 1,
            },
        };
        Ok(MedsLayout {
            files,
            n_objects,
            psf: self.psf,
            use_coadd: self.use_coadd,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(files: &[&str]) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        for set in default_sets() {
            std::fs::create_dir_all(d.path().join(&set)).unwrap();
            for f in files {
                std::fs::write(d.path().join(&set).join(f), b"").unwrap();
            }
        }
        d
    }

    fn campaign(root: &std::path::Path, source_extra: &str) -> crate::campaign::Campaign {
        crate::campaign::Campaign::from_toml(&format!(
            "name = \"m\"\n[[variants]]\nname = \"v\"\n[source]\nkind = \"meds\"\n\
             root = {:?}\nshear = 0.02\nn_objects = 5\n{source_extra}",
            root.display().to_string()
        ))
        .unwrap()
    }

    fn field(c: &crate::campaign::Campaign) -> String {
        match c.resolve().unwrap_err() {
            CampaignError::Invalid { field, .. } => field,
            e => panic!("{e}"),
        }
    }

    #[test]
    fn resolves_regions_jobs_and_the_shear() {
        let d = setup(&["f_H158_7.fits", "f_H158_30.fits.gz", "other.txt"]);
        let r = campaign(d.path(), "pattern = \"f_{band}_{region}.fits*\"\n")
            .resolve()
            .unwrap();
        assert_eq!(r.regions, vec![7, 30]);
        assert_eq!(r.campaign.objects_per_region, 5);
        assert_eq!(r.variants[0].sim.shear, 0.02);
        let spec = r.job_spec(JobKey {
            region: 30,
            realisation: 2,
        });
        assert_eq!(spec.n_objects, 5);
        let m = spec.meds.unwrap();
        assert_eq!(m.files, vec![d.path().join("g2002/f_H158_30.fits.gz")]);
        assert_eq!(m.psf, MedsPsf::FromFile);
        // An explicit list, region from the digits.
        let r = campaign(
            d.path(),
            "files = [\"f_{band}_7.fits\"]\npsf = \"roman\"\nuse_coadd = true\n",
        )
        .resolve()
        .unwrap();
        assert_eq!(r.regions, vec![7]);
        let m = r
            .job_spec(JobKey {
                region: 7,
                realisation: 0,
            })
            .meds
            .unwrap();
        assert_eq!((m.psf, m.use_coadd), (MedsPsf::Roman, true));
    }

    #[test]
    fn errors_name_the_field() {
        let d = setup(&["f_1.fits", "f_2.fits"]);
        let p = "pattern = \"f_{region}.fits\"\n";
        assert_eq!(field(&campaign(d.path(), "")), "source.pattern");
        assert_eq!(
            field(&campaign(d.path(), "pattern = \"f_1.fits\"\n")),
            "source.pattern"
        );
        assert_eq!(
            field(&campaign(d.path(), &format!("{p}sets = [\"a\", \"b\"]\n"))),
            "source.sets"
        );
        assert_eq!(
            field(&campaign(
                d.path(),
                &format!("{p}sets = [\"g1002\", \"g1002\", \"c\", \"d\"]\n")
            )),
            "source.sets[1]"
        );
        assert_eq!(
            field(&campaign(
                d.path(),
                "files = [\"f_1.fits\", \"x/f_1.fits\"]\n"
            )),
            "source.files[1]"
        );
        assert_eq!(
            field(&campaign(d.path(), "files = [\"nodigits.fits\"]\n")),
            "source.files[0]"
        );
        let mut c = campaign(d.path(), p);
        c.source.as_mut().unwrap().shear = 0.0;
        assert_eq!(field(&c), "source.shear");
        let mut c = campaign(d.path(), p);
        c.source.as_mut().unwrap().n_objects = Some(0);
        assert_eq!(field(&c), "source.n_objects");
        let mut c = campaign(d.path(), p);
        c.source.as_mut().unwrap().bands = vec!["H158".into(), "J129".into()];
        assert_eq!(field(&c), "source.pattern");
        // A file missing in one set names that set and the path.
        std::fs::remove_file(d.path().join("g2n002/f_2.fits")).unwrap();
        let c = campaign(d.path(), p);
        let e = c.resolve().unwrap_err().to_string();
        assert_eq!(field(&c), "source.sets[3]");
        assert!(e.contains("g2n002") && e.contains("f_2.fits"), "{e}");
        // Ids are read from the files when n_objects is not given: an empty file is an error
        // naming it.
        let mut c = campaign(d.path(), "pattern = \"f_1.fits\"\n");
        c.source.as_mut().unwrap().pattern = Some("f_{region}.fits".into());
        c.source.as_mut().unwrap().n_objects = None;
        let e = c.resolve().unwrap_err().to_string();
        assert!(e.contains("f_1.fits"), "{e}");
        assert!(
            crate::campaign::Campaign::from_toml(
                "name = \"m\"\n[source]\nkind = \"meds\"\nshear = 0.02\nbogus = 1\n"
            )
            .unwrap_err()
            .to_string()
            .contains("bogus")
        );
    }

    #[test]
    fn patterns() {
        assert_eq!(
            match_pattern("f_{region}.fits*", "f_2285117.fits.gz"),
            Some(Some(2285117))
        );
        assert_eq!(match_pattern("f_{region}.fits", "f_.fits"), None);
        assert_eq!(match_pattern("f_{region}.fits", "f_12a.fits"), None);
        assert_eq!(
            match_pattern("f_H158_{region}.fits", "f_H158_7.fits"),
            Some(Some(7))
        );
        assert_eq!(
            match_pattern("?_{region}9.fits", "a_1239.fits"),
            Some(Some(123))
        );
        assert_eq!(match_pattern("*.fits", "x.fits"), Some(None));
        assert_eq!(last_digits("fiducial__2285117.fits.gz"), Some(2285117));
        assert_eq!(last_digits("a12b34c"), Some(34));
        assert_eq!(last_digits("abc"), None);
    }
}
