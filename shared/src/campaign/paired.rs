//! The reference variant of a campaign's paired differences (`paired_reference`).
//!
//! Every variant of a campaign measures the same objects under the same noise (all draws are
//! keyed by seed, region, object and purpose, never by variant), so the final summary gives,
//! for every variant other than the reference, Δm1, Δm2, Δc1, Δc2 against the reference with
//! errors from one joint bootstrap (`shearfarm::stats::paired`). The reference is the variant
//! named by the top-level `paired_reference`, else the first variant.

use super::CampaignError;
use super::invalid;
use crate::job::VariantSpec;

/// Index of the reference variant: the one named `name`, else the first; `None` with fewer
/// than two variants (nothing to pair).
///
/// # Errors
/// [`CampaignError::Invalid`] on `paired_reference` when it names no variant.
pub fn reference_index(
    name: Option<&str>,
    variants: &[VariantSpec],
) -> Result<Option<usize>, CampaignError> {
    let index = match name {
        None => 0,
        Some(n) => variants.iter().position(|v| v.name == n).ok_or_else(|| {
            invalid(
                "paired_reference",
                format!(
                    "`{n}` is not a variant of this campaign (variants: {})",
                    variants
                        .iter()
                        .map(|v| format!("`{}`", v.name))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?,
    };
    Ok((variants.len() >= 2).then_some(index))
}

/// Why variant `variant` cannot be paired with `reference` (None: it can). Only variants with
/// the same applied shear can be paired: a different shear is a different experiment, not a
/// setting's effect. (All variants share the campaign's realisations; with fewer than four no
/// m exists and the pair gets no estimate.)
pub fn unpairable(reference: &VariantSpec, variant: &VariantSpec) -> Option<String> {
    (reference.sim.shear.to_bits() != variant.sim.shear.to_bits()).then(|| {
        format!(
            "not paired with `{}`: applied shear {} differs from the reference's {}",
            reference.name, variant.sim.shear, reference.sim.shear
        )
    })
}

#[cfg(test)]
mod tests {
    use super::CampaignError;
    use super::*;
    use crate::campaign::Campaign;

    const TWO: &str = "name = \"t\"\npreset = \"basic-0.02\"\n[regions]\ncount = 2\n[[variants]]\nname = \"a\"\n[[variants]]\nname = \"b\"\n[variants.measure]\nwarm_start = true\n";

    #[test]
    fn reference_defaults_to_the_first_variant_and_must_name_one() {
        let c = Campaign::from_toml(TWO).unwrap();
        assert_eq!(c.resolve().unwrap().paired_reference, Some(0));
        let c = Campaign::from_toml(&format!("paired_reference = \"b\"\n{TWO}")).unwrap();
        assert_eq!(c.resolve().unwrap().paired_reference, Some(1));
        let c = Campaign::from_toml(&format!("paired_reference = \"zz\"\n{TWO}")).unwrap();
        match c.resolve().unwrap_err() {
            CampaignError::Invalid { field, reason } => {
                assert_eq!(field, "paired_reference");
                assert!(reason.contains("`a`, `b`"), "{reason}");
            }
            e => panic!("{e}"),
        }
        // One variant: nothing to pair, but the name is still checked.
        let one = "name = \"t\"\npreset = \"basic-0.02\"\n[regions]\ncount = 2\n";
        assert_eq!(
            Campaign::from_toml(one)
                .unwrap()
                .resolve()
                .unwrap()
                .paired_reference,
            None
        );
        let c = Campaign::from_toml(&format!("paired_reference = \"basic-0.02\"\n{one}")).unwrap();
        assert_eq!(c.resolve().unwrap().paired_reference, None);
        let c = Campaign::from_toml(&format!("paired_reference = \"x\"\n{one}")).unwrap();
        assert!(c.resolve().is_err());
    }

    #[test]
    fn different_shears_cannot_be_paired() {
        let text = "name = \"t\"\n[regions]\ncount = 2\n[[variants]]\nname = \"a\"\npreset = \"basic-0.02\"\n[[variants]]\nname = \"b\"\npreset = \"basic-0.05\"\n[[variants]]\nname = \"c\"\npreset = \"doublesky-0.02\"\n";
        let r = Campaign::from_toml(text).unwrap().resolve().unwrap();
        let v = &r.variants;
        let note = unpairable(&v[0], &v[1]).unwrap();
        assert!(note.contains("0.05") && note.contains("`a`"), "{note}");
        assert_eq!(unpairable(&v[0], &v[2]), None);
    }
}

/// The committed campaign files (`campaigns/*.toml`) parse and validate. A file may use a
/// field this build does not have yet if it says so with a `# pending-field: PREFIX` line:
/// it must then fail on that field only (the error names it), and validate once the
/// non-comment lines starting with PREFIX are removed.
#[cfg(test)]
mod committed_files {
    use crate::campaign::{Campaign, ResolvedCampaign};

    fn check_experiment(file: &str, c: &Campaign, rc: &ResolvedCampaign) {
        let r = rc
            .paired_reference
            .unwrap_or_else(|| panic!("{file}: fewer than 2 variants"));
        // A paired experiment changes what its tables say and nothing else: every simulation
        // field that differs from the reference's is named in the variant's (or the
        // reference's) `[variants.sim]` table, unless the variant names another preset.
        let named = |i: usize| -> Vec<String> {
            c.variants
                .get(i)
                .and_then(|v| v.sim.as_ref())
                .map(|t| t.0.keys().cloned().collect())
                .unwrap_or_default()
        };
        let table = |s: &crate::sim::SimSpec| toml::Table::try_from(s).unwrap();
        let reference = table(&rc.variants[r].sim);
        for (i, v) in rc.variants.iter().enumerate() {
            if c.variants.get(i).map(|e| &e.preset) != c.variants.get(r).map(|e| &e.preset) {
                continue;
            }
            let this = table(&v.sim);
            let allowed: Vec<String> = named(i).into_iter().chain(named(r)).collect();
            for k in this.keys().chain(reference.keys()) {
                assert!(
                    this.get(k) == reference.get(k) || allowed.contains(k),
                    "{file}: `{}` differs from the reference in sim.{k}, which no table names",
                    v.name
                );
            }
        }
        let shear = rc.variants[r].sim.shear;
        assert!(
            rc.variants.iter().all(|v| v.sim.shear == shear),
            "{file}: shears differ"
        );
        let objects = rc.regions.len() as u64 * rc.campaign.objects_per_region as u64;
        assert!(
            objects >= 100_000,
            "{file}: {objects} objects per variant < 1e5"
        );
        if file == "exp-stamp-rule.toml" {
            let base = crate::sim::preset("basic-0.02").unwrap();
            let mut fractions = Vec::new();
            for v in &rc.variants {
                let mut s = v.sim.clone();
                fractions.push(s.stamp_flux_fraction);
                s.stamp_flux_fraction = base.stamp_flux_fraction;
                assert_eq!(
                    s, base,
                    "{file}: `{}` differs from basic-0.02 beyond the stamp rule",
                    v.name
                );
            }
            assert_eq!(fractions, [0.9999, 0.999, 0.995]);
        }
    }

    /// The paper's eight measurements: one simulation (so one render serves all eight), and
    /// inputs that differ as the variant names say.
    fn check_table5(rc: &ResolvedCampaign) {
        use crate::render::Band;
        let v = &rc.variants;
        assert_eq!(v.len(), 8);
        assert!(v.iter().all(|x| x.sim == v[0].sim && x.sim.hlis.is_some()));
        for x in v {
            let i = &x.measure.input;
            assert_eq!(i.coadd.is_some(), x.name.contains("coadd"), "{}", x.name);
            assert_eq!(
                i.bands.len() == 3,
                x.name.starts_with("multi-band"),
                "{}",
                x.name
            );
            for b in [Band::J129, Band::H158, Band::F184] {
                if x.name.starts_with("single-band") {
                    assert_eq!(
                        i.bands == [b],
                        x.name.contains(&format!("{b:?}")),
                        "{}",
                        x.name
                    );
                }
            }
            assert_eq!(i.min_good_fraction, 0.8);
        }
        assert_eq!(
            v[rc.paired_reference.unwrap()].name,
            "multi-band multi-epoch"
        );
    }

    #[test]
    fn committed_campaign_files_parse_and_validate() {
        let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../campaigns"));
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        files.sort();
        assert!(files.len() >= 8, "{files:?}");
        for path in files {
            let file = path.file_name().unwrap().to_string_lossy().to_string();
            let text = std::fs::read_to_string(&path).unwrap();
            let pending: Vec<&str> = text
                .lines()
                .filter_map(|l| l.strip_prefix("# pending-field:"))
                .map(str::trim)
                .collect();
            let rc = match Campaign::from_toml(&text).and_then(|c| c.resolve()) {
                Ok(rc) => rc,
                Err(e) => {
                    let msg = e.to_string();
                    assert!(!pending.is_empty(), "{file}: {msg}");
                    let named = pending.iter().any(|p| {
                        p.split(|c: char| !(c.is_alphanumeric() || c == '_'))
                            .any(|w| !w.is_empty() && msg.contains(w))
                    });
                    assert!(
                        named,
                        "{file} fails on something else than {pending:?}: {msg}"
                    );
                    let stripped: String = text
                        .lines()
                        .filter(|l| {
                            l.starts_with('#') || !pending.iter().any(|p| l.trim().starts_with(p))
                        })
                        .map(|l| format!("{l}\n"))
                        .collect();
                    Campaign::from_toml(&stripped)
                        .and_then(|c| c.resolve())
                        .unwrap_or_else(|e| panic!("{file} without {pending:?}: {e}"))
                }
            };
            if file.starts_with("exp-") {
                check_experiment(&file, &rc.campaign, &rc);
            }
            if file == "hlis-table5.toml" {
                check_table5(&rc);
            }
        }
    }
}
