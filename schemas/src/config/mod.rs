//! Run configuration, read from TOML.
//!
//! Every struct denies unknown fields and defaults to the paper's settings (CoRL 2022 command
//! in `docs/REFERENCE.md` §2, §4.1), so an empty file reproduces the paper.
//! Errors name the file and the key. The sections are defined here; reading them is in
//! `load.rs`, their valid ranges in `validate.rs`.
//!
//! ```
//! let cfg = schemas::RunConfig::from_toml_str("[sac]\nbatch_size = 32\n", "inline.toml").unwrap();
//! assert_eq!(cfg.sac.batch_size, 32);
//! assert_eq!(cfg.sac.gamma, 0.99);
//! let err = schemas::RunConfig::from_toml_str("[sac]\nbatchsize = 32\n", "run.toml").unwrap_err();
//! assert!(err.to_string().contains("run.toml") && err.to_string().contains("sac.batchsize"));
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::env::Task;

mod load;
mod validate;

macro_rules! coded_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $v:ident = $code:literal => $s:literal,)+ }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $s)] $v = $code,)+
        }

        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$v),+];

            /// The variant with wire code `code`, if any.
            pub fn from_code(code: u32) -> Option<Self> {
                Self::ALL.iter().copied().find(|v| *v as u32 == code)
            }

            /// The name used in TOML and on the command line.
            pub fn name(self) -> &'static str {
                match self { $($name::$v => $s,)+ }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

coded_enum! {
    /// The symmetry group of the equivariant networks (docs/REFERENCE.md §1.1).
    Group {
        /// Rotations by multiples of 90°.
        C4 = 0 => "c4",
        /// Rotations by multiples of 45°.
        C8 = 1 => "c8",
        /// C4 and the flip world y → −y.
        D4 = 2 => "d4",
        /// C8 and the flip.
        D8 = 3 => "d8",
        /// All rotations, maximum frequency 3.
        So2 = 4 => "so2",
        /// All rotations and the flip, maximum frequency 3.
        O2 = 5 => "o2",
    }
}

coded_enum! {
    /// Which networks the agent uses (`--model` of the reference, docs/REFERENCE.md §1).
    Model {
        /// Equivariant actor and critic (`equi_both`).
        Equi = 0 => "equi",
        /// Equivariant actor, CNN critic.
        EquiActor = 1 => "equi_actor",
        /// CNN actor, equivariant critic.
        EquiCritic = 2 => "equi_critic",
        /// Plain CNN SAC (docs/REFERENCE.md §1.7).
        Cnn = 3 => "cnn",
        /// The FERM encoder (docs/REFERENCE.md §1.8).
        Ferm = 4 => "ferm",
    }
}

coded_enum! {
    /// The learning algorithm (`--alg` of the reference).
    Algorithm {
        /// Soft actor-critic.
        Sac = 0 => "sac",
        /// SAC from demonstrations: + an MSE to the expert action on expert samples.
        Sacfd = 1 => "sacfd",
        /// DrQ (docs/REFERENCE.md §1.9): SAC on K = M = 2 randomly shifted views of each
        /// sample, the target averaged over the views of s′, the losses over those of s.
        SacDrq = 2 => "sac_drq",
        /// SAC with the auxiliary equivariance loss as the paper defines it (docs/REFERENCE.md
        /// §3.3): both networks are pulled toward equivariance under a random rotation.
        SacAux = 4 => "sac_aux",
        /// FERM (docs/REFERENCE.md §1.8): SAC on the FERM networks (`network.model = "ferm"`),
        /// whose critic encoder also learns a contrastive (CURL) loss between two random
        /// 128 crops of the 142 maps (`env.heightmap_size = 142`); `sac.pretrain_steps` are
        /// contrastive updates on the demonstrations.
        Ferm = 5 => "ferm",
    }
}

coded_enum! {
    /// What the replay buffer adds on every `add` (docs/REFERENCE.md §3.1).
    BufferAugmentation {
        /// Only the original transition.
        None = 0 => "none",
        /// `aug_n` copies rotated by θ ~ U[0, 2π) (the paper's buffer augmentation).
        So2 = 1 => "so2",
    }
}

coded_enum! {
    /// How the replay buffer picks a batch's entries (docs/REFERENCE.md §2.1).
    Sampling {
        /// Uniformly with replacement (the reference's `aug` buffer, plain SAC).
        Uniform = 0 => "uniform",
        /// In proportion to priority^`per_alpha`, priority = |TD error| + `per_eps`, plus
        /// `per_expert_bonus` on expert entries (the reference's `per_expert_aug`, its SACfD
        /// buffer).
        Prioritized = 1 => "prioritized",
    }
}

coded_enum! {
    /// What is applied to each sampled batch (docs/REFERENCE.md §3.2).
    SampleAugmentation {
        None = 0 => "none",
        /// Rot-RAD: one fresh rotation per sample.
        So2 = 1 => "so2",
        /// RAD's crop (docs/REFERENCE.md §1.9): one random 128 × 128 window of the 142 × 142
        /// maps per sample, the same for its obs and next obs; acting reads the centre window.
        /// Needs `env.heightmap_size = 142`.
        Crop = 2 => "crop",
    }
}

coded_enum! {
    /// Where the next mini-batch is gathered while the update before it runs (the learner's
    /// `draw` module). The batches are the same bit for bit in every mode.
    Prefetch {
        /// On a thread of its own when the learner trains on a GPU; on the SGD thread on the
        /// CPU, whose cores the update's own threads use.
        Auto = 0 => "auto",
        /// Always on a thread of its own.
        On = 1 => "on",
        /// Always on the SGD thread, before the update.
        Off = 2 => "off",
    }
}

/// The whole configuration of one run. `[run]`, `[env]`, `[network]`, `[sac]`, `[buffer]`,
/// `[bridge]` sections; every key optional. The robot's own settings (addresses, workspace, safety
/// limits) are robot-worker's `robot.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub run: RunSection,
    pub env: EnvConfig,
    pub network: NetworkConfig,
    pub sac: SacConfig,
    pub buffer: BufferConfig,
    pub bridge: BridgeConfig,
}

/// Where the hosts of a run meet when its learner and its workers run on different hosts
/// (`bus-bridge`); a run on one host ignores this section. A resumed run may change it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// The learner's host, as the worker hosts reach it: a name or an address. Empty on the
    /// learner's own host.
    pub learner_host: String,
    /// The port the learner host's bridge listens on.
    pub port: u16,
    /// Folder holding the lab's key (`bus-bridge lab-key`). With it the hosts speak TLS and
    /// each proves that it holds the key; without it (empty) they speak plain TCP, for a
    /// closed network only.
    pub lab_key: String,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            learner_host: String::new(),
            port: 7447,
            lab_key: String::new(),
        }
    }
}

/// Naming, seeding and length of the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Bus namespace: every service is `equiloop/<name>/...`.
    pub name: String,
    /// Master seed: every random choice of every process derives from it.
    pub seed: u64,
    /// Number of actor workers.
    pub workers: u32,
    /// SGD updates after which the run ends (CoRL: 10,000).
    pub max_train_steps: u64,
    /// The learner publishes actor weights every this many SGD updates.
    pub weights_every: u64,
    /// The learner checkpoints every this many SGD updates (and on a clean stop); a
    /// transition is acknowledged once a checkpoint holds it. It also checkpoints whenever
    /// half of a worker's outbox awaits acknowledgement, so no interval can stall a run.
    pub checkpoint_every: u64,
    /// Transitions each worker keeps until acknowledged, to re-send after a learner restart
    /// (~128 KB each). Any size runs; a small one makes the learner checkpoint often (every
    /// half outbox of transitions).
    pub outbox_capacity: u64,
    /// Seconds without an SGD step or a stored transition, while a worker is alive, after
    /// which the learner reports a stall: what each side waits for and what to change. A
    /// stall in which the learner and every worker wait for each other ends the run.
    pub stall_timeout_s: f64,
    /// The learner also saves the actor every this many SGD updates, as
    /// `snapshots/actor_<step>.safetensors`, for a greedy-success learning curve (0: never).
    pub snapshot_every: u64,
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            name: "sim".to_owned(),
            seed: 0,
            workers: 1,
            max_train_steps: 10_000,
            weights_every: 1,
            checkpoint_every: 1_000,
            outbox_capacity: 2_048,
            stall_timeout_s: 60.0,
            snapshot_every: 0,
        }
    }
}

/// The environment and the expert phase. The action scale is the paper's and not a setting:
/// [`crate::PhysicalAction::DPOS_M`] (5 cm) and [`crate::PhysicalAction::DROT_RAD`] (π/4) per
/// step, in the simulator, the experts and on the robot alike.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub task: Task,
    /// Steps after which an episode times out (`--max_episode_steps=50`).
    pub max_episode_steps: u32,
    /// Successful expert episodes stored before training (`--planner_episode=20`).
    pub expert_episodes: u32,
    /// Height-map side in pixels: 128, or 142 for the crop baselines.
    pub heightmap_size: u32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            task: Task::BlockPicking,
            max_episode_steps: 50,
            expert_episodes: 20,
            heightmap_size: 128,
        }
    }
}

/// The networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub model: Model,
    /// Symmetry group of the equivariant parts.
    pub group: Group,
    /// Width `n_hidden` (64 in both reference branches).
    pub n_hidden: u32,
    /// Let dθ change sign under the group's reflections, as a rotation's direction does in a
    /// mirror image. The reference keeps it invariant (false), so a dihedral policy cannot
    /// turn toward the block's yaw in both a state and its mirror image.
    pub dtheta_sign: bool,
    /// Metres subtracted from the depth channel before the networks' first layer (0 = none,
    /// the reference). Centring the heightmap (about 0.1 m in the simulated tasks) keeps
    /// first-layer fields from starting dead on every input; equivariant models only.
    pub depth_offset: f64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            model: Model::Equi,
            group: Group::D4,
            n_hidden: 64,
            dtheta_sign: false,
            depth_offset: 0.0,
        }
    }
}

/// `section.key` → value (as written) of every `key = value` line of a flat, sectioned TOML
/// like [`RunConfig::to_toml`]'s: what two configs' texts are compared by, even when one of
/// them no longer parses (a checkpoint's of an older version).
pub fn toml_keys(toml: &str) -> BTreeMap<String, String> {
    let mut section = "";
    let mut out = BTreeMap::new();
    for line in toml.lines().map(str::trim) {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name;
        } else if let Some((k, v)) = line.split_once('=') {
            out.insert(format!("{section}.{}", k.trim()), v.trim().to_owned());
        }
    }
    out
}

/// SAC hyper-parameters (docs/REFERENCE.md §2.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    pub algorithm: Algorithm,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Adam learning rate of log α.
    pub alpha_lr: f64,
    /// Initial temperature α₀.
    pub init_alpha: f64,
    /// Target entropy, nats (−action dimension).
    pub target_entropy: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Soft target update rate τ, after every update.
    pub tau: f64,
    /// `ferm` only: the target (momentum) encoder's rate, the positives' encoder of the
    /// contrastive loss (0.05, FERM's).
    pub encoder_tau: f64,
    pub batch_size: u32,
    /// Updates start once the buffer holds this many transitions.
    pub training_offset: u64,
    /// SGD updates per env step the learner keeps (1 in the paper).
    pub update_to_data: f64,
    /// `sacfd` only: weight of the demonstration loss, the MSE between the actor's sampled
    /// action and the expert's on expert samples (the reference's `demon_w`, 1).
    pub demo_loss_weight: f64,
    /// The weight of dθ's squared error in the demonstration loss, the other components'
    /// being 1 (1, the reference).
    pub demo_dtheta_weight: f64,
    /// Whether the demonstration loss's dθ term counts on the buffer's rotated copies too
    /// (true, the reference) or on the stored transitions alone. A copy rotates the drawn
    /// fingers with the block, a view the arm never gives at an episode's start, where the
    /// expert turns by the block's yaw: with dθ fitted on every copy, a behaviour clone of
    /// Block Picking does not learn the turn; on the originals alone it does (measurements in
    /// docs/BENCHMARKS.md).
    pub demo_dtheta_rotated: bool,
    /// Decay β in [0, 1) of an exponential moving average of the actor's weights, updated
    /// after every SGD step (0 = off, the reference). When on, the run delivers the average
    /// (`actor.safetensors`, the snapshots, the greedy evaluation) and keeps the actor itself
    /// as `actor_online.safetensors`; the workers act with the actor itself either way.
    pub actor_average: f64,
    /// Updates on the demonstrations before the policy first acts (0 = none, the reference's
    /// SAC). Behaviour cloning of the actor: the demonstration loss, MSE(a ~ π(s), a_expert),
    /// with `pretrain_entropy` SAC's entropy term too, with the actor's Adam. For `ferm`
    /// instead: contrastive updates of the critic's encoder (1600 in FERM). They are not SGD
    /// steps: the update-to-data ratio and `run.max_train_steps` count only the SAC updates
    /// after them.
    pub pretrain_steps: u64,
    /// Whether the pre-training's loss keeps SAC's entropy term α₀ log π, the actor's SAC loss
    /// without Q (false = the demonstration loss alone). Alone, that loss shrinks the clone's
    /// spread toward nothing (entropy −50 nats on Block Picking) and SAC's first updates blow
    /// it up to the target entropy; with the term the clone starts SAC near its balance
    /// (entropy −4). Not in `quick`: it helped one seed and hurt another (docs/BENCHMARKS.md).
    pub pretrain_entropy: bool,
    /// The first SGD steps that train the critic alone (0 = none, the reference): the actor
    /// and α stay as they are (a cloned actor keeps acting as cloned) while the critic learns
    /// the values of the policy the workers act with, so that the actor does not start out
    /// following an untrained critic. They are SGD steps, counted by the rate limit and
    /// `run.max_train_steps`; each costs about half a full one.
    pub critic_warmup_steps: u64,
    /// Whether the actor's loss reads the critic as it was before this update's critic step,
    /// off that step's own forward pass (rlkit's order), instead of the critic just updated
    /// (false, the reference). It saves a second pass of the critic's encoder over the batch,
    /// about a tenth of an update on a CPU. Not in `quick`: it learned less on Block Picking
    /// (docs/BENCHMARKS.md).
    pub joint_update: bool,
    /// Whether the critic's target keeps the entropy term, y = r + γ (min Q′ − α log π′)
    /// (true, the reference), or backs up the return alone, y = r + γ min Q′ (jaxrl's
    /// `backup_entropy = False`). The actor's loss keeps α log π either way. With a clone's
    /// near-deterministic policy (entropy −10 to −40 nats) the term is −0.1 to −0.4 a step,
    /// larger than the task's reward share, so Q measures how peaked the policy is more than
    /// whether the grasp succeeds. Not in `quick`: it did not help on Block Picking
    /// (docs/BENCHMARKS.md).
    pub backup_entropy: bool,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            algorithm: Algorithm::Sac,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            alpha_lr: 1e-3,
            init_alpha: 1e-2,
            target_entropy: -5.0,
            gamma: 0.99,
            tau: 0.01,
            encoder_tau: 0.05,
            batch_size: 64,
            training_offset: 100,
            update_to_data: 1.0,
            demo_loss_weight: 1.0,
            demo_dtheta_weight: 1.0,
            demo_dtheta_rotated: true,
            actor_average: 0.0,
            pretrain_steps: 0,
            pretrain_entropy: false,
            critic_warmup_steps: 0,
            joint_update: false,
            backup_entropy: true,
        }
    }
}

/// The replay buffer (docs/REFERENCE.md §2.1, §3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BufferConfig {
    /// FIFO capacity in entries, augmented copies included.
    pub capacity: u64,
    pub augmentation: BufferAugmentation,
    /// Augmented copies per stored transition (`buffer_aug_n`).
    pub aug_n: u32,
    pub sample_augmentation: SampleAugmentation,
    pub sampling: Sampling,
    /// `prioritized` only: the exponent α of the priorities (0.6).
    pub per_alpha: f64,
    /// `prioritized` only: added to every |TD error| (1e-6).
    pub per_eps: f64,
    /// `prioritized` only: added to the priority of expert entries (1).
    pub per_expert_bonus: f64,
    /// Where the next batch is gathered; a run may resume with another setting.
    pub prefetch: Prefetch,
}

impl Default for BufferConfig {
    fn default() -> Self {
        BufferConfig {
            capacity: 100_000,
            augmentation: BufferAugmentation::So2,
            aug_n: 4,
            sample_augmentation: SampleAugmentation::None,
            sampling: Sampling::Uniform,
            per_alpha: 0.6,
            per_eps: 1e-6,
            per_expert_bonus: 1.0,
            prefetch: Prefetch::Auto,
        }
    }
}

/// A configuration that cannot be used; the message names the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read: check the path.
    #[error("config {}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type: fix the key named.
    #[error("config {}: key '{key}': {message}", path.display())]
    Parse {
        path: PathBuf,
        key: String,
        message: String,
    },
    /// A value outside its range: fix the key named.
    #[error("config {}: key '{key}': {message}", path.display())]
    Invalid {
        path: PathBuf,
        key: &'static str,
        message: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_keys_names_every_value_by_its_section() {
        let mut cfg = RunConfig::default();
        cfg.sac.pretrain_entropy = true;
        cfg.run.name = "a_run".to_owned();
        let keys = toml_keys(&cfg.to_toml());
        assert_eq!(keys["sac.pretrain_entropy"], "true");
        assert_eq!(keys["run.name"], "\"a_run\"");
        assert_eq!(keys["network.n_hidden"], cfg.network.n_hidden.to_string());
        assert_eq!(
            toml_keys("[a]\nx = 1\n\n[b]\nx = \"p = q\"\n"),
            BTreeMap::from([
                ("a.x".to_owned(), "1".to_owned()),
                ("b.x".to_owned(), "\"p = q\"".to_owned())
            ])
        );
    }

    #[test]
    fn overrides_apply_on_top_of_the_file_and_bad_ones_name_the_key() {
        let cfg = RunConfig::with_overrides(
            None,
            &[
                "env.task=block_pushing".into(),
                "run.workers = 3".into(),
                "sac.actor_lr=3e-4".into(),
            ],
        )
        .unwrap();
        assert_eq!(cfg.env.task, Task::BlockPushing);
        assert_eq!(cfg.run.workers, 3);
        assert_eq!(cfg.sac.actor_lr, 3e-4);
        let err = RunConfig::with_overrides(None, &["sac.lrr=1".into()]).unwrap_err();
        assert!(err.to_string().contains("lrr"), "{err}");
        let err = RunConfig::with_overrides(None, &["workers=1".into()]).unwrap_err();
        assert!(err.to_string().contains("section.key"), "{err}");
    }

    #[test]
    fn an_empty_file_gives_the_papers_settings() {
        let c = RunConfig::from_toml_str("", "empty.toml").unwrap();
        assert_eq!(c, RunConfig::default());
        assert_eq!(
            (c.sac.actor_lr, c.sac.critic_lr, c.sac.alpha_lr),
            (1e-3, 1e-3, 1e-3)
        );
        assert_eq!((c.sac.init_alpha, c.sac.target_entropy), (0.01, -5.0));
        assert_eq!((c.sac.gamma, c.sac.tau, c.sac.batch_size), (0.99, 0.01, 64));
        assert_eq!((c.buffer.capacity, c.buffer.aug_n), (100_000, 4));
        assert_eq!(c.buffer.augmentation, BufferAugmentation::So2);
        assert_eq!((c.env.expert_episodes, c.env.max_episode_steps), (20, 50));
        assert_eq!(
            (c.network.n_hidden, c.network.group, c.network.model),
            (64, Group::D4, Model::Equi)
        );
        assert_eq!(c.env.task, Task::BlockPicking);
    }

    #[test]
    fn the_defaults_round_trip_through_toml() {
        let c = RunConfig {
            network: NetworkConfig {
                group: Group::C8,
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(RunConfig::from_toml_str(&c.to_toml(), "x.toml").unwrap(), c);
    }

    #[test]
    fn unknown_keys_and_sections_name_the_key_and_the_file() {
        let e = RunConfig::from_toml_str("[sac]\ngamma = 0.9\nlrr = 1.0\n", "cfg/run.toml")
            .unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("cfg/run.toml") && m.contains("'sac.lrr'") && m.contains("unknown field"),
            "{m}"
        );
        let e = RunConfig::from_toml_str("[optimizer]\nlr = 1.0\n", "a.toml").unwrap_err();
        assert!(e.to_string().contains("optimizer"), "{e}");
    }

    #[test]
    fn wrong_types_and_names_name_the_key() {
        let e = RunConfig::from_toml_str("[network]\ngroup = 'd5'\n", "a.toml").unwrap_err();
        assert!(e.to_string().contains("network.group"), "{e}");
        let e = RunConfig::from_toml_str("[sac]\nbatch_size = 'big'\n", "a.toml").unwrap_err();
        assert!(e.to_string().contains("sac.batch_size"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_refused_with_their_key() {
        for (text, key) in [
            ("[sac]\ngamma = 1.5", "sac.gamma"),
            ("[sac]\nactor_lr = 0.0", "sac.actor_lr"),
            ("[sac]\nactor_average = 1.0", "sac.actor_average"),
            ("[sac]\ndemo_loss_weight = -1.0", "sac.demo_loss_weight"),
            ("[sac]\ndemo_dtheta_weight = -0.5", "sac.demo_dtheta_weight"),
            ("[network]\ndepth_offset = 2.0", "network.depth_offset"),
            (
                "[network]\nmodel = \"cnn\"\ndepth_offset = 0.1",
                "network.depth_offset",
            ),
            (
                "[sac]\npretrain_steps = 100\n[env]\nexpert_episodes = 0",
                "sac.pretrain_steps",
            ),
            ("[run]\nworkers = 0", "run.workers"),
            ("[run]\nname = 'a/b'", "run.name"),
            ("[bridge]\nport = 0", "bridge.port"),
            (
                "[bridge]\nlearner_host = 'tcp/gpu:7447'",
                "bridge.learner_host",
            ),
            ("[env]\nheightmap_size = 100", "env.heightmap_size"),
            ("[env]\nheightmap_size = 142", "env.heightmap_size"),
            (
                "[buffer]\nsample_augmentation = \"crop\"",
                "env.heightmap_size",
            ),
            (
                "[sac]\nalgorithm = \"ferm\"\n[env]\nheightmap_size = 142",
                "sac.algorithm",
            ),
            (
                "[sac]\nalgorithm = \"ferm\"\n[network]\nmodel = \"ferm\"\n\
                 [env]\nheightmap_size = 142\n[buffer]\nsample_augmentation = \"crop\"",
                "buffer.sample_augmentation",
            ),
            ("[sac]\nencoder_tau = 0.0", "sac.encoder_tau"),
            ("[buffer]\nper_alpha = 0.0", "buffer.per_alpha"),
            (
                "[buffer]\nper_expert_bonus = -1.0",
                "buffer.per_expert_bonus",
            ),
        ] {
            let e = RunConfig::from_toml_str(text, "r.toml").unwrap_err();
            assert!(
                matches!(e, ConfigError::Invalid { .. }) && e.to_string().contains(key),
                "{text}: {e}"
            );
        }
    }

    #[test]
    fn a_missing_file_names_the_path() {
        let e = RunConfig::from_file(std::path::Path::new("/nonexistent/run.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/run.toml"), "{e}");
    }

    #[test]
    fn coded_enums_round_trip() {
        for g in Group::ALL {
            assert_eq!(Group::from_code(*g as u32), Some(*g));
        }
        assert_eq!(Model::from_code(99), None);
        assert_eq!(Algorithm::Sacfd.name(), "sacfd");
    }
}
