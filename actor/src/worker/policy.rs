//! The policy a worker acts with: an `equi` actor whose weights arrive as a flat vector.

use equi::models::{NetConfig, OBS_SIDE, SacActor};
use schemas::{Action, Observation};
use tch::nn::VarStore;
use tch::{Kind, Tensor};

use crate::{Policy, PolicyError};

/// A stochastic or greedy policy backed by an `equi` actor whose weights arrive as a flat
/// vector (the bus format).
pub struct NetPolicy {
    vs: VarStore,
    actor: Box<dyn SacActor>,
    device: tch::Device,
    version: u64,
}

impl NetPolicy {
    pub fn new(net: &NetConfig, device: tch::Device) -> Result<Self, PolicyError> {
        let vs = VarStore::new(device);
        let actor = equi::models::actor(&vs.root(), net).map_err(PolicyError::new)?;
        actor.set_inference(true);
        Ok(NetPolicy {
            vs,
            actor,
            device,
            version: 0,
        })
    }

    /// The number of parameters the flat vector must have.
    pub fn param_count(&self) -> usize {
        equi::params::num_parameters(&self.vs) as usize
    }

    /// The version of the weights in use (0 = the random initialisation).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Loads published weights; refreshes the cached inference filters.
    pub fn load(&mut self, version: u64, params: &[f32]) -> Result<(), PolicyError> {
        equi::params::load_flat(&mut self.vs, params).map_err(PolicyError::new)?;
        // Re-entering inference mode drops filters expanded from the old weights.
        self.actor.set_inference(false);
        self.actor.set_inference(true);
        self.version = version;
        Ok(())
    }

    /// Loads weights saved as safetensors (the learner's `actor.safetensors`).
    pub fn load_file(&mut self, path: &std::path::Path) -> Result<(), PolicyError> {
        equi::params::load_safetensors(&mut self.vs, path).map_err(PolicyError::new)?;
        self.actor.set_inference(false);
        self.actor.set_inference(true);
        Ok(())
    }
}

/// `[1, 2, 128, 128]`: depth and the holding flag as a constant plane (docs/REFERENCE.md
/// §1.1). A larger map (the crop baselines' 142) gives its centre window, as their acting
/// does (§1.9).
pub fn obs_tensor(obs: &Observation, device: tch::Device) -> Tensor {
    let s = obs.side() as i64;
    let depth = Tensor::from_slice(obs.depth()).view([1, 1, s, s]);
    let plane = Tensor::full(
        [1, 1, s, s],
        f64::from(u8::from(obs.holding)),
        (Kind::Float, tch::Device::Cpu),
    );
    let x = Tensor::cat(&[depth, plane], 1);
    let (side, at) = (OBS_SIDE.min(s), (s - OBS_SIDE).max(0) / 2);
    x.narrow(2, at, side).narrow(3, at, side).to_device(device)
}

impl Policy for NetPolicy {
    fn act(&mut self, obs: &Observation, greedy: bool) -> Result<Action, PolicyError> {
        ActorPolicy {
            actor: self.actor.as_ref(),
            device: self.device,
        }
        .act(obs, greedy)
    }
}

/// A borrowed `equi` actor as a policy (a learner's, an example's), its weights not copied.
pub struct ActorPolicy<'a> {
    pub actor: &'a dyn SacActor,
    pub device: tch::Device,
}

impl Policy for ActorPolicy<'_> {
    fn act(&mut self, obs: &Observation, greedy: bool) -> Result<Action, PolicyError> {
        let x = obs_tensor(obs, self.device);
        let a = tch::no_grad(|| {
            if greedy {
                self.actor.greedy(&x)
            } else {
                self.actor.sample(&x).map(|s| s.action)
            }
        })
        .map_err(PolicyError::new)?;
        let v: Vec<f32> =
            Vec::<f32>::try_from(a.to_kind(Kind::Float).reshape([-1])).map_err(PolicyError::new)?;
        let mut arr = [0.0f32; 5];
        for (d, s) in arr.iter_mut().zip(&v) {
            *d = s.clamp(-1.0, 1.0);
        }
        Ok(Action::from_array(arr))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use equi::models::net_config;

    /// dθ of the greedy action on a random observation and on its mirror image.
    fn dtheta_and_mirrored(dtheta_sign: bool) -> (f64, f64) {
        let mut cfg = schemas::RunConfig::default();
        cfg.network.n_hidden = 8;
        cfg.network.dtheta_sign = dtheta_sign;
        let net = net_config(&cfg);
        tch::manual_seed(3);
        let vs = VarStore::new(tch::Device::Cpu);
        let actor = equi::models::actor(&vs.root(), &net).unwrap();
        let obs = Tensor::rand([1, 2, 128, 128], (Kind::Float, tch::Device::Cpu));
        let dtheta = |x: &Tensor| actor.greedy(x).unwrap().double_value(&[0, 4]);
        (dtheta(&obs), dtheta(&obs.flip([2])))
    }

    #[test]
    fn a_142_pixel_map_reaches_the_network_as_its_centre_128_window() {
        let depth: Vec<f32> = (0..142 * 142).map(|i| i as f32).collect();
        let obs = Observation::new(142, depth, true).unwrap();
        let x = obs_tensor(&obs, tch::Device::Cpu);
        assert_eq!(x.size(), [1, 2, 128, 128]);
        // Row 7, column 7 of the map is the window's first pixel; the plane is the flag.
        assert_eq!(x.double_value(&[0, 0, 0, 0]), (7 * 142 + 7) as f64);
        assert_eq!(x.double_value(&[0, 0, 127, 127]), (134 * 142 + 134) as f64);
        assert_eq!(x.double_value(&[0, 1, 5, 9]), 1.0);
    }

    #[test]
    fn network_dtheta_sign_makes_the_rotation_flip_in_a_mirror_image() {
        let (d, m) = dtheta_and_mirrored(true);
        assert!(d.abs() > 1e-3, "dθ {d} is too small to tell");
        assert!((d + m).abs() < 1e-4, "dθ {d}, mirrored {m}");
        let (d, m) = dtheta_and_mirrored(false);
        assert!(
            (d - m).abs() < 1e-4,
            "the reference's invariant dθ: {d}, mirrored {m}"
        );
    }
}
