//! Demonstration episodes: the owned [`Episode`] a generator produces and the zero-copy
//! [`EpisodeView`] a reader gets from a memory-mapped [`Dataset`](super::Dataset).

use crate::env::babyai::Level;

/// Bytes of one MiniGrid egocentric observation: `(7, 7, 3)` in C order, `[vx][vy][channel]`.
pub const IMAGE_BYTES: usize = 7 * 7 * 3;

/// One observation image, as MiniGrid's `obs["image"]` bytes.
pub type Image = [u8; IMAGE_BYTES];

/// Number of MiniGrid actions; valid actions are `0..NUM_ACTIONS`.
pub const NUM_ACTIONS: usize = 7;

/// Number of agent directions; valid directions are `0..NUM_DIRECTIONS`.
pub const NUM_DIRECTIONS: usize = 4;

/// MiniGrid action names, indexed by action id.
pub const ACTION_NAMES: [&str; NUM_ACTIONS] = [
    "left", "right", "forward", "pickup", "drop", "toggle", "done",
];

/// One expert demonstration: the observation recorded BEFORE each action (as the public BabyAI
/// demos). `images`, `directions` and `actions` have the same length `T`, the number of steps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Episode {
    /// The level (stored as its gym id, e.g. `"BabyAI-GoToSeq-v0"`).
    pub level: Level,
    /// Level seed used for reset.
    pub seed: u64,
    /// Mission string.
    pub instruction: String,
    /// MiniGrid `obs["image"]` bytes per step, `(7,7,3)` C order, `[vx][vy][c]`.
    pub images: Vec<Image>,
    /// `agent_dir` (0..3) per step.
    pub directions: Vec<u8>,
    /// Action (0..6) per step.
    pub actions: Vec<u8>,
    /// Whether the episode reached the goal.
    pub success: bool,
    /// The level's step limit.
    pub max_steps: u32,
}

impl Episode {
    /// Number of steps `T`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The borrowed view of this episode (with `index` 0 and `step_offset` 0).
    pub fn view(&self) -> EpisodeView<'_> {
        EpisodeView {
            index: 0,
            step_offset: 0,
            seed: self.seed,
            success: self.success,
            max_steps: self.max_steps,
            instruction: &self.instruction,
            images: &self.images,
            directions: &self.directions,
            actions: &self.actions,
        }
    }
}

/// A borrowed episode: slices into a dataset's memory map (or into an [`Episode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeView<'a> {
    /// Index of the episode in its dataset.
    pub index: usize,
    /// Index of the episode's first step in the dataset's flat step arrays.
    pub step_offset: usize,
    /// Level seed used for reset.
    pub seed: u64,
    /// Whether the episode reached the goal.
    pub success: bool,
    /// The level's step limit.
    pub max_steps: u32,
    /// Mission string.
    pub instruction: &'a str,
    /// Observation before each action.
    pub images: &'a [Image],
    /// `agent_dir` before each action.
    pub directions: &'a [u8],
    /// Actions.
    pub actions: &'a [u8],
}

impl EpisodeView<'_> {
    /// Number of steps `T`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Copies the view into an owned [`Episode`] of `level`.
    pub fn to_episode(&self, level: Level) -> Episode {
        Episode {
            level,
            seed: self.seed,
            instruction: self.instruction.to_string(),
            images: self.images.to_vec(),
            directions: self.directions.to_vec(),
            actions: self.actions.to_vec(),
            success: self.success,
            max_steps: self.max_steps,
        }
    }
}

/// Views `bytes` as whole observation images; `None` unless `bytes.len()` is a multiple of
/// [`IMAGE_BYTES`].
pub fn as_images(bytes: &[u8]) -> Option<&[Image]> {
    let (images, rest) = bytes.as_chunks::<IMAGE_BYTES>();
    rest.is_empty().then_some(images)
}

/// The flat bytes of `images` (the inverse of [`as_images`]).
pub fn images_as_bytes(images: &[Image]) -> &[u8] {
    images.as_flattened()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_cast_round_trip() {
        let bytes: Vec<u8> = (0..IMAGE_BYTES * 3).map(|i| (i % 251) as u8).collect();
        let images = as_images(&bytes).unwrap();
        assert_eq!(images.len(), 3);
        assert_eq!(images[1][0], (IMAGE_BYTES % 251) as u8);
        assert_eq!(
            images[2][IMAGE_BYTES - 1],
            ((3 * IMAGE_BYTES - 1) % 251) as u8
        );
        assert_eq!(images_as_bytes(images), &bytes[..]);
        assert!(as_images(&bytes[..IMAGE_BYTES + 1]).is_none());
        assert_eq!(as_images(&[]).unwrap().len(), 0);
    }

    #[test]
    fn view_of_owned_episode() {
        let ep = Episode {
            level: Level::GoTo,
            seed: 5,
            instruction: "go to the red ball".into(),
            images: vec![[1; IMAGE_BYTES], [2; IMAGE_BYTES]],
            directions: vec![0, 1],
            actions: vec![2, 6],
            success: true,
            max_steps: 64,
        };
        let v = ep.view();
        assert_eq!(v.len(), 2);
        assert_eq!(v.to_episode(Level::GoTo), ep);
    }
}
