//! Steerable kernel bases: every k×k kernel K with K(g·x) = ρ_out(g) K(x) ρ_in(g)⁻¹.
//!
//! Both representations are split into irreps ([`Rep::irrep_decomposition`]), and the kernels
//! are built between irreps, as e2cnn builds them: on a harmonic basis of the plane — Gaussian
//! rings exp(−(|x| − r)²/2σ²) times cos(mφ), sin(mφ) up to a per-ring maximum frequency — each
//! group element acts by a known matrix Λ(g), so the constraint is linear in the coefficients
//! W: Σ_m W_m Λ(g)_{mn} = ψ_out(g) W_n ψ_in(g)⁻¹ for the group's generators. It does not mix
//! harmonics; its null space for each (irrep pair, ring, frequency) gives one to four basis
//! kernels, which are sampled on the k×k grid (angular harmonics with m > 0 are 0 at the
//! origin, where they have no value), moved into the representations' bases and scaled to
//! e2cnn's norm. Each (ρ_in, ρ_out, rings) case is solved once per process and cached.
//!
//! Why e2cnn's elements and not any basis of the same span: the parameters are coefficients
//! on it, and Adam adapts each coefficient's step to its own gradient. With one coefficient
//! per (irrep pair, ring, frequency), how the critic's output turns with the action's (dx, dy)
//! has coefficients of its own; an orthonormalised span (this crate's first basis) mixed every
//! harmonic into every coefficient, and its critic took 5–10× more steps to learn what a
//! translation does (`tests --example critic_fit`, docs/BENCHMARKS.md).
//!
//! The basis must be the same in every process: the networks' parameters are coefficients on
//! it, trained in the learner and used by workers that may run on another machine or another
//! number of threads. An eigen-solver returns an arbitrary orthonormal basis of a degenerate
//! eigenspace — LAPACK's choice changes with the thread count — so the null space's
//! eigenvectors are replaced by [`canonical_basis`]: Gram–Schmidt, in index order, on the
//! columns of the subspace's orthogonal projector, which is unique. The irrep decomposition
//! is written down, not solved for.
//!
//! ```
//! use equi::basis::KernelBasis;
//! use equi::group::Group;
//! let c4 = Group::Cyclic(4);
//! let b = KernelBasis::get(c4.regular(), c4.regular(), 3).unwrap();
//! assert_eq!(b.len(), 24);
//! ```

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::sync::{Arc, Mutex, OnceLock};

use tch::{Kind, Tensor};

use crate::error::{EquiError, Result};
use crate::group::{Element, Rep};

/// Which basis the networks' coefficients are on: bumped whenever the kernels change, so saved
/// weights of another basis are refused ([`crate::params::load_safetensors`]). 1 was the
/// orthonormalised span, 2 is e2cnn's per-irrep elements.
pub const BASIS_VERSION: i64 = 2;

/// One Gaussian ring of the harmonic basis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ring {
    pub radius: f64,
    pub sigma: f64,
    pub max_freq: u32,
}

/// The reference's rings for a k×k kernel: radius 0 (σ 0.005, frequency 0) and, for k ≥ 3,
/// radii 1 … (k−1)/2 (σ 0.4, frequencies up to 2 at radius 1 and 2r beyond).
pub fn default_rings(k: usize) -> Vec<Ring> {
    let mut rings = vec![Ring {
        radius: 0.0,
        sigma: 0.005,
        max_freq: 0,
    }];
    for r in 1..=(k.saturating_sub(1) / 2) {
        rings.push(Ring {
            radius: r as f64,
            sigma: 0.4,
            max_freq: 2 * r as u32,
        });
    }
    rings
}

/// A basis of the equivariant k×k kernels from a field of `rho_in` to one of `rho_out`, made of
/// e2cnn's elements: each maps one input irrep (of `rho_in`'s irrep decomposition) to one
/// output irrep copy through one harmonic of one ring, has squared norm dim ψ_out, and is
/// orthogonal to the elements of other irrep pairs.
#[derive(Debug)]
pub struct KernelBasis {
    pub rho_in: Rep,
    pub rho_out: Rep,
    pub kernel_size: usize,
    /// Row-major `[len, dim_out, dim_in, k, k]`, in the representations' own bases.
    pub data: Vec<f64>,
    /// What each kernel connects, in `data`'s order.
    pub elements: Vec<BasisElement>,
}

/// The irreps one basis kernel connects (what e2cnn's initialisation counts).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BasisElement {
    /// The position of the output irrep in `rho_out.irrep_decomposition()`.
    pub out_copy: usize,
    pub in_irrep: Rep,
}

type Key = (Rep, Rep, usize, Vec<(u64, u64, u32)>);

fn cache() -> &'static Mutex<HashMap<Key, Arc<KernelBasis>>> {
    static CACHE: OnceLock<Mutex<HashMap<Key, Arc<KernelBasis>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The harmonic functions: (ring, frequency, is_sin).
fn harmonics(rings: &[Ring]) -> Vec<(usize, u32, bool)> {
    let mut h = Vec::new();
    for (i, ring) in rings.iter().enumerate() {
        for m in 0..=ring.max_freq {
            h.push((i, m, false));
            if m > 0 {
                h.push((i, m, true));
            }
        }
    }
    h
}

/// Λ(g) with φ(g·x) = Λ(g) φ(x), row-major `nh × nh`.
fn harmonic_action(h: &[(usize, u32, bool)], g: &Element) -> Vec<f64> {
    let n = h.len();
    let mut m = vec![0.0; n * n];
    let s = if g.flip { -1.0 } else { 1.0 };
    let mut i = 0;
    while i < n {
        let (_, freq, _) = h[i];
        if freq == 0 {
            m[i * n + i] = 1.0;
            i += 1;
            continue;
        }
        // The angle ψ of g·x is θ + sψ: cos(mψ') = cos mθ cos mψ − s sin mθ sin mψ, etc.
        let (sn, cs) = (f64::from(freq) * g.angle()).sin_cos();
        let (c, sv) = (i, i + 1);
        m[c * n + c] = cs;
        m[c * n + sv] = -s * sn;
        m[sv * n + c] = sn;
        m[sv * n + sv] = s * cs;
        i += 2;
    }
    m
}

fn kron3(a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    a.kron(b).kron(c)
}

fn mat(data: &[f64], rows: usize, cols: usize) -> Result<Tensor> {
    Ok(Tensor::from_slice(data).f_reshape([rows as i64, cols as i64])?)
}

impl KernelBasis {
    /// The cached basis with the default rings for `k`.
    pub fn get(rho_in: Rep, rho_out: Rep, k: usize) -> Result<Arc<KernelBasis>> {
        Self::with_rings(rho_in, rho_out, k, &default_rings(k))
    }

    /// The cached basis for explicit rings.
    pub fn with_rings(
        rho_in: Rep,
        rho_out: Rep,
        k: usize,
        rings: &[Ring],
    ) -> Result<Arc<KernelBasis>> {
        let key: Key = (
            rho_in,
            rho_out,
            k,
            rings
                .iter()
                .map(|r| (r.radius.to_bits(), r.sigma.to_bits(), r.max_freq))
                .collect(),
        );
        {
            let map = cache()
                .lock()
                .map_err(|_| EquiError::Unsupported("kernel basis cache poisoned".into()))?;
            if let Some(b) = map.get(&key) {
                return Ok(Arc::clone(b));
            }
        }
        let start = std::time::Instant::now();
        let basis = Arc::new(Self::solve(rho_in, rho_out, k, rings)?);
        tracing::debug!(
            "kernel basis {} {rho_in} → {rho_out}, {k}×{k}: {} kernels, solved in {:.1} ms",
            rho_in.group,
            basis.len(),
            start.elapsed().as_secs_f64() * 1e3
        );
        let mut map = cache()
            .lock()
            .map_err(|_| EquiError::Unsupported("kernel basis cache poisoned".into()))?;
        Ok(Arc::clone(map.entry(key).or_insert(basis)))
    }

    /// The number of basis kernels.
    pub fn len(&self) -> usize {
        self.elements.len()
    }

    pub fn is_empty(&self) -> bool {
        self.elements.is_empty()
    }

    /// The basis as a `[len, dim_out, dim_in, k, k]` float tensor.
    pub fn tensor(&self) -> Result<Tensor> {
        let (o, i, k) = (
            self.rho_out.dim() as i64,
            self.rho_in.dim() as i64,
            self.kernel_size as i64,
        );
        Ok(Tensor::from_slice(&self.data)
            .f_reshape([self.len() as i64, o, i, k, k])?
            .to_kind(Kind::Float))
    }

    fn solve(rho_in: Rep, rho_out: Rep, k: usize, rings: &[Ring]) -> Result<KernelBasis> {
        if rho_in.group != rho_out.group {
            return Err(EquiError::Unsupported(format!(
                "kernel from {} to {}: representations of different groups",
                rho_in.group, rho_out.group
            )));
        }
        if k.is_multiple_of(2) {
            return Err(EquiError::Unsupported(format!(
                "kernel size {k}: only odd sizes have a centre pixel"
            )));
        }
        let (di, dout) = (rho_in.dim(), rho_out.dim());
        let h = harmonics(rings);
        let phi = sample_harmonics(&h, rings, k);
        let kk = k * k;
        let d = dout * di * kk;
        let ins = rho_in.irrep_decomposition();
        let _guard = tch::no_grad_guard();
        let mut data = Vec::new();
        let mut elements = Vec::new();
        let mut pair_cache: HashMap<(Rep, Rep), Vec<IrrepKernel>> = HashMap::new();
        for (out_copy, (psi_o, qo)) in rho_out.irrep_decomposition().iter().enumerate() {
            for (psi_i, qi) in &ins {
                let (po, pi) = (psi_o.dim(), psi_i.dim());
                let kernels = match pair_cache.entry((*psi_i, *psi_o)) {
                    Entry::Occupied(e) => e.into_mut(),
                    Entry::Vacant(e) => e.insert(irrep_kernels(*psi_i, *psi_o, &h)?),
                };
                for kernel in kernels.iter() {
                    let e = kernel.sample(&phi, kk);
                    let kern = embed(&e, (qo, dout, po), (qi, di, pi), kk);
                    // e2cnn's normalisation: squared norm dim ψ_out (1 per output row).
                    let norm = kern.iter().map(|x| x * x).sum::<f64>().sqrt();
                    if norm < COLLAPSED {
                        continue; // a harmonic with no value on this grid
                    }
                    let scale = (po as f64).sqrt() / norm;
                    data.extend(kern.iter().map(|x| x * scale));
                    elements.push(BasisElement {
                        out_copy,
                        in_irrep: *psi_i,
                    });
                }
            }
        }
        let len = elements.len();
        if len > 0 {
            // Distinct harmonics can coincide on a coarse grid: the elements must stay a basis.
            let t = mat(&data, len, d)?;
            let evals = Vec::<f64>::try_from(&t.f_matmul(&t.tr())?.f_linalg_eigvalsh("L")?)?;
            let (lo, hi) = evals
                .iter()
                .fold((f64::MAX, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
            if lo < 1e-8 * hi {
                return Err(EquiError::Unsupported(format!(
                    "kernel basis {rho_in} → {rho_out}, {k}×{k}: harmonics alias on the grid \
                     (Gram eigenvalues {lo:.1e} … {hi:.1e}); use fewer frequencies per ring"
                )));
            }
        }
        Ok(KernelBasis {
            rho_in,
            rho_out,
            kernel_size: k,
            data,
            elements,
        })
    }
}

/// Below this norm a sampled basis kernel counts as zero on the grid.
const COLLAPSED: f64 = 1e-6;

/// The harmonics sampled on the k×k grid, row-major `[nh, k·k]`: φ_m(row, col) at
/// (a, b) = (row − c, col − c), angle atan2(b, a).
fn sample_harmonics(h: &[(usize, u32, bool)], rings: &[Ring], k: usize) -> Vec<f64> {
    let c = (k as f64 - 1.0) / 2.0;
    let mut phi = vec![0.0; h.len() * k * k];
    for row in 0..k {
        for col in 0..k {
            let (a, b) = (row as f64 - c, col as f64 - c);
            let r = (a * a + b * b).sqrt();
            let psi = b.atan2(a);
            for (m, &(ring, freq, is_sin)) in h.iter().enumerate() {
                let Ring { radius, sigma, .. } = rings[ring];
                let radial = (-(r - radius).powi(2) / (2.0 * sigma * sigma)).exp();
                let angular = if r < 1e-9 {
                    // No angle at the origin: only frequency 0 has a value there.
                    if freq == 0 { 1.0 } else { 0.0 }
                } else if is_sin {
                    (f64::from(freq) * psi).sin()
                } else {
                    (f64::from(freq) * psi).cos()
                };
                phi[m * k * k + row * k + col] = radial * angular;
            }
        }
    }
    phi
}

/// One equivariant kernel between two irreps, on the harmonics of one (ring, frequency).
#[derive(Debug)]
struct IrrepKernel {
    /// The harmonics it uses (cos, and sin for frequencies > 0), as indices into the list.
    harmonics: Vec<usize>,
    /// W[o', i', t], row-major `[dψ_out, dψ_in, harmonics]`.
    coefficients: Vec<f64>,
}

impl IrrepKernel {
    /// The kernel on the grid, E[o', i', p] = Σ_t W[o', i', t] φ_t(p), row-major
    /// `[dψ_out · dψ_in, kk]`, from the sampled harmonics `phi` (`[nh, kk]`).
    fn sample(&self, phi: &[f64], kk: usize) -> Vec<f64> {
        let nt = self.harmonics.len();
        let mut e = vec![0.0; self.coefficients.len() / nt * kk];
        for (oi, e_oi) in e.chunks_exact_mut(kk).enumerate() {
            for (t, &m) in self.harmonics.iter().enumerate() {
                let c = self.coefficients[oi * nt + t];
                for (x, f) in e_oi.iter_mut().zip(&phi[m * kk..(m + 1) * kk]) {
                    *x += c * f;
                }
            }
        }
        e
    }
}

/// An irrep-space kernel `e` (`[dψ_out · dψ_in, kk]`) in the representations' bases,
/// K = Q_out E Q_inᵀ (`[dim_out · dim_in, kk]`); each side is (Q row-major `dim × dψ`, dim, dψ).
fn embed(
    e: &[f64],
    (qo, dout, po): (&[f64], usize, usize),
    (qi, di, pi): (&[f64], usize, usize),
    kk: usize,
) -> Vec<f64> {
    let mut kern = vec![0.0; dout * di * kk];
    for (oi, out) in kern.chunks_exact_mut(kk).enumerate() {
        let (o, i) = (oi / di, oi % di);
        for (ab, src) in e.chunks_exact(kk).enumerate() {
            let c = qo[o * po + ab / pi] * qi[i * pi + ab % pi];
            if c != 0.0 {
                for (x, y) in out.iter_mut().zip(src) {
                    *x += c * y;
                }
            }
        }
    }
    kern
}

/// The equivariant kernels from irrep ψ_in to irrep ψ_out, one harmonic (ring, frequency) at a
/// time, orthonormal within each. The constraint Σ_t' W_t' Λ(g)_{t't} = ψ_out(g) W_t
/// ψ_in(g)⁻¹ does not mix harmonics, so its null space is the sum of theirs.
fn irrep_kernels(psi_in: Rep, psi_out: Rep, h: &[(usize, u32, bool)]) -> Result<Vec<IrrepKernel>> {
    let (di, dout) = (psi_in.dim(), psi_out.dim());
    let cpu = (Kind::Double, tch::Device::Cpu);
    let mut kernels = Vec::new();
    let mut first = 0;
    while first < h.len() {
        let (ring, freq, _) = h[first];
        let harm: Vec<usize> = (first..h.len())
            .take_while(|&m| (h[m].0, h[m].1) == (ring, freq))
            .collect();
        first += harm.len();
        let sub: Vec<(usize, u32, bool)> = harm.iter().map(|&m| h[m]).collect();
        let nt = sub.len();
        let n = dout * di * nt;
        // Unknown W[o', i', t] at (o'·di + i')·nt + t; A_g = I ⊗ I ⊗ Λᵀ − ψ_out ⊗ ψ_in⁻ᵀ ⊗ I
        // (ψ orthogonal: ψ⁻ᵀ = ψ), and W is in the null space of Σ A_gᵀ A_g.
        let mut gram = Tensor::zeros([n as i64, n as i64], cpu);
        for g in psi_in.group.generators() {
            let lam = mat(&harmonic_action(&sub, &g), nt, nt)?;
            let ro = mat(&psi_out.matrix(&g), dout, dout)?;
            let ri = mat(&psi_in.matrix(&g), di, di)?;
            let eye_o = Tensor::eye(dout as i64, cpu);
            let eye_i = Tensor::eye(di as i64, cpu);
            let eye_t = Tensor::eye(nt as i64, cpu);
            let a = kron3(&eye_o, &eye_i, &lam.tr().contiguous()) - kron3(&ro, &ri, &eye_t);
            gram += a.tr().f_matmul(&a)?;
        }
        let (evals, evecs) = gram.f_linalg_eigh("L")?;
        let evals: Vec<f64> = Vec::<f64>::try_from(&evals)?;
        let keep: Vec<i64> = evals
            .iter()
            .enumerate()
            .filter(|(_, v)| **v < 1e-8)
            .map(|(i, _)| i as i64)
            .collect();
        if keep.is_empty() {
            continue;
        }
        let q = keep.len();
        let null = evecs.f_index_select(1, &Tensor::from_slice(&keep))?; // [n, q]
        let projector = Vec::<f64>::try_from(&null.f_matmul(&null.tr())?.f_reshape([-1])?)?;
        for w in canonical_basis(&projector, n, q).chunks_exact(n) {
            kernels.push(IrrepKernel {
                harmonics: harm.clone(),
                coefficients: w.to_vec(),
            });
        }
    }
    Ok(kernels)
}

/// An orthonormal basis of the `rank`-dimensional subspace whose orthogonal projector is the
/// row-major `dim`×`dim` matrix `projector`: Gram–Schmidt (twice, for stability) on its
/// columns in index order, skipping those already in the span. It depends on the subspace
/// alone, not on how it was computed. Returns `rank` rows of length `dim`, row-major.
pub fn canonical_basis(projector: &[f64], dim: usize, rank: usize) -> Vec<f64> {
    debug_assert_eq!(projector.len(), dim * dim);
    // A column already in the span leaves a rounding-level residual (≲ 1e-13); a new direction
    // of the subspace a residual of order its distance from the span found so far.
    const NEW_DIRECTION: f64 = 1e-6;
    let mut basis: Vec<f64> = Vec::with_capacity(rank * dim);
    for j in 0..dim {
        if basis.len() == rank * dim {
            break;
        }
        // The projector is symmetric: column j is row j.
        let mut v = projector[j * dim..(j + 1) * dim].to_vec();
        for _ in 0..2 {
            for b in basis.chunks_exact(dim) {
                let dot: f64 = b.iter().zip(&v).map(|(x, y)| x * y).sum();
                for (vi, bi) in v.iter_mut().zip(b) {
                    *vi -= dot * bi;
                }
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > NEW_DIRECTION {
            basis.extend(v.iter().map(|x| x / norm));
        }
    }
    debug_assert_eq!(
        basis.len(),
        rank * dim,
        "the projector's rank is not {rank}"
    );
    basis
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::group::Group;

    #[test]
    fn the_canonical_basis_depends_on_the_subspace_not_on_its_eigenvectors() {
        // A 2-D subspace of R⁴ given by two different orthonormal bases (one a rotation of
        // the other within the subspace, as a degenerate eigen-solve may return).
        let a = [[0.6, 0.8, 0.0, 0.0], [0.0, 0.0, 0.8, -0.6]];
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let b: Vec<[f64; 4]> = (0..2)
            .map(|r| {
                let (x, y) = if r == 0 { (c, s) } else { (-s, c) };
                std::array::from_fn(|i| x * a[0][i] + y * a[1][i])
            })
            .collect();
        let projector = |rows: &[[f64; 4]]| -> Vec<f64> {
            (0..16)
                .map(|ij| rows.iter().map(|r| r[ij / 4] * r[ij % 4]).sum())
                .collect()
        };
        let from_a = canonical_basis(&projector(&a), 4, 2);
        let from_b = canonical_basis(&projector(&b), 4, 2);
        for (x, y) in from_a.iter().zip(&from_b) {
            assert!((x - y).abs() < 1e-12, "{from_a:?} vs {from_b:?}");
        }
        // Orthonormal, and spanning the subspace: each row is its own projection.
        let p = projector(&a);
        for r in from_a.chunks_exact(4) {
            assert!((r.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12);
            for i in 0..4 {
                let pr: f64 = (0..4).map(|k| p[i * 4 + k] * r[k]).sum();
                assert!((pr - r[i]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_basis_is_the_same_whatever_the_thread_count() {
        // LAPACK's eigenvectors of a degenerate eigenspace change with the thread count; the
        // basis the parameters are coefficients on must not (a worker acting with 1 thread
        // once saw a different basis than the 2-thread learner that trained it).
        let d4 = Group::Dihedral(4);
        let solve = |threads: i32| {
            tch::set_num_threads(threads);
            KernelBasis::solve(d4.regular(), d4.regular(), 3, &default_rings(3)).unwrap()
        };
        let before = tch::get_num_threads();
        let one = solve(1);
        let two = solve(2);
        tch::set_num_threads(before);
        assert_eq!(one.len(), two.len());
        let worst = one
            .data
            .iter()
            .zip(&two.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "largest difference {worst}");
    }

    fn dims(group: Group) -> (usize, usize, usize) {
        let (t, r) = (group.trivial(), group.regular());
        (
            KernelBasis::get(t, r, 3).unwrap().len(),
            KernelBasis::get(r, r, 3).unwrap().len(),
            KernelBasis::get(r, t, 3).unwrap().len(),
        )
    }

    #[test]
    fn basis_dimensions_match_the_reference() {
        assert_eq!(dims(Group::Cyclic(4)), (6, 24, 6));
        assert_eq!(dims(Group::Dihedral(4)), (6, 48, 6));
        assert_eq!(dims(Group::Cyclic(8)), (6, 48, 6));
        assert_eq!(dims(Group::Dihedral(8)), (6, 96, 6));
    }

    #[test]
    fn hand_counted_cases() {
        let c4 = Group::Cyclic(4);
        let t = c4.trivial();
        // trivial→trivial, 3×3: only the two frequency-0 harmonics (centre and ring) are
        // invariant under 90° turns (frequencies 1 and 2 change sign or turn).
        assert_eq!(KernelBasis::get(t, t, 3).unwrap().len(), 2);
        // 1×1 intertwiners: trivial→regular is the all-ones direction; regular→regular of C4 has
        // dimension |G| = 4 (the group algebra); ρ₁→ρ₁ of C4 commutes with R(90°): 2.
        assert_eq!(KernelBasis::get(t, c4.regular(), 1).unwrap().len(), 1);
        assert_eq!(
            KernelBasis::get(c4.regular(), c4.regular(), 1)
                .unwrap()
                .len(),
            4
        );
        let rho1 = c4.rho1().unwrap();
        assert_eq!(KernelBasis::get(rho1, rho1, 1).unwrap().len(), 2);
        // For D4 only the identity commutes with ρ₁ of the flip too: 1.
        let d4 = Group::Dihedral(4);
        let rho1 = d4.rho1().unwrap();
        assert_eq!(KernelBasis::get(rho1, rho1, 1).unwrap().len(), 1);
        assert_eq!(KernelBasis::get(d4.trivial(), rho1, 1).unwrap().len(), 0);
    }

    #[test]
    fn elements_have_e2cnns_norm_and_irrep_pairs_are_orthogonal() {
        let d4 = Group::Dihedral(4);
        for (i, o) in [(d4.trivial(), d4.regular()), (d4.regular(), d4.regular())] {
            let b = KernelBasis::get(i, o, 3).unwrap();
            let t = Tensor::from_slice(&b.data).reshape([b.len() as i64, -1]);
            let gram = Vec::<f64>::try_from(t.matmul(&t.tr()).reshape([-1])).unwrap();
            let n = b.len();
            let outs = o.irrep_decomposition();
            for (x, ex) in b.elements.iter().enumerate() {
                let want = outs[ex.out_copy].0.dim() as f64;
                assert!((gram[x * n + x] - want).abs() < 1e-10, "{i}->{o} {x}");
                for (y, ey) in b.elements.iter().enumerate() {
                    let other_pair = ex.out_copy != ey.out_copy || ex.in_irrep != ey.in_irrep;
                    if other_pair {
                        assert!(gram[x * n + y].abs() < 1e-10, "{i}->{o} {x},{y}");
                    }
                }
            }
        }
    }

    /// K(g·x) = ρ_out(g) K(x) ρ_in(g)⁻¹ on the sampled grid, for the 90° elements exactly;
    /// `transform_image` gives K(g⁻¹x) = ρ_out(g)ᵀ K(x) ρ_in(g).
    #[test]
    fn sampled_kernels_satisfy_the_constraint() {
        for group in [Group::Cyclic(4), Group::Dihedral(4), Group::Dihedral(8)] {
            let reps = [group.trivial(), group.regular(), group.rho1().unwrap()];
            for &ri in &reps {
                for &ro in &reps {
                    let b = KernelBasis::get(ri, ro, 3).unwrap();
                    let kern = b.tensor().unwrap().to_kind(Kind::Double); // [q, o, i, 3, 3]
                    for g in group
                        .elements()
                        .unwrap()
                        .iter()
                        .filter(|g| g.quarter_turns().is_some())
                    {
                        let moved = crate::field::transform_image(&kern, g).unwrap();
                        let mo = mat(&ro.matrix(g), ro.dim(), ro.dim()).unwrap();
                        let mi = mat(&ri.matrix(g), ri.dim(), ri.dim()).unwrap();
                        let rhs = Tensor::einsum(
                            "ba,qbcxy,cd->qadxy",
                            &[&mo, &kern, &mi],
                            None::<&[i64]>,
                        );
                        let err = (moved - rhs).abs().max().double_value(&[]);
                        assert!(err < 1e-9, "{group} {ri}->{ro} {g:?}: {err}");
                    }
                }
            }
        }
    }
}
