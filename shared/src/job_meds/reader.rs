//! Reading a MEDS job's files through [`crate::meds`] (see [`super`]).

use super::{MedsJob, MedsPsf, measure_read_object};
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
    /// read fails (the read error's flags, else `BAD_INPUT`).
    pub fn read_id(&self, id: u32) -> Result<(crate::MultiBandObsList, u16), u32> {
        use crate::row::flags::BAD_INPUT;
        let mut mb = crate::MultiBandObsList::default();
        let mut stamp = 0u16;
        for b in &self.bands {
            let row = *b.row_of_id.get(&id).ok_or(BAD_INPUT)?;
            let obj = b
                .file
                .read_object(row as usize, &self.options)
                .map_err(|_| BAD_INPUT)?;
            // Cutouts the reader flagged are left out (as ngmix skips them); an object with no
            // usable cutout in some band is bad input.
            if obj.obs.is_empty() {
                return Err(BAD_INPUT);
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
        let id = self.id_of_row(row);
        match u32::try_from(id) {
            Ok(id) => measure_read_object(
                self.read_id(id),
                cfg,
                seed,
                region,
                realisation,
                id,
                variant,
            ),
            Err(_) => measure_read_object(
                Err(crate::row::flags::BAD_INPUT),
                cfg,
                seed,
                region,
                realisation,
                0,
                variant,
            ),
        }
    }
}
