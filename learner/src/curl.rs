//! FERM's contrastive loss (CURL; Laskin et al. 2020; docs/REFERENCE.md §1.8): the critic's
//! encoder learns to tell a crop of an observation from the crops of the batch's others.
//!
//! For anchors z_a (the critic encoder's features of one crop of each obs) and positives z_p
//! (the target encoder's of another crop of the same obs, no gradient), the logits are
//! z_a W z_pᵀ with a learned W, less each row's maximum, and the loss is the cross-entropy
//! of each row against its own column: sample i's positive is the right match, the other
//! samples' the negatives.

use tch::{Kind, Tensor, nn};

/// The learned bilinear W, `[dim, dim]`, in `vs` (the critic's store: it trains with the
/// critic's Adam and is checkpointed with it). Uniform in [0, 1) as CURL initialises it.
pub fn bilinear(vs: &nn::VarStore, dim: i64) -> Tensor {
    vs.root().var(
        "curl_w",
        &[dim, dim],
        nn::Init::Uniform { lo: 0.0, up: 1.0 },
    )
}

/// The contrastive loss of `anchor` `[B, dim]` against `positive` `[B, dim]`.
pub fn contrastive_loss(w: &Tensor, anchor: &Tensor, positive: &Tensor) -> Tensor {
    let positive = positive.detach();
    let logits = anchor.matmul(&w.matmul(&positive.transpose(0, 1)));
    let logits = &logits - logits.amax([1i64].as_slice(), true).detach();
    let labels = Tensor::arange(anchor.size()[0], (Kind::Int64, anchor.device()));
    logits.cross_entropy_for_logits(&labels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn matching_pairs_score_lower_than_shuffled_ones() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let w = bilinear(&vs, 32);
        w.detach()
            .copy_(&Tensor::eye(32, (Kind::Float, Device::Cpu)));
        let z = Tensor::randn([8, 32], (Kind::Float, Device::Cpu)) * 3.0;
        let matched = contrastive_loss(&w, &z, &z).double_value(&[]);
        let shuffled = contrastive_loss(&w, &z, &z.roll([1], [0])).double_value(&[]);
        assert!(matched < 0.5 && shuffled > 2.0, "{matched} {shuffled}");
    }
}
