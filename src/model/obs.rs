//! Observation features: what the skill encoder and the denoiser see of a state.
//!
//! A feature map turns a batch of observations into one (B, D) f32 tensor. It fills a single
//! `Vec<f32>` and makes one `Tensor::from_vec`, so building a batch costs one allocation. Values
//! outside the encoding's range (corrupt data) are an [`ObsError`], never a panic.
//!
//! * [`Minigrid151`]: LISA's BabyAI state, the 7×7×3 MiniGrid encoding (object, colour, state
//!   indices) as 147 raw values, then the agent direction one-hot (4): D = 151.
//! * [`Minigrid151Unit`]: the same 151 values with each channel divided by its largest index
//!   (object / 10, colour / 5, state / 2), so that every feature lies in [0, 1], the scale of the
//!   direction one-hot and of a standardised text embedding beside it.
//! * [`MinigridOneHot`]: one-hot per channel and cell, 11 object + 6 colour + 3 state = 20 values
//!   for each of the 49 cells (980, cell-major: cell 0's 20 values first), then the direction
//!   one-hot: D = 984.
//! * [`StateVector`]: a continuous state passed through (LORel, CALVIN), for datasets that are
//!   not MiniGrid.
//!
//! [`ObsSpec`] names one of them in a configuration.

use crate::data::{Image, IMAGE_BYTES, NUM_DIRECTIONS};
use crate::env::grid::{Color, ObjType};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// Number of MiniGrid object types (`OBJECT_TO_IDX`).
pub const NUM_OBJECTS: usize = ObjType::ALL.len();
/// Number of MiniGrid colours (`COLOR_TO_IDX`).
pub const NUM_COLORS: usize = Color::ALL.len();
/// Number of MiniGrid door states (`STATE_TO_IDX`).
pub const NUM_STATES: usize = 3;
/// Cells in the 7×7 view.
pub const NUM_CELLS: usize = IMAGE_BYTES / 3;
/// One-hot values per cell.
pub const ONEHOT_PER_CELL: usize = NUM_OBJECTS + NUM_COLORS + NUM_STATES;

/// A value out of its encoding's range, or a shape that does not fit the feature map.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObsError {
    #[error("observation {index}: {channel} value {value} at cell {cell} is out of range (expected 0..{limit}); the data is corrupt or not a MiniGrid encoding")]
    OutOfRange {
        /// Position of the observation in the batch.
        index: usize,
        /// "object", "colour" or "state".
        channel: &'static str,
        cell: usize,
        value: u8,
        limit: usize,
    },
    #[error("observation {index}: direction {value} is out of range (expected 0..4)")]
    BadDirection { index: usize, value: u8 },
    #[error("observation {index}: {what}")]
    Mismatch { index: usize, what: String },
    #[error("observation {index}: non-finite state value at position {position}")]
    NonFinite { index: usize, position: usize },
    #[error("building the feature tensor: {0}")]
    Tensor(String),
}

/// One observation, borrowed from a dataset or an environment.
#[derive(Clone, Copy, Debug)]
pub enum Observation<'a> {
    /// A MiniGrid partial view and the agent direction.
    Minigrid { image: &'a Image, direction: u8 },
    /// A continuous state vector.
    State(&'a [f32]),
}

/// Observation -> feature vector. Implement this to plug another state representation in.
pub trait ObsFeatures: Send + Sync {
    /// A short name recorded in checkpoints (`"minigrid151"`).
    fn name(&self) -> String;

    /// Feature dimension D.
    fn dim(&self) -> usize;

    /// Writes the features of `obs` (the `index`-th of its batch, for error messages) into `out`
    /// (`out.len() == self.dim()`; the caller zeroes it).
    fn write(&self, index: usize, obs: &Observation<'_>, out: &mut [f32]) -> Result<(), ObsError>;

    /// Features of a batch: (B, D).
    fn batch(&self, obs: &[Observation<'_>]) -> Result<Tensor, ObsError> {
        let d = self.dim();
        let mut buf = vec![0f32; obs.len() * d];
        for (i, (o, out)) in obs.iter().zip(buf.chunks_exact_mut(d.max(1))).enumerate() {
            self.write(i, o, out)?;
        }
        Tensor::from_vec(buf, (obs.len(), d), &Device::Cpu)
            .map_err(|e| ObsError::Tensor(e.to_string()))
    }

    /// Features of MiniGrid observations given as parallel slices (a dataset's layout): (B, D).
    fn minigrid_batch(&self, images: &[Image], directions: &[u8]) -> Result<Tensor, ObsError> {
        let buf = self.minigrid_vec(images, directions)?;
        Tensor::from_vec(buf, (images.len(), self.dim()), &Device::Cpu)
            .map_err(|e| ObsError::Tensor(e.to_string()))
    }

    /// As [`ObsFeatures::minigrid_batch`], into a plain row-major buffer.
    fn minigrid_vec(&self, images: &[Image], directions: &[u8]) -> Result<Vec<f32>, ObsError> {
        same_lengths(images, directions)?;
        let d = self.dim();
        let mut buf = vec![0f32; images.len() * d];
        for (i, ((image, &direction), out)) in images
            .iter()
            .zip(directions)
            .zip(buf.chunks_exact_mut(d.max(1)))
            .enumerate()
        {
            self.write(i, &Observation::Minigrid { image, direction }, out)?;
        }
        Ok(buf)
    }
}

fn minigrid<'a>(index: usize, obs: &Observation<'a>) -> Result<(&'a Image, u8), ObsError> {
    match *obs {
        Observation::Minigrid { image, direction } => {
            if direction as usize >= NUM_DIRECTIONS {
                return Err(ObsError::BadDirection {
                    index,
                    value: direction,
                });
            }
            Ok((image, direction))
        }
        Observation::State(_) => Err(ObsError::Mismatch {
            index,
            what: "a continuous state was given to a MiniGrid feature map".into(),
        }),
    }
}

const CHANNELS: [(&str, usize); 3] = [
    ("object", NUM_OBJECTS),
    ("colour", NUM_COLORS),
    ("state", NUM_STATES),
];

fn check_cell(index: usize, cell: usize, enc: &[u8]) -> Result<(), ObsError> {
    for (c, &(channel, limit)) in CHANNELS.iter().enumerate() {
        if enc[c] as usize >= limit {
            return Err(ObsError::OutOfRange {
                index,
                channel,
                cell,
                value: enc[c],
                limit,
            });
        }
    }
    Ok(())
}

/// A dataset's parallel slices must be as long as each other.
fn same_lengths(images: &[Image], directions: &[u8]) -> Result<(), ObsError> {
    if images.len() != directions.len() {
        return Err(ObsError::Mismatch {
            index: 0,
            what: format!(
                "{} images but {} directions",
                images.len(),
                directions.len()
            ),
        });
    }
    Ok(())
}

/// Checks MiniGrid observations against the encoding's ranges (object < 11, colour < 6,
/// state < 3 in every cell, direction < 4): the check every MiniGrid feature map makes while it
/// builds features, for whoever must refuse corrupt data before using any of it. The error's
/// `index` is the position in `images`.
pub fn check_minigrid(images: &[Image], directions: &[u8]) -> Result<(), ObsError> {
    same_lengths(images, directions)?;
    for (index, (image, &direction)) in images.iter().zip(directions).enumerate() {
        minigrid(index, &Observation::Minigrid { image, direction })?;
        for (cell, enc) in image.chunks_exact(3).enumerate() {
            check_cell(index, cell, enc)?;
        }
    }
    Ok(())
}

/// [`check_minigrid`] on every episode of a dataset: what `train`, `stats` and the explorer
/// check before they use a dataset. The message names the dataset folder, the episode and the
/// step (`DIR: episode 3: observation 7: object value 255 at cell 12 is out of range ...`).
pub fn check_dataset_observations(dataset: &crate::data::Dataset) -> Result<(), String> {
    for ep in dataset.iter() {
        check_minigrid(ep.images, ep.directions)
            .map_err(|e| format!("{}: episode {}: {e}", dataset.dir().display(), ep.index))?;
    }
    Ok(())
}

/// LISA's BabyAI features: the 147 encoding values as f32, then the direction one-hot (D = 151).
#[derive(Clone, Copy, Debug, Default)]
pub struct Minigrid151;

impl ObsFeatures for Minigrid151 {
    fn name(&self) -> String {
        "minigrid151".into()
    }

    fn dim(&self) -> usize {
        IMAGE_BYTES + NUM_DIRECTIONS
    }

    fn write(&self, index: usize, obs: &Observation<'_>, out: &mut [f32]) -> Result<(), ObsError> {
        let (image, direction) = minigrid(index, obs)?;
        for (cell, enc) in image.chunks_exact(3).enumerate() {
            check_cell(index, cell, enc)?;
        }
        for (o, &v) in out[..IMAGE_BYTES].iter_mut().zip(image.iter()) {
            *o = v as f32;
        }
        out[IMAGE_BYTES + direction as usize] = 1.0;
        Ok(())
    }
}

/// [`Minigrid151`] with each channel scaled to [0, 1] (D = 151).
#[derive(Clone, Copy, Debug, Default)]
pub struct Minigrid151Unit;

impl ObsFeatures for Minigrid151Unit {
    fn name(&self) -> String {
        "minigrid151-unit".into()
    }

    fn dim(&self) -> usize {
        IMAGE_BYTES + NUM_DIRECTIONS
    }

    fn write(&self, index: usize, obs: &Observation<'_>, out: &mut [f32]) -> Result<(), ObsError> {
        let (image, direction) = minigrid(index, obs)?;
        let scale = CHANNELS.map(|(_, limit)| 1.0 / (limit - 1) as f32);
        for (cell, enc) in image.chunks_exact(3).enumerate() {
            check_cell(index, cell, enc)?;
            for c in 0..3 {
                out[3 * cell + c] = enc[c] as f32 * scale[c];
            }
        }
        out[IMAGE_BYTES + direction as usize] = 1.0;
        Ok(())
    }
}

/// One-hot per channel: 20 values per cell (11 object, 6 colour, 3 state), cell-major, then the
/// direction one-hot (D = 49 · 20 + 4 = 984).
#[derive(Clone, Copy, Debug, Default)]
pub struct MinigridOneHot;

impl ObsFeatures for MinigridOneHot {
    fn name(&self) -> String {
        "minigrid-onehot".into()
    }

    fn dim(&self) -> usize {
        NUM_CELLS * ONEHOT_PER_CELL + NUM_DIRECTIONS
    }

    fn write(&self, index: usize, obs: &Observation<'_>, out: &mut [f32]) -> Result<(), ObsError> {
        let (image, direction) = minigrid(index, obs)?;
        for (cell, enc) in image.chunks_exact(3).enumerate() {
            check_cell(index, cell, enc)?;
            let base = cell * ONEHOT_PER_CELL;
            out[base + enc[0] as usize] = 1.0;
            out[base + NUM_OBJECTS + enc[1] as usize] = 1.0;
            out[base + NUM_OBJECTS + NUM_COLORS + enc[2] as usize] = 1.0;
        }
        out[NUM_CELLS * ONEHOT_PER_CELL + direction as usize] = 1.0;
        Ok(())
    }
}

/// A continuous state of fixed dimension, passed through (non-finite values are an error).
#[derive(Clone, Copy, Debug)]
pub struct StateVector {
    pub dim: usize,
}

impl ObsFeatures for StateVector {
    fn name(&self) -> String {
        format!("state{}", self.dim)
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn write(&self, index: usize, obs: &Observation<'_>, out: &mut [f32]) -> Result<(), ObsError> {
        match *obs {
            Observation::State(s) => {
                if s.len() != self.dim {
                    return Err(ObsError::Mismatch {
                        index,
                        what: format!("state of length {}, expected {}", s.len(), self.dim),
                    });
                }
                if let Some(position) = s.iter().position(|v| !v.is_finite()) {
                    return Err(ObsError::NonFinite { index, position });
                }
                out.copy_from_slice(s);
                Ok(())
            }
            Observation::Minigrid { .. } => Err(ObsError::Mismatch {
                index,
                what: "a MiniGrid observation was given to a continuous-state feature map".into(),
            }),
        }
    }
}

/// Which feature map a model uses (stored in its configuration).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum ObsSpec {
    /// [`Minigrid151`].
    #[default]
    Minigrid151,
    /// [`Minigrid151Unit`].
    Minigrid151Unit,
    /// [`MinigridOneHot`].
    MinigridOnehot,
    /// [`StateVector`] of the given dimension.
    State { dim: usize },
}

impl ObsSpec {
    /// The feature map.
    pub fn build(&self) -> Box<dyn ObsFeatures> {
        match *self {
            ObsSpec::Minigrid151 => Box::new(Minigrid151),
            ObsSpec::Minigrid151Unit => Box::new(Minigrid151Unit),
            ObsSpec::MinigridOnehot => Box::new(MinigridOneHot),
            ObsSpec::State { dim } => Box::new(StateVector { dim }),
        }
    }

    /// Its feature dimension.
    pub fn dim(&self) -> usize {
        self.build().dim()
    }

    /// Whether it reads MiniGrid observations (image + direction).
    pub fn is_minigrid(&self) -> bool {
        !matches!(self, ObsSpec::State { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(f: impl Fn(usize) -> [u8; 3]) -> Image {
        let mut im = [0u8; IMAGE_BYTES];
        for c in 0..NUM_CELLS {
            im[3 * c..3 * c + 3].copy_from_slice(&f(c));
        }
        im
    }

    #[test]
    fn minigrid151_unit_is_the_raw_encoding_scaled_to_unit_range() {
        let im = image(|c| [(c % 11) as u8, (c % 6) as u8, (c % 3) as u8]);
        let raw = Minigrid151.minigrid_vec(&[im], &[2]).unwrap();
        let unit = Minigrid151Unit.minigrid_vec(&[im], &[2]).unwrap();
        assert_eq!(unit.len(), 151);
        for i in 0..IMAGE_BYTES {
            let limit = [10.0, 5.0, 2.0][i % 3];
            assert!((unit[i] - raw[i] / limit).abs() < 1e-7, "{i}");
            assert!((0.0..=1.0).contains(&unit[i]));
        }
        assert_eq!(&unit[IMAGE_BYTES..], &raw[IMAGE_BYTES..]);
        assert_eq!(unit.iter().cloned().fold(0f32, f32::max), 1.0);
        let mut bad = im;
        bad[1] = 6;
        assert!(Minigrid151Unit.minigrid_vec(&[bad], &[0]).is_err());
    }

    #[test]
    fn minigrid151_layout() {
        let im = image(|c| [(c % 11) as u8, (c % 6) as u8, (c % 3) as u8]);
        let t = Minigrid151.minigrid_batch(&[im, im], &[0, 3]).unwrap();
        assert_eq!(t.dims(), &[2, 151]);
        let v = t.to_vec2::<f32>().unwrap();
        for (i, &b) in im.iter().enumerate() {
            assert_eq!(v[0][i], b as f32);
        }
        assert_eq!(&v[0][147..], &[1.0, 0.0, 0.0, 0.0]);
        assert_eq!(&v[1][147..], &[0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn onehot_layout() {
        let im = image(|c| [(c % 11) as u8, (c % 6) as u8, (c % 3) as u8]);
        let t = MinigridOneHot.minigrid_batch(&[im], &[2]).unwrap();
        assert_eq!(t.dims(), &[1, 984]);
        let v = &t.to_vec2::<f32>().unwrap()[0];
        assert_eq!(v.iter().sum::<f32>(), 49.0 * 3.0 + 1.0);
        for c in 0..NUM_CELLS {
            let cell = &v[c * 20..c * 20 + 20];
            assert_eq!(cell[c % 11], 1.0);
            assert_eq!(cell[11 + c % 6], 1.0);
            assert_eq!(cell[17 + c % 3], 1.0);
        }
        assert_eq!(v[980 + 2], 1.0);
    }

    #[test]
    fn corrupt_values_are_errors() {
        let mut im = image(|_| [1, 0, 0]);
        im[3 * 5] = 11;
        let e = Minigrid151.minigrid_batch(&[im], &[0]).unwrap_err();
        assert!(
            matches!(
                e,
                ObsError::OutOfRange {
                    channel: "object",
                    cell: 5,
                    value: 11,
                    ..
                }
            ),
            "{e}"
        );
        let mut im = image(|_| [1, 0, 0]);
        im[3 * 7 + 1] = 6;
        assert!(MinigridOneHot.minigrid_batch(&[im], &[0]).is_err());
        let mut im = image(|_| [1, 0, 0]);
        im[3 * 7 + 2] = 3;
        assert!(MinigridOneHot.minigrid_batch(&[im], &[0]).is_err());
        let im = image(|_| [1, 0, 0]);
        let e = Minigrid151.minigrid_batch(&[im], &[4]).unwrap_err();
        assert!(matches!(e, ObsError::BadDirection { value: 4, .. }));
        assert!(Minigrid151.minigrid_batch(&[im], &[0, 1]).is_err());
        let s = [1.0, f32::NAN];
        assert!(StateVector { dim: 2 }
            .batch(&[Observation::State(&s)])
            .is_err());
        assert!(StateVector { dim: 3 }
            .batch(&[Observation::State(&s)])
            .is_err());
    }

    #[test]
    fn spec_roundtrip() {
        for spec in [
            ObsSpec::Minigrid151,
            ObsSpec::MinigridOnehot,
            ObsSpec::State { dim: 21 },
        ] {
            let s = serde_json::to_string(&spec).unwrap();
            assert_eq!(serde_json::from_str::<ObsSpec>(&s).unwrap(), spec);
        }
        assert_eq!(ObsSpec::Minigrid151.dim(), 151);
        assert_eq!(ObsSpec::MinigridOnehot.dim(), 984);
    }
}
