//! The SGD thread's state ([`Learning`]): the networks, the replay buffer and its intake, the
//! sampling stream and the counters; one SGD step, pre-training, checkpoints and resuming.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use bus::rate::RateLimiter;
use crossbeam::channel::Receiver;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use schemas::{BufferAugmentation, MAX_WORKERS, RunConfig, Sampling, TransitionFlags, Waiting};

use super::{Controls, LearnerError, Progress, Published, SgdContext, sgd_side::snapshot};
use crate::buffer::{Batch, ReplayBuffer, TransitionIn};
use crate::draw::{Drawn, Draws};
use crate::durability::CheckpointPolicy;
use crate::intake::{Incoming, Intake, Offer};
use crate::priority::PerParams;
use crate::sac::{BatchTensors, Sac, SacError, SacHyper, UpdateStats};
use crate::segments;
use crate::state::{
    CHECKPOINT_FILE, LearnerState, RngState, STATE_FORMAT, Sequencing, StateError, Tally,
};

/// The run's SAC, over whichever actor and critic the config names.
pub(super) type RunSac = Sac<dyn equi::models::SacActor, dyn equi::models::SacCritic>;

/// The SGD thread's state between updates.
pub(super) struct Learning {
    pub(super) sac: RunSac,
    pub(super) buffer: ReplayBuffer,
    pub(super) rng: ChaCha8Rng,
    pub(super) tally: Tally,
    pub(super) intake: Intake,
    pub(super) durable_next: [u64; MAX_WORKERS],
    pub(super) policy: CheckpointPolicy,
    /// What keeps the SGD thread from updating (reported to the bus thread).
    pub(super) waiting: Waiting,
    /// Each frame segment's generation in the run's checkpoint (empty before the first).
    pub(super) frame_segments: Vec<u64>,
    /// The next update's batch, drawn during the last one ([`crate::draw`]).
    pub(super) ahead: Option<Drawn>,
    /// A used batch's memory, for the next gather.
    pub(super) spare: Batch,
}

/// What pre-training changes, as it was before: undone when it is stopped.
struct Before {
    actor: Vec<f32>,
    critic: Vec<f32>,
    target: Vec<f32>,
    actor_opt: crate::adam::AdamState,
    critic_opt: crate::adam::AdamState,
    rng: ChaCha8Rng,
}

impl Before {
    fn of(l: &Learning) -> Result<Self, LearnerError> {
        let sac = &l.sac;
        Ok(Before {
            actor: equi::params::to_flat(&sac.actor_vs)?,
            critic: equi::params::to_flat(&sac.critic_vs)?,
            target: equi::params::to_flat(&sac.target_vs)?,
            actor_opt: sac.actor_opt.state().map_err(SacError::from)?,
            critic_opt: sac.critic_opt.state().map_err(SacError::from)?,
            rng: l.rng.clone(),
        })
    }

    fn restore(self, l: &mut Learning) -> Result<(), LearnerError> {
        let sac = &mut l.sac;
        equi::params::load_flat(&mut sac.actor_vs, &self.actor)?;
        equi::params::load_flat(&mut sac.critic_vs, &self.critic)?;
        equi::params::load_flat(&mut sac.target_vs, &self.target)?;
        sac.actor_opt
            .restore(&self.actor_opt)
            .map_err(SacError::from)?;
        sac.critic_opt
            .restore(&self.critic_opt)
            .map_err(SacError::from)?;
        l.rng = self.rng;
        Ok(())
    }
}

impl Learning {
    /// One SGD step: update t on the batch drawn ahead (or drawn now), batch t + 1 gathered
    /// meanwhile ([`crate::draw`]); the critic alone in the first `sac.critic_warmup_steps`;
    /// then the batch's entries get their new priorities.
    pub(super) fn sgd_step(
        &mut self,
        cfg: &RunConfig,
        device: tch::Device,
    ) -> Result<UpdateStats, LearnerError> {
        let draws = Draws::of(cfg, device);
        let drawn = match self.ahead.take() {
            Some(d) if d.is_stale(&self.buffer) => draws.gather(&self.buffer, d.plan, d.batch),
            Some(d) => d,
            None => self.draw_now(cfg, device),
        };
        seed_update_noise(cfg.run.seed, NoiseStream::Sgd, self.tally.sgd_steps);
        let warmup = self.tally.sgd_steps < cfg.sac.critic_warmup_steps;
        let (update, ahead) = self.update_beside(&draws, &drawn, |sac, b| {
            if warmup {
                sac.update_critic(b)
            } else {
                sac.update(b)
            }
        })?;
        let update = update?;
        self.ahead = Some(ahead);
        self.buffer
            .update_priorities(&drawn.batch, &update.td_error);
        self.spare = drawn.batch;
        self.tally.sgd_steps += 1;
        self.sac.average_actor(self.tally.sgd_steps)?;
        Ok(update.stats)
    }

    /// `update` on `drawn`'s tensors while the next batch, planned now from the buffer as it
    /// is, is gathered into the spare batch's memory ([`Draws::gather_beside`]).
    fn update_beside<T>(
        &mut self,
        draws: &Draws,
        drawn: &Drawn,
        update: impl FnOnce(&mut RunSac, &BatchTensors) -> T,
    ) -> Result<(T, Drawn), LearnerError> {
        let plan = draws.plan(&self.buffer, &mut self.rng);
        let (sac, spare) = (&mut self.sac, std::mem::take(&mut self.spare));
        let (out, next) =
            draws.gather_beside(&self.buffer, plan, spare, || update(sac, &drawn.tensors));
        Ok((out, next.map_err(|_| LearnerError::SgdThread)?))
    }

    /// A batch planned and gathered now, on this thread.
    pub(super) fn draw_now(&mut self, cfg: &RunConfig, device: tch::Device) -> Drawn {
        let draws = Draws::of(cfg, device);
        let plan = draws.plan(&self.buffer, &mut self.rng);
        draws.gather(&self.buffer, plan, std::mem::take(&mut self.spare))
    }

    pub(super) fn fresh(ctx: &SgdContext<'_>) -> Result<Self, LearnerError> {
        let cfg = ctx.cfg;
        tch::manual_seed(cfg.run.seed as i64);
        let copies = match cfg.buffer.augmentation {
            BufferAugmentation::None => 0,
            BufferAugmentation::So2 => cfg.buffer.aug_n as usize,
        };
        let side = cfg.env.heightmap_size as usize;
        let sequencing = Sequencing::new();
        let mut buffer = ReplayBuffer::new(cfg.buffer.capacity as usize, copies, side);
        if cfg.buffer.sampling == Sampling::Prioritized {
            buffer = buffer.prioritized(PerParams {
                alpha: cfg.buffer.per_alpha,
                eps: cfg.buffer.per_eps,
                expert_bonus: cfg.buffer.per_expert_bonus,
            });
        }
        Ok(Learning {
            sac: build_sac(ctx)?,
            buffer,
            rng: ChaCha8Rng::seed_from_u64(cfg.run.seed),
            tally: Tally::default(),
            intake: Intake::new(&sequencing),
            durable_next: [0; MAX_WORKERS],
            policy: CheckpointPolicy::of(cfg),
            waiting: Waiting::Nothing,
            frame_segments: Vec::new(),
            ahead: None,
            spare: Batch::default(),
        })
    }

    pub(super) fn resumed(ctx: &SgdContext<'_>, path: &Path) -> Result<Self, LearnerError> {
        let state = LearnerState::load(path)?;
        check_same_run(path, &state.config_toml, &ctx.cfg.to_toml())?;
        // Accepted (e.g. a longer run.max_train_steps): the run's config from now on, which
        // the workers read.
        let config = ctx.run_dir.join("config.toml");
        crate::checkpoint::replace_file(&config, ctx.cfg.to_toml().as_bytes()).map_err(|e| {
            LearnerError::Output {
                path: config.clone(),
                detail: e.to_string(),
            }
        })?;
        let mut sac = build_sac(ctx)?;
        let mismatch = |what: &str, e: String| {
            LearnerError::State(StateError::Mismatch {
                path: path.to_owned(),
                detail: format!("{what}: {e}"),
            })
        };
        for (what, vs, flat) in [
            ("actor", &mut sac.actor_vs, &state.actor),
            ("critic", &mut sac.critic_vs, &state.critic),
            ("target", &mut sac.target_vs, &state.target),
            ("alpha", &mut sac.alpha_vs, &state.log_alpha),
        ] {
            equi::params::load_flat(vs, flat).map_err(|e| mismatch(what, e.to_string()))?;
        }
        if let Some(vs) = &mut sac.actor_average_vs {
            equi::params::load_flat(vs, &state.actor_average)
                .map_err(|e| mismatch("averaged actor", e.to_string()))?;
        }
        for (what, opt, st) in [
            ("actor optimiser", &mut sac.actor_opt, &state.actor_opt),
            ("critic optimiser", &mut sac.critic_opt, &state.critic_opt),
            ("alpha optimiser", &mut sac.alpha_opt, &state.alpha_opt),
        ] {
            opt.restore(st).map_err(|e| mismatch(what, e.to_string()))?;
        }
        let mut durable_next = [0; MAX_WORKERS];
        durable_next.copy_from_slice(&state.sequencing.next_seq);
        let ahead = state.ahead.map(|plan| {
            Draws::of(ctx.cfg, ctx.device).gather(&state.buffer, plan, Batch::default())
        });
        tracing::info!(
            path = %path.display(),
            sgd_steps = state.tally.sgd_steps,
            stored = state.tally.stored,
            buffer = state.buffer.len(),
            "resumed from checkpoint"
        );
        Ok(Learning {
            sac,
            intake: Intake::new(&state.sequencing),
            rng: state.rng.rng(),
            tally: state.tally,
            buffer: state.buffer,
            durable_next,
            policy: CheckpointPolicy::of(ctx.cfg),
            waiting: Waiting::Nothing,
            frame_segments: state.frame_segments,
            ahead,
            spare: Batch::default(),
        })
    }

    /// Writes the delivered actor to `delivered`, and with an averaged actor the actor itself
    /// (the one the workers act with) to `online`.
    pub(super) fn save_actors(&self, delivered: &Path, online: &Path) -> Result<(), LearnerError> {
        save_actor(self.sac.delivered_actor(), delivered)?;
        if self.sac.actor_average_vs.is_some() {
            save_actor(&self.sac.actor_vs, online)?;
        }
        Ok(())
    }

    /// Writes the checkpoint; afterwards everything committed so far is durable.
    pub(super) fn checkpoint(&mut self, cfg: &RunConfig, path: &Path) -> Result<(), LearnerError> {
        let started = Instant::now();
        let next_seq = self.intake.next_seq();
        let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs);
        let placeholder = ReplayBuffer::new(1, 0, 1);
        let generation = self.frame_segments.iter().max().map_or(1, |g| g + 1);
        let frames = self.buffer.frames();
        let table = segments::write_changed(path, frames, &self.frame_segments, generation)
            .map_err(StateError::from)?;
        let state = LearnerState {
            format: STATE_FORMAT,
            config_toml: cfg.to_toml(),
            tally: self.tally,
            sequencing: Sequencing::of(next_seq),
            actor: flat(&self.sac.actor_vs)?,
            actor_average: match &self.sac.actor_average_vs {
                Some(vs) => flat(vs)?,
                None => Vec::new(),
            },
            critic: flat(&self.sac.critic_vs)?,
            target: flat(&self.sac.target_vs)?,
            log_alpha: flat(&self.sac.alpha_vs)?,
            actor_opt: self.sac.actor_opt.state().map_err(SacError::from)?,
            critic_opt: self.sac.critic_opt.state().map_err(SacError::from)?,
            alpha_opt: self.sac.alpha_opt.state().map_err(SacError::from)?,
            rng: RngState::of(&self.rng),
            // Moved in and back out: the buffer is archived without a copy.
            buffer: std::mem::replace(&mut self.buffer, placeholder),
            frame_segments: table,
            ahead: self.ahead.as_ref().map(|d| d.plan.clone()),
        };
        let saved = state.save(path);
        self.buffer = state.buffer;
        saved?;
        self.buffer.frames_mut().saved();
        segments::prune(path, &state.frame_segments).map_err(StateError::from)?;
        self.frame_segments = state.frame_segments;
        self.durable_next = next_seq;
        tracing::info!(
            sgd_steps = self.tally.sgd_steps,
            transitions = self.buffer.len(),
            secs = started.elapsed().as_secs_f64(),
            "checkpoint written"
        );
        Ok(())
    }

    pub(super) fn take(&mut self, t: Incoming) {
        let Learning {
            buffer,
            rng,
            tally,
            intake,
            ..
        } = self;
        let demo_end = t.expert() && t.flags.contains(TransitionFlags::LAST);
        if intake.offer(t, tally, |t| store(buffer, t, rng)) == Offer::Stored && demo_end {
            tally.demos += 1;
        }
    }

    /// Takes every transition waiting in `incoming`; returns how many.
    pub(super) fn take_all(&mut self, incoming: &Receiver<Incoming>) -> usize {
        let mut got = 0;
        for msg in incoming.try_iter() {
            got += 1;
            self.take(msg);
        }
        got
    }

    /// `sac.pretrain_steps` updates on the buffer's demonstrations (the buffer holds only
    /// those yet, unless resumed): behaviour cloning of the actor, or FERM's contrastive
    /// updates of the critic's encoder. Not SGD steps: the tally does not count them. Returns
    /// the last loss, or `None` when `stop` came first: Ctrl-C does not wait minutes for
    /// them. Stopped pre-training is undone — the networks, their optimisers and the
    /// sampling RNG are put back as they were — so half-trained weights are neither
    /// published nor checkpointed, and the resumed run pre-trains exactly as one never
    /// stopped. Each step's successor batch is gathered while it trains, as in
    /// [`Learning::sgd_step`] (`buffer.prefetch`); the buffer holds still meanwhile, so the
    /// batches are those of a serial pre-training, and no batch is drawn past the last step.
    pub(super) fn pretrain(
        &mut self,
        cfg: &RunConfig,
        device: tch::Device,
        stop: &AtomicBool,
    ) -> Result<Option<f64>, LearnerError> {
        let steps = cfg.sac.pretrain_steps;
        let what = if self.sac.hyper.contrastive {
            "pre-training the critic's encoder on the demonstrations (contrastive)"
        } else {
            "pre-training the actor on the demonstrations"
        };
        let started = Instant::now();
        let before = Before::of(self)?;
        let draws = Draws::of(cfg, device);
        let mut loss = f64::NAN;
        let mut drawn = None;
        for step in 1..=steps {
            if stop.load(Ordering::Relaxed) {
                before.restore(self)?;
                tracing::info!(step, of = steps, "pre-training stopped and undone");
                return Ok(None);
            }
            let this = match drawn.take() {
                Some(d) => d,
                None => self.draw_now(cfg, device),
            };
            seed_update_noise(cfg.run.seed, NoiseStream::Pretrain, step);
            let train = |sac: &mut RunSac, b: &BatchTensors| -> Result<_, LearnerError> {
                Ok(if sac.hyper.contrastive {
                    (sac.contrastive_step(b)?, None)
                } else {
                    let clone = sac.clone_step(b)?;
                    (clone.demo_loss, Some(clone.entropy))
                })
            };
            let result = if step < steps {
                let (result, next) = self.update_beside(&draws, &this, train)?;
                drawn = Some(next);
                result
            } else {
                train(&mut self.sac, &this.tensors)
            };
            let entropy;
            (loss, entropy) = result?;
            self.spare = this.batch;
            if step % 50 == 0 || step == steps {
                let secs = started.elapsed().as_secs_f64();
                tracing::info!(step, of = steps, loss, entropy, secs, "{what}");
            }
        }
        self.sac.restart_average()?;
        Ok(Some(loss))
    }

    /// What keeps the learner from its next update, or [`Waiting::Nothing`].
    pub(super) fn what_blocks(
        &self,
        cfg: &RunConfig,
        limiter: &RateLimiter,
        controls: &Controls,
    ) -> Waiting {
        if controls.paused.load(Ordering::Relaxed) {
            Waiting::Paused
        } else if (self.buffer.len() as u64) < cfg.sac.training_offset.max(1) {
            Waiting::TrainingOffset
        } else if !limiter.learner_may_update(self.tally.agent_steps, self.tally.sgd_steps) {
            Waiting::AgentSteps
        } else {
            Waiting::Nothing
        }
    }

    /// One SGD step with what follows it: the weights to publish (`run.weights_every`), the
    /// checkpoint when due, the actor snapshot (`run.snapshot_every`).
    pub(super) fn update(
        &mut self,
        ctx: &SgdContext<'_>,
        version: &mut u64,
    ) -> Result<(UpdateStats, Option<Published>), LearnerError> {
        let cfg = ctx.cfg;
        let stats = self.sgd_step(cfg, ctx.device)?;
        let step = self.tally.sgd_steps;
        let publish =
            step.is_multiple_of(cfg.run.weights_every.max(1)) || step == cfg.run.max_train_steps;
        let from = WeightsFrom::Update {
            step,
            critic_loss: stats.critic_loss,
        };
        let weights = if publish {
            let flat = publishable(equi::params::to_flat(&self.sac.actor_vs)?, from)?;
            *version += 1;
            self.tally.weights_version = *version;
            Some((*version, flat))
        } else {
            None
        };
        let ckpt_path = ctx.run_dir.join(CHECKPOINT_FILE);
        let interval = self.policy.interval_due(step);
        self.checkpoint_if_due(cfg, &ckpt_path, ctx.controls, interval, from)?;
        if cfg.run.snapshot_every > 0 && step.is_multiple_of(cfg.run.snapshot_every) {
            self.save_actors(
                &snapshot(ctx.run_dir, "actor", step),
                &snapshot(ctx.run_dir, "online", step),
            )?;
        }
        Ok((stats, weights))
    }

    /// Checkpoints when `interval` says so, when a worker's outbox passes the fill mark
    /// ([`CheckpointPolicy`]) or when a `Checkpoint` command asked; returns whether it did.
    /// The actor is checked first (`from` made it), so that no checkpoint holds a diverged one.
    pub(super) fn checkpoint_if_due(
        &mut self,
        cfg: &RunConfig,
        path: &Path,
        controls: &Controls,
        interval: bool,
        from: WeightsFrom,
    ) -> Result<bool, LearnerError> {
        let outbox = self
            .policy
            .outbox_due(&self.intake.next_seq(), &self.durable_next);
        let asked = controls.checkpoint.swap(false, Ordering::Relaxed);
        if !(interval || asked || outbox.is_some()) {
            return Ok(false);
        }
        publishable(equi::params::to_flat(&self.sac.actor_vs)?, from)?;
        if let Some(worker) = outbox {
            tracing::debug!(
                worker,
                mark = self.policy.fill_mark(),
                "outbox half full: checkpoint"
            );
        }
        self.checkpoint(cfg, path)?;
        Ok(true)
    }

    pub(super) fn progress(
        &self,
        stats: Option<UpdateStats>,
        weights: Option<Published>,
        done: bool,
    ) -> Progress {
        Progress {
            tally: self.tally,
            buffer_len: self.buffer.entries() as u64,
            received_next: self.intake.next_seq(),
            durable_next: self.durable_next,
            waiting: self.waiting,
            stats,
            weights,
            done,
        }
    }
}

/// What produced the actor's weights, to say what to do when they are not finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightsFrom {
    /// A fresh run's initialisation.
    Init,
    /// The run's checkpoint, on `--resume`.
    Checkpoint,
    /// `sac.pretrain_steps` of behaviour cloning, with the last clone loss.
    Pretraining { loss: f64 },
    /// An SGD step, with its critic loss.
    Update { step: u64, critic_loss: f64 },
}

impl WeightsFrom {
    pub(super) fn remedy(&self) -> &'static str {
        match self {
            Self::Init => {
                "the network's initialisation is broken: report it with the run's config.toml"
            }
            Self::Checkpoint => {
                "the run had diverged before its last checkpoint: start a fresh run"
            }
            Self::Pretraining { .. } => "lower sac.actor_lr or set sac.pretrain_steps = 0",
            Self::Update { .. } => "lower the learning rate or check the rewards",
        }
    }
}

impl std::fmt::Display for WeightsFrom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Init => write!(f, "initialising the actor"),
            Self::Checkpoint => write!(f, "the checkpoint"),
            Self::Pretraining { loss } => {
                write!(f, "pre-training on the demonstrations (last loss {loss})")
            }
            Self::Update { step, critic_loss } => {
                write!(f, "SGD step {step} (critic loss {critic_loss})")
            }
        }
    }
}

/// The actor's weights if every one is finite; NaN or infinite weights are never published
/// (the learner stops with a diagnostic instead).
/// Which updates a [`seed_update_noise`] seed is for.
#[derive(Clone, Copy)]
pub(super) enum NoiseStream {
    Pretrain = 1,
    Sgd = 2,
}

/// Seeds torch's generator, the source of the policy's sampling noise in an update, from the
/// run seed and the update's index alone. libtorch's generator state cannot be archived
/// through tch, so this is what makes update k draw the same noise in a run never stopped and
/// in one resumed from a checkpoint: the resumed learner repeats the uninterrupted one bit for
/// bit. A SplitMix64 finaliser keeps neighbouring steps' seeds unrelated.
pub(super) fn seed_update_noise(run_seed: u64, stream: NoiseStream, index: u64) {
    let mut z = run_seed
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((stream as u64) << 56)
        .wrapping_add(index);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    tch::manual_seed((z ^ (z >> 31)) as i64);
}

pub(super) fn publishable(flat: Vec<f32>, from: WeightsFrom) -> Result<Vec<f32>, LearnerError> {
    if flat.iter().all(|v| v.is_finite()) {
        Ok(flat)
    } else {
        Err(LearnerError::NonFinite { from })
    }
}

/// Stores one transition; false when it is malformed (NaN, out-of-range action, wrong size).
pub(super) fn store(buffer: &mut ReplayBuffer, t: &Incoming, rng: &mut ChaCha8Rng) -> bool {
    let r = buffer.push(
        &TransitionIn {
            obs: &t.obs,
            holding: t.flags.contains(TransitionFlags::HOLDING),
            action: t.action,
            reward: t.reward,
            done: t.flags.contains(TransitionFlags::DONE),
            next_obs: &t.next_obs,
            next_holding: t.flags.contains(TransitionFlags::NEXT_HOLDING),
            is_expert: t.expert(),
        },
        rng,
    );
    if let Err(e) = &r {
        tracing::warn!(error = %e, worker = t.worker_id, seq = t.seq, "rejected a transition");
    }
    r.is_ok()
}

pub(super) fn build_sac(ctx: &SgdContext<'_>) -> Result<RunSac, LearnerError> {
    let cfg = ctx.cfg;
    let hyper = SacHyper::from(&cfg.sac);
    let mut sac = Sac::new(
        ctx.device,
        hyper,
        |p| equi::models::actor(p, &ctx.net),
        |p| equi::models::critic(p, &ctx.net),
    )?;
    if ctx.net.actor_arch == equi::models::Architecture::Ferm {
        sac.tie_actor_convs("enc.convs.");
    }
    Ok(sac)
}

/// Keys a resumed run may change: `run.max_train_steps` (to extend a run),
/// `buffer.prefetch` (the same batches either way) and where its hosts meet (`bridge.*`).
fn resumable_change(key: &str) -> bool {
    ["run.max_train_steps", "buffer.prefetch"].contains(&key) || key.starts_with("bridge.")
}

/// Refuses to resume a checkpoint of another configuration; only a [`resumable_change`] may
/// differ.
pub(super) fn check_same_run(path: &Path, saved: &str, now: &str) -> Result<(), LearnerError> {
    let (a, b) = (schemas::toml_keys(saved), schemas::toml_keys(now));
    let differing: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| !resumable_change(k) && a.get(*k) != b.get(*k))
        .map(|k| {
            format!(
                "{k} = {} in the checkpoint, {} now",
                a.get(k).map_or("(absent)", String::as_str),
                b.get(k).map_or("(absent)", String::as_str)
            )
        })
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    if differing.is_empty() {
        return Ok(());
    }
    Err(LearnerError::State(StateError::Mismatch {
        path: path.to_owned(),
        detail: format!(
            "written for another configuration ({}); resume with the run's own config.toml",
            differing.join("; ")
        ),
    }))
}

/// Writes the actor's weights to `path` atomically (a reader never sees half a file).
pub(super) fn save_actor(vs: &tch::nn::VarStore, path: &Path) -> Result<(), LearnerError> {
    let output = |detail: String| LearnerError::Output {
        path: path.to_owned(),
        detail,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| output(e.to_string()))?;
    }
    let tmp = schemas::files::tmp_path(path);
    equi::params::save_safetensors(vs, &tmp)?;
    schemas::files::commit(&tmp, path).map_err(|e| output(e.to_string()))
}
