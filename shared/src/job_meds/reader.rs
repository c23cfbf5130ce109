//! Reading a MEDS job's files through [`crate::meds`] (see [`super`]).

use super::{MedsJob, MedsPsf, ReadFailure, describe_meds_flags, measure_read_object};
use std::path::PathBuf;

/// The open MEDS files of one job (one per band), shared by the compute threads
/// ([`crate::meds::MedsFile`] serialises its own I/O).
pub struct MedsJobReader {
    bands: Vec<BandFile>,
    options: crate::meds::ReadOptions,
}

struct BandFile {
    path: PathBuf,
    file: crate::meds::MedsFile,
    ids: Vec<i64>,
    row_of_id: std::collections::HashMap<u32, u32>,
}

impl std::fmt::Debug for MedsJobReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let paths: Vec<_> = self.bands.iter().map(|b| &b.path).collect();
        f.debug_struct("MedsJobReader")
            .field("files", &paths)
            .finish()
    }
}

impl MedsJobReader {
    /// Opens every file of the job and indexes its ids.
    ///
    /// # Errors
    /// A file that cannot be opened, or bad ids (named by file and row).
    pub fn open(job: &MedsJob) -> crate::Result<Self> {
        if job.files.is_empty() {
            return Err(crate::Error::InvalidInput("MEDS job without files".into()));
        }
        let mut bands = Vec::with_capacity(job.files.len());
        for path in &job.files {
            let file = crate::meds::MedsFile::open(path)?;
            let ids: Vec<i64> = (0..file.n_objects()).map(|i| file.id(i)).collect();
            let row_of_id = MedsJob::index_of_id(path, &ids)?;
            bands.push(BandFile {
                path: path.clone(),
                file,
                ids,
                row_of_id,
            });
        }
        let psf = match job.psf {
            MedsPsf::FromFile => crate::meds::PsfSource::FromFile,
            // The Roman PSF at the SCA centre, by the cutout's `sca` column, in H158 (the
            // paper's band; the file does not say its band): see crate::roman::meds_model.
            MedsPsf::Roman => crate::meds::PsfSource::Model(
                crate::roman::meds_model::meds_psf_model(crate::render::Band::H158),
            ),
        };
        Ok(Self {
            bands,
            options: crate::meds::ReadOptions {
                use_coadd: job.use_coadd,
                psf,
                ..Default::default()
            },
        })
    }

    /// Objects (file rows) of the first band's file.
    pub fn n_rows(&self) -> usize {
        self.bands[0].ids.len()
    }

    /// The id of file row `row` of the first band's file.
    pub fn id_of_row(&self, row: usize) -> i64 {
        self.bands[0].ids[row]
    }

    /// Reads the object with id `id` in every band; `Err(flags)` when a band lacks it or a
    /// read fails (`BAD_INPUT`, with `NO_EPOCH_CUTOUTS` for a coadd-only object). See
    /// [`MedsJobReader::read_id_why`] for the reason.
    pub fn read_id(&self, id: u32) -> Result<(crate::MultiBandObsList, u16), u32> {
        self.read_id_why(id).map_err(|e| e.flags)
    }

    /// [`MedsJobReader::read_id`] with the reason of a failure (file, row, cause).
    pub fn read_id_why(&self, id: u32) -> Result<(crate::MultiBandObsList, u16), ReadFailure> {
        use crate::row::flags::{BAD_INPUT, NO_EPOCH_CUTOUTS};
        let fail = |flags: u32, reason: String| ReadFailure { flags, reason };
        let mut mb = crate::MultiBandObsList::default();
        let mut stamp = 0u16;
        for b in &self.bands {
            let Some(&row) = b.row_of_id.get(&id) else {
                return Err(fail(
                    BAD_INPUT,
                    format!("{}: no object with id {id}", b.path.display()),
                ));
            };
            let at = format!("{} row {row} (id {id})", b.path.display());
            let obj = b
                .file
                .read_object(row as usize, &self.options)
                .map_err(|e| fail(BAD_INPUT, format!("{at}: {e}")))?;
            // Cutouts the reader flagged are left out (as ngmix skips them); an object with no
            // usable cutout in some band is bad input.
            if obj.obs.is_empty() {
                let ncut = b.file.ncutout(row as usize);
                let standard = b.file.variant() == crate::meds::MedsVariant::Standard;
                if !self.options.use_coadd && ncut == 1 && standard {
                    return Err(fail(
                        BAD_INPUT | NO_EPOCH_CUTOUTS,
                        format!(
                            "{at}: ncutout = 1, no single-epoch cutout (only the coadd, cutout 0); measure the coadd with --use-coadd"
                        ),
                    ));
                }
                if ncut == 0 || (ncut == 1 && !self.options.use_coadd) {
                    return Err(fail(
                        BAD_INPUT,
                        format!("{at}: ncutout = {ncut}, no cutout"),
                    ));
                }
                let flagged: Vec<String> = obj
                    .cutouts
                    .iter()
                    .filter(|c| c.flags != 0)
                    .map(|c| format!("cutout {}: {}", c.icut, describe_meds_flags(c.flags)))
                    .collect();
                return Err(fail(
                    BAD_INPUT,
                    format!("{at}: every cutout was dropped ({})", flagged.join(", ")),
                ));
            }
            stamp = obj.obs[0].image.shape().0 as u16;
            mb.bands.push(obj.obs);
        }
        Ok((mb, stamp))
    }

    /// Measures object `object` (= MEDS id) of a MEDS job for one variant.
    pub fn measure(
        &self,
        spec: &crate::job::JobSpec,
        variant: usize,
        object: u32,
    ) -> crate::ShapeRow {
        measure_read_object(
            self.read_id(object),
            &spec.variants[variant].measure,
            spec.campaign_seed,
            spec.region,
            spec.realisation,
            object,
            variant,
        )
    }

    /// Measures file row `row` of the first band (by its id), for `measure-meds`. An id
    /// outside `0..2^32` gives a row flagged `BAD_INPUT` with object 0.
    pub fn measure_row(
        &self,
        row: usize,
        cfg: &crate::measure::MeasureConfig,
        seed: u64,
        region: u64,
        realisation: u8,
        variant: usize,
    ) -> crate::ShapeRow {
        self.measure_row_why(row, cfg, seed, region, realisation, variant)
            .0
    }

    /// [`MedsJobReader::measure_row`] with the reason when the object could not be read.
    pub fn measure_row_why(
        &self,
        row: usize,
        cfg: &crate::measure::MeasureConfig,
        seed: u64,
        region: u64,
        realisation: u8,
        variant: usize,
    ) -> (crate::ShapeRow, Option<ReadFailure>) {
        let id = self.id_of_row(row);
        let (obs, object) = match u32::try_from(id) {
            Ok(id) => (self.read_id_why(id), id),
            Err(_) => (
                Err(ReadFailure {
                    flags: crate::row::flags::BAD_INPUT,
                    reason: format!(
                        "{} row {row}: id {id} not in 0..2^32",
                        self.bands[0].path.display()
                    ),
                }),
                0,
            ),
        };
        let why = obs.as_ref().err().cloned();
        let r = measure_read_object(
            obs.map_err(|e| e.flags),
            cfg,
            seed,
            region,
            realisation,
            object,
            variant,
        );
        (r, why)
    }
}
