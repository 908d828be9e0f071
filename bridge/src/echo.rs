//! Control commands cross hosts both ways, and a bridge's own local subscriber sees what it
//! published itself: [`Echo`] keeps it from sending those back.

use std::collections::{BTreeSet, VecDeque};

use schemas::Control;

/// The control commands this bridge published locally, so that its own subscriber, which
/// sees them too, does not send them back to the host they came from.
#[derive(Default)]
pub(crate) struct Echo {
    recent: VecDeque<(u64, u64, u32, u32)>,
    seen: BTreeSet<(u64, u64, u32, u32)>,
}

impl Echo {
    fn key(c: &Control) -> (u64, u64, u32, u32) {
        (c.stamp.run_id.0, c.nonce, c.command, c.target)
    }

    pub(crate) fn remember(&mut self, c: Control) {
        let k = Self::key(&c);
        if self.seen.insert(k) {
            self.recent.push_back(k);
        }
        while self.recent.len() > 256 {
            if let Some(old) = self.recent.pop_front() {
                self.seen.remove(&old);
            }
        }
    }

    pub(crate) fn ours(&self, c: &Control) -> bool {
        self.seen.contains(&Self::key(c))
    }
}
