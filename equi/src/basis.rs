//! Steerable kernel bases: every k×k kernel K with K(g·x) = ρ_out(g) K(x) ρ_in(g)⁻¹.
//!
//! The kernel's entries are expanded on a harmonic basis of the plane — Gaussian rings
//! exp(−(|x| − r)²/2σ²) times cos(mφ), sin(mφ) up to a per-ring maximum frequency — on which
//! each group element acts by a known matrix Λ(g). The constraint is then linear in the
//! coefficients W: Σ_m W_m Λ(g)_{mn} = ρ_out(g) W_n ρ_in(g)⁻¹ for the group's generators. Its
//! null space (an eigen-decomposition of the stacked constraint's Gram matrix, i.e. its
//! SVD) gives the analytic basis, which is sampled on the k×k grid and orthonormalised there
//! (dropping kernels that collapse when sampled). Angular harmonics with m > 0 are set to 0 at
//! the origin, where they have no value. Each (ρ_in, ρ_out, rings) case is solved once per
//! process and cached.
//!
//! The basis must be the same in every process: the networks' parameters are coefficients on
//! it, trained in the learner and used by workers that may run on another machine or another
//! number of threads. An eigen-solver returns an arbitrary orthonormal basis of a degenerate
//! eigenspace — LAPACK's choice changes with the thread count — so neither the null space's
//! eigenvectors nor an SVD of the sampled kernels is used as the basis. Both are replaced by
//! [`canonical_basis`]: Gram–Schmidt, in index order, on the columns of the subspace's
//! orthogonal projector, which is unique.
//!
//! ```
//! use equi::basis::KernelBasis;
//! use equi::group::Group;
//! let c4 = Group::Cyclic(4);
//! let b = KernelBasis::get(c4.regular(), c4.regular(), 3).unwrap();
//! assert_eq!(b.len(), 24);
//! ```

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use tch::{Kind, Tensor};

use crate::error::{EquiError, Result};
use crate::group::{Element, Rep};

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

/// An orthonormal basis of equivariant k×k kernels from a field of `rho_in` to one of `rho_out`.
#[derive(Debug)]
pub struct KernelBasis {
    pub rho_in: Rep,
    pub rho_out: Rep,
    pub kernel_size: usize,
    /// Row-major `[len, dim_out, dim_in, k, k]`, each basis kernel of unit Frobenius norm and
    /// orthogonal to the others.
    pub data: Vec<f64>,
    len: usize,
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
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The basis as a `[len, dim_out, dim_in, k, k]` float tensor.
    pub fn tensor(&self) -> Result<Tensor> {
        let (o, i, k) = (
            self.rho_out.dim() as i64,
            self.rho_in.dim() as i64,
            self.kernel_size as i64,
        );
        Ok(Tensor::from_slice(&self.data)
            .f_reshape([self.len as i64, o, i, k, k])?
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
        let group = rho_in.group;
        let (di, dout) = (rho_in.dim(), rho_out.dim());
        let h = harmonics(rings);
        let nh = h.len();
        let n = dout * di * nh;
        let _guard = tch::no_grad_guard();

        // Unknown W[o, i, m] at (o·di + i)·nh + m. For each generator:
        // A_g = I ⊗ I ⊗ Λᵀ − ρ_out ⊗ ρ_in⁻ᵀ ⊗ I, and W is in the null space of Σ A_gᵀ A_g.
        let mut gram = Tensor::zeros([n as i64, n as i64], (Kind::Double, tch::Device::Cpu));
        for g in group.generators() {
            let lam = mat(&harmonic_action(&h, &g), nh, nh)?;
            let ro = mat(&rho_out.matrix(&g), dout, dout)?;
            // ρ orthogonal: ρ⁻ᵀ = ρ.
            let ri = mat(&rho_in.matrix(&g), di, di)?;
            let eye_o = Tensor::eye(dout as i64, (Kind::Double, tch::Device::Cpu));
            let eye_i = Tensor::eye(di as i64, (Kind::Double, tch::Device::Cpu));
            let eye_h = Tensor::eye(nh as i64, (Kind::Double, tch::Device::Cpu));
            let a = kron3(&eye_o, &eye_i, &lam.tr().contiguous()) - kron3(&ro, &ri, &eye_h);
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
            return Ok(KernelBasis {
                rho_in,
                rho_out,
                kernel_size: k,
                data: Vec::new(),
                len: 0,
            });
        }
        let q = keep.len();
        let null = evecs.f_index_select(1, &Tensor::from_slice(&keep))?; // [n, q]
        let projector = Vec::<f64>::try_from(&null.f_matmul(&null.tr())?.f_reshape([-1])?)?;
        let null = canonical_basis(&projector, n, q); // q rows of length n
        let null = mat(&null, q, n)?.tr(); // [n, q]

        // Sample the harmonics on the grid: φ[m, p] for the k² grid points p = (row, col).
        let c = (k as f64 - 1.0) / 2.0;
        let mut phi = vec![0.0; nh * k * k];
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
        let phi = mat(&phi, nh, k * k)?;
        // kernels[q, o, i, p] = Σ_m W[o, i, m, q] φ[m, p]
        let w = null
            .f_reshape([(dout * di) as i64, nh as i64, q as i64])?
            .f_permute([2, 0, 1])?;
        let d = dout * di * k * k;
        let sampled = w.f_matmul(&phi)?.f_reshape([q as i64, d as i64])?;
        // The sampled kernels' span, through its projector Sᵀ (S Sᵀ)⁺ S: kernels that
        // collapse on the grid (singular values below 1e-6 of the largest) are dropped.
        let (sq, u) = sampled.f_matmul(&sampled.tr())?.f_linalg_eigh("L")?;
        let sq: Vec<f64> = Vec::<f64>::try_from(&sq)?;
        let smax = sq.iter().copied().fold(0.0, f64::max).sqrt();
        let kept: Vec<i64> = sq
            .iter()
            .enumerate()
            .filter(|(_, v)| v.max(0.0).sqrt() > 1e-6 * smax.max(1e-12))
            .map(|(i, _)| i as i64)
            .collect();
        let rank = kept.len();
        let kept_t = Tensor::from_slice(&kept);
        let sigma = Tensor::from_slice(&sq).f_index_select(0, &kept_t)?.sqrt();
        let u = u.f_index_select(1, &kept_t)?;
        let rows = u.tr().f_matmul(&sampled)? / sigma.unsqueeze(1); // orthonormal, [rank, d]
        let projector = Vec::<f64>::try_from(&rows.tr().f_matmul(&rows)?.f_reshape([-1])?)?;
        let data = canonical_basis(&projector, d, rank);
        Ok(KernelBasis {
            rho_in,
            rho_out,
            kernel_size: k,
            data,
            len: rank,
        })
    }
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
    fn bases_are_orthonormal() {
        let d4 = Group::Dihedral(4);
        for (i, o) in [(d4.trivial(), d4.regular()), (d4.regular(), d4.regular())] {
            let b = KernelBasis::get(i, o, 3).unwrap();
            let t = Tensor::from_slice(&b.data).reshape([b.len() as i64, -1]);
            let gram = t.matmul(&t.tr());
            let eye = Tensor::eye(b.len() as i64, (Kind::Double, tch::Device::Cpu));
            let err = (gram - eye).abs().max().double_value(&[]);
            assert!(err < 1e-10, "{err}");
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
