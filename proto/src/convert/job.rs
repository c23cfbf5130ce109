//! Jobs: [`JobKey`], [`shearfarm::job::JobSpec`] ↔ [`pb::JobSpec`].
//!
//! The simulation and measurement parts of a variant travel as JSON strings (`sim_json`,
//! `measure_json`) because `SimSpec` and `MeasureConfig` are still growing; everything else is
//! typed.

use crate::ProtoError;
use crate::pb;
use shearfarm::job::{JobSpec, VariantSpec};

/// Identifies a job (defined in the science core's campaign model, re-exported here).
pub use shearfarm::job::JobKey;

impl From<JobKey> for pb::JobKey {
    fn from(k: JobKey) -> Self {
        pb::JobKey {
            region: k.region,
            realisation: k.realisation as u32,
        }
    }
}

impl TryFrom<pb::JobKey> for JobKey {
    type Error = ProtoError;
    fn try_from(k: pb::JobKey) -> Result<Self, ProtoError> {
        let realisation = u8::try_from(k.realisation).map_err(|_| ProtoError::OutOfRange {
            field: "key.realisation",
            value: k.realisation as u64,
        })?;
        Ok(JobKey {
            region: k.region,
            realisation,
        })
    }
}

/// Decodes an optional key field (`key` of most requests), `Missing` when absent.
pub fn key_from_opt(k: Option<pb::JobKey>) -> Result<JobKey, ProtoError> {
    k.ok_or(ProtoError::Missing { field: "key" })?.try_into()
}

impl From<&VariantSpec> for pb::VariantSpec {
    fn from(v: &VariantSpec) -> Self {
        pb::VariantSpec {
            name: v.name.clone(),
            // Serialising plain serde structs to JSON cannot fail (no maps with non-string keys).
            sim_json: serde_json::to_string(&v.sim).expect("SimSpec serialises"),
            measure_json: serde_json::to_string(&v.measure).expect("MeasureConfig serialises"),
        }
    }
}

impl TryFrom<pb::VariantSpec> for VariantSpec {
    type Error = ProtoError;
    fn try_from(v: pb::VariantSpec) -> Result<Self, ProtoError> {
        Ok(VariantSpec {
            name: v.name,
            sim: serde_json::from_str(&v.sim_json).map_err(|source| ProtoError::Json {
                field: "variants.sim_json",
                source,
            })?,
            measure: serde_json::from_str(&v.measure_json).map_err(|source| ProtoError::Json {
                field: "variants.measure_json",
                source,
            })?,
        })
    }
}

impl From<&JobSpec> for pb::JobSpec {
    fn from(s: &JobSpec) -> Self {
        pb::JobSpec {
            campaign_seed: s.campaign_seed,
            region: s.region,
            realisation: s.realisation as u32,
            n_objects: s.n_objects,
            variants: s.variants.iter().map(Into::into).collect(),
            meds_json: s.meds.as_ref().map_or_else(String::new, |m| {
                serde_json::to_string(m).expect("MedsJob serialises")
            }),
        }
    }
}

impl TryFrom<pb::JobSpec> for JobSpec {
    type Error = ProtoError;
    fn try_from(s: pb::JobSpec) -> Result<Self, ProtoError> {
        let realisation = u8::try_from(s.realisation)
            .ok()
            .filter(|r| *r < shearfarm::job::N_REALISATIONS)
            .ok_or(ProtoError::OutOfRange {
                field: "spec.realisation",
                value: s.realisation as u64,
            })?;
        Ok(JobSpec {
            campaign_seed: s.campaign_seed,
            region: s.region,
            realisation,
            n_objects: s.n_objects,
            variants: s
                .variants
                .into_iter()
                .map(TryInto::try_into)
                .collect::<Result<_, _>>()?,
            meds: match s.meds_json.as_str() {
                "" => None,
                j => Some(serde_json::from_str(j).map_err(|source| ProtoError::Json {
                    field: "spec.meds_json",
                    source,
                })?),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::sample_spec;

    #[test]
    fn spec_round_trip() {
        let spec = sample_spec(42, 2, 30);
        let wire = pb::JobSpec::from(&spec);
        assert_eq!(wire.variants[0].name, spec.variants[0].name);
        let back = JobSpec::try_from(wire).unwrap();
        assert_eq!(back, spec);
    }

    #[test]
    fn bad_json_and_realisation_name_the_field() {
        let mut wire = pb::JobSpec::from(&sample_spec(1, 0, 1));
        wire.variants[0].sim_json = "{\"shear\": \"x\"}".into();
        let e = JobSpec::try_from(wire.clone()).unwrap_err();
        assert!(e.to_string().contains("variants.sim_json"), "{e}");
        wire.variants[0].sim_json =
            serde_json::to_string(&sample_spec(1, 0, 1).variants[0].sim).unwrap();
        wire.realisation = 4;
        let e = JobSpec::try_from(wire).unwrap_err();
        assert!(e.to_string().contains("spec.realisation"), "{e}");
    }

    #[test]
    fn key_round_trip_and_missing() {
        let k = JobKey {
            region: 99,
            realisation: 3,
        };
        assert_eq!(JobKey::try_from(pb::JobKey::from(k)).unwrap(), k);
        assert!(matches!(
            key_from_opt(None),
            Err(ProtoError::Missing { field: "key" })
        ));
        assert!(
            JobKey::try_from(pb::JobKey {
                region: 1,
                realisation: 256
            })
            .is_err()
        );
    }
}
