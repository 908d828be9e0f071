//! The SGD thread's loop: the demonstrations, pre-training, updates as the rate limit allows,
//! then the last transitions, the final checkpoint and the delivered actor.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use bus::rate::RateLimiter;
use crossbeam::channel::{Receiver, Sender};
use schemas::Waiting;

use super::learning::{Learning, WeightsFrom, publishable};
use super::{LearnerError, Progress, SgdContext};
use crate::intake::Incoming;
use crate::state::CHECKPOINT_FILE;

pub(super) fn sgd_thread(
    ctx: &SgdContext<'_>,
    incoming: Receiver<Incoming>,
    progress: Sender<Progress>,
    param_count: &Sender<Result<usize, String>>,
) -> Result<(), LearnerError> {
    let cfg = ctx.cfg;
    let ckpt_path = ctx.run_dir.join(CHECKPOINT_FILE);
    let mut l = if ctx.resume {
        Learning::resumed(ctx, &ckpt_path)?
    } else {
        Learning::fresh(ctx)?
    };
    let flat = equi::params::to_flat(&l.sac.actor_vs)?;
    let _ = param_count.send(Ok(flat.len()));
    let mut version = l.tally.weights_version + 1;
    l.tally.weights_version = version;
    let send = |p: Progress| progress.send(p).map_err(|_| LearnerError::SgdThread);

    if cfg.sac.critic_warmup_steps > 0 && cfg.sac.critic_warmup_steps >= cfg.run.max_train_steps {
        tracing::warn!(
            warmup = cfg.sac.critic_warmup_steps,
            steps = cfg.run.max_train_steps,
            "sac.critic_warmup_steps covers the whole run: the actor will not train (lower it)"
        );
    }
    let limiter = RateLimiter {
        ratio: cfg.sac.update_to_data,
    };
    // A run stopped before its first SGD step (in its expert phase or pre-training) pre-trains
    // when it is resumed.
    let initial = if cfg.sac.pretrain_steps > 0 && l.tally.sgd_steps == 0 {
        pretrained(&mut l, ctx, &incoming, &send)?
    } else if ctx.resume {
        Some(publishable(flat, WeightsFrom::Checkpoint)?)
    } else {
        Some(publishable(flat, WeightsFrom::Init)?)
    };
    // The initial (or resumed, or pre-trained) policy: the workers act once it is in. After a
    // stop before it, the run goes straight to its final checkpoint, which keeps the
    // demonstrations stored so far.
    if let Some(flat) = initial {
        send(l.progress(None, Some((version, flat)), false))?;
    }
    // What made the actor a checkpoint between updates holds.
    let mut last = if ctx.resume {
        WeightsFrom::Checkpoint
    } else {
        WeightsFrom::Init
    };
    while l.tally.sgd_steps < cfg.run.max_train_steps && !ctx.controls.stop.load(Ordering::Relaxed)
    {
        let got = l.take_all(&incoming);
        let waiting = l.what_blocks(cfg, &limiter, ctx.controls);
        let changed = waiting != l.waiting;
        l.waiting = waiting;
        if waiting == Waiting::Nothing {
            // Said before an update, which may outlast run.stall_timeout_s on a loaded CPU:
            // the bus thread must not take a learner busy updating for one waiting for data.
            if changed {
                send(l.progress(None, None, false))?;
            }
            let (stats, weights) = l.update(ctx, &mut version)?;
            last = WeightsFrom::Update {
                step: l.tally.sgd_steps,
                critic_loss: stats.critic_loss,
            };
            send(l.progress(Some(stats), weights, false))?;
            continue;
        }
        if l.checkpoint_if_due(cfg, &ckpt_path, ctx.controls, false, last)? || got > 0 || changed {
            send(l.progress(None, None, false))?;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    // Training is over, but workers may still be finishing a step: take everything until
    // the bus thread closes the channel, so that nothing a worker sent is lost; the episodes
    // the workers stopped in are stored as they are.
    send(l.progress(None, None, true))?;
    for msg in incoming.iter() {
        l.take(msg);
        // The bus thread waits for every stopped worker to be caught up: keep it informed.
        send(l.progress(None, None, true))?;
    }
    l.checkpoint(cfg, &ckpt_path)?;
    send(l.progress(None, None, true))?;
    l.save_actors(
        &ctx.run_dir.join("actor.safetensors"),
        &ctx.run_dir.join("actor_online.safetensors"),
    )
}

/// The pre-trained actor's weights, once the demonstrations are in (a resumed run trains on
/// those its checkpoint holds) and the actor is cloned on them, its snapshot saved as step 0
/// of the learning curve; `None` when the run stopped first.
pub(super) fn pretrained(
    l: &mut Learning,
    ctx: &SgdContext<'_>,
    incoming: &Receiver<Incoming>,
    send: &impl Fn(Progress) -> Result<(), LearnerError>,
) -> Result<Option<Vec<f32>>, LearnerError> {
    let cfg = ctx.cfg;
    wait_for_demos(l, ctx, incoming, send)?;
    l.waiting = Waiting::Pretraining;
    send(l.progress(None, None, false))?;
    let Some(loss) = l.pretrain(cfg, ctx.device, &ctx.controls.stop)? else {
        return Ok(None);
    };
    l.waiting = Waiting::Nothing;
    let flat = publishable(
        equi::params::to_flat(&l.sac.actor_vs)?,
        WeightsFrom::Pretraining { loss },
    )?;
    if cfg.run.snapshot_every > 0 {
        l.save_actors(
            &snapshot(ctx.run_dir, "actor", 0),
            &snapshot(ctx.run_dir, "online", 0),
        )?;
    }
    Ok(Some(flat))
}

/// `snapshots/<kind>_<step>.safetensors` in the run folder.
pub(super) fn snapshot(run_dir: &Path, kind: &str, step: u64) -> PathBuf {
    run_dir
        .join("snapshots")
        .join(format!("{kind}_{step:07}.safetensors"))
}

/// How long the learner waits for the next transition of an unfinished expert phase before
/// it pre-trains on the demonstrations it has: a worker restarted in its expert phase skips
/// the rest of it.
const DEMO_STALL: Duration = Duration::from_secs(120);

/// Takes transitions until all `env.expert_episodes` demonstrations are stored (or the run
/// stops), checkpointing when an outbox passes its fill mark and keeping the bus thread
/// informed, so the workers' outboxes drain.
pub(super) fn wait_for_demos(
    l: &mut Learning,
    ctx: &SgdContext<'_>,
    incoming: &Receiver<Incoming>,
    send: &impl Fn(Progress) -> Result<(), LearnerError>,
) -> Result<(), LearnerError> {
    let (cfg, controls) = (ctx.cfg, ctx.controls);
    let path = ctx.run_dir.join(CHECKPOINT_FILE);
    let want = u64::from(cfg.env.expert_episodes);
    let mut heard = Instant::now();
    l.waiting = Waiting::Demonstrations;
    while l.tally.demos < want && !controls.stop.load(Ordering::Relaxed) {
        let got = l.take_all(incoming);
        if got > 0 {
            heard = Instant::now();
        }
        if l.checkpoint_if_due(cfg, &path, controls, false, WeightsFrom::Init)? || got > 0 {
            send(l.progress(None, None, false))?;
        } else if l.tally.demos > 0 && heard.elapsed() > DEMO_STALL {
            tracing::warn!(
                have = l.tally.demos,
                want,
                secs = DEMO_STALL.as_secs(),
                "no transition for a while with the expert phase unfinished (a worker restarted \
                 in it skips the rest): pre-training on the demonstrations stored"
            );
            break;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    tracing::info!(
        demonstrations = l.tally.demos,
        transitions = l.buffer.len(),
        "demonstrations in"
    );
    Ok(())
}
