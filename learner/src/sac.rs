//! Soft Actor-Critic as the reference implements it (Haarnoja et al. 2018; Wang et al.,
//! CoRL 2022; `docs/REFERENCE.md` §2), over any actor and twin-Q critic — the equivariant
//! networks of `equi` or the CNN baseline.
//!
//! The networks are `equi`'s [`SacActor`] and [`SacCritic`]. One update, top to bottom:
//! 1. critic: L = MSE(Q1, y) + MSE(Q2, y) with
//!    y = r + (1 − done)·γ·(min Q_target(s′, a′) − α log π(a′|s′)), a′ ~ π(·|s′) — or, with
//!    `backup_entropy` off (not in the reference; jaxrl's knob), without the −α log π′ term;
//! 2. actor: L = mean(α log π(a|s) − min(Q1, Q2)(s, a)), a ~ π(·|s) reparameterised, with the
//!    critic just updated — or, with `joint_update` (not in the reference; rlkit's order), with
//!    the critic before step 1's Adam step, read off step 1's own encoder pass, which saves a
//!    second pass of the critic's encoder over s (~10 % of an update);
//! 3. temperature: L = −mean(log α · (log π + H_target)), detached log π;
//! 4. target: θ′ ← (1 − τ) θ′ + τ θ after every update.
//!
//! [`Sac::update_critic`] is steps 1 and 4 alone: the critic warm-up (`sac.critic_warmup_steps`,
//! not in the reference), in which the critic learns the values of the policy the workers act
//! with before that policy starts to follow it.
//!
//! SAC + the auxiliary equivariance loss (`sac_aux`) adds to steps 1 and 2 the losses of
//! [`critic_aux_loss`] and [`actor_aux_loss`] under a fresh rotation each.
//!
//! DrQ (`sac_drq`, docs/REFERENCE.md §1.9) is the same update on a batch of V shifted views
//! of each sample stacked along the batch ([`BatchTensors::from_views`]): step 1's target is
//! the mean of y over the V views of s′, its loss and step 2's the mean over the views of s.
//!
//! FERM (`ferm`, docs/REFERENCE.md §1.8) adds to step 1's loss [`crate::curl`]'s contrastive
//! loss of the critic's features of s against the target encoder's of a second crop of s
//! ([`BatchTensors::positive`]), and moves the target's encoder at its own rate
//! (`encoder_tau`). The reference takes a second Adam step over the encoder for that loss,
//! after the actor's, on a third crop as the anchor; here one step trains on the sum, the
//! critic's crop the anchor. The actor's convs are the critic's
//! ([`Sac::tie_actor_convs`]): copied in after every critic step, never trained by the actor.
//! Its pre-training is [`Sac::contrastive_step`].
//!
//! Not in the reference: with `sac.actor_average` = β > 0, [`Sac::average_actor`] keeps φ̄,
//! an exponential moving average of the actor's weights φ over the updates so far, and that
//! is the policy a run delivers. The workers act with φ itself, so SAC still collects with
//! its current policy; the average only smooths what is evaluated and deployed.

use equi::field::transform_image;
use equi::group::{Element, Group};
use equi::models::{SacActor, SacCritic, act_on_action};
use schemas::config::{Algorithm, SacConfig};
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::buffer::Batch;

/// SAC's hyperparameters; the defaults are the paper's (docs/REFERENCE.md §2.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SacHyper {
    pub lr_actor: f64,
    pub lr_critic: f64,
    /// The reference hard-codes 1e-3 for the temperature's Adam.
    pub lr_alpha: f64,
    pub alpha0: f64,
    /// −(action dimension) = −5.
    pub target_entropy: f64,
    pub gamma: f64,
    pub tau: f64,
    /// SACfD's demonstration loss weight (0 = plain SAC): the actor's loss gains
    /// `demo_weight · MSE(a ~ π(s), a_expert)` over the batch's expert samples.
    pub demo_weight: f64,
    /// The weight of dθ's squared error within the demonstration loss (the others' is 1).
    pub demo_dtheta_weight: f64,
    /// Whether the demonstration loss's dθ term counts on rotated copies (true) or on the
    /// stored transitions alone.
    pub demo_dtheta_rotated: bool,
    /// Decay β of the actor's weight average (0 = none, the reference).
    pub actor_average: f64,
    /// Whether the pre-training's clone loss keeps SAC's entropy term α log π.
    pub pretrain_entropy: bool,
    /// SAC + the auxiliary equivariance loss (`sac_aux`): each update the critic's loss gains
    /// MSE(Q(g·s, g·a), Q(s, a)) per head and the actor's MSE(π̄(g·s), g·π̄(s)) (π̄ the greedy
    /// action, the target detached), for one rotation g ~ U[0, 2π) each ([`critic_aux_loss`],
    /// [`actor_aux_loss`]).
    pub equivariance_aux: bool,
    /// Whether the actor's loss reads the critic before this update's critic step (from that
    /// step's own forward pass) instead of after it.
    pub joint_update: bool,
    /// Whether the critic's target keeps −α log π′ (the reference) or backs up the return
    /// alone.
    pub backup_entropy: bool,
    /// FERM: the critic's loss gains the contrastive loss on the batch's positives.
    pub contrastive: bool,
    /// FERM: the target encoder's soft-update rate (its Q heads' stays `tau`).
    pub encoder_tau: f64,
}

impl From<&SacConfig> for SacHyper {
    /// The configuration's values; the demonstration loss only for SACfD.
    fn from(c: &SacConfig) -> Self {
        SacHyper {
            lr_actor: c.actor_lr,
            lr_critic: c.critic_lr,
            lr_alpha: c.alpha_lr,
            alpha0: c.init_alpha,
            target_entropy: c.target_entropy,
            gamma: c.gamma,
            tau: c.tau,
            demo_weight: if c.algorithm == Algorithm::Sacfd {
                c.demo_loss_weight
            } else {
                0.0
            },
            demo_dtheta_weight: c.demo_dtheta_weight,
            demo_dtheta_rotated: c.demo_dtheta_rotated,
            actor_average: c.actor_average,
            pretrain_entropy: c.pretrain_entropy,
            equivariance_aux: c.algorithm == Algorithm::SacAux,
            joint_update: c.joint_update,
            backup_entropy: c.backup_entropy,
            contrastive: c.algorithm == Algorithm::Ferm,
            encoder_tau: c.encoder_tau,
        }
    }
}

impl Default for SacHyper {
    /// The paper's values (`SacConfig::default()`: plain SAC).
    fn default() -> Self {
        SacHyper::from(&SacConfig::default())
    }
}

/// What one update measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    /// Step 1's loss: the TD errors', plus the auxiliary (`sac_aux`) or the contrastive
    /// (`ferm`, about ln B at first) loss.
    pub critic_loss: f64,
    /// The actor's and the temperature's losses; None on a critic-only update.
    pub actor_loss: Option<f64>,
    pub alpha_loss: Option<f64>,
    /// α after the update.
    pub alpha: f64,
    /// −mean log π of the actor's samples: the policy's entropy estimate, nats (None on a
    /// critic-only update).
    pub entropy: Option<f64>,
    /// Mean min(Q1, Q2) of the batch's stored (s, a), before the update.
    pub q_mean: f64,
    /// SACfD's demonstration loss before `demo_weight`: the mean squared distance of the
    /// actor's sampled actions from the expert's over the batch's expert samples (dθ's term
    /// as `demo_dtheta_*` say; None without any, or on a critic-only update), measured
    /// whether or not `demo_weight` trains on it.
    pub demo_loss: Option<f64>,
}

/// One update's measurements and its per-sample TD errors ½(|Q1 − y| + |Q2 − y|), before
/// the update, for prioritized replay.
#[derive(Clone, Debug, PartialEq)]
pub struct Update {
    pub stats: UpdateStats,
    pub td_error: Vec<f32>,
}

/// Step 1's forward pass, before the critic's Adam step: its loss, the encoder's features of
/// s, the mean min(Q1, Q2) of the stored actions and the per-sample TD errors (on the device).
struct CriticPass {
    loss: Tensor,
    features: Tensor,
    q_mean: Tensor,
    td_error: Tensor,
}

/// `scalars`' values and `td_error`'s, read back from the device in one copy: a read of each
/// would wait for the device once per value.
fn read_back(scalars: &[&Tensor], td_error: &Tensor) -> Result<(Vec<f64>, Vec<f32>), SacError> {
    let mut parts: Vec<Tensor> = scalars
        .iter()
        .map(|t| t.detach().to_kind(Kind::Float).reshape([1]))
        .collect();
    parts.push(td_error.detach().to_kind(Kind::Float).reshape([-1]));
    let all = Vec::<f32>::try_from(Tensor::f_cat(&parts, 0)?.to_device(Device::Cpu))?;
    let (values, td_error) = all.split_at(scalars.len());
    Ok((
        values.iter().map(|&v| f64::from(v)).collect(),
        td_error.to_vec(),
    ))
}

/// What one behaviour-cloning update measured, before the update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloneStep {
    /// SACfD's demonstration loss before `demo_weight`.
    pub demo_loss: f64,
    /// −mean log π of the actor's samples, nats.
    pub entropy: f64,
}

/// A mini-batch on the learner's device.
pub struct BatchTensors {
    /// `[B, 2, S, S]`: depth (metres) and the holding flag tiled as a plane
    /// (docs/REFERENCE.md §1.1).
    pub obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub done: Tensor,
    pub next_obs: Tensor,
    /// `[B, 1]`: 1 for expert (demonstration) samples, 0 for the agent's.
    pub expert: Tensor,
    /// How many of `expert` are 1, counted on the host: the demonstration loss needs it, and
    /// reading it back from the device would cost a sync every update.
    pub n_expert: usize,
    /// `[B, 1]`: 1 for stored transitions, 0 for the buffer's rotated copies.
    pub original: Tensor,
    /// How many views of each sample the rows hold, view-major: B = views × samples (1
    /// but for DrQ).
    pub views: i64,
    /// FERM's positives `[B, 2, S, S]`: another crop of each obs, with its holding plane.
    pub positive: Option<Tensor>,
}

/// `t` on `device`: on a GPU copied from pinned memory, without waiting for the copy (the
/// device orders it before the kernels that read it); on the CPU `t` itself.
fn onto(t: Tensor, device: Device) -> Tensor {
    if device == Device::Cpu {
        return t;
    }
    match t.f_pin_memory(device) {
        Ok(pinned) => pinned.to_device_(device, pinned.kind(), true, false),
        Err(_) => t.to_device(device),
    }
}

impl BatchTensors {
    pub fn from_batch(b: &Batch, device: Device) -> Self {
        let (n, s) = (b.len as i64, b.side as i64);
        let stack = |depth: &[f32], holding: &[f32]| {
            let depth = Tensor::from_slice(depth).view([n, 1, s, s]);
            let plane = Tensor::from_slice(holding)
                .view([n, 1, 1, 1])
                .expand([n, 1, s, s], false);
            onto(Tensor::cat(&[depth, plane], 1), device)
        };
        let rows = |v: &[f32], width: i64| onto(Tensor::from_slice(v).view([n, width]), device);
        let flags = |f: &[bool]| {
            let f: Vec<f32> = f.iter().map(|&x| f32::from(u8::from(x))).collect();
            rows(&f, 1)
        };
        BatchTensors {
            obs: stack(&b.obs, &b.holding),
            next_obs: stack(&b.next_obs, &b.next_holding),
            action: rows(&b.action, 5),
            reward: rows(&b.reward, 1),
            done: rows(&b.done, 1),
            expert: flags(&b.is_expert),
            n_expert: b.is_expert.iter().filter(|&&e| e).count(),
            original: flags(&b.angle.iter().map(|&t| t == 0.0).collect::<Vec<_>>()),
            views: 1,
            positive: (!b.positive.is_empty()).then(|| stack(&b.positive, &b.holding)),
        }
    }

    /// DrQ's batch: the views of the same samples (each a [`Batch::shifted`] copy) stacked
    /// view by view.
    pub fn from_views(views: &[Batch], device: Device) -> Self {
        let each: Vec<BatchTensors> = views.iter().map(|b| Self::from_batch(b, device)).collect();
        let cat = |f: fn(&BatchTensors) -> &Tensor| {
            Tensor::cat(&each.iter().map(f).collect::<Vec<_>>(), 0)
        };
        BatchTensors {
            obs: cat(|t| &t.obs),
            action: cat(|t| &t.action),
            reward: cat(|t| &t.reward),
            done: cat(|t| &t.done),
            next_obs: cat(|t| &t.next_obs),
            expert: cat(|t| &t.expert),
            n_expert: each.iter().map(|t| t.n_expert).sum(),
            original: cat(|t| &t.original),
            views: each.len() as i64,
            positive: None,
        }
    }
}

/// The mean of `x` `[views × B, 1]` over the views of each sample: `[B, 1]`.
fn per_sample_mean(x: &Tensor, views: i64) -> Tensor {
    if views == 1 {
        return x.shallow_clone();
    }
    x.view([views, -1, 1]).mean_dim(0, false, Kind::Float)
}

/// [`per_sample_mean`] repeated for each view: DrQ's target.
fn mean_over_views(x: &Tensor, views: i64) -> Tensor {
    if views == 1 {
        return x.shallow_clone();
    }
    per_sample_mean(x, views).repeat([views, 1])
}

/// The learner's networks, target, temperature and optimisers.
pub struct Sac<A: ?Sized, C: ?Sized> {
    pub hyper: SacHyper,
    pub actor: Box<A>,
    pub actor_vs: nn::VarStore,
    /// The exponential moving average of the actor's weights, when `hyper.actor_average` > 0:
    /// the same variables as `actor_vs`, never trained.
    pub actor_average_vs: Option<nn::VarStore>,
    pub critic: Box<C>,
    pub critic_vs: nn::VarStore,
    pub target: Box<C>,
    pub target_vs: nn::VarStore,
    pub log_alpha: Tensor,
    pub alpha_vs: nn::VarStore,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
    /// FERM's contrastive W, a variable of `critic_vs` (None but for FERM).
    pub curl_w: Option<Tensor>,
    /// (actor variable, critic variable) pairs the actor takes from the critic after every
    /// critic step ([`Sac::tie_actor_convs`]).
    tied: Vec<(Tensor, Tensor)>,
}

/// Why SAC could not be built or updated.
#[derive(Debug, thiserror::Error)]
pub enum SacError {
    #[error("building or running the networks: {0}")]
    Network(#[from] equi::EquiError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("restoring an optimiser: {0}")]
    Optimiser(#[from] crate::adam::AdamStateMismatch),
    #[error("a contrastive update needs FERM's positives: sac.algorithm = \"ferm\" samples them")]
    NoPositives,
}

/// A frozen copy of `vs`'s variables under the same names. Made without initialising a
/// network, so it draws nothing from torch's generator: a run with the averaged actor
/// initialises and trains exactly as the same seed's run without it.
fn frozen_copy(vs: &nn::VarStore) -> nn::VarStore {
    let mut copy = nn::VarStore::new(vs.device());
    for (name, value) in vs.variables() {
        let mut path = copy.root();
        let mut parts = name.split('.').peekable();
        while let Some(part) = parts.next() {
            if parts.peek().is_some() {
                path = path / part;
            } else {
                let _ = path.var_copy(part, &value);
            }
        }
    }
    copy.freeze();
    copy
}

impl<A: SacActor + ?Sized, C: SacCritic + ?Sized> Sac<A, C> {
    /// Builds the networks with `make_actor` / `make_critic` (the critic twice: once for the
    /// target, which starts as an exact copy). The averaged actor, when there is one, starts
    /// as a copy of the actor's variables (`frozen_copy`).
    pub fn new(
        device: Device,
        hyper: SacHyper,
        make_actor: impl Fn(&nn::Path) -> equi::Result<Box<A>>,
        make_critic: impl Fn(&nn::Path) -> equi::Result<Box<C>>,
    ) -> Result<Self, SacError> {
        let actor_vs = nn::VarStore::new(device);
        let actor = make_actor(&actor_vs.root())?;
        // Only the variables are kept: the average is saved, never run here.
        let actor_average_vs = (hyper.actor_average > 0.0).then(|| frozen_copy(&actor_vs));
        let critic_vs = nn::VarStore::new(device);
        let critic = make_critic(&critic_vs.root())?;
        let mut target_vs = nn::VarStore::new(device);
        let target = make_critic(&target_vs.root())?;
        target_vs.copy(&critic_vs)?;
        target_vs.freeze();
        let curl_w = hyper
            .contrastive
            .then(|| crate::curl::bilinear(&critic_vs, equi::models::FERM_FEATURE));
        let alpha_vs = nn::VarStore::new(device);
        let log_alpha = alpha_vs
            .root()
            .var("log_alpha", &[1], nn::Init::Const(hyper.alpha0.ln()));
        Ok(Sac {
            actor_opt: Adam::new(&actor_vs, hyper.lr_actor),
            critic_opt: Adam::new(&critic_vs, hyper.lr_critic),
            alpha_opt: Adam::new(&alpha_vs, hyper.lr_alpha),
            hyper,
            actor,
            actor_vs,
            actor_average_vs,
            critic,
            critic_vs,
            target,
            target_vs,
            log_alpha,
            alpha_vs,
            curl_w,
            tied: Vec::new(),
        })
    }

    /// Ties the actor's variables whose names start with `prefix` to the critic's of the same
    /// name (FERM's convs, `"enc.convs."`): they take the critic's values now and after every
    /// critic step. The actor must not train them (FERM's actor detaches its convs).
    pub fn tie_actor_convs(&mut self, prefix: &str) {
        let critic = self.critic_vs.variables();
        self.tied = self
            .actor_vs
            .variables()
            .into_iter()
            .filter(|(name, _)| name.starts_with(prefix))
            .filter_map(|(name, a)| critic.get(&name).map(|c| (a, c.shallow_clone())))
            .collect();
        self.copy_tied();
    }

    fn copy_tied(&mut self) {
        tch::no_grad(|| {
            for (a, c) in &mut self.tied {
                a.copy_(c);
            }
        });
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }

    /// One SAC update on `b`.
    pub fn update(&mut self, b: &BatchTensors) -> Result<Update, SacError> {
        let h = self.hyper;
        let alpha = self.log_alpha.exp().detach();
        let critic = self.critic_pass(b, &alpha)?;

        // 2. actor (gradients that reach the critic here are cleared by its next zero_grad),
        // after step 1's Adam step (the reference) or before it (`joint_update`). The critic's
        // encoder does not see the action, so its features need no graph: the actor's gradient
        // is the same, without a backward pass through the encoder.
        let features = if h.joint_update {
            critic.features.detach()
        } else {
            self.critic_step(&critic);
            tch::no_grad(|| self.critic.encode(&b.obs))?
        };
        let sample = self.actor.sample(&b.obs)?;
        let (a, logp) = (sample.action, sample.log_prob);
        let (q1, q2) = self.critic.q(&features, &a)?;
        let mut actor_loss = (&alpha * &logp - q1.minimum(&q2)).mean(Kind::Float);
        if h.equivariance_aux {
            actor_loss += actor_aux_loss(&*self.actor, &b.obs, &aux_rotation())?;
        }
        let demo = demo_loss(&a, &b.action, &b.expert, b.n_expert, &b.original, &h);
        if h.demo_weight > 0.0 {
            // SACfD (docs/REFERENCE.md §2.1): pull the sampled action toward the expert's on
            // expert samples.
            actor_loss += &demo * h.demo_weight;
        }
        self.actor_opt.zero_grad();
        actor_loss.backward();
        if h.joint_update {
            // Only now: the actor's backward pass needed the Q heads' weights as they were.
            self.critic_step(&critic);
        }
        self.actor_opt.step();

        // 3. temperature
        let logp = logp.detach();
        let alpha_loss = -(&self.log_alpha * (&logp + h.target_entropy)).mean(Kind::Float);
        self.alpha_opt.zero_grad();
        alpha_loss.backward();
        self.alpha_opt.step();

        // 4. target
        self.soft_update_target()?;

        let entropy = -logp.mean(Kind::Float);
        let alpha = self.log_alpha.exp();
        let scalars = [
            &critic.loss,
            &actor_loss,
            &alpha_loss,
            &alpha,
            &entropy,
            &critic.q_mean,
            &demo,
        ];
        let (v, td_error) = read_back(&scalars, &critic.td_error)?;
        let stats = UpdateStats {
            critic_loss: v[0],
            actor_loss: Some(v[1]),
            alpha_loss: Some(v[2]),
            alpha: v[3],
            entropy: Some(v[4]),
            q_mean: v[5],
            demo_loss: (b.n_expert > 0).then_some(v[6]),
        };
        Ok(Update { stats, td_error })
    }

    /// A critic-only update on `b` (steps 1 and 4): the critic and its target learn, the
    /// actor and α stay as they are, and the update costs about half a full one.
    pub fn update_critic(&mut self, b: &BatchTensors) -> Result<Update, SacError> {
        let alpha = self.log_alpha.exp().detach();
        let critic = self.critic_pass(b, &alpha)?;
        self.critic_step(&critic);
        self.soft_update_target()?;
        let scalars = [&critic.loss, &self.log_alpha.exp(), &critic.q_mean];
        let (v, td_error) = read_back(&scalars, &critic.td_error)?;
        let stats = UpdateStats {
            critic_loss: v[0],
            actor_loss: None,
            alpha_loss: None,
            alpha: v[1],
            entropy: None,
            q_mean: v[2],
            demo_loss: None,
        };
        Ok(Update { stats, td_error })
    }

    /// Step 1's forward pass: the twin critics' loss toward the soft Bellman target.
    fn critic_pass(&mut self, b: &BatchTensors, alpha: &Tensor) -> Result<CriticPass, SacError> {
        let y = tch::no_grad(|| -> Result<Tensor, SacError> {
            let next = self.actor.sample(&b.next_obs)?;
            let (q1t, q2t) = self.target.forward(&b.next_obs, &next.action)?;
            let mut v = q1t.minimum(&q2t);
            if self.hyper.backup_entropy {
                v -= alpha * next.log_prob;
            }
            Ok(mean_over_views(
                &(&b.reward + (1.0 - &b.done) * self.hyper.gamma * v),
                b.views,
            ))
        })?;
        let features = self.critic.encode(&b.obs)?;
        let (q1, q2) = self.critic.q(&features, &b.action)?;
        let mut loss =
            q1.mse_loss(&y, tch::Reduction::Mean) + q2.mse_loss(&y, tch::Reduction::Mean);
        if let Some(contrastive) = self.contrastive_loss(b, &features)? {
            loss += contrastive;
        }
        if self.hyper.equivariance_aux {
            let g = aux_rotation();
            loss += critic_aux_loss(&*self.critic, &b.obs, &b.action, (&q1, &q2), &g)?;
        }
        let (q_mean, td_error) = tch::no_grad(|| {
            (
                q1.minimum(&q2).mean(Kind::Float),
                per_sample_mean(&(((&q1 - &y).abs() + (&q2 - &y).abs()) * 0.5), b.views),
            )
        });
        Ok(CriticPass {
            loss,
            features,
            q_mean,
            td_error,
        })
    }

    /// Step 1's Adam step of the twin critics on `pass`'s loss.
    fn critic_step(&mut self, pass: &CriticPass) {
        self.critic_step_on(&pass.loss);
    }

    fn critic_step_on(&mut self, loss: &Tensor) {
        self.critic_opt.zero_grad();
        loss.backward();
        self.critic_opt.step();
        self.copy_tied();
    }

    /// FERM's contrastive loss of the critic's `features` of `b.obs` against the target
    /// encoder's of `b.positive`; None without FERM or positives.
    fn contrastive_loss(
        &self,
        b: &BatchTensors,
        features: &Tensor,
    ) -> Result<Option<Tensor>, SacError> {
        let (Some(w), Some(positive)) = (&self.curl_w, &b.positive) else {
            return Ok(None);
        };
        let z_pos = tch::no_grad(|| self.target.encode(positive))?;
        Ok(Some(crate::curl::contrastive_loss(w, features, &z_pos)))
    }

    /// FERM's pre-training update: the contrastive loss alone, one Adam step of the critic
    /// (only its encoder and W have a gradient), then the target's soft update. Returns the
    /// loss before the step.
    pub fn contrastive_step(&mut self, b: &BatchTensors) -> Result<f64, SacError> {
        let features = self.critic.encode(&b.obs)?;
        let Some(loss) = self.contrastive_loss(b, &features)? else {
            return Err(SacError::NoPositives);
        };
        self.critic_step_on(&loss);
        self.soft_update_target()?;
        Ok(loss.double_value(&[]))
    }

    /// One behaviour-cloning update of the actor alone on `b`'s expert samples (the
    /// pre-training before the policy first acts): SACfD's demonstration loss before
    /// `demo_weight`, and with `pretrain_entropy` SAC's entropy term α log π too — the actor's
    /// SAC loss without Q. The demonstration loss alone shrinks the spread toward 0 (entropy
    /// −50 after 300 updates on Block Picking) and SAC's first updates then blow it up to the
    /// target entropy; with the term the clone settles where the two balance, as in SAC.
    pub fn clone_step(&mut self, b: &BatchTensors) -> Result<CloneStep, SacError> {
        let sample = self.actor.sample(&b.obs)?;
        let demo = demo_loss(
            &sample.action,
            &b.action,
            &b.expert,
            b.n_expert,
            &b.original,
            &self.hyper,
        );
        let mut loss = demo.shallow_clone();
        if self.hyper.pretrain_entropy {
            let alpha = self.log_alpha.exp().detach();
            loss += (&alpha * &sample.log_prob).mean(Kind::Float);
        }
        self.actor_opt.zero_grad();
        loss.backward();
        self.actor_opt.step();
        Ok(CloneStep {
            demo_loss: demo.double_value(&[]),
            entropy: -sample.log_prob.mean(Kind::Float).double_value(&[]),
        })
    }

    /// θ′ ← (1 − τ) θ′ + τ θ; FERM's encoder (`enc.`) at `encoder_tau` instead.
    pub fn soft_update_target(&mut self) -> Result<(), SacError> {
        let h = self.hyper;
        let rate = |name: &str| {
            if h.contrastive && name.starts_with("enc.") {
                h.encoder_tau
            } else {
                h.tau
            }
        };
        Ok(equi::params::soft_update_each(
            &mut self.target_vs,
            &self.critic_vs,
            rate,
        )?)
    }

    /// Folds the actor after its `updates`-th update into the average (no-op without one):
    /// φ̄ ← φ̄ + r (φ − φ̄) with r = (1 − β) / (1 − βᵗ), the bias-corrected moving average,
    /// so that φ̄ weighs the updates so far as β^age and not the untrained start.
    pub fn average_actor(&mut self, updates: u64) -> Result<(), SacError> {
        if let Some(average) = &mut self.actor_average_vs {
            let beta = self.hyper.actor_average;
            let rate = (1.0 - beta) / (1.0 - beta.powf(updates.max(1) as f64));
            equi::params::soft_update(average, &self.actor_vs, rate)?;
        }
        Ok(())
    }

    /// Restarts the average at the actor itself (no-op without one): after pre-training, so
    /// that until the first update the run delivers the cloned actor, not the untrained one.
    pub fn restart_average(&mut self) -> Result<(), SacError> {
        if let Some(average) = &mut self.actor_average_vs {
            equi::params::soft_update(average, &self.actor_vs, 1.0)?;
        }
        Ok(())
    }

    /// The weights a run delivers: the averaged actor's when there is one, else the actor's.
    pub fn delivered_actor(&self) -> &nn::VarStore {
        self.actor_average_vs.as_ref().unwrap_or(&self.actor_vs)
    }
}

/// A rotation g ~ U[0, 2π) for the auxiliary equivariance loss, from torch's generator (which
/// the learner seeds per update).
fn aux_rotation() -> Element {
    let u = Tensor::rand([1], (Kind::Double, Device::Cpu)).double_value(&[0]);
    Group::So2 { max_freq: 1 }.element_at_angle(false, u * std::f64::consts::TAU)
}

/// The critic's auxiliary equivariance loss under `g` (docs/REFERENCE.md §3.3, as the paper
/// defines it: each channel of s rotated as an image): Σ over the heads of
/// MSE(Q(g·s, g·a), Q(s, a)), `q` = Q(s, a) not detached. 0 for an invariant critic.
pub fn critic_aux_loss<C: SacCritic + ?Sized>(
    critic: &C,
    obs: &Tensor,
    action: &Tensor,
    q: (&Tensor, &Tensor),
    g: &Element,
) -> Result<Tensor, SacError> {
    let gs = transform_image(obs, g)?;
    let ga = act_on_action(g, action, false)?;
    let (q1g, q2g) = critic.forward(&gs, &ga)?;
    Ok(q1g.mse_loss(q.0, tch::Reduction::Mean) + q2g.mse_loss(q.1, tch::Reduction::Mean))
}

/// The actor's auxiliary equivariance loss under `g`: MSE(π̄(g·s), g·π̄(s)) over the greedy
/// actions π̄, the target g·π̄(s) detached. 0 for an equivariant actor.
pub fn actor_aux_loss<A: SacActor + ?Sized>(
    actor: &A,
    obs: &Tensor,
    g: &Element,
) -> Result<Tensor, SacError> {
    let target = act_on_action(g, &actor.greedy(obs)?.detach(), false)?;
    let turned = actor.greedy(&transform_image(obs, g)?)?;
    Ok(turned.mse_loss(&target, tch::Reduction::Mean))
}

/// SACfD's demonstration loss (before its weight): the MSE between the actions `a` `[B, 5]`
/// and the expert's `target` over the samples where `expert` `[B, 1]` is 1 (`n_expert` of
/// them; 0 without any), dθ's term weighted by `h.demo_dtheta_weight` and, unless
/// `h.demo_dtheta_rotated`, kept where `original` `[B, 1]` is 1 (the unrotated samples).
/// Public so that behaviour cloning (`actor_fit`) fits the learner's loss itself.
pub fn demo_loss(
    a: &Tensor,
    target: &Tensor,
    expert: &Tensor,
    n_expert: usize,
    original: &Tensor,
    h: &SacHyper,
) -> Tensor {
    let ones = original.ones_like();
    let kept = if h.demo_dtheta_rotated {
        &ones
    } else {
        original
    };
    // Weights multiplied in, not a sum apart: at weight 1 the loss is the reference's exactly.
    let w = Tensor::cat(
        &[ones.expand([-1, 4], false), kept * h.demo_dtheta_weight],
        1,
    );
    let sq = (a - target).square() * expert * w;
    sq.sum(Kind::Float) / (n_expert.max(1) * a.size()[1] as usize) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tanh-Gaussian MLP policy on the flattened observation.
    #[derive(Debug)]
    struct MlpActor {
        body: nn::Sequential,
    }

    impl SacActor for MlpActor {
        fn forward(&self, obs: &Tensor) -> equi::Result<(Tensor, Tensor)> {
            use tch::nn::Module;
            let out = self.body.forward(&obs.flatten(1, -1));
            let mean = out.narrow(1, 0, 5);
            let log_std = out.narrow(1, 5, 5).clamp(-20.0, 2.0);
            Ok((mean, log_std))
        }
    }
    #[derive(Debug)]
    struct MlpCritic {
        q1: nn::Sequential,
        q2: nn::Sequential,
    }

    impl SacCritic for MlpCritic {
        fn encode(&self, obs: &Tensor) -> equi::Result<Tensor> {
            Ok(obs.flatten(1, -1))
        }

        fn q(&self, h: &Tensor, action: &Tensor) -> equi::Result<(Tensor, Tensor)> {
            use tch::nn::Module;
            let x = Tensor::cat(&[h.shallow_clone(), action.shallow_clone()], 1);
            Ok((self.q1.forward(&x), self.q2.forward(&x)))
        }
    }

    const IN: i64 = 2 * 2 * 2;

    fn mlp(p: &nn::Path, i: i64, o: i64) -> nn::Sequential {
        nn::seq()
            .add(nn::linear(p / "l1", i, 32, Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(p / "l2", 32, o, Default::default()))
    }

    fn sac() -> Sac<MlpActor, MlpCritic> {
        sac_with(SacHyper::default())
    }

    fn sac_with(hyper: SacHyper) -> Sac<MlpActor, MlpCritic> {
        tch::manual_seed(0);
        Sac::new(
            Device::Cpu,
            hyper,
            |p| {
                Ok(Box::new(MlpActor {
                    body: mlp(&(p / "actor"), IN, 10),
                }))
            },
            |p| {
                Ok(Box::new(MlpCritic {
                    q1: mlp(&(p / "q1"), IN + 5, 1),
                    q2: mlp(&(p / "q2"), IN + 5, 1),
                }))
            },
        )
        .unwrap()
    }

    /// A one-step bandit: reward = dx of the stored action, every transition terminal.
    fn bandit_batch() -> BatchTensors {
        let n = 64;
        let action = Tensor::rand([n, 5], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        BatchTensors {
            obs: Tensor::randn([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::randn([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            reward: action.narrow(1, 1, 1).shallow_clone(),
            done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            expert: Tensor::zeros([n, 1], (Kind::Float, Device::Cpu)),
            n_expert: 0,
            original: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            views: 1,
            positive: None,
            action,
        }
    }

    #[test]
    fn updates_lower_the_critic_loss_and_move_alpha_toward_the_target_entropy() {
        let _rng = equi::testing::torch_rng_lock();
        let mut sac = sac();
        let batch = bandit_batch();
        let first = sac.update(&batch).unwrap().stats;
        // No expert sample in the batch: no demonstration loss to measure.
        assert_eq!(first.demo_loss, None);
        let mut last = first;
        for _ in 0..300 {
            last = sac.update(&batch).unwrap().stats;
        }
        assert!(
            last.critic_loss < 0.2 * first.critic_loss,
            "critic loss {} -> {}",
            first.critic_loss,
            last.critic_loss
        );
        // α's gradient is (entropy − H_target): below the target entropy α grows, above it α
        // shrinks. Adam's first step moves log α by about lr in that direction.
        let entropy = first.entropy.unwrap();
        let expected = (-5.0 - entropy).signum();
        let moved = (first.alpha.ln() - 0.01f64.ln()) / 1e-3;
        assert!(
            (moved - expected).abs() < 0.05,
            "entropy {entropy}, log-alpha moved {moved} lr"
        );
    }

    #[test]
    fn td_errors_are_the_mean_absolute_twin_errors_before_the_update() {
        let _rng = equi::testing::torch_rng_lock();
        let mut sac = sac();
        let batch = bandit_batch();
        // Every transition is terminal, so the target is the reward.
        let (q1, q2) = sac.critic.forward(&batch.obs, &batch.action).unwrap();
        let expected = ((&q1 - &batch.reward).abs() + (&q2 - &batch.reward).abs()) * 0.5;
        let expected = Vec::<f32>::try_from(expected.reshape([-1])).unwrap();
        let update = sac.update(&batch).unwrap();
        assert_eq!(update.td_error.len(), 64);
        for (got, want) in update.td_error.iter().zip(&expected) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
    }

    #[test]
    fn the_actor_learns_to_prefer_the_rewarded_direction() {
        let _rng = equi::testing::torch_rng_lock();
        let mut sac = sac();
        let batch = bandit_batch();
        for _ in 0..400 {
            sac.update(&batch).unwrap();
        }
        let a = sac.actor.sample(&batch.obs).unwrap().action;
        let mean_dx = a.narrow(1, 1, 1).mean(Kind::Float).double_value(&[]);
        assert!(mean_dx > 0.5, "mean dx {mean_dx}");
    }

    /// No reward anywhere, so only SACfD's demonstration loss can pull the policy toward the
    /// expert's action; with weight 0 nothing does.
    #[test]
    fn sacfd_pulls_the_policy_toward_the_expert_actions_and_plain_sac_does_not() {
        let _rng = equi::testing::torch_rng_lock();
        let expert_action = Tensor::from_slice(&[-0.8f32, 0.6, -0.5, 0.7, 0.4]);
        let n = 64;
        let batch = BatchTensors {
            obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            reward: Tensor::zeros([n, 1], (Kind::Float, Device::Cpu)),
            done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            action: expert_action.view([1, 5]).expand([n, 5], false).copy(),
            expert: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            n_expert: n as usize,
            original: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            views: 1,
            positive: None,
        };
        // The gap of the greedy mean action, and the reported demonstration loss before the
        // first update and at the last.
        let gap = |weight: f64| {
            let mut sac = sac_with(SacHyper {
                demo_weight: weight,
                ..SacHyper::default()
            });
            let demo = |sac: &mut Sac<_, _>| sac.update(&batch).unwrap().stats.demo_loss.unwrap();
            let first = demo(&mut sac);
            let mut last = first;
            for _ in 0..300 {
                last = demo(&mut sac);
            }
            let a = sac.actor.greedy(&batch.obs).unwrap();
            let gap = (a.mean_dim(0, false, Kind::Float) - &expert_action)
                .abs()
                .max()
                .double_value(&[]);
            (gap, first, last)
        };
        // A strong weight: the critic, fit to one action only, has an arbitrary slope elsewhere
        // that pulls the policy too.
        let ((fd, fd_first, fd_last), (plain, plain_first, plain_last)) = (gap(10.0), gap(0.0));
        assert!(fd < 0.2, "SACfD's mean action is {fd} from the expert's");
        assert!(plain > 0.3, "plain SAC moved to the expert too ({plain})");
        // The metric is measured either way, and shows the pull only where it trains.
        assert!(
            fd_last < 0.25 * fd_first,
            "SACfD's demo loss {fd_first} -> {fd_last}"
        );
        assert!(
            plain_last > 0.5 * plain_first,
            "plain SAC's demo loss {plain_first} -> {plain_last}"
        );
    }

    const EXPERT: [f32; 5] = [-0.8, 0.6, -0.5, 0.7, 0.4];

    /// Half the batch is the expert's action `EXPERT`, half an agent's other one, on the same
    /// state.
    fn expert_and_agent_batch() -> BatchTensors {
        let agent = [0.5f32, -0.5, 0.5, -0.5, 0.0];
        let n = 64;
        let actions: Vec<f32> = (0..n)
            .flat_map(|i| if i % 2 == 0 { EXPERT } else { agent })
            .collect();
        let flags: Vec<f32> = (0..n).map(|i| f32::from(u8::from(i % 2 == 0))).collect();
        BatchTensors {
            obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            reward: Tensor::zeros([n, 1], (Kind::Float, Device::Cpu)),
            done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            action: Tensor::from_slice(&actions).view([n, 5]),
            expert: Tensor::from_slice(&flags).view([n, 1]),
            n_expert: flags.iter().filter(|&&f| f > 0.0).count(),
            original: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            views: 1,
            positive: None,
        }
    }

    /// The largest gap between the mean greedy action on `b` and `EXPERT`.
    fn greedy_gap(sac: &Sac<MlpActor, MlpCritic>, b: &BatchTensors) -> f64 {
        let a = sac
            .actor
            .greedy(&b.obs)
            .unwrap()
            .mean_dim(0, false, Kind::Float);
        (a - Tensor::from_slice(&EXPERT))
            .abs()
            .max()
            .double_value(&[])
    }

    /// Cloning on `expert_and_agent_batch` goes to the expert's action alone, and nothing but
    /// the actor changes.
    #[test]
    fn cloning_fits_the_expert_samples_only_and_touches_only_the_actor() {
        let _rng = equi::testing::torch_rng_lock();
        let batch = expert_and_agent_batch();
        let mut sac = sac();
        let critic = equi::params::to_flat(&sac.critic_vs).unwrap();
        let target = equi::params::to_flat(&sac.target_vs).unwrap();
        let alpha = sac.alpha();
        let first = sac.clone_step(&batch).unwrap().demo_loss;
        let mut last = first;
        for _ in 0..300 {
            last = sac.clone_step(&batch).unwrap().demo_loss;
        }
        assert!(last < first / 4.0, "the loss went from {first} to {last}");
        // The mean of the two actions is ≥ 0.5 from the expert's in every component but dθ.
        let gap = greedy_gap(&sac, &batch);
        assert!(gap < 0.2, "the greedy action is {gap} from the expert's");
        assert_eq!(equi::params::to_flat(&sac.critic_vs).unwrap(), critic);
        assert_eq!(equi::params::to_flat(&sac.target_vs).unwrap(), target);
        assert_eq!(sac.alpha(), alpha);
    }

    /// dθ's term of the demonstration loss is weighted by `demo_dtheta_weight` and, without
    /// `demo_dtheta_rotated`, counted on the stored transitions alone (`Batch::angle` 0).
    #[test]
    fn the_demonstration_loss_weights_dtheta_and_can_skip_rotated_copies() {
        // An expert original, an expert rotated copy and an agent's sample, all at action 0.
        let batch = Batch {
            side: 1,
            len: 3,
            obs: vec![0.0; 3],
            holding: vec![0.0; 3],
            action: vec![0.0; 15],
            reward: vec![0.0; 3],
            done: vec![1.0; 3],
            next_obs: vec![0.0; 3],
            next_holding: vec![0.0; 3],
            is_expert: vec![true, true, false],
            angle: vec![0.0, 1.0, 0.0],
            entry: vec![0, 1, 2],
            ..Batch::default()
        };
        let b = BatchTensors::from_batch(&batch, Device::Cpu);
        // Off by 1 in every component but dθ, off by 2 there.
        let a = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 1.0, 2.0])
            .view([1, 5])
            .expand([3, 5], false);
        let loss = |weight: f64, rotated: bool| {
            let h = SacHyper {
                demo_dtheta_weight: weight,
                demo_dtheta_rotated: rotated,
                ..SacHyper::default()
            };
            demo_loss(&a, &b.action, &b.expert, b.n_expert, &b.original, &h).double_value(&[])
        };
        // Over 2 expert samples × 5 components: each expert sample adds 4 + weight × 4.
        let close = |got: f64, want: f64| assert!((got - want).abs() < 1e-6, "{got} != {want}");
        close(loss(1.0, true), 2.0 * 8.0 / 10.0);
        close(loss(10.0, true), 2.0 * 44.0 / 10.0);
        close(loss(10.0, false), (44.0 + 4.0) / 10.0);
        close(loss(1.0, false), (8.0 + 4.0) / 10.0);
        // The reference's loss is the plain MSE over the expert samples.
        let mse = (a.narrow(0, 0, 2) - b.action.narrow(0, 0, 2))
            .square()
            .mean(Kind::Float);
        close(loss(1.0, true), mse.double_value(&[]));
    }

    /// On one state the stored transitions turn by +0.6 and their rotated copies by −0.6:
    /// a clone fitted on every copy turns by their mean, one fitted on the originals' dθ
    /// alone turns as they do (its greedy turn beyond theirs: the clone fits sampled actions,
    /// and tanh flattens the spread's upper half).
    #[test]
    fn a_clone_without_rotated_dtheta_turns_as_the_stored_transitions() {
        let _rng = equi::testing::torch_rng_lock();
        let n = 64;
        let actions: Vec<f32> = (0..n)
            .flat_map(|i| [-0.8, 0.6, -0.5, 0.7, if i % 2 == 0 { 0.6 } else { -0.6 }])
            .collect();
        let original: Vec<f32> = (0..n).map(|i| f32::from(u8::from(i % 2 == 0))).collect();
        let batch = BatchTensors {
            obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::zeros([n, 2, 2, 2], (Kind::Float, Device::Cpu)),
            reward: Tensor::zeros([n, 1], (Kind::Float, Device::Cpu)),
            done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            action: Tensor::from_slice(&actions).view([n, 5]),
            expert: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            n_expert: n as usize,
            original: Tensor::from_slice(&original).view([n, 1]),
            views: 1,
            positive: None,
        };
        let turn = |rotated: bool| {
            let mut sac = sac_with(SacHyper {
                demo_dtheta_rotated: rotated,
                ..SacHyper::default()
            });
            for _ in 0..300 {
                sac.clone_step(&batch).unwrap();
            }
            let a = sac.actor.greedy(&batch.obs).unwrap();
            a.select(1, 4).mean(Kind::Float).double_value(&[])
        };
        let (all, originals) = (turn(true), turn(false));
        assert!(
            all.abs() < 0.15,
            "fitted on every copy, the clone turns by {all}"
        );
        assert!(
            (0.45..0.9).contains(&originals),
            "fitted on the originals, the clone turns by {originals}"
        );
    }

    /// The demonstration loss alone collapses the clone's spread; with SAC's entropy term the
    /// clone keeps one near where α log π and the loss balance, as greedy as before.
    #[test]
    fn the_entropy_term_keeps_the_clones_spread() {
        let _rng = equi::testing::torch_rng_lock();
        let batch = expert_and_agent_batch();
        let clone = |pretrain_entropy: bool| {
            let mut sac = sac_with(SacHyper {
                pretrain_entropy,
                ..SacHyper::default()
            });
            let mut last = sac.clone_step(&batch).unwrap();
            for _ in 0..1500 {
                last = sac.clone_step(&batch).unwrap();
            }
            (last, greedy_gap(&sac, &batch))
        };
        // Measured: entropy −9.1 nats alone, −2.8 with the term, still falling alone and
        // settled with it; both greedy actions within 0.02 of the expert's.
        let (plain, plain_gap) = clone(false);
        let (kept, kept_gap) = clone(true);
        assert!(
            kept.entropy > plain.entropy + 4.0,
            "entropy {} with the term, {} without",
            kept.entropy,
            plain.entropy
        );
        assert!(
            plain_gap < 0.1 && kept_gap < 0.1,
            "greedy gaps {plain_gap} / {kept_gap}"
        );
    }

    #[test]
    fn the_averaged_actor_is_the_bias_corrected_moving_average_of_the_actor() {
        let _rng = equi::testing::torch_rng_lock();
        assert!(
            sac().actor_average_vs.is_none(),
            "averaging is off by default"
        );
        let mut sac = sac_with(SacHyper {
            actor_average: 0.9,
            ..SacHyper::default()
        });
        let copy = |vs: &nn::VarStore| -> Vec<(String, Tensor)> {
            vs.variables()
                .into_iter()
                .map(|(k, v)| (k, v.copy()))
                .collect()
        };
        let batch = bandit_batch();
        // The first update's average is that update's actor: the untrained start weighs nothing.
        sac.update(&batch).unwrap();
        sac.average_actor(1).unwrap();
        let first = copy(&sac.actor_vs);
        let average = sac.delivered_actor().variables();
        for (name, v) in &first {
            assert!(v.equal(&average[name]), "{name} is not the first actor");
        }
        // The second: (β(1 − β) φ₁ + (1 − β) φ₂) / (1 − β²) = (0.09 φ₁ + 0.1 φ₂) / 0.19.
        sac.update(&batch).unwrap();
        sac.average_actor(2).unwrap();
        let (actor, average) = (sac.actor_vs.variables(), sac.delivered_actor().variables());
        let mut actor_moved = 0.0f64;
        for (name, old) in first {
            let expect = (&old * 0.09 + &actor[&name] * 0.1) / 0.19;
            let diff = (&average[&name] - expect).abs().max().double_value(&[]);
            assert!(diff < 1e-6, "{name}: {diff}");
            actor_moved = actor_moved.max((&actor[&name] - &old).abs().max().double_value(&[]));
        }
        assert!(actor_moved > 1e-4, "the update did not move the actor");
    }

    /// The average is only delivered: with it, the same seed trains the same actor and critic
    /// bit for bit (so the online actor of an averaged run is the unaveraged run's actor).
    #[test]
    fn averaging_the_actor_changes_nothing_that_trains() {
        let _rng = equi::testing::torch_rng_lock();
        let train = |actor_average: f64| {
            let mut sac = sac_with(SacHyper {
                actor_average,
                ..SacHyper::default()
            });
            for step in 1..=3 {
                sac.update(&bandit_batch()).unwrap();
                sac.average_actor(step).unwrap();
            }
            let flat = |vs: &nn::VarStore| equi::params::to_flat(vs).unwrap();
            (flat(&sac.actor_vs), flat(&sac.critic_vs), sac.alpha())
        };
        assert!(train(0.0) == train(0.9), "the average changed the training");
    }

    /// One joint update is the reference's critic step and, for the actor and α, the update
    /// against a critic that does not move (critic lr 0): the same draws in the same order.
    #[test]
    fn the_joint_update_trains_the_actor_against_the_critic_before_its_step() {
        let _rng = equi::testing::torch_rng_lock();
        let train = |joint_update: bool, lr_critic: f64, updates: usize| {
            let mut sac = sac_with(SacHyper {
                joint_update,
                lr_critic,
                ..SacHyper::default()
            });
            for _ in 0..updates {
                sac.update(&bandit_batch()).unwrap();
            }
            let flat = |vs: &nn::VarStore| equi::params::to_flat(vs).unwrap();
            (flat(&sac.actor_vs), flat(&sac.critic_vs), sac.alpha())
        };
        let joint = train(true, 1e-3, 1);
        let after = train(false, 1e-3, 1);
        let before = train(false, 0.0, 1);
        assert!(
            joint.1 == after.1,
            "the critic step differs from the reference's"
        );
        assert!(
            joint.0 != after.0,
            "the actor saw the critic after its step"
        );
        assert!(
            joint.0 == before.0 && joint.2 == before.2,
            "the actor did not see the critic before its step"
        );
        // With a critic that never moves, the two orders are one and the same training.
        assert!(
            train(true, 0.0, 3) == train(false, 0.0, 3),
            "the orders differ"
        );
    }

    /// Without the entropy backup the critic's target does not read α: one update at two
    /// temperatures trains the critic alike. With it (the reference) they differ.
    #[test]
    fn without_the_entropy_backup_the_critic_target_ignores_the_temperature() {
        let _rng = equi::testing::torch_rng_lock();
        let critic_after = |backup_entropy: bool, alpha0: f64| {
            let mut sac = sac_with(SacHyper {
                backup_entropy,
                alpha0,
                ..SacHyper::default()
            });
            // Non-terminal transitions: the target reads Q′ and log π′ at s′.
            let batch = BatchTensors {
                done: Tensor::zeros([64, 1], (Kind::Float, Device::Cpu)),
                ..bandit_batch()
            };
            let loss = sac.update(&batch).unwrap().stats.critic_loss;
            (loss, equi::params::to_flat(&sac.critic_vs).unwrap())
        };
        assert!(
            critic_after(false, 0.01) == critic_after(false, 1.0),
            "the target read α"
        );
        assert!(
            critic_after(true, 0.01) != critic_after(true, 1.0),
            "the reference's target lost its entropy term"
        );
    }

    #[test]
    fn the_aux_loss_adds_to_the_critics_loss_of_a_network_that_is_not_invariant() {
        let _rng = equi::testing::torch_rng_lock();
        // Terminal bandit transitions: the target is r, so the losses differ by the aux term.
        let loss = |equivariance_aux: bool| {
            tch::manual_seed(9);
            let mut sac = sac_with(SacHyper {
                equivariance_aux,
                ..SacHyper::default()
            });
            tch::manual_seed(10);
            sac.update(&bandit_batch()).unwrap().stats
        };
        let (plain, aux) = (loss(false), loss(true));
        assert!(
            aux.critic_loss > plain.critic_loss,
            "{aux:?} against {plain:?}"
        );
    }

    #[test]
    fn drq_targets_are_the_mean_over_the_views_of_each_sample() {
        let y = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 5.0, 6.0, 9.0]).view([6, 1]);
        let m = Vec::<f32>::try_from(mean_over_views(&y, 2).reshape([-1])).unwrap();
        assert_eq!(m, [3.0, 4.0, 6.0, 3.0, 4.0, 6.0]);
        let one = Vec::<f32>::try_from(mean_over_views(&y, 1).reshape([-1])).unwrap();
        assert_eq!(one, [1.0, 2.0, 3.0, 5.0, 6.0, 9.0]);
    }

    #[test]
    fn drq_on_two_identical_views_is_the_plain_update_and_gives_one_td_error_per_sample() {
        let _rng = equi::testing::torch_rng_lock();
        // Terminal transitions: the target is r whatever the actor samples at s′, so the two
        // batches must give the same target, loss and step if DrQ averages over the views.
        let b = bandit_batch();
        let twice = |t: &Tensor| Tensor::cat(&[t.shallow_clone(), t.shallow_clone()], 0);
        let views = BatchTensors {
            obs: twice(&b.obs),
            action: twice(&b.action),
            reward: twice(&b.reward),
            done: twice(&b.done),
            next_obs: twice(&b.next_obs),
            expert: twice(&b.expert),
            n_expert: 0,
            original: twice(&b.original),
            views: 2,
            positive: None,
        };
        let after = |batch: &BatchTensors| {
            tch::manual_seed(5);
            let mut sac = sac();
            let u = sac.update_critic(batch).unwrap();
            let w = equi::params::to_flat(&sac.critic_vs).unwrap();
            (u.td_error, u.stats.critic_loss, w)
        };
        let (td_plain, loss_plain, w_plain) = after(&b);
        let (td_views, loss_views, w_views) = after(&views);
        assert_eq!(td_views.len(), 64);
        assert!(
            td_plain
                .iter()
                .zip(&td_views)
                .all(|(a, b)| (a - b).abs() < 1e-6)
        );
        assert!(
            (loss_plain - loss_views).abs() < 1e-6,
            "{loss_plain} against {loss_views}"
        );
        let diff = w_plain
            .iter()
            .zip(&w_views)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-5, "the views moved the critic by {diff} more");
    }

    #[test]
    fn the_target_moves_by_tau_toward_the_critic() {
        let _rng = equi::testing::torch_rng_lock();
        let mut sac = sac();
        let before = sac.target_vs.variables();
        let critic = sac.critic_vs.variables();
        // Make the critic differ from the target, then soft-update once.
        tch::no_grad(|| {
            for v in critic.values() {
                let _ = v.shallow_clone().g_add_scalar_(1.0);
            }
        });
        let before: Vec<(String, Tensor)> =
            before.into_iter().map(|(k, v)| (k, v.copy())).collect();
        sac.soft_update_target().unwrap();
        let after = sac.target_vs.variables();
        for (name, old) in before {
            let expect = &old * 0.99 + &critic[&name] * 0.01;
            let diff = (&after[&name] - expect).abs().max().double_value(&[]);
            assert!(diff < 1e-6, "{name}: {diff}");
        }
    }
}
