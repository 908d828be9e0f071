//! Equivariance of every layer, for every element of C4, D4, C8 and D8.
#![allow(clippy::unwrap_used)]

use equi::field::{FieldType, GeometricTensor};
use equi::group::{Element, Group};
use equi::nn::{
    Compute, EquivariantModule, GatedNonLinearity, GroupPooling, NormMaxPool, NormPool,
    PointwiseMaxPool, R2Conv, R2ConvConfig, ReLU, to_onednn,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const EXACT: f64 = 1e-4;

use equi::testing::torch_rng_lock as rng_lock;

fn groups() -> [Group; 4] {
    [
        Group::Cyclic(4),
        Group::Dihedral(4),
        Group::Cyclic(8),
        Group::Dihedral(8),
    ]
}

/// max |L(g·x) − g·L(x)| / max |g·L(x)|.
fn equivariance_error(layer: &dyn EquivariantModule, x: &GeometricTensor, g: &Element) -> f64 {
    let lhs = layer.forward(&x.transform(g).unwrap()).unwrap();
    let rhs = layer.forward(x).unwrap().transform(g).unwrap();
    let scale = rhs.tensor().abs().max().double_value(&[]).max(1e-12);
    (lhs.tensor() - rhs.tensor()).abs().max().double_value(&[]) / scale
}

/// The same inside the inscribed disk only: a rotation by an angle that is not a multiple of
/// 90° brings zeros in at the corners, where a constant (bias) output cannot follow.
fn disk_equivariance_error(layer: &dyn EquivariantModule, x: &GeometricTensor, g: &Element) -> f64 {
    let lhs = layer
        .forward(&x.transform(g).unwrap())
        .unwrap()
        .into_tensor();
    let rhs = layer
        .forward(x)
        .unwrap()
        .transform(g)
        .unwrap()
        .into_tensor();
    let side = rhs.size()[3];
    let c = (side as f64 - 1.0) / 2.0;
    let inside: Vec<f32> = (0..side * side)
        .map(|i| {
            let (a, b) = ((i / side) as f64 - c, (i % side) as f64 - c);
            f32::from(u8::from((a * a + b * b).sqrt() <= c - 1.0))
        })
        .collect();
    let mask = Tensor::from_slice(&inside).reshape([1, 1, side, side]);
    let scale = (&rhs * &mask).abs().max().double_value(&[]).max(1e-12);
    ((lhs - rhs) * mask).abs().max().double_value(&[]) / scale
}

fn random(ty: &FieldType, side: i64) -> GeometricTensor {
    GeometricTensor::new(
        Tensor::randn([2, ty.size() as i64, side, side], tch::kind::FLOAT_CPU),
        ty.clone(),
    )
    .unwrap()
}

fn exact_elements(group: Group) -> Vec<Element> {
    group
        .elements()
        .unwrap()
        .into_iter()
        .filter(|g| g.quarter_turns().is_some())
        .collect()
}

fn mixed_type(group: Group) -> FieldType {
    let t = group.trivial();
    let mut reps = vec![group.regular(), t, group.rho1().unwrap(), group.regular()];
    if group.has_flip() {
        reps.push(group.sign().unwrap());
    }
    FieldType::new(group, reps).unwrap()
}

#[test]
fn r2conv_is_equivariant_to_90_degree_turns_and_flips() {
    let _rng = rng_lock();
    tch::manual_seed(1);
    for group in groups() {
        let vs = VarStore::new(Device::Cpu);
        let types = [
            FieldType::trivial(group, 2),
            FieldType::regular(group, 2).unwrap(),
            mixed_type(group),
        ];
        for (i, ti) in types.iter().enumerate() {
            for (o, to) in types.iter().enumerate() {
                for (k, pad) in [(3, 1), (3, 0), (1, 0)] {
                    let p = vs.root() / format!("c{i}{o}{k}{pad}");
                    let conv = R2Conv::new(&p, ti, to, R2ConvConfig::new(k, pad)).unwrap();
                    // A non-zero bias too, so its placement is tested.
                    for (_, mut v) in equi::params::variables_by_name(&vs) {
                        let _ = tch::no_grad(|| v.normal_(0.0, 1.0));
                    }
                    let x = random(ti, 9);
                    for g in exact_elements(group) {
                        let err = equivariance_error(&conv, &x, &g);
                        assert!(err <= EXACT, "{group} {ti} -> {to} k{k}: {g:?} error {err}");
                    }
                }
            }
        }
    }
}

/// Deterministic uniform values in [−√3, √3) (unit variance) from a seeded ChaCha8, so the
/// tolerance tests do not depend on how parallel tests share torch's global generator.
fn seeded(seed: u64, n: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let half = 3f32.sqrt();
    (0..n).map(|_| rng.random_range(-half..half)).collect()
}

/// Overwrites every parameter of `vs` with seeded values.
fn seed_params(vs: &mut VarStore, seed: u64) {
    let n = equi::params::num_parameters(vs) as usize;
    equi::params::load_flat(vs, &seeded(seed, n)).unwrap();
}

/// A smooth field (bilinear upsampling of a seeded 5×5 one) that vanishes outside a disk, so
/// a rotation by any angle loses nothing at the corners.
fn smooth_disk(ty: &FieldType, side: i64, seed: u64) -> GeometricTensor {
    let c_in = ty.size() as i64;
    let coarse = Tensor::from_slice(&seeded(seed, (c_in * 25) as usize)).reshape([1, c_in, 5, 5]);
    let fine = coarse.upsample_bilinear2d([side, side], true, None, None);
    let c = (side as f64 - 1.0) / 2.0;
    let r: Vec<f32> = (0..side * side)
        .map(|i| {
            let (a, b) = ((i / side) as f64 - c, (i % side) as f64 - c);
            let d = (a * a + b * b).sqrt() / (c - 3.0);
            ((1.0 - d * d).max(0.0) as f32).powi(2)
        })
        .collect();
    let mask = Tensor::from_slice(&r).reshape([1, 1, side, side]);
    GeometricTensor::new(fine * mask, ty.clone()).unwrap()
}

/// The stated tolerance for 45° turns of C8 and D8: 8 % of the output's maximum inside the
/// inscribed disk, on a smooth input of side 33 (measured worst: 5.4 %, D8 regular→trivial).
/// The error is the bilinear interpolation of the input and the sampling of the kernel: the
/// 3×3 grid is not closed under 45° turns.
const ROT45: f64 = 0.08;

#[test]
fn r2conv_is_equivariant_to_45_degree_turns_within_the_stated_tolerance() {
    let _rng = rng_lock();
    for group in [Group::Cyclic(8), Group::Dihedral(8)] {
        let mut vs = VarStore::new(Device::Cpu);
        let (t, r) = (
            FieldType::trivial(group, 2),
            FieldType::regular(group, 2).unwrap(),
        );
        for (name, ti, to) in [("t2r", &t, &r), ("r2r", &r, &r), ("r2t", &r, &t)] {
            let conv = R2Conv::new(&(vs.root() / name), ti, to, R2ConvConfig::new(3, 1)).unwrap();
            seed_params(&mut vs, 21);
            let x = smooth_disk(ti, 33, 22);
            let mut worst: f64 = 0.0;
            for g in group
                .elements()
                .unwrap()
                .into_iter()
                .filter(|g| g.quarter_turns().is_none())
            {
                worst = worst.max(disk_equivariance_error(&conv, &x, &g));
            }
            println!("{group} {name}: worst 45° relative error {worst:.4}");
            assert!(worst <= ROT45, "{group} {name}: {worst}");
            assert!(worst > 0.0);
        }
    }
}

#[test]
fn pointwise_layers_and_group_pooling_are_equivariant() {
    let _rng = rng_lock();
    for group in groups() {
        let r = FieldType::regular(group, 3).unwrap();
        let rt = FieldType::new(
            group,
            vec![group.regular(), group.trivial(), group.regular()],
        )
        .unwrap();
        let x = random(&rt, 8);
        let relu = ReLU::new(&rt).unwrap();
        let pool = PointwiseMaxPool::new(&rt, 2).unwrap();
        let gpool = GroupPooling::new(&rt).unwrap();
        assert_eq!(gpool.out_type(), &FieldType::trivial(group, 3));
        for g in exact_elements(group) {
            assert!(equivariance_error(&relu, &x, &g) <= EXACT);
            assert!(equivariance_error(&pool, &x, &g) <= EXACT);
            assert!(equivariance_error(&gpool, &x, &g) <= EXACT);
        }
        // GroupPooling is the max over each regular field's |G| channels.
        let x = random(&r, 1);
        let y = GroupPooling::new(&r).unwrap().forward(&x).unwrap();
        let n = group.order().unwrap() as i64;
        let expect = x.tensor().reshape([2, 3, n, 1, 1]).amax([2], false);
        assert!(y.tensor().allclose(&expect, 0.0, 0.0, false));
    }
}

#[test]
fn nonlinearities_refuse_non_permutation_fields() {
    let _rng = rng_lock();
    let group = Group::Dihedral(4);
    let ty = mixed_type(group);
    let err = ReLU::new(&ty).unwrap_err().to_string();
    assert!(err.contains("permutation"), "{err}");
    assert!(PointwiseMaxPool::new(&ty, 2).is_err());
    assert!(GroupPooling::new(&ty).is_err());
}

#[test]
fn layers_name_the_field_type_they_expected() {
    let _rng = rng_lock();
    let group = Group::Cyclic(4);
    let vs = VarStore::new(Device::Cpu);
    let r = FieldType::regular(group, 2).unwrap();
    let conv = R2Conv::new(&(vs.root() / "conv1"), &r, &r, R2ConvConfig::new(3, 1)).unwrap();
    let wrong = random(&FieldType::trivial(group, 8), 5);
    let err = conv.forward(&wrong).unwrap_err().to_string();
    assert!(
        err.contains("conv1") && err.contains("2×regular") && err.contains("8×trivial"),
        "{err}"
    );
}

#[test]
fn the_initialisation_is_e2cnns_unit_filter_norm() {
    let _rng = rng_lock();
    tch::manual_seed(3);
    let group = Group::Dihedral(4);
    let vs = VarStore::new(Device::Cpu);
    let mut ty = FieldType::trivial(group, 2);
    let mut x = random(&ty, 24);
    for i in 0..6 {
        let out = FieldType::regular(group, 8).unwrap();
        let conv = R2Conv::new(
            &(vs.root() / format!("c{i}")),
            &ty,
            &out,
            R2ConvConfig::new(3, 1),
        )
        .unwrap();
        let y = conv.forward(&x).unwrap();
        // Expanded-filter entry variance is 1 / (c_in k²): check it, then the signal.
        let filter = conv.expand_filter().unwrap();
        let var = filter.square().mean(Kind::Float).double_value(&[]);
        let target = 1.0 / (ty.size() as f64 * 9.0);
        assert!(
            (var / target - 1.0).abs() < 0.35,
            "layer {i}: filter variance {var} vs {target}"
        );
        x = ReLU::new(&out).unwrap().forward(&y).unwrap();
        ty = out;
    }
    // Unit-norm filters keep the pre-activation scale and each ReLU halves the second moment,
    // so six layers take the input's 1 to about 1/64; equivariant filters share entries, and
    // the non-zero mean of ReLU outputs adds up (measured 0.035 alone; torch's global
    // generator is shared with tests running in parallel, so other draws). He's factor 2 per
    // layer gives 64 times as much (2.5–19 measured) and fails, as would a factor 2 too small.
    let ms = x.tensor().square().mean(Kind::Float).double_value(&[]);
    println!("second moment after 6 D4 layers: {ms:.3}");
    assert!(
        (0.01..1.0).contains(&ms),
        "second moment after 6 layers {ms}"
    );
}

#[test]
fn cached_filters_match_and_follow_weight_changes() {
    let _rng = rng_lock();
    let group = Group::Dihedral(4);
    let vs = VarStore::new(Device::Cpu);
    let r = FieldType::regular(group, 2).unwrap();
    let conv = R2Conv::new(&(vs.root() / "c"), &r, &r, R2ConvConfig::new(3, 1)).unwrap();
    let x = random(&r, 6);
    let plain = conv.forward(&x).unwrap().into_tensor();
    conv.set_cache(true);
    let cached = tch::no_grad(|| conv.forward(&x).unwrap().into_tensor());
    assert!(cached.allclose(&plain, 1e-6, 1e-6, false));
    // An in-place update (what an optimiser step does) must refresh the cache.
    for (_, mut v) in vs.variables() {
        let _ = tch::no_grad(|| v.g_mul_scalar_(2.0));
    }
    let after = tch::no_grad(|| conv.forward(&x).unwrap().into_tensor());
    conv.set_cache(false);
    let fresh = conv.forward(&x).unwrap().into_tensor();
    assert!(after.allclose(&fresh, 1e-6, 1e-6, false));
    assert!(!after.allclose(&cached, 1e-3, 1e-3, false));
}

#[test]
fn onednn_inference_matches_the_dense_path_and_follows_weight_changes() {
    let _rng = rng_lock();
    let group = Group::Dihedral(4);
    let vs = VarStore::new(Device::Cpu);
    let r = FieldType::regular(group, 2).unwrap();
    let conv = R2Conv::new(&(vs.root() / "c"), &r, &r, R2ConvConfig::new(3, 1)).unwrap();
    let (relu, pool) = (
        ReLU::new(&r).unwrap(),
        PointwiseMaxPool::new(&r, 2).unwrap(),
    );
    let onednn = Compute {
        onednn: true,
        ..Compute::default()
    };
    assert!(
        to_onednn(
            &Tensor::zeros([1], tch::kind::FLOAT_CPU),
            Compute::default()
        )
        .unwrap()
        .is_none()
    );
    let on = |x: &GeometricTensor| {
        let t = to_onednn(x.tensor(), onednn).unwrap().unwrap();
        GeometricTensor::new(t, r.clone()).unwrap()
    };
    let dense = |y: GeometricTensor| {
        assert!(y.tensor().is_mkldnn());
        y.into_tensor().to_dense(None::<Kind>, false)
    };
    let x = random(&r, 6);
    // Without cached filters there is nothing reordered to convolve with.
    let err = conv.forward(&on(&x)).unwrap_err().to_string();
    assert!(err.contains("inference mode"), "{err}");
    let chain = |x: &GeometricTensor| {
        let y = relu.forward(&conv.forward(x).unwrap()).unwrap();
        pool.forward(&y).unwrap()
    };
    let plain = chain(&x).into_tensor();
    conv.set_cache(true);
    let got = dense(tch::no_grad(|| chain(&on(&x))));
    assert!(got.allclose(&plain, 1e-5, 1e-6, false));
    // Another batch size gets a filter reordered for it.
    let x3 = random(&r, 6);
    let x3 = GeometricTensor::new(Tensor::cat(&[x.tensor(), x3.tensor()], 0), r.clone()).unwrap();
    let got3 = dense(tch::no_grad(|| chain(&on(&x3))));
    assert!(got3.narrow(0, 0, 2).allclose(&plain, 1e-5, 1e-6, false));
    // An optimiser-like in-place update must refresh the reordered filter too.
    for (_, mut v) in vs.variables() {
        let _ = tch::no_grad(|| v.g_mul_scalar_(2.0));
    }
    let after = dense(tch::no_grad(|| chain(&on(&x))));
    conv.set_cache(false);
    assert!(after.allclose(&chain(&x).into_tensor(), 1e-5, 1e-6, false));
    assert!(!after.allclose(&got, 1e-3, 1e-3, false));
}

#[test]
fn gradients_reach_the_basis_coefficients() {
    let _rng = rng_lock();
    let group = Group::Cyclic(4);
    let vs = VarStore::new(Device::Cpu);
    let (t, r) = (
        FieldType::trivial(group, 1),
        FieldType::regular(group, 1).unwrap(),
    );
    let conv = R2Conv::new(&(vs.root() / "c"), &t, &r, R2ConvConfig::new(3, 1)).unwrap();
    assert_eq!(conv.num_parameters(), 6 + 1);
    let y = conv.forward(&random(&t, 5)).unwrap();
    y.tensor().sum(Kind::Float).backward();
    for (name, v) in vs.variables() {
        assert!(
            v.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0,
            "{name}"
        );
    }
}

fn continuous_groups() -> [Group; 2] {
    [Group::So2 { max_freq: 3 }, Group::O2 { max_freq: 3 }]
}

/// Quarter turns (and their flips) of SO(2)/O(2): exact pixel permutations.
fn quarter_turns(group: Group) -> Vec<Element> {
    let flips: &[bool] = if group.has_flip() {
        &[false, true]
    } else {
        &[false]
    };
    flips
        .iter()
        .flat_map(|&f| {
            (0..4)
                .map(move |q| group.element_at_angle(f, f64::from(q) * std::f64::consts::FRAC_PI_2))
        })
        .collect()
}

/// Angles that are no multiple of 45°, with and without the flip.
fn random_elements(group: Group) -> Vec<Element> {
    [0.3, 1.1, 2.0, 2.9, 4.4, 5.5]
        .iter()
        .enumerate()
        .map(|(i, &a)| group.element_at_angle(i % 2 == 1, a))
        .collect()
}

/// The stated tolerance for other angles of SO(2)/O(2): 8 % of the output's maximum inside the
/// inscribed disk, on the same smooth inputs as the 45° test (measured worst: 3.0 %).
const RANDOM_ANGLE: f64 = 0.08;

#[test]
fn so2_and_o2_layers_are_equivariant() {
    let _rng = rng_lock();
    tch::manual_seed(4);
    for group in continuous_groups() {
        let mut vs = VarStore::new(Device::Cpu);
        let copy = FieldType::new(group, group.irreps()).unwrap();
        let hidden = copy.concat(&copy).unwrap();
        let t = FieldType::trivial(group, 2);
        let gate = GatedNonLinearity::new(&(vs.root() / "gate"), &hidden).unwrap();
        for (_, mut v) in vs.variables() {
            let _ = tch::no_grad(|| v.normal_(0.0, 1.0));
        }
        let conv_in = R2Conv::new(
            &(vs.root() / "c1"),
            &t,
            gate.in_type(),
            R2ConvConfig::new(3, 1),
        )
        .unwrap();
        let conv_hh = R2Conv::new(
            &(vs.root() / "c2"),
            &hidden,
            &hidden,
            R2ConvConfig::new(3, 1),
        )
        .unwrap();
        seed_params(&mut vs, 41);
        let pool = NormMaxPool::new(&hidden, 2);
        let norm = NormPool::new(&hidden);
        let layers: [(&str, &dyn EquivariantModule); 5] = [
            ("conv t→gates+hidden", &conv_in),
            ("conv hidden→hidden", &conv_hh),
            ("gate", &gate),
            ("NormMaxPool", &pool),
            ("NormPool", &norm),
        ];
        for (name, layer) in layers {
            let x = random(layer.in_type(), 8);
            for g in quarter_turns(group) {
                let err = equivariance_error(layer, &x, &g);
                assert!(err <= EXACT, "{group} {name} {g:?}: {err}");
            }
        }
        for (name, layer) in [
            ("conv t→gates+hidden", &conv_in as &dyn EquivariantModule),
            ("conv hidden→hidden", &conv_hh),
        ] {
            let x = smooth_disk(layer.in_type(), 33, 42);
            let worst = random_elements(group)
                .iter()
                .map(|g| disk_equivariance_error(layer, &x, g))
                .fold(0.0, f64::max);
            println!("{group} {name}: worst random-angle relative error {worst:.4}");
            assert!(worst <= RANDOM_ANGLE, "{group} {name}: {worst}");
        }
        // NormPool gives the norm of each field, in field order.
        let x = random(&copy, 1);
        let y = NormPool::new(&copy).forward(&x).unwrap().into_tensor();
        let (field, off) = copy
            .reps()
            .iter()
            .zip(copy.offsets())
            .position(|(r, _)| r.dim() == 2)
            .map(|i| (i, copy.offsets()[i]))
            .unwrap();
        let first = x
            .tensor()
            .narrow(1, off as i64, 2)
            .square()
            .sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
            .sqrt();
        assert!(
            y.narrow(1, field as i64, 1)
                .allclose(&first, 1e-5, 1e-6, false)
        );
    }
}
