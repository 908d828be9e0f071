//! The networks a run configuration (`schemas::RunConfig`'s `[network]`) asks for.

use super::{Architecture, NetConfig};

/// The `equi` networks a run configuration asks for.
pub fn net_config(cfg: &schemas::RunConfig) -> NetConfig {
    use crate::group::Group as G;
    use schemas::{Group, Model};
    let group = match cfg.network.group {
        Group::C4 => G::Cyclic(4),
        Group::C8 => G::Cyclic(8),
        Group::D4 => G::Dihedral(4),
        Group::D8 => G::Dihedral(8),
        Group::So2 => G::So2 { max_freq: 3 },
        Group::O2 => G::O2 { max_freq: 3 },
    };
    let equi = Architecture::Equivariant(group);
    let (actor_arch, critic_arch) = match cfg.network.model {
        Model::Equi => (equi, equi),
        Model::EquiActor => (equi, Architecture::Cnn),
        Model::EquiCritic => (Architecture::Cnn, equi),
        Model::Cnn => (Architecture::Cnn, Architecture::Cnn),
        Model::Ferm => (Architecture::Ferm, Architecture::Ferm),
    };
    NetConfig {
        actor_arch,
        critic_arch,
        n_hidden: i64::from(cfg.network.n_hidden),
        dtheta_sign: cfg.network.dtheta_sign,
        depth_offset: cfg.network.depth_offset,
        ..NetConfig::default()
    }
}
