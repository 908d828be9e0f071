//! A learner checkpoint's config, actor and critic, for the probe examples.

use equi::models::{SacActor, SacCritic};
use schemas::RunConfig;

pub struct Nets {
    pub cfg: RunConfig,
    pub actor: Box<dyn SacActor>,
    pub critic: Box<dyn SacCritic>,
}

pub fn load(path: &std::path::Path) -> anyhow::Result<Nets> {
    let state = learner::state::LearnerState::load(path)?;
    let cfg = RunConfig::from_toml_str(&state.config_toml, path)?;
    let net = equi::models::net_config(&cfg);
    let mut critic_vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let critic = equi::models::critic(&critic_vs.root(), &net)?;
    equi::params::load_flat(&mut critic_vs, &state.critic)?;
    let mut actor_vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let actor = equi::models::actor(&actor_vs.root(), &net)?;
    equi::params::load_flat(&mut actor_vs, &state.actor)?;
    Ok(Nets { cfg, actor, critic })
}
