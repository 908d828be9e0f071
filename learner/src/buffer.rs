//! The replay buffer: compact FIFO storage with SO(2) buffer augmentation
//! (docs/REFERENCE.md §2.1, §3.1).
//!
//! The reference stores every transition plus `n` rotated copies (5 entries per env step) as
//! uint8 images. We store each real transition once — depth as 16-bit fixed point, the holding
//! flag as one byte — together with the `n` angles drawn for its copies. Sampling picks a stored
//! transition uniformly, then one of its `n + 1` versions uniformly (angle 0 being the original),
//! and materialises the rotation then. Since every stored transition owns exactly `n + 1`
//! entries, this is exactly uniform sampling over the reference's entries, with the same fixed
//! angle each time a copy is drawn — the distribution of storing rotated images, at
//! 2 bytes × 1 instead of 1 byte × 5 per pixel.
//!
//! Capacity counts entries as the reference does (100,000 = 20,000 real transitions with
//! 4 copies each).
//!
//! Each depth frame is stored once ([`crate::frames`]): a transition's next observation is the
//! following transition's observation, so an episode of L steps keeps L + 1 frames, not 2L.
//!
//! Sampling is uniform over entries, or prioritized ([`ReplayBuffer::prioritized`], the
//! reference's SACfD buffer): then every entry, copies included, has its own priority.

use rand::Rng;

use crate::augment::{crop_image, rotate_action, rotate_image, shift_image};
use crate::frames::Frames;
use crate::priority::{PerParams, Priorities};

/// Largest depth the compact storage represents, metres; deeper values are clipped (the
/// reference clips at 0.32 m and quantises to 255/0.4 per metre).
pub const MAX_DEPTH_M: f32 = 0.4;
const DEPTH_SCALE: f32 = u16::MAX as f32 / MAX_DEPTH_M;

/// One transition as it enters the buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct TransitionIn<'a> {
    /// Row-major depth, metres (see `schemas::Observation`).
    pub obs: &'a [f32],
    pub holding: bool,
    /// Normalised `[p, dx, dy, dz, dθ]`.
    pub action: [f32; 5],
    pub reward: f32,
    /// Terminal for bootstrapping (success, invalid state or time-out, as in the reference).
    pub done: bool,
    pub next_obs: &'a [f32],
    pub next_holding: bool,
    /// Recorded from the expert planner.
    pub is_expert: bool,
}

/// Why a transition was not stored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BufferError {
    /// The image does not match the buffer's side length: the worker and learner disagree on
    /// the observation size (check both configs).
    #[error("observation has {len} pixels, this buffer stores {side}x{side}")]
    WrongSize { side: usize, len: usize },
    /// NaN or infinity in the observation, action or reward: the transition is rejected.
    #[error("transition contains a non-finite value in {0}")]
    NonFinite(&'static str),
    /// An action entry outside [−1, 1].
    #[error("action {0:?} is outside [-1, 1]")]
    ActionOutOfRange([f32; 5]),
}

/// A sampled mini-batch, as flat row-major arrays ready for a tensor.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub side: usize,
    pub len: usize,
    /// `len × side × side`, metres, rotated.
    pub obs: Vec<f32>,
    pub holding: Vec<f32>,
    /// `len × 5`, rotated and clipped.
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    /// 1.0 where the transition is terminal.
    pub done: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub next_holding: Vec<f32>,
    pub is_expert: Vec<bool>,
    /// The angle each sample was rotated by, radians (0 for originals).
    pub angle: Vec<f32>,
    /// Which entry each sample is (for [`ReplayBuffer::update_priorities`]).
    pub entry: Vec<usize>,
    /// FERM's positives: a second crop of each obs (empty but for FERM).
    pub positive: Vec<f32>,
}

/// Where a buffer's FIFO stood at one moment: which slots the transitions stored since then
/// replaced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mark {
    pushes: u64,
    next: usize,
}

/// Whether a sample's obs and next obs are cropped at one offset or at one each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CropOffsets {
    Shared,
    Independent,
}

impl Batch {
    /// A copy of the batch with each sample's obs and next obs shifted by one random offset
    /// in 0..2·`pad` per axis ([`shift_image`]: DrQ's view); the rest is the same.
    pub fn shifted(&self, pad: usize, rng: &mut impl Rng) -> Batch {
        let n = self.side * self.side;
        let mut view = Batch {
            obs: vec![0.0; self.len * n],
            next_obs: vec![0.0; self.len * n],
            ..self.clone_without_images()
        };
        for i in 0..self.len {
            let (dr, dc) = (rng.random_range(0..2 * pad), rng.random_range(0..2 * pad));
            for (from, to) in [
                (&self.obs, &mut view.obs),
                (&self.next_obs, &mut view.next_obs),
            ] {
                let at = i * n..(i + 1) * n;
                shift_image(&from[at.clone()], self.side, pad, dr, dc, &mut to[at]);
            }
        }
        view
    }

    /// A copy of the batch with each sample's images cut to their `out_side` window at a
    /// random offset: one offset for obs and next obs under [`CropOffsets::Shared`] (RAD),
    /// one each under [`CropOffsets::Independent`] (FERM); the rest is the same.
    pub fn cropped(&self, out_side: usize, offsets: CropOffsets, rng: &mut impl Rng) -> Batch {
        let obs_at = self.crop_offsets(out_side, rng);
        let next_at = match offsets {
            CropOffsets::Shared => obs_at.clone(),
            CropOffsets::Independent => self.crop_offsets(out_side, rng),
        };
        Batch {
            side: out_side,
            obs: self.crop_each(&self.obs, out_side, &obs_at),
            next_obs: self.crop_each(&self.next_obs, out_side, &next_at),
            ..self.clone_without_images()
        }
    }

    /// Each sample's obs cut to its `out_side` window at a fresh random offset (FERM's
    /// positives).
    pub fn cropped_obs(&self, out_side: usize, rng: &mut impl Rng) -> Vec<f32> {
        let at = self.crop_offsets(out_side, rng);
        self.crop_each(&self.obs, out_side, &at)
    }

    /// A random `out_side` window's offset (row, column) per sample.
    fn crop_offsets(&self, out_side: usize, rng: &mut impl Rng) -> Vec<(usize, usize)> {
        let span = self.side - out_side + 1;
        (0..self.len)
            .map(|_| (rng.random_range(0..span), rng.random_range(0..span)))
            .collect()
    }

    /// `images` (one per sample) each cut to the `out_side` window at its offset in `at`.
    fn crop_each(&self, images: &[f32], out_side: usize, at: &[(usize, usize)]) -> Vec<f32> {
        let (n, m) = (self.side * self.side, out_side * out_side);
        let mut out = vec![0.0; self.len * m];
        for (i, &(row, col)) in at.iter().enumerate() {
            let (src, dst) = (&images[i * n..(i + 1) * n], &mut out[i * m..(i + 1) * m]);
            crop_image(src, self.side, row, col, out_side, dst);
        }
        out
    }

    /// The batch without its obs and next obs (empty), for a view that replaces them.
    fn clone_without_images(&self) -> Batch {
        Batch {
            side: self.side,
            len: self.len,
            obs: Vec::new(),
            holding: self.holding.clone(),
            action: self.action.clone(),
            reward: self.reward.clone(),
            done: self.done.clone(),
            next_obs: Vec::new(),
            next_holding: self.next_holding.clone(),
            is_expert: self.is_expert.clone(),
            angle: self.angle.clone(),
            entry: self.entry.clone(),
            positive: Vec::new(),
        }
    }

    /// Rot-RAD (docs/REFERENCE.md §3.2): each sample turned by a fresh θ ~ U[0, 2π), its obs
    /// and next obs by the same θ, its action's (dx, dy) with them; `angle` adds θ.
    pub fn rotate_each(&mut self, rng: &mut impl Rng) {
        let n = self.side * self.side;
        let mut src = vec![0.0; n];
        for i in 0..self.len {
            let theta = rng.random_range(0.0..std::f32::consts::TAU);
            for images in [&mut self.obs, &mut self.next_obs] {
                let image = &mut images[i * n..(i + 1) * n];
                src.copy_from_slice(image);
                rotate_image(&src, self.side, theta, image);
            }
            let a = &mut self.action[i * 5..(i + 1) * 5];
            let mut stored = [0.0; 5];
            stored.copy_from_slice(a);
            a.copy_from_slice(&rotate_action(stored, theta));
            self.angle[i] += theta;
        }
    }
}

/// FIFO ring of compact transitions with their augmentation angles. It archives with rkyv
/// as it is (the compact storage is the checkpoint format; see `crate::state`).
#[derive(rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct ReplayBuffer {
    side: usize,
    copies: usize,
    slots: usize,
    len: usize,
    next: usize,
    frames: Frames,
    /// Each stored transition's observation and next observation in `frames`.
    frame: Vec<[u32; 2]>,
    flags: Vec<u8>,
    action: Vec<[f32; 5]>,
    reward: Vec<f32>,
    angles: Vec<f32>,
    /// Present when sampling is prioritized.
    priorities: Option<Priorities>,
    /// Transitions stored since the buffer was made.
    pushes: u64,
    #[rkyv(with = rkyv::with::Skip)]
    encoded: Vec<u16>,
}

const HOLDING: u8 = 1;
const NEXT_HOLDING: u8 = 2;
const DONE: u8 = 4;
const EXPERT: u8 = 8;

impl ReplayBuffer {
    /// The frame store (the checkpoint writes its segments).
    pub fn frames(&self) -> &Frames {
        &self.frames
    }

    pub fn frames_mut(&mut self) -> &mut Frames {
        &mut self.frames
    }

    /// `capacity` entries (originals and copies together), `copies` rotated copies per
    /// transition (the reference's `buffer_aug_n`, 4), images of `side` × `side`.
    pub fn new(capacity: usize, copies: usize, side: usize) -> Self {
        let slots = (capacity / (copies + 1)).max(1);
        ReplayBuffer {
            side,
            copies,
            slots,
            len: 0,
            next: 0,
            frames: Frames::new(side * side),
            frame: Vec::new(),
            flags: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            angles: Vec::new(),
            priorities: None,
            pushes: 0,
            encoded: vec![0; side * side],
        }
    }

    /// The same buffer sampling by priority (an empty buffer: set before the first push).
    pub fn prioritized(mut self, params: PerParams) -> Self {
        debug_assert!(self.is_empty(), "priorities set on a filled buffer");
        self.priorities = Some(Priorities::new(self.slots * (self.copies + 1), params));
        self
    }

    /// The PER settings, when sampling is prioritized.
    pub fn per_params(&self) -> Option<PerParams> {
        self.priorities.as_ref().map(Priorities::params)
    }

    /// Checks a buffer read back from a checkpoint: every array as long as `len` slots need,
    /// and the scratch space that is not archived.
    pub fn validated(mut self) -> Result<Self, String> {
        let n = self.side * self.side;
        let filled = self.flags.len();
        let ok = self.slots > 0
            && self.len <= self.slots
            && self.next < self.slots
            && filled >= self.len
            && self.frame.len() == filled
            && self.action.len() == filled
            && self.reward.len() == filled
            && self.angles.len() == filled * self.copies
            && self
                .priorities
                .as_ref()
                .is_none_or(|p| p.is_consistent(self.slots * (self.copies + 1)));
        if !ok {
            return Err(format!(
                "replay buffer arrays are inconsistent (len {}, slots {}, {} flags, {} frame pairs)",
                self.len,
                self.slots,
                filled,
                self.frame.len()
            ));
        }
        self.frames
            .validated(self.frame.iter().flatten().copied())
            .map_err(|e| format!("replay buffer: {e}"))?;
        self.encoded = vec![0; n];
        Ok(self)
    }

    /// Stored real transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Entries as the reference counts them: each transition and its copies.
    pub fn entries(&self) -> usize {
        self.len * (self.copies + 1)
    }

    pub fn side(&self) -> usize {
        self.side
    }

    /// Stores a transition (evicting the oldest when full) and draws its copies' angles from
    /// U[0, 2π) with `rng`.
    pub fn push(&mut self, t: &TransitionIn<'_>, rng: &mut impl Rng) -> Result<(), BufferError> {
        let n = self.side * self.side;
        for img in [t.obs, t.next_obs] {
            if img.len() != n {
                return Err(BufferError::WrongSize {
                    side: self.side,
                    len: img.len(),
                });
            }
        }
        if !t.obs.iter().chain(t.next_obs).all(|v| v.is_finite()) {
            return Err(BufferError::NonFinite("observation"));
        }
        if !t.reward.is_finite() {
            return Err(BufferError::NonFinite("reward"));
        }
        if !t.action.iter().all(|v| v.is_finite()) {
            return Err(BufferError::NonFinite("action"));
        }
        if !t.action.iter().all(|v| (-1.0..=1.0).contains(v)) {
            return Err(BufferError::ActionOutOfRange(t.action));
        }
        let bit = |on: bool, mask: u8| if on { mask } else { 0 };
        let flags = bit(t.holding, HOLDING)
            | bit(t.next_holding, NEXT_HOLDING)
            | bit(t.done, DONE)
            | bit(t.is_expert, EXPERT);
        let slot = self.next;
        if let Some(&[obs, next]) = self.frame.get(slot) {
            self.frames.release(obs);
            self.frames.release(next);
        }
        encode_into(&mut self.encoded, t.obs);
        let obs = self.frames.observation(&self.encoded);
        encode_into(&mut self.encoded, t.next_obs);
        let frames = [obs, self.frames.next_observation(&self.encoded)];
        if slot == self.frame.len() {
            self.frame.push(frames);
            self.flags.push(flags);
            self.action.push(t.action);
            self.reward.push(t.reward);
            self.angles
                .extend((0..self.copies).map(|_| rng.random_range(0.0..std::f32::consts::TAU)));
        } else {
            self.frame[slot] = frames;
            self.flags[slot] = flags;
            self.action[slot] = t.action;
            self.reward[slot] = t.reward;
            for a in &mut self.angles[slot * self.copies..(slot + 1) * self.copies] {
                *a = rng.random_range(0.0..std::f32::consts::TAU);
            }
        }
        if let Some(p) = &mut self.priorities {
            let versions = self.copies + 1;
            for entry in slot * versions..(slot + 1) * versions {
                p.insert(entry);
            }
        }
        self.next = (self.next + 1) % self.slots;
        self.len = (self.len + 1).min(self.slots);
        self.pushes += 1;
        Ok(())
    }

    /// The `version`-th version of stored transition `slot`: 0 is the original, 1..=copies
    /// its rotated copies. Returns the angle used.
    fn version_angle(&self, slot: usize, version: usize) -> f32 {
        if version == 0 {
            0.0
        } else {
            self.angles[slot * self.copies + version - 1]
        }
    }

    /// Samples `batch` entries with replacement into `out` (reusing its memory): uniformly, or
    /// in proportion to their priorities. [`Self::plan`] then [`Self::gather_into`].
    ///
    /// Panics if the buffer is empty.
    pub fn sample_into(&self, batch: usize, rng: &mut impl Rng, out: &mut Batch) {
        let entries = self.plan(batch, rng);
        self.gather_into(&entries, out);
    }

    /// Draws `batch` entries with replacement: uniformly, or in proportion to their
    /// priorities. Cheap; the pixels are [`Self::gather_into`]'s work.
    ///
    /// Panics if the buffer is empty.
    pub fn plan(&self, batch: usize, rng: &mut impl Rng) -> Vec<usize> {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let versions = self.copies + 1;
        (0..batch)
            .map(|_| match &self.priorities {
                Some(p) => p.draw(rng.random()),
                None => rng.random_range(0..self.len) * versions + rng.random_range(0..versions),
            })
            .collect()
    }

    /// `entries` (as [`Self::plan`] draws them, each below [`Self::entries`]) into `out`,
    /// reusing its memory.
    pub fn gather_into(&self, entries: &[usize], out: &mut Batch) {
        out.side = self.side;
        out.len = 0;
        for v in [
            &mut out.obs,
            &mut out.next_obs,
            &mut out.holding,
            &mut out.next_holding,
            &mut out.action,
            &mut out.reward,
            &mut out.done,
            &mut out.angle,
        ] {
            v.clear();
        }
        out.is_expert.clear();
        out.entry.clear();
        out.positive.clear();
        let versions = self.copies + 1;
        let mut scratch = vec![0.0; self.side * self.side];
        for &entry in entries {
            self.materialise_with(entry / versions, entry % versions, out, &mut scratch);
        }
    }

    /// Where the FIFO stands now.
    pub fn mark(&self) -> Mark {
        Mark {
            pushes: self.pushes,
            next: self.next,
        }
    }

    /// Whether a transition stored since `mark` went into the slot of one of `entries`.
    pub fn replaced_any(&self, mark: Mark, entries: &[usize]) -> bool {
        let pushed = match self.pushes.checked_sub(mark.pushes) {
            Some(pushed) if pushed < self.slots as u64 => pushed,
            _ => return true,
        };
        let versions = self.copies + 1;
        entries
            .iter()
            .any(|&e| (e / versions + self.slots - mark.next) % self.slots < pushed as usize)
    }

    /// Appends stored transition `slot` in version `version` to `out`.
    pub fn materialise(&self, slot: usize, version: usize, out: &mut Batch) {
        let mut scratch = vec![0.0; self.side * self.side];
        self.materialise_with(slot, version, out, &mut scratch);
    }

    fn materialise_with(&self, slot: usize, version: usize, out: &mut Batch, scratch: &mut [f32]) {
        let n = self.side * self.side;
        let theta = self.version_angle(slot, version);
        for (next, &index) in self.frame[slot].iter().enumerate() {
            let dst = if next == 1 {
                &mut out.next_obs
            } else {
                &mut out.obs
            };
            let src = self.frames.get(index);
            if theta == 0.0 {
                dst.extend(src.iter().map(|&d| decode_depth(d)));
            } else {
                for (s, &d) in scratch.iter_mut().zip(src) {
                    *s = decode_depth(d);
                }
                let start = dst.len();
                dst.resize(start + n, 0.0);
                rotate_image(scratch, self.side, theta, &mut dst[start..]);
            }
        }
        let flags = self.flags[slot];
        out.len += 1;
        out.holding.push(f32::from(flags & HOLDING != 0));
        out.next_holding.push(f32::from(flags & NEXT_HOLDING != 0));
        out.done.push(f32::from(flags & DONE != 0));
        out.is_expert.push(flags & EXPERT != 0);
        out.reward.push(self.reward[slot]);
        out.action.extend(rotate_action(self.action[slot], theta));
        out.angle.push(theta);
        out.entry.push(slot * (self.copies + 1) + version);
    }

    /// After an update on a batch sampled from this buffer: its entries' TD errors (no-op
    /// when sampling is uniform).
    pub fn update_priorities(&mut self, batch: &Batch, td_error: &[f32]) {
        debug_assert_eq!(batch.entry.len(), td_error.len());
        if let Some(p) = &mut self.priorities {
            for ((&entry, &td), &expert) in batch.entry.iter().zip(td_error).zip(&batch.is_expert) {
                p.update(entry, f64::from(td), expert);
            }
        }
    }
}

fn encode_into(dst: &mut [u16], img: &[f32]) {
    for (d, &v) in dst.iter_mut().zip(img) {
        *d = encode_depth(v);
    }
}

fn encode_depth(d: f32) -> u16 {
    (d.clamp(0.0, MAX_DEPTH_M) * DEPTH_SCALE).round() as u16
}

fn decode_depth(v: u16) -> f32 {
    f32::from(v) / DEPTH_SCALE
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn image(side: usize, seed: f32) -> Vec<f32> {
        (0..side * side)
            .map(|i| ((i as f32 * 0.37 + seed).sin() * 0.5 + 0.5) * 0.3)
            .collect()
    }

    fn push(buf: &mut ReplayBuffer, k: usize, rng: &mut ChaCha8Rng) {
        let side = buf.side();
        let obs = image(side, k as f32);
        let next = image(side, k as f32 + 0.5);
        buf.push(
            &TransitionIn {
                obs: &obs,
                holding: k.is_multiple_of(2),
                action: [0.0, 0.8, -0.3, 0.1, 0.0],
                reward: k as f32,
                done: false,
                next_obs: &next,
                next_holding: false,
                is_expert: k < 2,
            },
            rng,
        )
        .unwrap();
    }

    #[test]
    fn depth_survives_compact_storage_within_its_quantum() {
        for d in [0.0, 0.013, 0.2, 0.3999] {
            assert!((decode_depth(encode_depth(d)) - d).abs() <= 0.5 / DEPTH_SCALE + 1e-7);
        }
        assert_eq!(decode_depth(encode_depth(1.0)), MAX_DEPTH_M);
    }

    #[test]
    fn fifo_evicts_the_oldest_and_counts_entries_like_the_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut buf = ReplayBuffer::new(15, 4, 4); // 3 real transitions
        for k in 0..5 {
            push(&mut buf, k, &mut rng);
        }
        assert_eq!((buf.len(), buf.entries()), (3, 15));
        let mut seen: Vec<f32> = (0..3).map(|s| buf.reward[s]).collect();
        seen.sort_by(f32::total_cmp);
        assert_eq!(seen, vec![2.0, 3.0, 4.0]);
    }

    #[test]
    fn sampling_is_uniform_over_entries_with_fixed_angles_per_copy() {
        // The reference stores 5 entries per transition and samples uniformly: each
        // (transition, version) pair must come up equally often, and a copy must always carry
        // the same angle (it is a stored rotated image, not a fresh augmentation).
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut buf = ReplayBuffer::new(20, 4, 4); // 4 real transitions, 20 entries
        for k in 0..4 {
            push(&mut buf, k, &mut rng);
        }
        let mut counts = std::collections::HashMap::new();
        let mut out = Batch::default();
        let draws = 40_000;
        buf.sample_into(draws, &mut rng, &mut out);
        for i in 0..draws {
            let key = (out.reward[i] as i32, out.angle[i].to_bits());
            *counts.entry(key).or_insert(0usize) += 1;
        }
        assert_eq!(
            counts.len(),
            20,
            "every entry is reachable, with one angle each"
        );
        let expected = draws as f64 / 20.0;
        let chi2: f64 = counts
            .values()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        // 19 degrees of freedom: the 99.9th percentile of chi-square is 43.8.
        assert!(chi2 < 43.8, "chi2 = {chi2}");
    }

    #[test]
    fn a_sampled_copy_is_the_stored_transition_rotated_by_its_angle() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let side = 16;
        let mut buf = ReplayBuffer::new(5, 4, side);
        push(&mut buf, 0, &mut rng);
        let mut out = Batch::default();
        buf.materialise(0, 3, &mut out);
        let theta = out.angle[0];
        assert!(theta > 0.0);
        let original: Vec<f32> = image(side, 0.0)
            .iter()
            .map(|&d| decode_depth(encode_depth(d)))
            .collect();
        let mut expect = vec![0.0; side * side];
        rotate_image(&original, side, theta, &mut expect);
        assert_eq!(out.obs, expect);
        assert_eq!(
            &out.action[..],
            &rotate_action([0.0, 0.8, -0.3, 0.1, 0.0], theta)[..]
        );
        assert_eq!((out.holding[0], out.is_expert[0]), (1.0, true));
    }

    #[test]
    fn prioritized_sampling_favours_expert_entries_and_rates_each_copy_on_its_own() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let params = PerParams {
            alpha: 1.0,
            eps: 0.01,
            expert_bonus: 1.0,
        };
        let mut buf = ReplayBuffer::new(20, 4, 4).prioritized(params);
        for k in 0..4 {
            push(&mut buf, k, &mut rng); // transitions 0 and 1 are expert
        }
        // Every entry once, with TD error 0; then one agent copy with a large one.
        let mut all = Batch::default();
        for entry in 0..20 {
            buf.materialise(entry / 5, entry % 5, &mut all);
        }
        buf.update_priorities(&all, &[0.0; 20]);
        let mut hot = Batch::default();
        buf.materialise(3, 2, &mut hot);
        buf.update_priorities(&hot, &[3.0]);

        let draws = 20_000;
        let mut out = Batch::default();
        buf.sample_into(draws, &mut rng, &mut out);
        let share = |pick: &dyn Fn(usize) -> bool| {
            (0..draws).filter(|&i| pick(i)).count() as f64 / draws as f64
        };
        // Priorities: 10 expert entries at 1.01, 9 agent entries at 0.01, one at 3.01.
        let total = 10.0 * 1.01 + 9.0 * 0.01 + 3.01;
        let expert = share(&|i| out.is_expert[i]);
        let hot_copy = share(&|i| out.entry[i] == 3 * 5 + 2);
        assert!(
            (expert - 10.1 / total).abs() < 0.02,
            "expert share {expert}"
        );
        assert!(
            (hot_copy - 3.01 / total).abs() < 0.02,
            "hot copy {hot_copy}"
        );
        // The hot copy keeps its own stored angle, not its original's or a sibling's.
        let i = (0..draws).find(|&i| out.entry[i] == 17).unwrap();
        assert_eq!(out.angle[i], hot.angle[0]);
        assert_ne!(hot.angle[0], 0.0);
    }

    /// A mark tells which slots the transitions stored since have replaced: none before
    /// the FIFO is full, then the oldest, around the ring.
    #[test]
    fn a_mark_tells_which_entries_later_transitions_replaced() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut buf = ReplayBuffer::new(20, 4, 4); // 4 slots of 5 entries
        for k in 0..3 {
            push(&mut buf, k, &mut rng);
        }
        let mark = buf.mark();
        assert!(!buf.replaced_any(mark, &(0..15).collect::<Vec<_>>()));
        push(&mut buf, 3, &mut rng); // into the free slot 3
        assert!(!buf.replaced_any(mark, &(0..15).collect::<Vec<_>>()));
        assert!(buf.replaced_any(mark, &[19]));
        let full = buf.mark();
        push(&mut buf, 4, &mut rng); // replaces slot 0
        assert!(buf.replaced_any(full, &[7, 3]), "entry 3 is slot 0's");
        assert!(!buf.replaced_any(full, &[5, 12, 19]));
        for k in 5..8 {
            push(&mut buf, k, &mut rng); // slots 1, 2, 3
        }
        assert!(buf.replaced_any(full, &[19]));
        assert!(buf.replaced_any(mark, &[0]), "a whole ring later");
    }

    /// Episodes of `len` steps from `workers` workers, interleaved step by step, each
    /// transition's next observation its successor's observation.
    fn interleaved(buf: &mut ReplayBuffer, workers: usize, len: usize, rng: &mut ChaCha8Rng) {
        let side = buf.side();
        let frame = |w: usize, t: usize| image(side, (w * 1000 + t) as f32 * 0.01);
        for t in 0..len {
            for w in 0..workers {
                let (obs, next) = (frame(w, t), frame(w, t + 1));
                let tr = TransitionIn {
                    obs: &obs,
                    holding: false,
                    action: [0.0; 5],
                    reward: (w * 1000 + t) as f32,
                    done: t + 1 == len,
                    next_obs: &next,
                    next_holding: false,
                    is_expert: false,
                };
                buf.push(&tr, rng).unwrap();
            }
        }
    }

    #[test]
    fn each_frame_is_stored_once_across_interleaved_workers_and_reads_back_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let side = 128;
        // Room for 60 transitions; 4 workers push 20-step episodes, 80 transitions in all.
        let mut buf = ReplayBuffer::new(60 * 5, 4, side);
        interleaved(&mut buf, 4, 20, &mut rng);
        assert_eq!(buf.len(), 60);
        // 60 live transitions of 4 chains: about 60 + 4 frames, never 120.
        assert!(
            buf.frames.allocated() <= 60 + 4 + 4,
            "{} frames",
            buf.frames.allocated()
        );
        let per_step = (buf.frames.bytes() + buf.len * (8 + 1 + 20 + 4 + 16)) / buf.len;
        assert!(per_step <= 36 * 1024, "{per_step} bytes per env step");
        // Every stored transition reads back its own frames.
        for slot in 0..buf.len {
            let mut out = Batch::default();
            buf.materialise(slot, 0, &mut out);
            let id = out.reward[0] as usize;
            let (w, t) = (id / 1000, id % 1000);
            let q = |img: Vec<f32>| -> Vec<f32> {
                img.iter().map(|&d| decode_depth(encode_depth(d))).collect()
            };
            assert_eq!(
                out.obs,
                q(image(side, (w * 1000 + t) as f32 * 0.01)),
                "obs of {w},{t}"
            );
            assert_eq!(
                out.next_obs,
                q(image(side, (w * 1000 + t + 1) as f32 * 0.01))
            );
        }
    }

    #[test]
    fn bad_transitions_are_rejected_not_stored() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut buf = ReplayBuffer::new(10, 4, 2);
        let ok = [0.1f32; 4];
        let nan = [0.1, f32::NAN, 0.1, 0.1];
        let t = |obs: &'static [f32], action: [f32; 5]| TransitionIn {
            obs,
            holding: false,
            action,
            reward: 0.0,
            done: true,
            next_obs: obs,
            next_holding: false,
            is_expert: false,
        };
        let ok: &'static [f32] = Box::leak(Box::new(ok));
        let nan: &'static [f32] = Box::leak(Box::new(nan));
        assert_eq!(
            buf.push(&t(nan, [0.0; 5]), &mut rng),
            Err(BufferError::NonFinite("observation"))
        );
        assert!(matches!(
            buf.push(&t(ok, [0.0, 1.5, 0.0, 0.0, 0.0]), &mut rng),
            Err(BufferError::ActionOutOfRange(_))
        ));
        assert!(matches!(
            buf.push(&t(&ok[..3], [0.0; 5]), &mut rng),
            Err(BufferError::WrongSize { side: 2, len: 3 })
        ));
        assert!(buf.is_empty());
        buf.push(&t(ok, [0.0; 5]), &mut rng).unwrap();
        assert_eq!(buf.len(), 1);
    }

    /// A transition whose next observation is its observation, action +x.
    fn still(obs: &[f32]) -> TransitionIn<'_> {
        TransitionIn {
            obs,
            holding: false,
            action: [0.0, 1.0, 0.0, 0.0, 0.0],
            reward: 0.5,
            done: false,
            next_obs: obs,
            next_holding: false,
            is_expert: false,
        }
    }

    #[test]
    fn a_drq_view_shifts_obs_and_next_obs_of_a_sample_by_the_same_offset() {
        let mut buf = ReplayBuffer::new(10, 0, 8);
        let obs = image(8, 0.0);
        let t = still(&obs);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        buf.push(&t, &mut rng).unwrap();
        let mut b = Batch::default();
        buf.sample_into(6, &mut rng, &mut b);
        let view = b.shifted(2, &mut rng);
        let offsets: Vec<(usize, usize)> = (0..6)
            .map(|i| {
                let at = i * 64..(i + 1) * 64;
                assert_eq!(view.obs[at.clone()], view.next_obs[at.clone()]);
                let mut out = vec![0.0; 64];
                let found = (0..4)
                    .flat_map(|r| (0..4).map(move |c| (r, c)))
                    .find(|&(r, c)| {
                        shift_image(&b.obs[at.clone()], 8, 2, r, c, &mut out);
                        out[..] == view.obs[at.clone()]
                    });
                found.expect("a shift by an offset in 0..4")
            })
            .collect();
        assert!(offsets.iter().any(|&o| o != offsets[0]), "{offsets:?}");
        assert_eq!((view.action, view.reward), (b.action, b.reward));
    }

    /// Where `window` (`out`×`out`) lies in the `side`×`side` image `src`.
    fn crop_offset(src: &[f32], side: usize, window: &[f32], out: usize) -> (usize, usize) {
        let mut cut = vec![0.0; out * out];
        (0..=side - out)
            .flat_map(|r| (0..=side - out).map(move |c| (r, c)))
            .find(|&(r, c)| {
                crop_image(src, side, r, c, out, &mut cut);
                cut[..] == window[..]
            })
            .expect("a window of the image")
    }

    #[test]
    fn rad_crops_obs_and_next_obs_at_one_offset_and_ferm_at_one_each() {
        let mut buf = ReplayBuffer::new(10, 0, 10);
        let obs = image(10, 0.0);
        buf.push(&still(&obs), &mut ChaCha8Rng::seed_from_u64(3))
            .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut b = Batch::default();
        buf.sample_into(16, &mut rng, &mut b);
        for (offsets, shared) in [
            (CropOffsets::Shared, true),
            (CropOffsets::Independent, false),
        ] {
            let view = b.cropped(6, offsets, &mut rng);
            assert_eq!(
                (view.side, view.obs.len(), view.next_obs.len()),
                (6, 16 * 36, 16 * 36)
            );
            let pairs: Vec<_> = (0..16)
                .map(|i| {
                    let (src, at) = (&b.obs[i * 100..(i + 1) * 100], i * 36..(i + 1) * 36);
                    let o = crop_offset(src, 10, &view.obs[at.clone()], 6);
                    let n = crop_offset(src, 10, &view.next_obs[at], 6);
                    (o, n)
                })
                .collect();
            assert_eq!(
                pairs.iter().all(|(o, n)| o == n),
                shared,
                "{offsets:?}: {pairs:?}"
            );
            assert!(
                pairs.iter().any(|p| p.0 != pairs[0].0),
                "fresh offsets: {pairs:?}"
            );
            assert!(
                pairs
                    .iter()
                    .all(|(o, n)| o.0.max(o.1).max(n.0).max(n.1) <= 4)
            );
            assert_eq!((&view.action, &view.holding), (&b.action, &b.holding));
        }
        // FERM's positives: obs alone, each a window at an offset of its own.
        let positives = b.cropped_obs(6, &mut rng);
        assert_eq!(positives.len(), 16 * 36);
        let at: Vec<_> = (0..16)
            .map(|i| {
                crop_offset(
                    &b.obs[i * 100..(i + 1) * 100],
                    10,
                    &positives[i * 36..(i + 1) * 36],
                    6,
                )
            })
            .collect();
        assert!(at.iter().any(|&o| o != at[0]), "fresh offsets: {at:?}");
    }

    #[test]
    fn rot_rad_turns_each_sample_by_its_own_angle_and_obs_with_next_obs() {
        let mut buf = ReplayBuffer::new(10, 0, 8);
        let obs = image(8, 0.0);
        let t = still(&obs);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        buf.push(&t, &mut rng).unwrap();
        let mut b = Batch::default();
        buf.sample_into(4, &mut rng, &mut b);
        let stored = b.clone();
        b.rotate_each(&mut rng);
        let mut angles = b.angle.clone();
        angles.dedup();
        assert_eq!(angles.len(), 4, "a fresh angle per sample: {angles:?}");
        let mut expect = vec![0.0; 64];
        for (i, &theta) in b.angle.iter().enumerate() {
            let at = i * 64..(i + 1) * 64;
            rotate_image(&stored.obs[at.clone()], 8, theta, &mut expect);
            assert_eq!(
                b.obs[at.clone()],
                expect[..],
                "sample {i} turned by its angle"
            );
            assert_eq!(
                b.next_obs[at.clone()],
                expect[..],
                "next obs turned with it"
            );
            let (sin, cos) = theta.sin_cos();
            assert!((b.action[i * 5 + 1] - cos).abs() < 1e-5);
            assert!((b.action[i * 5 + 2] - sin).abs() < 1e-5);
        }
    }
}
