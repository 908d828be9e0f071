//! The learner process's tests that need its internals.
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Instant;

use schemas::{RunConfig, SampleAugmentation, Sampling, TransitionFlags, Waiting};

use super::learning::*;
use super::sgd_side::*;
use super::*;
use crate::buffer::Batch;
use crate::intake::Incoming;
use crate::sac::UpdateStats;
use crate::state::CHECKPOINT_FILE;
use tch::Tensor;

fn config() -> RunConfig {
    let mut cfg = RunConfig::default();
    cfg.network.n_hidden = 8;
    cfg.buffer.capacity = 100;
    cfg.sac.batch_size = 4;
    cfg
}

fn context<'a>(
    cfg: &'a RunConfig,
    run_dir: &'a Path,
    resume: bool,
    controls: &'a Controls,
) -> SgdContext<'a> {
    SgdContext {
        cfg,
        net: equi::models::net_config(cfg),
        device: tch::Device::Cpu,
        run_dir,
        resume,
        controls,
    }
}

/// One expert episode of 6 transitions from worker 0.
fn demonstration() -> Vec<Incoming> {
    (0..6)
        .map(|seq| {
            let mut t = transition(0, seq, seq == 5);
            t.flags.set(TransitionFlags::EXPERT, true);
            t
        })
        .collect()
}

fn transition(worker: u32, seq: u64, last: bool) -> Incoming {
    let mut flags = TransitionFlags::default();
    flags.set(TransitionFlags::LAST, last);
    flags.set(TransitionFlags::DONE, last);
    let side = 128 * 128;
    Incoming {
        worker_id: worker,
        seq,
        obs: (0..side)
            .map(|i| (i % 97) as f32 * 0.003 + seq as f32 * 0.01)
            .collect(),
        next_obs: (0..side).map(|i| (i % 89) as f32 * 0.003).collect(),
        flags,
        action: [0.1, -0.2 * seq as f32 / 6.0, 0.3, 0.0, 0.5],
        reward: f32::from(u8::from(last)),
    }
}

fn update(l: &mut Learning, cfg: &RunConfig) -> UpdateStats {
    l.sgd_step(cfg, tch::Device::Cpu).unwrap()
}

#[test]
fn rot_rad_turns_the_sampled_batches_and_leaves_the_buffer_as_stored() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let controls = Controls::default();
    let mut plain_cfg = config();
    plain_cfg.buffer.augmentation = schemas::BufferAugmentation::None;
    let mut rot_rad = plain_cfg.clone();
    rot_rad.buffer.sample_augmentation = SampleAugmentation::So2;
    let mut batches = Vec::new();
    for cfg in [&plain_cfg, &rot_rad] {
        let mut l = Learning::fresh(&context(cfg, dir.path(), false, &controls)).unwrap();
        for seq in 0..6 {
            l.take(transition(0, seq, seq == 5));
        }
        batches.push(l.draw_now(cfg, tch::Device::Cpu).batch);
    }
    let (a, b) = (&batches[0], &batches[1]);
    assert!(
        a.angle.iter().all(|&t| t == 0.0),
        "no buffer copies: {:?}",
        a.angle
    );
    assert!(
        b.angle.iter().all(|&t| t != 0.0),
        "a fresh angle each: {:?}",
        b.angle
    );
    assert_eq!(a.entry, b.entry, "the same entries, turned");
    assert_ne!(a.obs, b.obs);
}

#[test]
fn the_critic_warmup_trains_the_critic_alone_then_the_actor_follows() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.sac.critic_warmup_steps = 2;
    let controls = Controls::default();
    let ctx = context(&cfg, dir.path(), false, &controls);
    let mut l = Learning::fresh(&ctx).unwrap();
    for seq in 0..6 {
        l.take(transition(0, seq, seq == 5));
    }
    let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs).unwrap();
    let (actor, alpha) = (flat(&l.sac.actor_vs), l.sac.alpha());
    let (mut critic, mut target) = (flat(&l.sac.critic_vs), flat(&l.sac.target_vs));
    for step in 1..=2 {
        let s = update(&mut l, &cfg);
        assert!(s.critic_loss.is_finite(), "step {step}");
        assert_eq!((s.actor_loss, s.alpha_loss, s.entropy), (None, None, None));
        assert_eq!(flat(&l.sac.actor_vs), actor, "step {step} moved the actor");
        assert_eq!(l.sac.alpha(), alpha, "step {step} moved α");
        assert_ne!(
            flat(&l.sac.critic_vs),
            critic,
            "step {step} left the critic"
        );
        assert_ne!(
            flat(&l.sac.target_vs),
            target,
            "step {step} left the target"
        );
        (critic, target) = (flat(&l.sac.critic_vs), flat(&l.sac.target_vs));
    }
    let s = update(&mut l, &cfg);
    assert!(s.actor_loss.is_some_and(f64::is_finite) && s.entropy.is_some());
    assert_ne!(
        flat(&l.sac.actor_vs),
        actor,
        "after the warm-up the actor trains"
    );
    assert_ne!(l.sac.alpha(), alpha);
    assert_eq!(l.tally.sgd_steps, 3, "warm-up steps are SGD steps");
}

#[test]
fn a_checkpoint_round_trip_gives_identical_networks_optimisers_and_buffer() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    // With priorities and an averaged actor, so that they round-trip too.
    cfg.buffer.sampling = Sampling::Prioritized;
    cfg.sac.actor_average = 0.9;
    let controls = Controls::default();
    let mut ctx = context(&cfg, dir.path(), false, &controls);
    let mut a = Learning::fresh(&ctx).unwrap();
    for seq in 0..6 {
        a.take(transition(0, seq, seq == 5));
    }
    a.take(transition(1, 0, false)); // mid-episode, and stored all the same
    update(&mut a, &cfg);
    update(&mut a, &cfg);
    let path = dir.path().join(CHECKPOINT_FILE);
    a.checkpoint(&cfg, &path).unwrap();
    assert_eq!(a.durable_next[..2], [6, 1]);

    ctx.resume = true;
    let mut b = Learning::resumed(&ctx, &path).unwrap();
    assert_eq!(a.tally, b.tally);
    assert_eq!(b.intake.next_seq()[..2], [6, 1]);
    let obs = Tensor::rand([2, 2, 128, 128], tch::kind::FLOAT_CPU) * 0.3;
    let act = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
    let (ma, sa) = a.sac.actor.forward(&obs).unwrap();
    let (mb, sb) = b.sac.actor.forward(&obs).unwrap();
    assert!(ma.equal(&mb) && sa.equal(&sb), "actor outputs differ");
    for (ca, cb) in [
        (&a.sac.critic, &b.sac.critic),
        (&a.sac.target, &b.sac.target),
    ] {
        let (qa, _) = ca.forward(&obs, &act).unwrap();
        let (qb, _) = cb.forward(&obs, &act).unwrap();
        assert!(qa.equal(&qb), "critic/target outputs differ");
    }
    assert_eq!(a.sac.alpha(), b.sac.alpha());
    let flat = |l: &Learning| equi::params::to_flat(l.sac.delivered_actor()).unwrap();
    assert_eq!(flat(&a), flat(&b), "the averaged actors differ");
    assert_ne!(
        flat(&a),
        equi::params::to_flat(&a.sac.actor_vs).unwrap(),
        "the average is the actor itself"
    );
    // Same buffer contents and sampling stream, same optimiser moments: the next update
    // is the same update.
    let (mut ba, mut bb) = (Batch::default(), Batch::default());
    let mut ra = a.rng.clone();
    let mut rb = b.rng.clone();
    a.buffer.sample_into(16, &mut ra, &mut ba);
    b.buffer.sample_into(16, &mut rb, &mut bb);
    assert_eq!(ba, bb, "the buffers differ");
    assert!(b.buffer.per_params().is_some(), "priorities were lost");
    // Each update seeds its own noise from the run seed and its index, so the torch draws
    // made above (by Tensor::rand, and by `a` before `b` here) do not matter: the resumed
    // learner repeats the one never stopped bit for bit.
    for _ in 0..2 {
        assert_eq!(update(&mut a, &cfg), update(&mut b, &cfg));
    }
    assert_eq!(flat(&a), flat(&b), "the averages moved apart");
    for (what, va, vb) in [
        ("actor", &a.sac.actor_vs, &b.sac.actor_vs),
        ("critic", &a.sac.critic_vs, &b.sac.critic_vs),
        ("target", &a.sac.target_vs, &b.sac.target_vs),
    ] {
        let (fa, fb) = (equi::params::to_flat(va), equi::params::to_flat(vb));
        assert_eq!(fa.unwrap(), fb.unwrap(), "the {what}s moved apart");
    }

    // The run delivers the average and keeps the actor itself beside it.
    let file = |name: &str| dir.path().join(name);
    a.save_actors(
        &file("actor.safetensors"),
        &file("actor_online.safetensors"),
    )
    .unwrap();
    a.save_actors(
        &file("snapshots/actor_0000003.safetensors"),
        &file("snapshots/online_0000003.safetensors"),
    )
    .unwrap();
    for (file, vs) in [
        ("actor.safetensors", a.sac.delivered_actor()),
        ("actor_online.safetensors", &a.sac.actor_vs),
        (
            "snapshots/actor_0000003.safetensors",
            a.sac.delivered_actor(),
        ),
        ("snapshots/online_0000003.safetensors", &a.sac.actor_vs),
    ] {
        let mut loaded = tch::nn::VarStore::new(tch::Device::Cpu);
        equi::models::actor(&loaded.root(), &ctx.net).unwrap();
        equi::params::load_safetensors(&mut loaded, &dir.path().join(file)).unwrap();
        assert_eq!(
            equi::params::to_flat(&loaded).unwrap(),
            equi::params::to_flat(vs).unwrap(),
            "{file}"
        );
    }
}

#[test]
fn non_finite_weights_are_not_published_and_the_error_says_what_to_do() {
    let _rng = equi::testing::torch_rng_lock();
    let update = WeightsFrom::Update {
        step: 3,
        critic_loss: f64::NAN,
    };
    assert_eq!(publishable(vec![0.5, -1.0], update).unwrap(), [0.5, -1.0]);
    let err = publishable(vec![0.5, f32::NAN], update)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("SGD step 3") && err.contains("without publishing"),
        "{err}"
    );
    for (from, says) in [
        (WeightsFrom::Init, "report it"),
        (WeightsFrom::Checkpoint, "start a fresh run"),
        (
            WeightsFrom::Pretraining { loss: f64::NAN },
            "sac.pretrain_steps = 0",
        ),
    ] {
        let err = publishable(vec![f32::INFINITY], from)
            .unwrap_err()
            .to_string();
        assert!(err.contains(says), "{err}");
    }
}

/// Pre-training moves the actor, and an averaged actor starts from the cloned one: the
/// step-0 snapshot is the policy the workers first act with.
#[test]
fn pretraining_clones_the_actor_and_the_average_starts_from_it() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.sac.actor_average = 0.9;
    cfg.sac.pretrain_steps = 3;
    let controls = Controls::default();
    let ctx = context(&cfg, dir.path(), false, &controls);
    let mut l = Learning::fresh(&ctx).unwrap();
    for t in demonstration() {
        l.take(t);
    }
    let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs).unwrap();
    let before = flat(&l.sac.actor_vs);
    assert_eq!(flat(l.sac.delivered_actor()), before);
    let loss = l
        .pretrain(&cfg, tch::Device::Cpu, &controls.stop)
        .unwrap()
        .expect("pre-training stopped without a stop");
    assert!(loss.is_finite() && loss > 0.0, "clone loss {loss}");
    let cloned = flat(&l.sac.actor_vs);
    assert_ne!(cloned, before, "pre-training did not move the actor");
    assert_eq!(
        flat(l.sac.delivered_actor()),
        cloned,
        "the average still holds the untrained actor"
    );
    assert_eq!(l.tally.sgd_steps, 0, "pre-training counted as SGD steps");
}

/// Pre-training gathers each next batch while a step trains: the clone is the serial one's
/// bit for bit, and no batch is drawn past the last step (the sampling RNG has drawn exactly
/// one plan per step, so the first SGD batch is the one it would have been).
#[test]
fn prefetched_pretraining_clones_the_serial_actor_and_draws_one_batch_per_step() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let controls = Controls::default();
    let mut on = config();
    on.sac.pretrain_steps = 4;
    on.buffer.prefetch = schemas::Prefetch::On;
    let mut off = on.clone();
    off.buffer.prefetch = schemas::Prefetch::Off;
    let fresh = |cfg: &RunConfig| {
        let mut l = Learning::fresh(&context(cfg, dir.path(), false, &controls)).unwrap();
        for t in demonstration() {
            l.take(t);
        }
        l
    };
    let mut drawing = fresh(&on);
    let draws = crate::draw::Draws::of(&on, tch::Device::Cpu);
    for _ in 0..on.sac.pretrain_steps {
        draws.plan(&drawing.buffer, &mut drawing.rng);
    }
    let [a, b] = [&on, &off].map(|cfg| {
        let mut l = fresh(cfg);
        l.pretrain(cfg, tch::Device::Cpu, &controls.stop)
            .unwrap()
            .expect("pre-training stopped without a stop");
        l
    });
    let flat = |l: &Learning| equi::params::to_flat(&l.sac.actor_vs).unwrap();
    assert_eq!(flat(&a), flat(&b), "the clones differ");
    assert!(
        a.rng == drawing.rng && b.rng == drawing.rng,
        "a batch drawn past the last step"
    );
}

/// The bus thread learns that the learner is updating before the update runs: an update
/// longer than the stall timeout (a starved CPU) must not read as a learner still waiting
/// for agent steps beside workers waiting for it, which would end the run.
#[test]
fn the_learner_says_it_is_updating_before_a_long_update() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.sac.pretrain_steps = 0;
    cfg.sac.training_offset = 4;
    cfg.run.max_train_steps = 1;
    cfg.run.snapshot_every = 0;
    let controls = Controls::default();
    let ctx = context(&cfg, dir.path(), false, &controls);
    let (tx, incoming) = channel::unbounded();
    let (progress, reports) = channel::unbounded();
    let (count, _count) = channel::bounded(1);
    let seen = std::thread::scope(|s| {
        let sgd = s.spawn(|| sgd_thread(&ctx, incoming, progress, &count));
        for t in demonstration() {
            tx.send(t).unwrap();
        }
        let mut seen = Vec::new();
        // The demonstrations alone: it waits for agent steps.
        loop {
            let p = reports.recv().unwrap();
            seen.push((p.waiting, p.stats.is_some()));
            if p.waiting == Waiting::AgentSteps {
                break;
            }
        }
        tx.send(transition(1, 0, false)).unwrap();
        drop(tx);
        sgd.join().unwrap().unwrap();
        seen.extend(reports.try_iter().map(|p| (p.waiting, p.stats.is_some())));
        seen
    });
    let update = seen
        .iter()
        .position(|(_, stats)| *stats)
        .expect("no update");
    assert_eq!(
        seen[update - 1],
        (Waiting::Nothing, false),
        "the update was not announced: {seen:?}"
    );
}

#[test]
fn a_run_stopped_before_pretraining_keeps_its_demonstrations_and_pretrains_when_resumed() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.sac.pretrain_steps = 3;
    cfg.run.max_train_steps = 0;
    cfg.run.snapshot_every = 0;
    // Runs the SGD thread on `sent` (then a closed channel); returns the weights it
    // published.
    let run = |resume: bool, stopped: bool, sent: Vec<Incoming>| -> Vec<Vec<f32>> {
        let controls = Controls::default();
        controls.stop.store(stopped, Ordering::Relaxed);
        let ctx = context(&cfg, dir.path(), resume, &controls);
        let (tx, incoming) = channel::unbounded();
        for t in sent {
            tx.send(t).unwrap();
        }
        drop(tx);
        let (progress, published) = channel::unbounded();
        let (count, _count) = channel::bounded(1);
        sgd_thread(&ctx, incoming, progress, &count).unwrap();
        published
            .try_iter()
            .filter_map(|p| p.weights)
            .map(|w| w.1)
            .collect()
    };
    // Ctrl-C while the demonstrations arrive: nothing published, nothing lost.
    assert!(
        run(false, true, demonstration()).is_empty(),
        "published before pre-training"
    );
    let path = dir.path().join(CHECKPOINT_FILE);
    let controls = Controls::default();
    let stored = Learning::resumed(&context(&cfg, dir.path(), true, &controls), &path).unwrap();
    assert_eq!(
        stored.buffer.len(),
        6,
        "the demonstrations were not checkpointed"
    );
    assert_eq!(stored.tally.sgd_steps, 0);
    let untrained = equi::params::to_flat(&stored.sac.actor_vs).unwrap();
    // Resumed, the run pre-trains on them before it publishes its first actor.
    let published = run(true, false, Vec::new());
    assert_eq!(published.len(), 1);
    assert_ne!(
        published[0], untrained,
        "the resumed run skipped pre-training"
    );
}

#[test]
fn a_stopped_clone_is_undone_and_the_resumed_clone_repeats_the_uninterrupted_one() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut long = config();
    long.sac.pretrain_steps = 1_000_000;
    let mut short = long.clone();
    short.sac.pretrain_steps = 3;
    let controls = Controls::default();
    let stop = &controls.stop;
    let demonstrated = || {
        let mut l = Learning::fresh(&context(&short, dir.path(), false, &controls)).unwrap();
        for t in demonstration() {
            l.take(t);
        }
        l
    };
    let flat = |l: &Learning| equi::params::to_flat(&l.sac.actor_vs).unwrap();
    let mut stopped = demonstrated();
    let (actor, opt, rng) = (
        flat(&stopped),
        stopped.sac.actor_opt.state().unwrap(),
        stopped.rng.clone(),
    );
    // Ctrl-C in the middle of a clone that could not finish in time.
    let started = Instant::now();
    let loss = std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(Duration::from_millis(300));
            stop.store(true, Ordering::Relaxed);
        });
        stopped
            .pretrain(&long, tch::Device::Cpu, &controls.stop)
            .unwrap()
    });
    assert_eq!(loss, None, "pre-training ran on after a stop");
    assert!(started.elapsed() >= Duration::from_millis(300));
    assert_eq!(flat(&stopped), actor, "the half-cloned actor was kept");
    assert_eq!(stopped.sac.actor_opt.state().unwrap(), opt);
    assert_eq!(stopped.rng, rng, "the sampling stream moved on");
    // Cloned again, it clones bit for bit as a learner that was never stopped.
    stop.store(false, Ordering::Relaxed);
    let mut never_stopped = demonstrated();
    for l in [&mut stopped, &mut never_stopped] {
        l.pretrain(&short, tch::Device::Cpu, &controls.stop)
            .unwrap()
            .expect("pre-training stopped without a stop");
    }
    assert_ne!(
        flat(&never_stopped),
        actor,
        "pre-training did not move the actor"
    );
    assert_eq!(flat(&stopped), flat(&never_stopped));
}

#[test]
fn corrupt_or_foreign_checkpoints_are_refused_naming_the_file() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config();
    let controls = Controls::default();
    let ctx = context(&cfg, dir.path(), true, &controls);
    let path = dir.path().join(CHECKPOINT_FILE);
    let mut l = Learning::fresh(&ctx).unwrap();
    l.checkpoint(&cfg, &path).unwrap();

    let mut other = config();
    other.network.n_hidden = 16;
    let other_ctx = SgdContext { cfg: &other, ..ctx };
    let err = Learning::resumed(&other_ctx, &path)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains(CHECKPOINT_FILE)
            && err.contains("network.n_hidden = 8 in the checkpoint, 16 now"),
        "{err}"
    );
    let mut longer = config();
    longer.run.max_train_steps += 500;
    let longer_ctx = SgdContext {
        cfg: &longer,
        ..ctx
    };
    assert!(
        Learning::resumed(&longer_ctx, &path).is_ok(),
        "extending a run is allowed"
    );

    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&path, bytes).unwrap();
    let err = Learning::resumed(&ctx, &path).err().unwrap().to_string();
    assert!(
        err.contains(CHECKPOINT_FILE) && err.contains("checksum"),
        "{err}"
    );
}

/// `n` expert transitions of 142-pixel maps, each with a 20-pixel block at its own place.
fn demonstrations_142(n: u64) -> Vec<Incoming> {
    let side = 142;
    let block = |seq: u64| -> Vec<f32> {
        let (r0, c0) = (10 + (seq * 37) % 100, 10 + (seq * 61) % 100);
        (0..side * side)
            .map(|i| {
                let (r, c) = ((i / side) as u64, (i % side) as u64);
                let inside = (r0..r0 + 20).contains(&r) && (c0..c0 + 20).contains(&c);
                if inside { 0.2 } else { 0.0 }
            })
            .collect()
    };
    (0..n)
        .map(|seq| {
            let mut t = transition(0, seq, seq == n - 1);
            t.flags.set(TransitionFlags::EXPERT, true);
            t.obs = block(seq);
            t.next_obs = block(seq + 1);
            t
        })
        .collect()
}

fn crop_config(rad: bool) -> RunConfig {
    let mut cfg = config();
    cfg.env.heightmap_size = 142;
    cfg.buffer.augmentation = schemas::BufferAugmentation::None;
    if rad {
        cfg.network.model = schemas::Model::Cnn;
        cfg.buffer.sample_augmentation = SampleAugmentation::Crop;
    } else {
        cfg.network.model = schemas::Model::Ferm;
        cfg.sac.algorithm = schemas::Algorithm::Ferm;
    }
    cfg
}

#[test]
fn rad_and_ferm_train_on_128_crops_of_the_142_maps_and_ferm_adds_its_positives() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let controls = Controls::default();
    for rad in [true, false] {
        let cfg = crop_config(rad);
        let mut l = Learning::fresh(&context(&cfg, dir.path(), false, &controls)).unwrap();
        for t in demonstrations_142(8) {
            l.take(t);
        }
        let b = l.draw_now(&cfg, tch::Device::Cpu).batch;
        assert_eq!((b.side, b.obs.len()), (128, 4 * 128 * 128));
        assert_eq!(b.positive.len(), if rad { 0 } else { 4 * 128 * 128 });
        let stats = update(&mut l, &cfg);
        assert!(stats.critic_loss.is_finite(), "rad {rad}: {stats:?}");
    }
}

/// FERM's pre-training: the contrastive loss falls on the demonstrations, the critic's Q
/// heads stay as they were, and the actor's convs follow the critic's.
#[test]
fn ferms_contrastive_pretraining_lowers_its_loss_and_ties_the_actors_convs() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let controls = Controls::default();
    let mut cfg = crop_config(false);
    cfg.sac.batch_size = 8;
    cfg.sac.pretrain_steps = 1;
    let mut l = Learning::fresh(&context(&cfg, dir.path(), false, &controls)).unwrap();
    for t in demonstrations_142(16) {
        l.take(t);
    }
    let var = |vs: &tch::nn::VarStore, name: &str| vs.variables()[name].copy();
    let conv = "enc.convs.conv1.weight";
    let (conv0, head0) = (
        var(&l.sac.critic_vs, conv),
        var(&l.sac.critic_vs, "q1.fc1.weight"),
    );
    assert!(
        var(&l.sac.actor_vs, conv).equal(&conv0),
        "tied from the start"
    );
    let mut pretrain = |steps: u64| {
        let cfg = RunConfig {
            sac: schemas::SacConfig {
                pretrain_steps: steps,
                ..cfg.sac.clone()
            },
            ..cfg.clone()
        };
        l.pretrain(&cfg, tch::Device::Cpu, &controls.stop)
            .unwrap()
            .unwrap()
    };
    // Each one-step pre-training returns that step's loss, before its update.
    let losses: Vec<f64> = (0..100).map(|_| pretrain(1)).collect();
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let (first, last) = (mean(&losses[..5]), mean(&losses[80..]));
    assert!(
        last < 0.6 * first,
        "contrastive loss {first} -> {last}: {losses:?}"
    );
    let conv1 = var(&l.sac.critic_vs, conv);
    assert!(!conv1.equal(&conv0), "the encoder did not learn");
    assert!(
        var(&l.sac.actor_vs, conv).equal(&conv1),
        "the actor's convs are not the critic's"
    );
    assert!(
        var(&l.sac.critic_vs, "q1.fc1.weight").equal(&head0),
        "a Q head moved"
    );
}

/// The batches drawn ahead on another thread are the ones the SGD thread gathers itself,
/// bit for bit, under each augmentation that draws random numbers: the same updates, the
/// same next batch, with transitions stored between the updates.
#[test]
fn prefetched_batches_are_the_serial_ones_bit_for_bit() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let controls = Controls::default();
    let mut rot_rad = config();
    rot_rad.buffer.sampling = Sampling::Prioritized;
    rot_rad.buffer.sample_augmentation = SampleAugmentation::So2;
    let mut drq = config();
    drq.sac.algorithm = schemas::Algorithm::SacDrq;
    for base in [rot_rad, drq] {
        let mut base = base;
        base.buffer.prefetch = schemas::Prefetch::On;
        let mut serial_cfg = base.clone();
        serial_cfg.buffer.prefetch = schemas::Prefetch::Off;
        let learners = [&base, &serial_cfg].map(|cfg| {
            let mut l = Learning::fresh(&context(cfg, dir.path(), false, &controls)).unwrap();
            for t in demonstration() {
                l.take(t);
            }
            l
        });
        let [mut ahead, mut serial] = learners;
        let mut batches = Vec::new();
        for seq in 0..4 {
            let stats =
                [(&mut ahead, &base), (&mut serial, &serial_cfg)].map(|(l, cfg)| update(l, cfg));
            assert_eq!(stats[0], stats[1], "{:?}: update {seq}", base.sac.algorithm);
            let next = [&ahead, &serial].map(|l| l.ahead.as_ref().unwrap());
            assert_eq!(next[0].batch, next[1].batch);
            assert!(next[0].tensors.obs.equal(&next[1].tensors.obs));
            assert!(next[0].tensors.next_obs.equal(&next[1].tensors.next_obs));
            batches.push(next[0].batch.clone());
            for l in [&mut ahead, &mut serial] {
                l.take(transition(1, seq, false));
            }
        }
        assert_ne!(batches[0].entry, batches[1].entry, "every batch alike");
        let flat = |l: &Learning| equi::params::to_flat(&l.sac.critic_vs).unwrap();
        assert_eq!(flat(&ahead), flat(&serial), "the critics moved apart");
    }
}

/// A checkpoint holds the plan of the batch drawn ahead, and the resumed run gathers it
/// again: it goes on exactly as the run never stopped, also when a transition stored after
/// the gather replaced one of the batch's entries (the FIFO is full).
#[test]
fn a_resumed_run_trains_on_the_batches_the_uninterrupted_one_does() {
    let _rng = equi::testing::torch_rng_lock();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.buffer.capacity = 15; // 3 transitions, 4 copies each
    cfg.buffer.sampling = Sampling::Prioritized;
    let controls = Controls::default();
    let mut ctx = context(&cfg, dir.path(), false, &controls);
    let mut a = Learning::fresh(&ctx).unwrap();
    for t in demonstration() {
        a.take(t);
    }
    update(&mut a, &cfg);
    // Store until one replaces an entry of the batch drawn ahead (3 replace every one).
    let mut seq = 0;
    while !a.ahead.as_ref().unwrap().is_stale(&a.buffer) {
        assert!(
            seq < 3,
            "3 transitions replaced none of the batch's entries"
        );
        a.take(transition(1, seq, false));
        seq += 1;
    }
    let path = dir.path().join(CHECKPOINT_FILE);
    a.checkpoint(&cfg, &path).unwrap();
    ctx.resume = true;
    let mut b = Learning::resumed(&ctx, &path).unwrap();
    let plans = [&a, &b].map(|l| l.ahead.as_ref().map(|d| d.plan.clone()));
    assert!(plans[0].is_some() && plans[0] == plans[1], "{plans:?}");
    for seq in seq..seq + 3 {
        assert_eq!(update(&mut a, &cfg), update(&mut b, &cfg), "update {seq}");
        for l in [&mut a, &mut b] {
            l.take(transition(1, seq, false));
        }
    }
    let flat = |l: &Learning| equi::params::to_flat(&l.sac.actor_vs).unwrap();
    assert_eq!(flat(&a), flat(&b), "the actors moved apart");
}

/// A resumed run may run longer, gather its batches elsewhere and meet its hosts elsewhere,
/// and nothing else; a checkpoint written before `[bridge]` existed resumes.
#[test]
fn a_resume_refuses_another_configuration_but_not_more_steps_another_prefetch_or_bridge() {
    let cfg = config();
    let path = Path::new("run/checkpoint.eqlk");
    let mut longer = cfg.clone();
    longer.run.max_train_steps += 100;
    longer.buffer.prefetch = schemas::Prefetch::Off;
    longer.bridge.learner_host = "gpu-server".into();
    longer.bridge.port = 7448;
    check_same_run(path, &cfg.to_toml(), &longer.to_toml()).unwrap();
    let before_bridge: String = cfg.to_toml().split("[bridge]").next().unwrap().into();
    check_same_run(path, &before_bridge, &longer.to_toml()).unwrap();
    let mut other = longer;
    other.sac.batch_size = 8;
    let e = check_same_run(path, &cfg.to_toml(), &other.to_toml())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sac.batch_size = 4 in the checkpoint, 8 now") && !e.contains("prefetch"),
        "{e}"
    );
}
