//! Prioritized replay with an expert bonus: the sampling of the reference's SACfD buffer
//! (`per_expert_aug`, docs/REFERENCE.md §2.1; Schaul et al. 2016).
//!
//! Every buffer entry — each original transition and each of its rotated copies — has a
//! priority p and is drawn with probability p^α / Σ p^α. A new entry gets the largest
//! priority seen so far (so it is replayed soon); after an update a sampled entry's priority
//! becomes |δ| + ε, plus a bonus for expert entries, where δ is its TD error
//! ½(|Q1 − y| + |Q2 − y|).
//!
//! The reference also computes importance-sampling weights (β from 0.4 rising to 1) but never
//! passes them to the loss, so sampling is the only effect its PER has. We do the same and
//! compute no weights.

/// PER's settings.
#[derive(Clone, Copy, Debug, PartialEq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct PerParams {
    /// How strongly priorities skew sampling (0 would be uniform); the reference's 0.6.
    pub alpha: f64,
    /// Added to every |δ| so that no entry becomes unreachable; the reference's 1e-6.
    pub eps: f64,
    /// Added to the priority of expert entries; the reference's 1.
    pub expert_bonus: f64,
}

impl Default for PerParams {
    fn default() -> Self {
        PerParams {
            alpha: 0.6,
            eps: 1e-6,
            expert_bonus: 1.0,
        }
    }
}

/// The priorities of a fixed number of entries, in a sum tree: setting one and drawing one
/// both cost O(log n).
#[derive(Clone, Debug, PartialEq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct Priorities {
    params: PerParams,
    /// Largest priority (before the exponent) given so far; new entries get it.
    max_priority: f64,
    /// Leaves start at `leaves`; node i holds the sum of nodes 2i and 2i + 1.
    leaves: usize,
    tree: Vec<f64>,
}

impl Priorities {
    /// `entries` entries, all at priority 0 (unreachable) until [`Priorities::insert`]ed.
    pub fn new(entries: usize, params: PerParams) -> Self {
        let leaves = entries.max(1).next_power_of_two();
        Priorities {
            params,
            max_priority: 1.0,
            leaves,
            tree: vec![0.0; 2 * leaves],
        }
    }

    pub fn params(&self) -> PerParams {
        self.params
    }

    /// Entries this tree can hold.
    pub fn capacity(&self) -> usize {
        self.leaves
    }

    /// A new entry at `index`: the largest priority so far.
    pub fn insert(&mut self, index: usize) {
        self.set(index, self.max_priority.powf(self.params.alpha));
    }

    /// After an update: entry `index` had TD error `td_error`.
    pub fn update(&mut self, index: usize, td_error: f64, expert: bool) {
        let bonus = if expert {
            self.params.expert_bonus
        } else {
            0.0
        };
        let priority = td_error.abs() + self.params.eps + bonus;
        // A NaN TD error stops the learner elsewhere; never let it poison the tree.
        if !priority.is_finite() {
            return;
        }
        self.max_priority = self.max_priority.max(priority);
        self.set(index, priority.powf(self.params.alpha));
    }

    /// The entry whose cumulative-mass interval holds `u · total`, `u` in [0, 1).
    pub fn draw(&self, u: f64) -> usize {
        let mut mass = u * self.total();
        let mut node = 1;
        while node < self.leaves {
            let left = 2 * node;
            if mass < self.tree[left] || self.tree[left + 1] <= 0.0 {
                node = left;
            } else {
                mass -= self.tree[left];
                node = left + 1;
            }
        }
        node - self.leaves
    }

    /// Σ p^α over all entries.
    pub fn total(&self) -> f64 {
        self.tree[1]
    }

    /// Entry `index`'s p^α.
    pub fn weight(&self, index: usize) -> f64 {
        self.tree[self.leaves + index]
    }

    fn set(&mut self, index: usize, value: f64) {
        let mut node = self.leaves + index;
        self.tree[node] = value;
        // Recomputed from the children (not adjusted by the difference): no drift.
        while node > 1 {
            node /= 2;
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1];
        }
    }

    /// Checks a tree read back from a checkpoint.
    pub fn is_consistent(&self, entries: usize) -> bool {
        self.leaves.is_power_of_two()
            && self.leaves >= entries
            && self.tree.len() == 2 * self.leaves
            && self.tree.iter().all(|v| v.is_finite() && *v >= 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn draws_follow_the_priorities_to_the_power_alpha() {
        let params = PerParams {
            alpha: 0.6,
            eps: 0.0,
            expert_bonus: 1.0,
        };
        let mut p = Priorities::new(5, params);
        for i in 0..5 {
            p.insert(i);
        }
        // Entry 4 stays at the insertion priority 1; 0 and 2 are expert entries.
        let td = [0.5, 0.1, 0.0, 2.0];
        for (i, &d) in td.iter().enumerate() {
            p.update(i, d, i % 2 == 0);
        }
        let prio = [1.5f64, 0.1, 1.0, 2.0, 1.0];
        let expected: Vec<f64> = prio.iter().map(|v| v.powf(0.6)).collect();
        let total: f64 = expected.iter().sum();
        assert!((p.total() - total).abs() < 1e-12);

        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let draws = 100_000;
        let mut counts = [0usize; 5];
        for _ in 0..draws {
            counts[p.draw(rng.random())] += 1;
        }
        let chi2: f64 = counts
            .iter()
            .zip(&expected)
            .map(|(&c, &w)| {
                let e = w / total * draws as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum();
        // 4 degrees of freedom: the 99.9th percentile of chi-square is 18.5.
        assert!(chi2 < 18.5, "chi2 = {chi2}, counts {counts:?}");
    }

    #[test]
    fn new_entries_get_the_largest_priority_seen() {
        let mut p = Priorities::new(3, PerParams::default());
        p.insert(0);
        p.update(0, 3.0, false);
        p.insert(1);
        assert!((p.weight(1) - (3.0f64 + 1e-6).powf(0.6)).abs() < 1e-9);
        // Entry 2 was never inserted: it is never drawn, even at the top of the range.
        assert_eq!(p.weight(2), 0.0);
        assert_ne!(p.draw(0.999_999), 2);
        // Nor is a padding leaf past the entries.
        assert!(p.capacity() >= 3);
    }

    #[test]
    fn a_non_finite_td_error_leaves_the_tree_as_it_was() {
        let mut p = Priorities::new(2, PerParams::default());
        p.insert(0);
        p.insert(1);
        let before = p.clone();
        p.update(1, f64::NAN, true);
        assert_eq!(p, before);
        assert!(p.is_consistent(2));
    }
}
