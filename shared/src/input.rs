//! What a variant measures of an object (`[variants.measure.input]`): which bands, which
//! epochs, and whether each band's epochs are coadded first. The paper's eight measurements
//! (its Table 5) are eight inputs of one render: single-band multi-epoch in J129, H158 and
//! F184, single-band coadd in each, multi-band multi-epoch, and multi-band coadd (a joint fit
//! over the three bands' coadds: one shape, one flux per band). `campaigns/hlis-table5.toml`
//! runs them as variants; the worker renders each object once for all of them
//! ([`crate::job::measure_object_all`]).
//!
//! The default input (every band the object has, every epoch, no coadd) passes the
//! observations through untouched, so existing campaigns measure the same rows.

use crate::coadd::{CoaddError, CoaddSpec, coadd, coadd_bands, good_fraction};
use crate::observation::MultiBandObsList;
use crate::render::Band;
use crate::row::flags;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// The input of a measurement (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputSpec {
    /// Bands measured together, e.g. `["H158"]`; empty (default) = every band the object
    /// has. A listed band the object lacks flags it `MISSING_BAND` (the paper's flag 3).
    /// Needs observations whose bands are known (the `roman-hlis` simulation).
    pub bands: Vec<Band>,
    /// Leave out epochs with fewer good pixels (weight > 0, no mask bit) than this fraction
    /// (0 = keep every epoch, the default; the paper's pipeline used 0.8). A band with no
    /// epoch left flags the object `NO_USABLE_EPOCH` (the paper's flag 5).
    pub min_good_fraction: f64,
    /// Coadd each band's epochs (psc, [`crate::coadd`]) and measure the coadds; absent =
    /// measure the epochs jointly. In TOML: `coadd = {}` for the defaults (0.8× pixels).
    pub coadd: Option<CoaddSpec>,
    /// With `coadd`: coadd every measured band into one flux-weighted image and PSF
    /// ([`crate::coadd::coadd_bands`]; psc's multi-band coadd), each band's flux estimated as
    /// the weighted mean of its epochs' image sums. Default false: one coadd per band, fitted
    /// jointly with a flux per band (the paper's multi-band coadd measurement).
    pub flux_weighted_bands: bool,
}

impl InputSpec {
    /// Whether this input passes observations through unchanged.
    pub fn is_passthrough(&self) -> bool {
        self.bands.is_empty()
            && self.min_good_fraction <= 0.0
            && self.coadd.is_none()
            && !self.flux_weighted_bands
    }

    /// Checks the fields; errors name them as `measure.input.<field>`.
    ///
    /// # Errors
    /// [`crate::Error::Config`] for the first invalid field.
    pub fn validate(&self) -> crate::Result<()> {
        for (i, b) in self.bands.iter().enumerate() {
            if self.bands[..i].contains(b) {
                return Err(crate::Error::Config {
                    field: "measure.input.bands".into(),
                    message: format!("{b:?} is listed twice"),
                });
            }
        }
        if !(0.0..=1.0).contains(&self.min_good_fraction) {
            return Err(crate::Error::Config {
                field: "measure.input.min_good_fraction".into(),
                message: format!("must be in [0, 1], got {}", self.min_good_fraction),
            });
        }
        if let Some(c) = &self.coadd {
            c.validate("measure.input.coadd")?;
        } else if self.flux_weighted_bands {
            return Err(crate::Error::Config {
                field: "measure.input.flux_weighted_bands".into(),
                message: "needs `coadd` (e.g. `coadd = {}`)".into(),
            });
        }
        Ok(())
    }

    /// The observations this input measures of an object whose band entries are `bands`
    /// (`None` when unknown, e.g. a single-band simple sim).
    ///
    /// # Errors
    /// The row flags of an object this input cannot measure: `MISSING_BAND`,
    /// `NO_USABLE_EPOCH`, or `BAD_INPUT` (bands asked for but unknown; a coadd PSF that sums
    /// to zero).
    pub fn select<'a>(
        &self,
        obs: &'a MultiBandObsList,
        bands: Option<&[Band]>,
    ) -> Result<Cow<'a, MultiBandObsList>, u32> {
        if self.is_passthrough() {
            return Ok(Cow::Borrowed(obs));
        }
        let picked: Vec<usize> = if self.bands.is_empty() {
            (0..obs.nband()).collect()
        } else {
            let known = bands.ok_or(flags::BAD_INPUT)?;
            self.bands
                .iter()
                .map(|b| known.iter().position(|k| k == b).ok_or(flags::MISSING_BAND))
                .collect::<Result<_, _>>()?
        };
        let mut lists = Vec::with_capacity(picked.len());
        for i in picked {
            let epochs: Vec<_> = obs.bands[i]
                .iter()
                .filter(|o| good_fraction(o) >= self.min_good_fraction)
                .cloned()
                .collect();
            if epochs.is_empty() {
                return Err(flags::NO_USABLE_EPOCH);
            }
            lists.push(epochs);
        }
        let flag = |e: CoaddError| match e {
            CoaddError::NoUsableEpoch => flags::NO_USABLE_EPOCH,
            CoaddError::BadPsf(_) => flags::BAD_INPUT,
        };
        let mut out = MultiBandObsList::default();
        match &self.coadd {
            None => out.bands = lists,
            Some(spec) if self.flux_weighted_bands => {
                let fluxes: Vec<f64> = lists.iter().map(|l| band_flux(l)).collect();
                out.bands
                    .push(vec![coadd_bands(&lists, &fluxes, spec).map_err(flag)?.obs]);
            }
            Some(spec) => {
                for l in &lists {
                    out.bands.push(vec![coadd(l, spec).map_err(flag)?.obs]);
                }
            }
        }
        Ok(Cow::Owned(out))
    }
}

/// A band's flux estimate for the flux-weighted coadd: its epochs' image sums, averaged with
/// their maximum weights.
fn band_flux(list: &[crate::observation::Observation]) -> f64 {
    let (mut s, mut w) = (0.0, 0.0);
    for o in list {
        let wi = o.weight.data().iter().cloned().fold(0.0, f64::max);
        s += wi * o.image.sum();
        w += wi;
    }
    if w > 0.0 { s / w } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;
    use crate::jacobian::Jacobian;
    use crate::observation::{Observation, PsfObs};

    fn obs(n: usize, value: f64) -> Observation {
        let c = (n as f64 - 1.0) / 2.0;
        let mut p = Image::zeros(9, 9);
        p.set(4, 4, 1.0);
        Observation::simple(
            Image::filled(n, n, value),
            1.0,
            Jacobian::from_scale(c, c, 0.11),
            PsfObs::new(p, 1.0, Jacobian::from_scale(4.0, 4.0, 0.11)),
        )
    }

    fn three_bands() -> (MultiBandObsList, Vec<Band>) {
        let mb = MultiBandObsList {
            bands: vec![
                vec![obs(16, 1.0)],
                vec![obs(16, 2.0), obs(16, 2.5)],
                vec![obs(16, 3.0)],
            ],
        };
        (mb, vec![Band::J129, Band::H158, Band::F184])
    }

    #[test]
    fn the_default_input_passes_the_observations_through() {
        let (mb, b) = three_bands();
        let s = InputSpec::default().select(&mb, Some(&b)).unwrap();
        assert!(matches!(s, Cow::Borrowed(_)));
    }

    #[test]
    fn a_band_list_picks_those_bands_in_its_order_and_a_missing_band_is_flagged() {
        let (mb, b) = three_bands();
        let spec = InputSpec {
            bands: vec![Band::F184, Band::H158],
            ..InputSpec::default()
        };
        let s = spec.select(&mb, Some(&b)).unwrap();
        assert_eq!(s.nband(), 2);
        assert_eq!(s.bands[0][0].image.get(0, 0), 3.0);
        assert_eq!(s.bands[1].len(), 2);
        assert_eq!(
            spec.select(&mb, Some(&b[..2])).unwrap_err(),
            flags::MISSING_BAND
        );
        assert_eq!(spec.select(&mb, None).unwrap_err(), flags::BAD_INPUT);
    }

    #[test]
    fn mostly_masked_epochs_are_left_out_and_a_band_without_epochs_is_flagged() {
        let (mut mb, b) = three_bands();
        // H158 epoch 0: 30 % zero weight.
        for p in 0..(16 * 16 * 3 / 10) {
            mb.bands[1][0].weight.data_mut()[p] = 0.0;
        }
        let spec = InputSpec {
            bands: vec![Band::H158],
            min_good_fraction: 0.8,
            ..InputSpec::default()
        };
        let s = spec.select(&mb, Some(&b)).unwrap();
        assert_eq!(s.bands[0].len(), 1);
        assert_eq!(s.bands[0][0].image.get(0, 0), 2.5);
        mb.bands[1][1].bmask = Some(vec![1; 256]);
        assert_eq!(
            spec.select(&mb, Some(&b)).unwrap_err(),
            flags::NO_USABLE_EPOCH
        );
    }

    #[test]
    fn a_coadd_input_gives_one_observation_per_band() {
        let (mb, b) = three_bands();
        let spec = InputSpec {
            coadd: Some(CoaddSpec::default()),
            ..InputSpec::default()
        };
        let s = spec.select(&mb, Some(&b)).unwrap();
        assert_eq!(s.nband(), 3);
        assert!(s.bands.iter().all(|l| l.len() == 1));
        assert_eq!(
            s.bands[0][0].image.nrow(),
            20,
            "16 native pixels at 0.8 → 20"
        );
        let one = InputSpec {
            flux_weighted_bands: true,
            ..spec.clone()
        };
        let s = one.select(&mb, Some(&b)).unwrap();
        assert_eq!(s.nband(), 1, "one flux-weighted image of the three bands");
        assert_eq!(s.bands[0].len(), 1);
        let bad = InputSpec {
            flux_weighted_bands: true,
            ..InputSpec::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("flux_weighted_bands")
        );
        let toml_spec: InputSpec = toml::from_str("bands = [\"H158\"]\ncoadd = {}\n").unwrap();
        assert_eq!(toml_spec.coadd, Some(CoaddSpec::default()));
        assert!(
            toml::from_str::<InputSpec>("coad = {}").is_err(),
            "unknown fields are errors"
        );
    }
}
