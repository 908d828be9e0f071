//! Whole-model tests: the critic is invariant, the actor's (dx, dy) mean rotates and the rest
//! is unchanged; parameters round-trip through safetensors and the flat vector.
#![allow(clippy::unwrap_used)]

use equi::field::transform_image;
use equi::group::{Element, Group};
use equi::models::{
    self, Architecture, EquiActor, EquiCritic, NetConfig, SacActor, SacCritic, act_on_action,
};
use equi::params;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const EXACT: f64 = 1e-4;

use equi::testing::{rel_err, torch_rng_lock as rng_lock};

fn obs(batch: i64) -> Tensor {
    let depth = Tensor::rand([batch, 1, 128, 128], tch::kind::FLOAT_CPU) * 0.3;
    let holding = Tensor::ones([batch, 1, 128, 128], tch::kind::FLOAT_CPU) * 0.5;
    Tensor::cat(&[depth, holding], 1)
}

/// The 90°-multiple elements (and their flips): those that move pixels exactly.
fn exact_elements(group: Group) -> Vec<Element> {
    let flips: &[bool] = if group.has_flip() {
        &[false, true]
    } else {
        &[false]
    };
    let quarter = std::f64::consts::FRAC_PI_2;
    flips
        .iter()
        .flat_map(|&f| (0..4).map(move |q| group.element_at_angle(f, f64::from(q) * quarter)))
        .collect()
}

/// Checks the actor and critic of `group` in `kind` (f32, or f64: see the SO(2) test).
fn check_models(group: Group, dtheta_sign: bool, kind: Kind) {
    tch::manual_seed(7);
    let mut vs = VarStore::new(Device::Cpu);
    let actor = EquiActor::new(&(vs.root() / "actor"), group, 8, dtheta_sign).unwrap();
    let critic = EquiCritic::new(&(vs.root() / "critic"), group, 8, dtheta_sign).unwrap();
    // Random biases and weights of a trained-looking scale, drawn in name order (the store's
    // map order changes from run to run, and with it which variable got which draw). Biases
    // at the features' scale: larger ones can switch a whole narrow layer off (C4's first has
    // one field), and a dead network is trivially invariant.
    for (name, mut v) in equi::params::variables_by_name(&vs) {
        let scale = if name.ends_with("bias") { 0.002 } else { 0.05 };
        let _ = tch::no_grad(|| v.g_add_(&(v.randn_like() * scale)));
    }
    vs.set_kind(kind);
    let s = obs(2).to_kind(kind);
    let a = (Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0).to_kind(kind);
    let (mean, log_std) = actor.forward(&s).unwrap();
    let (q1, q2) = critic.forward(&s, &a).unwrap();
    for g in exact_elements(group) {
        let gs = transform_image(&s, &g).unwrap();
        let (gmean, glog_std) = actor.forward(&gs).unwrap();
        let expect = act_on_action(&g, &mean, dtheta_sign).unwrap();
        assert!(
            rel_err(&gmean, &expect) <= EXACT,
            "{group} actor mean {g:?}: {}",
            rel_err(&gmean, &expect)
        );
        assert!(
            rel_err(&glog_std, &log_std) <= EXACT,
            "{group} actor log-std {g:?}"
        );
        let ga = act_on_action(&g, &a, dtheta_sign).unwrap();
        let (gq1, gq2) = critic.forward(&gs, &ga).unwrap();
        assert!(
            rel_err(&gq1, &q1) <= EXACT && rel_err(&gq2, &q2) <= EXACT,
            "{group} critic {g:?}"
        );
    }
    // Not trivially invariant: a non-symmetric change of the action changes Q.
    let (q1b, _) = critic.forward(&s, &(a.shallow_clone() * 0.5)).unwrap();
    assert!(rel_err(&q1b, &q1) > 1e-4);
    // And (dx, dy) really turns: a quarter turn maps it to (−dy, dx).
    let g = group.element_at_angle(false, std::f64::consts::FRAC_PI_2);
    let (gmean, _) = actor.forward(&transform_image(&s, &g).unwrap()).unwrap();
    let turned = Tensor::cat(&[mean.narrow(1, 2, 1).neg(), mean.narrow(1, 1, 1)], 1);
    let err = (gmean.narrow(1, 1, 2) - &turned)
        .abs()
        .max()
        .double_value(&[]);
    let scale = mean.abs().max().double_value(&[]);
    assert!(
        err <= EXACT * scale,
        "{group}: turned (dx, dy) off by {err:.1e}"
    );
    // An equivariant head may map the ρ₁ output to ~0 and pass every check above.
    let xy = mean.narrow(1, 1, 2).abs().max().double_value(&[]);
    println!("{group}: |mean (dx, dy)| {xy:.1e}, |mean| {scale:.1e}");
    // (On this noise image ρ₁ is weak: 4e-3 of the mean for D8, 1e-2 for C4.)
    assert!(
        xy > 1e-3 * scale,
        "{group}: the (dx, dy) mean is ~0: {xy:.1e} of {scale:.1e}"
    );
}

#[test]
fn c4_models_are_equivariant() {
    let _rng = rng_lock();
    check_models(Group::Cyclic(4), false, Kind::Float);
}

#[test]
fn d4_models_are_equivariant() {
    let _rng = rng_lock();
    check_models(Group::Dihedral(4), false, Kind::Float);
}

#[test]
fn c8_models_are_equivariant_for_90_degree_turns() {
    let _rng = rng_lock();
    check_models(Group::Cyclic(8), false, Kind::Float);
}

#[test]
fn d8_models_are_equivariant_for_90_degree_turns_and_flips() {
    let _rng = rng_lock();
    check_models(Group::Dihedral(8), false, Kind::Float);
}

// NormMaxPool keeps the largest-norm vector of each window. In f32 the rotated pass sums the
// same products in another order, so its norms differ from the original pass's by ~1e-7
// relative; on random inputs some window holds two norms that close, the other one wins,
// and Q moves by 1–12 % (2 of 20 runs failed in f32). In f64 that rounding is ~1e-16, while
// the two largest norms of every window (of those not all zero) of this seed's inputs are at
// least 7e-7 apart (measured over both tests, every element, both passes), so both passes
// pick the same winner everywhere and what is left is genuine equivariance, held to the same
// 1e-4 (measured error ~1e-15).
#[test]
fn so2_models_are_equivariant_for_90_degree_turns() {
    let _rng = rng_lock();
    check_models(Group::So2 { max_freq: 3 }, false, Kind::Double);
}

// See so2_models_are_equivariant_for_90_degree_turns: f64 for the NormMaxPool decisions.
#[test]
fn o2_models_are_equivariant_for_90_degree_turns_and_flips() {
    let _rng = rng_lock();
    check_models(Group::O2 { max_freq: 3 }, true, Kind::Double);
}

#[test]
fn d4_with_dtheta_as_the_sign_rep_negates_it_under_flips() {
    let _rng = rng_lock();
    check_models(Group::Dihedral(4), true, Kind::Float);
    // The flip negates dθ in the sign-rep action and keeps it in the reference's.
    let a = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4, 0.5]).reshape([1, 5]);
    let flip = Group::Dihedral(4).element(true, 0);
    let signed = act_on_action(&flip, &a, true).unwrap();
    let plain = act_on_action(&flip, &a, false).unwrap();
    assert_eq!(
        Vec::<f32>::try_from(signed.reshape([-1])).unwrap(),
        [0.1, 0.2, -0.3, 0.4, -0.5]
    );
    assert_eq!(
        Vec::<f32>::try_from(plain.reshape([-1])).unwrap(),
        [0.1, 0.2, -0.3, 0.4, 0.5]
    );
}

#[test]
fn sampling_is_squashed_and_its_log_prob_is_corrected() {
    let _rng = rng_lock();
    tch::manual_seed(11);
    let vs = VarStore::new(Device::Cpu);
    let cfg = NetConfig {
        actor_arch: Architecture::Equivariant(Group::Cyclic(4)),
        critic_arch: Architecture::Equivariant(Group::Cyclic(4)),
        n_hidden: 8,
        dtheta_sign: false,
        compute: equi::nn::Compute::default(),
        depth_offset: 0.0,
    };
    let actor = models::actor(&(vs.root() / "actor"), &cfg).unwrap();
    let s = obs(3);
    let sample = actor.sample(&s).unwrap();
    assert!(sample.action.abs().max().double_value(&[]) < 1.0);
    let (mean, log_std) = actor.forward(&s).unwrap();
    assert!(sample.greedy.allclose(&mean.tanh(), 1e-6, 1e-6, false));
    assert!(
        actor
            .greedy(&s)
            .unwrap()
            .allclose(&mean.tanh(), 1e-6, 1e-6, false)
    );
    // Recompute log π from the action: u = atanh(a).
    let u = sample.action.atanh();
    let std = log_std.exp();
    let z = (&u - &mean) / &std;
    let expect = (z.square() * -0.5
        - &log_std
        - 0.5 * (2.0 * std::f64::consts::PI).ln()
        - (sample.action.square().neg() + 1.0 + 1e-6).log())
    .sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
    assert!(
        rel_err(&sample.log_prob, &expect) < 1e-3,
        "{}",
        rel_err(&sample.log_prob, &expect)
    );
    assert!(log_std.max().double_value(&[]) <= models::LOG_STD_MAX);
}

#[test]
fn inference_mode_gives_the_same_actions() {
    let _rng = rng_lock();
    let vs = VarStore::new(Device::Cpu);
    let actor = EquiActor::new(&(vs.root() / "actor"), Group::Dihedral(4), 8, false).unwrap();
    let s = obs(1);
    let plain = actor.greedy(&s).unwrap();
    actor.set_inference(true);
    let cached = tch::no_grad(|| actor.greedy(&s).unwrap());
    let again = tch::no_grad(|| actor.greedy(&s).unwrap());
    assert!(cached.allclose(&plain, 1e-5, 1e-6, false));
    assert!(again.allclose(&cached, 0.0, 0.0, false));
}

/// Inference on oneDNN tensors (the default compute's) acts like the dense path, in fp32 to
/// float rounding and in bf16 to bf16 rounding, and stays equivariant.
#[test]
fn onednn_inference_gives_the_same_actions_and_stays_equivariant() {
    let _rng = rng_lock();
    use equi::nn::Compute;
    tch::manual_seed(3);
    let group = Group::Dihedral(4);
    let vs = VarStore::new(Device::Cpu);
    let actor = EquiActor::new(&(vs.root() / "actor"), group, 8, false).unwrap();
    let s = obs(1);
    let infer = |compute: Compute| {
        actor.set_compute(compute);
        actor.set_inference(true);
        let mean = tch::no_grad(|| actor.forward(&s).unwrap().0);
        actor.set_inference(false);
        mean
    };
    let dense = |compute: Compute| {
        actor.set_compute(compute);
        actor.forward(&s).unwrap().0
    };
    let fp32 = Compute {
        onednn: true,
        ..Compute::default()
    };
    let mean = infer(fp32);
    assert!(rel_err(&mean, &dense(Compute::default())) < 1e-5);
    let bf16 = models::BF16_COMPUTE;
    assert!(bf16.onednn);
    let dense_bf16 = dense(Compute {
        onednn: false,
        ..bf16
    });
    let err = rel_err(&infer(bf16), &dense_bf16);
    assert!(err < 2e-2, "{err}");
    actor.set_compute(fp32);
    actor.set_inference(true);
    for g in exact_elements(group) {
        let gs = transform_image(&s, &g).unwrap();
        let gmean = tch::no_grad(|| actor.forward(&gs).unwrap().0);
        let expect = act_on_action(&g, &mean, false).unwrap();
        assert!(rel_err(&gmean, &expect) <= EXACT, "{g:?}");
    }
}

#[test]
fn parameters_round_trip_through_safetensors_and_the_flat_vector() {
    let _rng = rng_lock();
    tch::manual_seed(5);
    let cfg = NetConfig {
        actor_arch: Architecture::Equivariant(Group::Dihedral(4)),
        critic_arch: Architecture::Equivariant(Group::Dihedral(4)),
        n_hidden: 8,
        dtheta_sign: false,
        compute: equi::nn::Compute::default(),
        depth_offset: 0.0,
    };
    let build = || {
        let vs = VarStore::new(Device::Cpu);
        let actor = models::actor(&(vs.root() / "actor"), &cfg).unwrap();
        (vs, actor)
    };
    let (vs, actor) = build();
    let (mut vs2, actor2) = build();
    let s = obs(1);
    let before = actor.greedy(&s).unwrap();
    assert!(
        !actor2
            .greedy(&s)
            .unwrap()
            .allclose(&before, 1e-4, 1e-4, false)
    );

    let dir = std::env::temp_dir().join(format!("equi-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("actor.safetensors");
    params::save_safetensors(&vs, &path).unwrap();
    params::load_safetensors(&mut vs2, &path).unwrap();
    assert!(
        actor2
            .greedy(&s)
            .unwrap()
            .allclose(&before, 1e-6, 1e-6, false)
    );
    // tch's own VarStore reads the same file.
    let (mut vs3, actor3) = build();
    vs3.load(&path).unwrap();
    assert!(
        actor3
            .greedy(&s)
            .unwrap()
            .allclose(&before, 1e-6, 1e-6, false)
    );
    // Weights without the basis entry (the first basis wrote none) are refused by name.
    let old = dir.join("old-basis.safetensors");
    let named: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
    tch::Tensor::write_safetensors(&named, &old).unwrap();
    let err = params::load_safetensors(&mut vs2, &old)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("kernel basis 1") && err.contains("retrain"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();

    let (mut vs4, actor4) = build();
    let flat = params::to_flat(&vs).unwrap();
    assert_eq!(flat.len() as i64, params::num_parameters(&vs));
    params::load_flat(&mut vs4, &flat).unwrap();
    assert!(
        actor4
            .greedy(&s)
            .unwrap()
            .allclose(&before, 1e-6, 1e-6, false)
    );
    let err = params::load_flat(&mut vs4, &flat[1..])
        .unwrap_err()
        .to_string();
    assert!(err.contains("parameter"), "{err}");
    assert!(
        params::layout(&vs)
            .iter()
            .any(|(n, _)| n == "actor.enc.conv1.weight")
    );
}

#[test]
fn soft_update_moves_the_target_by_tau() {
    let _rng = rng_lock();
    let cfg = NetConfig {
        actor_arch: Architecture::Equivariant(Group::Cyclic(4)),
        critic_arch: Architecture::Equivariant(Group::Cyclic(4)),
        n_hidden: 8,
        dtheta_sign: false,
        compute: equi::nn::Compute::default(),
        depth_offset: 0.0,
    };
    let vs = VarStore::new(Device::Cpu);
    let _critic = models::critic(&(vs.root() / "critic"), &cfg).unwrap();
    let mut target = VarStore::new(Device::Cpu);
    let _t = models::critic(&(target.root() / "critic"), &cfg).unwrap();
    let src = params::to_flat(&vs).unwrap();
    let old = params::to_flat(&target).unwrap();
    params::soft_update(&mut target, &vs, 0.01).unwrap();
    let new = params::to_flat(&target).unwrap();
    for ((s, o), n) in src.iter().zip(&old).zip(&new) {
        assert!((n - (0.01 * s + 0.99 * o)).abs() < 1e-6);
    }
    target.copy(&vs).unwrap();
    assert_eq!(params::to_flat(&target).unwrap(), src);
}

#[test]
fn the_action_gradient_needs_no_graph_through_the_critic_encoder() {
    // The SAC actor step differentiates Q through the action only, on features encoded
    // without a graph: that must be the gradient of the whole forward pass.
    let _rng = rng_lock();
    tch::manual_seed(11);
    let vs = VarStore::new(Device::Cpu);
    let s = obs(3);
    for arch in [
        Architecture::Equivariant(Group::Dihedral(4)),
        Architecture::Cnn,
        Architecture::Ferm,
    ] {
        let cfg = NetConfig {
            actor_arch: arch,
            critic_arch: arch,
            n_hidden: 8,
            dtheta_sign: false,
            compute: equi::nn::Compute::default(),
            depth_offset: 0.0,
        };
        let critic = models::critic(&(vs.root() / format!("{arch:?}")), &cfg).unwrap();
        let grad = |split: bool| {
            let a =
                (Tensor::rand([3, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0).set_requires_grad(true);
            let (q1, q2) = if split {
                let h = tch::no_grad(|| critic.encode(&s)).unwrap();
                critic.q(&h, &a).unwrap()
            } else {
                critic.forward(&s, &a).unwrap()
            };
            let q = q1.minimum(&q2).sum(Kind::Float);
            let g = Tensor::run_backward(&[&q], &[&a], false, false);
            (q.detach(), g[0].shallow_clone())
        };
        tch::manual_seed(5);
        let (q_whole, g_whole) = grad(false);
        tch::manual_seed(5);
        let (q_split, g_split) = grad(true);
        assert!(rel_err(&q_split, &q_whole) <= 1e-6, "{arch:?}: Q differs");
        assert!(
            g_whole.abs().max().double_value(&[]) > 0.0,
            "{arch:?}: Q depends on the action"
        );
        assert!(
            rel_err(&g_split, &g_whole) <= 1e-5,
            "{arch:?}: dQ/da differs by {}",
            rel_err(&g_split, &g_whole)
        );
    }
}

#[test]
fn baselines_have_the_reference_shapes() {
    let _rng = rng_lock();
    let vs = VarStore::new(Device::Cpu);
    let s = obs(2);
    let a = Tensor::zeros([2, 5], tch::kind::FLOAT_CPU);
    for arch in [Architecture::Cnn, Architecture::Ferm] {
        let cfg = NetConfig {
            actor_arch: arch,
            critic_arch: arch,
            n_hidden: 64,
            dtheta_sign: false,
            compute: equi::nn::Compute::default(),
            depth_offset: 0.0,
        };
        let name = format!("{arch:?}");
        let actor = models::actor(&(vs.root() / &name / "actor"), &cfg).unwrap();
        let critic = models::critic(&(vs.root() / &name / "critic"), &cfg).unwrap();
        let (mean, log_std) = actor.forward(&s).unwrap();
        assert_eq!(mean.size(), [2, 5]);
        assert_eq!(log_std.size(), [2, 5]);
        let (q1, q2) = critic.forward(&s, &a).unwrap();
        assert_eq!(q1.size(), [2, 1]);
        assert_eq!(q2.size(), [2, 1]);
    }
    // FERM's feature is 50-d and layer-normalised.
    let enc = equi::models::FermEncoder::new(&(vs.root() / "ferm_enc"));
    let f = enc.forward(&s, false).unwrap();
    assert_eq!(f.size(), [2, 50]);
    assert!(
        f.mean_dim([1i64].as_slice(), false, Kind::Float)
            .abs()
            .max()
            .double_value(&[])
            < 1e-4
    );
}

#[test]
fn ferm_actors_loss_reaches_its_fc_but_not_its_convs() {
    let _rng = rng_lock();
    let vs = VarStore::new(Device::Cpu);
    let actor = equi::models::FermActor::new(&(vs.root() / "actor")).unwrap();
    let (mean, _) = actor.forward(&obs(1)).unwrap();
    mean.sum(Kind::Float).backward();
    let vars = vs.variables();
    let grad = |name: &str| {
        let g = vars[name].grad();
        if g.defined() {
            g.abs().sum(Kind::Float).double_value(&[])
        } else {
            0.0
        }
    };
    assert_eq!(grad("actor.enc.convs.conv1.weight"), 0.0);
    assert!(grad("actor.enc.fc.weight") > 0.0);
}

#[test]
fn bad_inputs_are_clear_errors() {
    let _rng = rng_lock();
    let vs = VarStore::new(Device::Cpu);
    let actor = EquiActor::new(&(vs.root() / "actor"), Group::Cyclic(4), 8, false).unwrap();
    let err = actor
        .forward(&Tensor::zeros([1, 2, 64, 64], tch::kind::FLOAT_CPU))
        .unwrap_err()
        .to_string();
    assert!(err.contains("[batch, 2, 128, 128]"), "{err}");
    assert!(EquiActor::new(&(vs.root() / "a2"), Group::Cyclic(4), 12, false).is_err());
    assert!(EquiActor::new(&(vs.root() / "a3"), Group::Cyclic(2), 8, false).is_err());
}

/// The paper reports about 1.1M parameters for the D4, n_hidden 64 networks.
#[test]
fn d4_parameter_counts_next_to_the_paper() {
    let _rng = rng_lock();
    let vs = VarStore::new(Device::Cpu);
    let _a = EquiActor::new(&(vs.root() / "actor"), Group::Dihedral(4), 64, false).unwrap();
    let vc = VarStore::new(Device::Cpu);
    let _c = EquiCritic::new(&(vc.root() / "critic"), Group::Dihedral(4), 64, false).unwrap();
    let (na, nc) = (params::num_parameters(&vs), params::num_parameters(&vc));
    println!("D4 n_hidden 64: actor {na} parameters, critic {nc} (paper: about 1.1M)");
    assert!((900_000..1_400_000).contains(&na), "{na}");
    assert!(nc > na);
}

#[test]
fn bf16_and_channels_last_match_fp32_and_still_train() {
    let _rng = rng_lock();
    use equi::nn::Compute;
    tch::manual_seed(9);
    let vs = VarStore::new(Device::Cpu);
    let critic = EquiCritic::new(&(vs.root() / "critic"), Group::Dihedral(4), 8, false).unwrap();
    let s = obs(2);
    let a = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
    let (q32, _) = critic.forward(&s, &a).unwrap();
    for compute in [
        Compute {
            bf16: false,
            channels_last: true,
            onednn: false,
        },
        Compute {
            bf16: true,
            channels_last: false,
            onednn: false,
        },
        Compute {
            bf16: true,
            channels_last: true,
            onednn: false,
        },
    ] {
        critic.set_compute(compute);
        let (q, q2) = critic.forward(&s, &a).unwrap();
        assert_eq!(q.kind(), Kind::Float);
        let tol = if compute.bf16 { 5e-2 } else { 1e-5 };
        assert!(
            rel_err(&q, &q32) < tol,
            "{compute:?}: {}",
            rel_err(&q, &q32)
        );
        (q + q2).sum(Kind::Float).backward();
        let w = &vs.variables()["critic.enc.conv1.weight"];
        assert_eq!(w.kind(), Kind::Float);
        assert!(w.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        let _ = w.grad().zero_();
    }
}

/// bf16 encoder convolutions (the default where the CPU has bf16) change outputs by bf16
/// rounding (~1e-3) but stay equivariant to 90° turns and flips to bf16 precision: those permute pixels
/// exactly, but a convolution sums a turned image's products in another order, so an f32
/// accumulator can round to the other side of a bf16 step now and then (one bf16 step is
/// 2⁻⁸ ≈ 3.9e-3 relative; measured 1e-7 to 4e-4 with different bases).
#[test]
fn bf16_models_are_equivariant_to_bf16_precision() {
    let _rng = rng_lock();
    tch::manual_seed(13);
    let cfg = NetConfig {
        actor_arch: Architecture::Equivariant(Group::Dihedral(4)),
        critic_arch: Architecture::Equivariant(Group::Dihedral(4)),
        n_hidden: 8,
        compute: models::BF16_COMPUTE,
        ..Default::default()
    };
    let vs = VarStore::new(Device::Cpu);
    let actor = models::actor(&(vs.root() / "actor"), &cfg).unwrap();
    let critic = models::critic(&(vs.root() / "critic"), &cfg).unwrap();
    let s = obs(2);
    let a = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
    let (mean, _) = actor.forward(&s).unwrap();
    let (q1, _) = critic.forward(&s, &a).unwrap();
    let mut worst: f64 = 0.0;
    for g in exact_elements(Group::Dihedral(4)) {
        let gs = transform_image(&s, &g).unwrap();
        let (gmean, _) = actor.forward(&gs).unwrap();
        worst = worst.max(rel_err(&gmean, &act_on_action(&g, &mean, false).unwrap()));
        let (gq1, _) = critic
            .forward(&gs, &act_on_action(&g, &a, false).unwrap())
            .unwrap();
        worst = worst.max(rel_err(&gq1, &q1));
    }
    println!("bf16 D4 models: worst relative equivariance error {worst:.2e}");
    // And bf16 really runs: the fp32 model differs from it by more than float rounding.
    critic.set_compute(equi::nn::Compute::default());
    let (q32, _) = critic.forward(&s, &a).unwrap();
    println!("bf16 vs fp32 critic: {:.2e}", rel_err(&q1, &q32));
    assert!(rel_err(&q1, &q32) > 1e-5);
    assert!(worst < 3.9e-3, "{worst}");
}

/// bf16 trained ~10× slower than fp32 on an AVX2-only CPU (it is emulated there), so the
/// default asks for it only on a GPU or a CPU that computes it natively.
#[test]
fn fast_compute_uses_bf16_only_where_it_is_native() {
    assert_eq!(models::fast_compute(Device::Cuda(0)), models::BF16_COMPUTE);
    let cpu = models::fast_compute(Device::Cpu);
    #[cfg(target_arch = "x86_64")]
    assert_eq!(cpu.bf16, std::arch::is_x86_feature_detected!("avx512bf16"));
    assert!(cpu.channels_last && cpu.onednn);
    assert_eq!(NetConfig::default().compute, cpu);
}

/// A depth offset is the network seeing depth − offset: the same weights without it on the
/// shifted depth act and judge the same, the holding plane is not shifted, the networks stay
/// equivariant, and the baselines, which do not implement it, refuse it.
#[test]
fn a_depth_offset_shifts_the_depth_channel_only_and_keeps_equivariance() {
    let _rng = rng_lock();
    let offset = NetConfig {
        n_hidden: 8,
        compute: equi::nn::Compute::default(),
        depth_offset: 0.1,
        ..NetConfig::default()
    };
    let plain = NetConfig {
        depth_offset: 0.0,
        ..offset
    };
    tch::manual_seed(3);
    let vs = VarStore::new(Device::Cpu);
    let actor = models::actor(&(vs.root() / "actor"), &offset).unwrap();
    let critic = models::critic(&(vs.root() / "critic"), &offset).unwrap();
    let mut vs0 = VarStore::new(Device::Cpu);
    let actor0 = models::actor(&(vs0.root() / "actor"), &plain).unwrap();
    let critic0 = models::critic(&(vs0.root() / "critic"), &plain).unwrap();
    params::load_flat(&mut vs0, &params::to_flat(&vs).unwrap()).unwrap();

    let s = obs(2);
    let shifted = Tensor::cat(&[s.narrow(1, 0, 1) - 0.1, s.narrow(1, 1, 1)], 1);
    let a = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
    let (mean, _) = actor.forward(&s).unwrap();
    let (mean0, _) = actor0.forward(&shifted).unwrap();
    assert!(rel_err(&mean, &mean0) <= 1e-6, "{}", rel_err(&mean, &mean0));
    let (q, _) = critic.forward(&s, &a).unwrap();
    let (q0, _) = critic0.forward(&shifted, &a).unwrap();
    assert!(rel_err(&q, &q0) <= 1e-6);
    // Not a no-op: the unshifted input gives other actions.
    let (unshifted, _) = actor0.forward(&s).unwrap();
    assert!(rel_err(&unshifted, &mean) > 1e-3);
    // The holding plane is not shifted.
    let both = Tensor::cat(&[s.narrow(1, 0, 1) - 0.1, s.narrow(1, 1, 1) - 0.1], 1);
    assert!(rel_err(&actor0.forward(&both).unwrap().0, &mean) > 1e-3);

    for g in exact_elements(Group::Dihedral(4)) {
        let gs = transform_image(&s, &g).unwrap();
        let expect = act_on_action(&g, &mean, false).unwrap();
        assert!(rel_err(&actor.forward(&gs).unwrap().0, &expect) <= EXACT);
        let ga = act_on_action(&g, &a, false).unwrap();
        assert!(rel_err(&critic.forward(&gs, &ga).unwrap().0, &q) <= EXACT);
    }

    let cnn = NetConfig {
        actor_arch: Architecture::Cnn,
        critic_arch: Architecture::Cnn,
        ..offset
    };
    let err = models::actor(&(vs.root() / "cnn"), &cnn).unwrap_err();
    assert!(err.to_string().contains("depth offset"), "{err}");
    assert!(models::critic(&(vs.root() / "cnn_q"), &cnn).is_err());
}

#[test]
fn the_mixed_models_pair_one_equivariant_network_with_a_cnn() {
    let _rng = rng_lock();
    tch::manual_seed(13);
    let quarter = Group::Dihedral(4).element_at_angle(false, std::f64::consts::FRAC_PI_2);
    let s = obs(2);
    let gs = transform_image(&s, &quarter).unwrap();
    let a = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
    let ga = act_on_action(&quarter, &a, false).unwrap();
    for (model, equivariant_actor) in [
        (schemas::Model::EquiActor, true),
        (schemas::Model::EquiCritic, false),
    ] {
        let mut cfg = schemas::RunConfig::default();
        cfg.network.model = model;
        cfg.network.n_hidden = 8;
        let net = NetConfig {
            compute: equi::nn::Compute::default(),
            ..models::net_config(&cfg)
        };
        let vs = VarStore::new(Device::Cpu);
        let actor = models::actor(&(vs.root() / "actor"), &net).unwrap();
        let critic = models::critic(&(vs.root() / "critic"), &net).unwrap();
        let mean = actor.forward(&s).unwrap().0;
        let actor_err = rel_err(
            &actor.forward(&gs).unwrap().0,
            &act_on_action(&quarter, &mean, false).unwrap(),
        );
        let critic_err = rel_err(
            &critic.forward(&gs, &ga).unwrap().0,
            &critic.forward(&s, &a).unwrap().0,
        );
        let (equi_err, cnn_err) = if equivariant_actor {
            (actor_err, critic_err)
        } else {
            (critic_err, actor_err)
        };
        assert!(
            equi_err <= EXACT,
            "{model}: the equivariant half is off by {equi_err}"
        );
        assert!(
            cnn_err > 1e-3,
            "{model}: the CNN half is equivariant ({cnn_err})"
        );
    }
}
