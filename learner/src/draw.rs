//! Drawing mini-batches, in two parts:
//! - the plan ([`Draws::plan`]): which entries, and the seed of the augmentations' draws, with
//!   the run's sampling RNG. Cheap; it runs on the SGD thread.
//! - the gather ([`Draws::gather`]): the entries' pixels (rotated copies materialised), the
//!   sample augmentation (rot-RAD, RAD's or FERM's crops, DrQ's shifted views) from the plan's
//!   seed, and the batch tensors on the learner's device (through pinned memory on a GPU).
//!
//! The learner plans batch t + 1 as update t starts and gathers it while update t runs, on a
//! thread of its own, or before it on the SGD thread (`buffer.prefetch`; by default the thread
//! only on a GPU, as on a CPU the update's own threads use the cores): the same batch bit
//! for bit, since the gather reads only the plan and the buffer, which nothing stores into
//! until update t has returned. Batch t + 1 therefore sees the buffer and the priorities as
//! they were when update t started: the transitions stored during update t and the
//! priorities it sets reach batch t + 2 on. That moment does not depend on timing where the
//! sampling did not before (in simulation the workers wait for the learner). Pre-training
//! draws the same way; nothing is stored while it runs, and it draws no batch past its last
//! step.
//!
//! A checkpoint holds the plan of the batch drawn ahead, and a resumed run gathers it again:
//! checkpoints change nothing in what a run trains on. Should a transition stored after the
//! gather replace one of the batch's entries (the FIFO is full), the batch is gathered again
//! before its update, in every run alike, so that a resumed run, which gathers from the
//! checkpoint's buffer, cannot differ.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemas::{Algorithm, Prefetch, RunConfig, SampleAugmentation};

use crate::buffer::{Batch, CropOffsets, Mark, ReplayBuffer};
use crate::sac::BatchTensors;

/// DrQ's views per sample (its K = M = 2) and the shift's padding, pixels
/// (docs/REFERENCE.md §1.9).
const DRQ_VIEWS: usize = 2;
const DRQ_PAD: usize = 4;

/// What a run's batches are (their size and augmentations) and where they are gathered.
#[derive(Clone, Copy, Debug)]
pub struct Draws {
    pub batch_size: usize,
    pub augmentation: SampleAugmentation,
    pub algorithm: Algorithm,
    /// Where the batch tensors go.
    pub device: tch::Device,
    /// Whether [`Draws::gather_beside`] gathers on a thread of its own.
    pub on_a_thread: bool,
}

/// One batch's random choices: its entries and the seed of its augmentations.
#[derive(Clone, Debug, PartialEq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct Plan {
    pub entries: Vec<usize>,
    pub augment_seed: u64,
}

/// A gathered batch: its plan, the batch on the host (its entries, for the priorities) and
/// on the device.
pub struct Drawn {
    pub plan: Plan,
    pub batch: Batch,
    pub tensors: BatchTensors,
    /// The buffer when the batch was gathered.
    gathered_at: Mark,
}

impl Drawn {
    /// Whether a transition stored since the gather replaced one of the batch's entries.
    pub fn is_stale(&self, buffer: &ReplayBuffer) -> bool {
        buffer.replaced_any(self.gathered_at, &self.plan.entries)
    }
}

impl Draws {
    pub fn of(cfg: &RunConfig, device: tch::Device) -> Self {
        Draws {
            batch_size: cfg.sac.batch_size as usize,
            augmentation: cfg.buffer.sample_augmentation,
            algorithm: cfg.sac.algorithm,
            device,
            on_a_thread: match cfg.buffer.prefetch {
                Prefetch::Auto => device.is_cuda(),
                Prefetch::On => true,
                Prefetch::Off => false,
            },
        }
    }

    /// Panics if the buffer is empty.
    pub fn plan(&self, buffer: &ReplayBuffer, rng: &mut impl Rng) -> Plan {
        Plan {
            entries: buffer.plan(self.batch_size, rng),
            augment_seed: rng.random(),
        }
    }

    /// `plan`'s batch gathered into `batch`'s memory while `update` runs: on a thread of its
    /// own or, before `update`, on this one. The gather's `Err` says its thread panicked.
    pub fn gather_beside<T>(
        &self,
        buffer: &ReplayBuffer,
        plan: Plan,
        batch: Batch,
        update: impl FnOnce() -> T,
    ) -> (T, std::thread::Result<Drawn>) {
        let gather = move || self.gather(buffer, plan, batch);
        if self.on_a_thread {
            std::thread::scope(|s| {
                let gathering = s.spawn(gather);
                let updated = update();
                (updated, gathering.join())
            })
        } else {
            let drawn = gather();
            (update(), Ok(drawn))
        }
    }

    /// `plan`'s batch, gathered into `batch`'s memory.
    pub fn gather(&self, buffer: &ReplayBuffer, plan: Plan, mut batch: Batch) -> Drawn {
        buffer.gather_into(&plan.entries, &mut batch);
        let mut rng = ChaCha8Rng::seed_from_u64(plan.augment_seed);
        self.augment(&mut batch, &mut rng);
        let tensors = if self.algorithm == Algorithm::SacDrq {
            let views: Vec<Batch> = (0..DRQ_VIEWS)
                .map(|_| batch.shifted(DRQ_PAD, &mut rng))
                .collect();
            BatchTensors::from_views(&views, self.device)
        } else {
            BatchTensors::from_batch(&batch, self.device)
        };
        Drawn {
            plan,
            batch,
            tensors,
            gathered_at: buffer.mark(),
        }
    }

    /// Each sample turned by a fresh angle under rot-RAD (`buffer.sample_augmentation =
    /// "so2"`), or cut to the networks' 128 pixels by RAD's crop (`"crop"`) or FERM's, which
    /// crops obs and next obs apart and adds a second crop of obs as the contrastive loss's
    /// positive.
    fn augment(&self, batch: &mut Batch, rng: &mut impl Rng) {
        let side = equi::models::OBS_SIDE as usize;
        match self.augmentation {
            SampleAugmentation::So2 => batch.rotate_each(rng),
            SampleAugmentation::Crop => {
                *batch = batch.cropped(side, CropOffsets::Shared, rng);
            }
            SampleAugmentation::None => {}
        }
        if self.algorithm == Algorithm::Ferm {
            let positive = batch.cropped_obs(side, rng);
            *batch = Batch {
                positive,
                ..batch.cropped(side, CropOffsets::Independent, rng)
            };
        }
    }
}
