//! The auxiliary equivariance loss (`sac_aux`) is zero for exactly equivariant networks under
//! a quarter turn and not for the CNN baseline: what it measures is equivariance, as the
//! paper defines it (each channel rotated as an image).
#![allow(clippy::unwrap_used)]

use equi::group::Group;
use equi::models::{self, Architecture, NetConfig};
use learner::sac::{actor_aux_loss, critic_aux_loss};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

#[test]
fn the_aux_loss_is_zero_for_the_equivariant_networks_and_not_for_the_cnn() {
    let _rng = equi::testing::torch_rng_lock();
    tch::manual_seed(21);
    let quarter = Group::Dihedral(4).element_at_angle(false, std::f64::consts::FRAC_PI_2);
    let depth = Tensor::rand([3, 1, 128, 128], (Kind::Float, Device::Cpu)) * 0.3;
    let obs = Tensor::cat(
        &[
            depth,
            Tensor::ones([3, 1, 128, 128], (Kind::Float, Device::Cpu)),
        ],
        1,
    );
    let action = Tensor::rand([3, 5], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let d4 = Architecture::Equivariant(Group::Dihedral(4));
    for (arch, equivariant) in [(d4, true), (Architecture::Cnn, false)] {
        let cfg = NetConfig {
            actor_arch: arch,
            critic_arch: arch,
            n_hidden: 8,
            compute: equi::nn::Compute::default(),
            ..NetConfig::default()
        };
        let vs = VarStore::new(Device::Cpu);
        let actor = models::actor(&(vs.root() / "actor"), &cfg).unwrap();
        let critic = models::critic(&(vs.root() / "critic"), &cfg).unwrap();
        let (q1, q2) = critic.forward(&obs, &action).unwrap();
        let scale = (q1.square().mean(Kind::Float).double_value(&[])).max(1e-12);
        let c = critic_aux_loss(&*critic, &obs, &action, (&q1, &q2), &quarter)
            .unwrap()
            .double_value(&[])
            / scale;
        let a = actor_aux_loss(&*actor, &obs, &quarter)
            .unwrap()
            .double_value(&[]);
        if equivariant {
            assert!(c < 1e-8 && a < 1e-8, "{arch:?}: critic {c}, actor {a}");
        } else {
            assert!(c > 1e-6 && a > 1e-8, "{arch:?}: critic {c}, actor {a}");
        }
    }
}
