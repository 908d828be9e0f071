//! The ranges of a run configuration's values, one section at a time, then the rules that
//! tie two sections together. Each failure names its key and says what would be valid.

use super::{
    Algorithm, BridgeConfig, BufferConfig, EnvConfig, Model, NetworkConfig, RunConfig, RunSection,
    SacConfig, SampleAugmentation,
};

impl RunConfig {
    /// Each section's own ranges, then the rules that tie two sections together.
    pub(super) fn validate(&self) -> Result<(), Invalid> {
        self.run.validate()?;
        self.env.validate()?;
        self.network.validate()?;
        self.sac.validate()?;
        self.buffer.validate()?;
        self.bridge.validate()?;
        if self.sac.pretrain_steps > 0 && self.env.expert_episodes == 0 {
            return Err((
                "sac.pretrain_steps",
                format!(
                    "trains on the demonstrations, but env.expert_episodes = 0: set it (20 in the \
                     paper) or set sac.pretrain_steps = 0 (got {})",
                    self.sac.pretrain_steps
                ),
            ));
        }
        self.validate_crops()
    }

    /// The 142-pixel maps are for the crop baselines alone, and they need them: RAD's crop
    /// (`buffer.sample_augmentation = "crop"`) and FERM (`sac.algorithm = "ferm"`, on the
    /// FERM networks) cut 128 windows out of them, and every network reads 128.
    fn validate_crops(&self) -> Result<(), Invalid> {
        let rad = self.buffer.sample_augmentation == SampleAugmentation::Crop;
        let ferm = self.sac.algorithm == Algorithm::Ferm;
        if ferm && self.network.model != Model::Ferm {
            return Err((
                "sac.algorithm",
                format!(
                    "\"ferm\" trains the FERM networks' contrastive encoder: set \
                     network.model = \"ferm\" (got \"{}\")",
                    self.network.model
                ),
            ));
        }
        if rad && ferm {
            return Err((
                "buffer.sample_augmentation",
                "\"crop\" with sac.algorithm = \"ferm\" would crop twice: FERM crops on its \
                 own; set it to \"none\""
                    .to_owned(),
            ));
        }
        let wants = if rad || ferm { 142 } else { 128 };
        if self.env.heightmap_size != wants {
            let why = if wants == 142 {
                "RAD's crop and FERM cut 128 windows out of 142-pixel maps"
            } else {
                "the networks read 128 pixels; 142 is for RAD's crop and FERM"
            };
            return Err((
                "env.heightmap_size",
                format!(
                    "must be {wants} here: {why} (got {})",
                    self.env.heightmap_size
                ),
            ));
        }
        Ok(())
    }
}

/// A key that failed validation and why.
type Invalid = (&'static str, String);

fn positive(key: &'static str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((key, format!("must be > 0, got {v}")))
    }
}

fn at_least_1(key: &'static str, v: u64) -> Result<(), Invalid> {
    if v >= 1 {
        Ok(())
    } else {
        Err((key, "must be at least 1".to_owned()))
    }
}

/// `v` in `(0, 1]`.
fn unit_interval(key: &'static str, v: f64) -> Result<(), Invalid> {
    if v > 0.0 && v <= 1.0 {
        Ok(())
    } else {
        Err((key, format!("must be in (0, 1], got {v}")))
    }
}

/// A finite `v >= 0`, described as `what`.
fn non_negative(key: &'static str, v: f64, what: &str) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err((key, format!("must be {what} >= 0, got {v}")))
    }
}

impl RunSection {
    fn validate(&self) -> Result<(), Invalid> {
        if !crate::is_valid_run_name(&self.name) {
            return Err((
                "run.name",
                format!(
                    "'{}' is not a valid run name (1-64 of letters, digits, '-', '_', '.')",
                    self.name
                ),
            ));
        }
        let workers = u64::from(self.workers);
        if workers == 0 || workers > crate::MAX_WORKERS as u64 {
            return Err((
                "run.workers",
                format!("must be in 1..={}, got {workers}", crate::MAX_WORKERS),
            ));
        }
        at_least_1("run.weights_every", self.weights_every)?;
        at_least_1("run.checkpoint_every", self.checkpoint_every)?;
        at_least_1("run.outbox_capacity", self.outbox_capacity)?;
        positive("run.stall_timeout_s", self.stall_timeout_s)
    }
}

impl BridgeConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.port == 0 {
            return Err(("bridge.port", "must be a port in 1..=65535, got 0".into()));
        }
        let h = &self.learner_host;
        if h.chars().any(|c| c.is_whitespace() || "/[]".contains(c)) {
            return Err((
                "bridge.learner_host",
                format!("'{h}' is not a host name or address (e.g. gpu-server or 10.0.0.2)"),
            ));
        }
        Ok(())
    }
}

impl EnvConfig {
    fn validate(&self) -> Result<(), Invalid> {
        at_least_1("env.max_episode_steps", self.max_episode_steps.into())?;
        if !matches!(self.heightmap_size, 128 | 142) {
            return Err((
                "env.heightmap_size",
                format!("must be 128 or 142, got {}", self.heightmap_size),
            ));
        }
        Ok(())
    }
}

impl NetworkConfig {
    fn validate(&self) -> Result<(), Invalid> {
        at_least_1("network.n_hidden", self.n_hidden.into())?;
        if !(self.depth_offset.is_finite() && self.depth_offset.abs() <= 1.0) {
            return Err((
                "network.depth_offset",
                format!(
                    "must be a depth in metres within [-1, 1] (0.1 centres the simulated \
                     heightmaps), got {}",
                    self.depth_offset
                ),
            ));
        }
        if self.depth_offset != 0.0 && self.model != Model::Equi {
            return Err((
                "network.depth_offset",
                format!(
                    "is implemented for model = \"equi\" only, not \"{}\": set it to 0",
                    self.model.name()
                ),
            ));
        }
        Ok(())
    }
}

impl SacConfig {
    fn validate(&self) -> Result<(), Invalid> {
        positive("sac.actor_lr", self.actor_lr)?;
        positive("sac.critic_lr", self.critic_lr)?;
        positive("sac.alpha_lr", self.alpha_lr)?;
        positive("sac.init_alpha", self.init_alpha)?;
        positive("sac.update_to_data", self.update_to_data)?;
        unit_interval("sac.gamma", self.gamma)?;
        unit_interval("sac.tau", self.tau)?;
        unit_interval("sac.encoder_tau", self.encoder_tau)?;
        if !(self.actor_average >= 0.0 && self.actor_average < 1.0) {
            return Err((
                "sac.actor_average",
                format!(
                    "must be in [0, 1) (0 = no average, 0.995 = about the last 200 steps), got {}",
                    self.actor_average
                ),
            ));
        }
        if !self.target_entropy.is_finite() {
            return Err(("sac.target_entropy", "must be finite".to_owned()));
        }
        at_least_1("sac.batch_size", self.batch_size.into())?;
        non_negative("sac.demo_loss_weight", self.demo_loss_weight, "a weight")?;
        non_negative(
            "sac.demo_dtheta_weight",
            self.demo_dtheta_weight,
            "a weight",
        )
    }
}

impl BufferConfig {
    fn validate(&self) -> Result<(), Invalid> {
        at_least_1("buffer.capacity", self.capacity)?;
        positive("buffer.per_alpha", self.per_alpha)?;
        positive("buffer.per_eps", self.per_eps)?;
        non_negative("buffer.per_expert_bonus", self.per_expert_bonus, "a bonus")
    }
}
