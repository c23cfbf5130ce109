//! Observations: an image with its weight, optional noise and mask, its PSF and its Jacobian.
//!
//! A measurement takes a [`MultiBandObsList`]: one [`ObsList`] per band, each holding one
//! [`Observation`] per epoch (or a single coadd). Single-epoch, multi-epoch, multi-band and
//! coadd measurements are therefore one code path.

use crate::error::{Error, Result};
use crate::image::{BitMask, Image};
use crate::jacobian::Jacobian;
use serde::{Deserialize, Serialize};

/// A PSF image with its own Jacobian and weight (`1/σ²` per pixel).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PsfObs {
    /// PSF image; contains the pixel response when it was drawn with one.
    pub image: Image,
    /// Inverse variance per pixel.
    pub weight: Image,
    /// Jacobian whose reference pixel is the PSF centre.
    pub jacobian: Jacobian,
}

impl PsfObs {
    /// Gives the images' buffers back to this thread's pool (see [`Image::recycle`]).
    pub fn recycle(self) {
        self.image.recycle();
        self.weight.recycle();
    }

    /// A PSF observation with a uniform weight.
    pub fn new(image: Image, weight: f64, jacobian: Jacobian) -> Self {
        let (nr, nc) = image.shape();
        Self {
            image,
            weight: Image::filled(nr, nc, weight),
            jacobian,
        }
    }
}

/// One exposure (or coadd) of one object in one band.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Background-subtracted image in electrons (or the file's flux unit).
    pub image: Image,
    /// Inverse variance per pixel; pixels with weight ≤ 0 are ignored by fits and moments.
    pub weight: Image,
    /// Optional noise realisation with the statistics of the image noise (MEDS `noise_cutouts`).
    pub noise: Option<Image>,
    /// Optional bit mask; nonzero marks a bad pixel.
    pub bmask: Option<BitMask>,
    /// Pixel → sky mapping; the reference pixel is the object's nominal centre.
    pub jacobian: Jacobian,
    /// The PSF at the object's position in this exposure.
    pub psf: PsfObs,
}

impl Observation {
    /// Gives the images' buffers back to this thread's pool (see [`Image::recycle`]).
    pub fn recycle(self) {
        self.image.recycle();
        self.weight.recycle();
        if let Some(n) = self.noise {
            n.recycle();
        }
        self.psf.recycle();
    }

    /// Builds an observation, checking that the weight, noise and mask have the image's shape.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] naming the array whose shape differs.
    pub fn try_new(
        image: Image,
        weight: Image,
        noise: Option<Image>,
        bmask: Option<BitMask>,
        jacobian: Jacobian,
        psf: PsfObs,
    ) -> Result<Self> {
        let shape = image.shape();
        if weight.shape() != shape {
            return Err(Error::ShapeMismatch {
                what: "weight",
                expected: shape,
                actual: weight.shape(),
            });
        }
        if let Some(n) = &noise
            && n.shape() != shape
        {
            return Err(Error::ShapeMismatch {
                what: "noise",
                expected: shape,
                actual: n.shape(),
            });
        }
        if let Some(m) = &bmask
            && m.len() != shape.0 * shape.1
        {
            return Err(Error::ShapeMismatch {
                what: "bmask",
                expected: shape,
                actual: (m.len(), 1),
            });
        }
        if psf.weight.shape() != psf.image.shape() {
            return Err(Error::ShapeMismatch {
                what: "psf weight",
                expected: psf.image.shape(),
                actual: psf.weight.shape(),
            });
        }
        Ok(Self {
            image,
            weight,
            noise,
            bmask,
            jacobian,
            psf,
        })
    }

    /// An observation with a uniform weight and no noise image or mask.
    pub fn simple(image: Image, weight: f64, jacobian: Jacobian, psf: PsfObs) -> Self {
        let (nr, nc) = image.shape();
        Self {
            image,
            weight: Image::filled(nr, nc, weight),
            noise: None,
            bmask: None,
            jacobian,
            psf,
        }
    }
}

/// The epochs of one band.
pub type ObsList = Vec<Observation>;

/// One [`ObsList`] per band.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiBandObsList {
    /// Bands, each a list of epochs.
    pub bands: Vec<ObsList>,
}

impl MultiBandObsList {
    /// A single band with a single epoch.
    pub fn single(obs: Observation) -> Self {
        Self {
            bands: vec![vec![obs]],
        }
    }

    /// Number of bands.
    pub fn nband(&self) -> usize {
        self.bands.len()
    }

    /// Iterates over every observation of every band.
    pub fn iter(&self) -> impl Iterator<Item = &Observation> {
        self.bands.iter().flatten()
    }
}
