//! The replay buffer's frame store: each depth image once, shared by the transitions that
//! use it. A transition's next observation is the following transition's observation (same
//! worker, same episode), so storing both per transition, as the reference does, keeps every
//! frame twice. Here a transition refers to two frames; a frame lives while a transition
//! refers to it, and its memory is reused after.
//!
//! Sharing needs no worker identity: an incoming observation is compared, byte for byte,
//! with the next observations of the last [`RECENT`] transitions (one per worker in a run of
//! up to that many workers). Equal bytes are the same frame; a miss only costs memory.

/// How many recent next-frames an observation is compared with (a run's most workers).
pub const RECENT: usize = schemas::MAX_WORKERS;

/// Frames per checkpoint segment ([`crate::segments`]): 8 MB of 128-pixel frames.
pub const SEGMENT_FRAMES: usize = 256;

/// Reference-counted fixed-size frames of 16-bit depth.
#[derive(Clone, Debug, Default, PartialEq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct Frames {
    /// Pixels per frame.
    pixels: usize,
    /// The pixels, frame after frame. Not in the checkpoint's archive: its segments hold them
    /// ([`crate::segments`]).
    #[rkyv(with = rkyv::with::Skip)]
    data: Vec<u16>,
    /// Per segment, whether its pixels changed since they were last saved.
    #[rkyv(with = rkyv::with::Skip)]
    changed: Vec<bool>,
    /// Transitions referring to each frame (0: free).
    refs: Vec<u8>,
    free: Vec<u32>,
    /// The next-frames of the last transitions, newest last.
    recent: Vec<u32>,
}

impl Frames {
    pub fn new(pixels: usize) -> Self {
        Frames {
            pixels,
            ..Frames::default()
        }
    }

    /// The frame `index`.
    pub fn get(&self, index: u32) -> &[u16] {
        let i = index as usize * self.pixels;
        &self.data[i..i + self.pixels]
    }

    /// A frame holding `pixels` as an observation: a recent next-frame with the same bytes,
    /// shared, or a new one.
    pub fn observation(&mut self, pixels: &[u16]) -> u32 {
        let hit = self
            .recent
            .iter()
            .rev()
            .copied()
            .find(|&i| self.refs[i as usize] > 0 && self.get(i) == pixels);
        match hit {
            Some(i) => {
                self.refs[i as usize] += 1;
                i
            }
            None => self.insert(pixels),
        }
    }

    /// A new frame holding `pixels` as a next observation, remembered for the next
    /// transitions' observations.
    pub fn next_observation(&mut self, pixels: &[u16]) -> u32 {
        let i = self.insert(pixels);
        if self.recent.len() == RECENT {
            self.recent.remove(0);
        }
        self.recent.push(i);
        i
    }

    fn insert(&mut self, pixels: &[u16]) -> u32 {
        debug_assert_eq!(pixels.len(), self.pixels);
        let i = match self.free.pop() {
            Some(i) => {
                let at = i as usize * self.pixels;
                self.data[at..at + self.pixels].copy_from_slice(pixels);
                self.refs[i as usize] = 1;
                i
            }
            None => {
                self.data.extend_from_slice(pixels);
                self.refs.push(1);
                (self.refs.len() - 1) as u32
            }
        };
        let segment = i as usize / SEGMENT_FRAMES;
        if self.changed.len() <= segment {
            self.changed.resize(segment + 1, true);
        }
        self.changed[segment] = true;
        i
    }

    /// How many segments the frames fill (the last one may be partial).
    pub fn segments(&self) -> usize {
        self.refs.len().div_ceil(SEGMENT_FRAMES)
    }

    /// The pixels of segment `s`.
    pub fn segment(&self, s: usize) -> &[u16] {
        let per = SEGMENT_FRAMES * self.pixels;
        &self.data[s * per..((s + 1) * per).min(self.data.len())]
    }

    /// Whether segment `s`'s pixels changed since [`Frames::saved`].
    pub fn changed(&self, s: usize) -> bool {
        self.changed.get(s).copied().unwrap_or(true)
    }

    /// Every segment is as last saved.
    pub fn saved(&mut self) {
        self.changed = vec![false; self.segments()];
    }

    /// The pixels read back from a checkpoint's segments, as saved.
    pub fn restore_pixels(&mut self, data: Vec<u16>) {
        self.data = data;
        self.saved();
    }

    /// A transition no longer refers to frame `index`.
    pub fn release(&mut self, index: u32) {
        let r = &mut self.refs[index as usize];
        *r = r.saturating_sub(1);
        if *r == 0 {
            self.free.push(index);
        }
    }

    /// Frames allocated (live and free).
    pub fn allocated(&self) -> usize {
        self.refs.len()
    }

    /// Bytes of frame memory.
    pub fn bytes(&self) -> usize {
        self.data.len() * 2 + self.refs.len() + self.free.len() * 4
    }

    /// Checks a store read back from a checkpoint against the references `uses` (each
    /// transition's two frames): every count right, every free frame unreferenced.
    pub fn validated(&self, uses: impl Iterator<Item = u32>) -> Result<(), String> {
        let n = self.refs.len();
        if self.data.len() != n * self.pixels {
            return Err(format!(
                "{} pixels for {n} frames of {}",
                self.data.len(),
                self.pixels
            ));
        }
        let mut counted = vec![0u32; n];
        for i in uses {
            let Some(c) = counted.get_mut(i as usize) else {
                return Err(format!("a transition refers to frame {i} of {n}"));
            };
            *c += 1;
        }
        let counts_agree = counted
            .iter()
            .zip(&self.refs)
            .all(|(&c, &r)| c == u32::from(r));
        let free_ok = self
            .free
            .iter()
            .all(|&i| (i as usize) < n && self.refs[i as usize] == 0)
            && self.free.len() == self.refs.iter().filter(|&&r| r == 0).count();
        if !(counts_agree && free_ok && self.recent.iter().all(|&i| (i as usize) < n)) {
            return Err("frame reference counts disagree with the transitions".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_observation_equal_to_a_recent_next_frame_is_shared_and_freed_last() {
        let mut f = Frames::new(3);
        let next = f.next_observation(&[1, 2, 3]);
        let obs = f.observation(&[1, 2, 3]);
        assert_eq!(obs, next);
        assert_eq!(f.allocated(), 1);
        let other = f.observation(&[1, 2, 4]);
        assert_ne!(other, next);
        f.release(next);
        assert_eq!(f.get(obs), &[1, 2, 3], "still referred to once");
        f.release(obs);
        // Freed: its memory holds the next new frame.
        let again = f.observation(&[9, 9, 9]);
        assert_eq!((again, f.allocated()), (next, 2));
        assert_eq!(f.get(other), &[1, 2, 4]);
    }

    #[test]
    fn a_freed_frame_is_never_shared() {
        let mut f = Frames::new(2);
        let next = f.next_observation(&[5, 5]);
        f.release(next);
        let obs = f.observation(&[5, 5]);
        // Reused memory, but as a new frame with one reference.
        assert_eq!(obs, next);
        f.validated([obs].into_iter()).unwrap();
    }
}
