//! Symmetry groups of the plane, their elements and their representations.
//!
//! Four families: the cyclic group C_N (rotations by multiples of 2π/N), the dihedral group D_N
//! (C_N plus the flip), and the continuous SO(2) and O(2), whose representations are
//! band-limited by a maximum frequency. Every element is `R(θ)·F^f`: first the flip F (when
//! `f = 1`), then the rotation R(θ). F maps the plane point (a, b) to (a, −b); on an image
//! indexed `[row, col]` with (a, b) = (row − c, col − c) it mirrors the columns.
//!
//! ```
//! use equi::group::Group;
//! let d4 = Group::dihedral(4).unwrap();
//! let g = d4.elements().unwrap()[5]; // a flip followed by a quarter turn
//! let back = d4.compose(&g, &d4.inverse(&g));
//! assert_eq!(back, d4.identity());
//! let rho = d4.regular();
//! assert_eq!(rho.dim(), 8);
//! ```

use std::f64::consts::PI;
use std::fmt;

use crate::error::{EquiError, Result};

/// A symmetry group of the plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// C_N: the N rotations by multiples of 2π/N (N ≥ 1).
    Cyclic(u32),
    /// D_N: C_N and the flip (a, b) → (a, −b); 2N elements (N ≥ 1).
    Dihedral(u32),
    /// SO(2), its representations limited to frequencies up to `max_freq`.
    So2 { max_freq: u32 },
    /// O(2), its representations limited to frequencies up to `max_freq`.
    O2 { max_freq: u32 },
}

/// The rotation part of an element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rotation {
    /// `r` steps of 2π/n, 0 ≤ r < n (finite groups).
    Step { r: u32, n: u32 },
    /// An angle in radians, in [0, 2π) (continuous groups).
    Angle(f64),
}

impl Rotation {
    /// The angle in radians.
    pub fn angle(&self) -> f64 {
        match *self {
            Rotation::Step { r, n } => 2.0 * PI * f64::from(r) / f64::from(n),
            Rotation::Angle(theta) => theta,
        }
    }
}

/// A group element `R(θ)·F^flip`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Element {
    pub flip: bool,
    pub rotation: Rotation,
}

impl Element {
    /// The rotation angle θ in radians.
    pub fn angle(&self) -> f64 {
        self.rotation.angle()
    }

    /// Whether this element maps the pixel grid onto itself (a multiple of 90°, with or without
    /// the flip), so that it acts on images by an exact pixel permutation.
    pub fn quarter_turns(&self) -> Option<u32> {
        match self.rotation {
            Rotation::Step { r, n } if (4 * r) % n == 0 => Some(4 * r / n),
            Rotation::Step { .. } => None,
            Rotation::Angle(theta) => {
                let q = theta / (PI / 2.0);
                let qr = q.round();
                ((q - qr).abs() < 1e-12).then_some((qr as i64).rem_euclid(4) as u32)
            }
        }
    }

    /// The element acting on a plane point (a, b).
    pub fn act_on_point(&self, p: [f64; 2]) -> [f64; 2] {
        let [a, b] = p;
        let b = if self.flip { -b } else { b };
        let (s, c) = self.angle().sin_cos();
        [c * a - s * b, s * a + c * b]
    }
}

impl fmt::Display for Group {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Group::Cyclic(n) => write!(f, "C{n}"),
            Group::Dihedral(n) => write!(f, "D{n}"),
            Group::So2 { max_freq } => write!(f, "SO(2)[freq ≤ {max_freq}]"),
            Group::O2 { max_freq } => write!(f, "O(2)[freq ≤ {max_freq}]"),
        }
    }
}

fn wrap_angle(theta: f64) -> f64 {
    theta.rem_euclid(2.0 * PI)
}

impl Group {
    /// C_N, N ≥ 1.
    pub fn cyclic(n: u32) -> Result<Group> {
        if n == 0 {
            return Err(EquiError::Unsupported("C_N needs N ≥ 1".into()));
        }
        Ok(Group::Cyclic(n))
    }

    /// D_N, N ≥ 1.
    pub fn dihedral(n: u32) -> Result<Group> {
        if n == 0 {
            return Err(EquiError::Unsupported("D_N needs N ≥ 1".into()));
        }
        Ok(Group::Dihedral(n))
    }

    /// Parses the names used in configs: `c4`, `c8`, `d4`, `d8` (any N), `so2`, `o2` (maximum
    /// frequency 3, the reference's), case-insensitive.
    pub fn parse(name: &str) -> Result<Group> {
        let lower = name.to_ascii_lowercase();
        match lower.as_str() {
            "so2" => return Ok(Group::So2 { max_freq: 3 }),
            "o2" => return Ok(Group::O2 { max_freq: 3 }),
            _ => {}
        }
        let bad = || {
            EquiError::Unsupported(format!(
                "unknown group '{name}': expected cN, dN, so2 or o2"
            ))
        };
        let (family, n) = lower.split_at_checked(1).ok_or_else(bad)?;
        let n: u32 = n.parse().map_err(|_| bad())?;
        match family {
            "c" => Group::cyclic(n),
            "d" => Group::dihedral(n),
            _ => Err(bad()),
        }
    }

    /// The number of rotations of a finite group; `None` for SO(2) and O(2).
    pub fn rotation_order(&self) -> Option<u32> {
        match *self {
            Group::Cyclic(n) | Group::Dihedral(n) => Some(n),
            Group::So2 { .. } | Group::O2 { .. } => None,
        }
    }

    /// Whether the group contains the flip.
    pub fn has_flip(&self) -> bool {
        matches!(self, Group::Dihedral(_) | Group::O2 { .. })
    }

    /// The number of elements; `None` for continuous groups.
    pub fn order(&self) -> Option<usize> {
        let n = self.rotation_order()? as usize;
        Some(if self.has_flip() { 2 * n } else { n })
    }

    /// The maximum frequency of a continuous group's representations.
    pub fn max_freq(&self) -> Option<u32> {
        match *self {
            Group::So2 { max_freq } | Group::O2 { max_freq } => Some(max_freq),
            _ => None,
        }
    }

    pub fn identity(&self) -> Element {
        self.element(false, 0)
    }

    /// The element `R^r F^flip` of a finite group (`r` taken modulo N); for a continuous
    /// group `r` counts radians.
    pub fn element(&self, flip: bool, r: i64) -> Element {
        match self.rotation_order() {
            Some(n) => Element {
                flip: flip && self.has_flip(),
                rotation: Rotation::Step {
                    r: r.rem_euclid(i64::from(n)) as u32,
                    n,
                },
            },
            None => self.element_at_angle(flip, r as f64),
        }
    }

    /// The element `R(θ) F^flip` of a continuous group. For a finite group θ is rounded to the
    /// nearest multiple of 2π/N.
    pub fn element_at_angle(&self, flip: bool, theta: f64) -> Element {
        match self.rotation_order() {
            Some(n) => {
                let r = (theta / (2.0 * PI) * f64::from(n)).round() as i64;
                self.element(flip, r)
            }
            None => Element {
                flip: flip && self.has_flip(),
                rotation: Rotation::Angle(wrap_angle(theta)),
            },
        }
    }

    /// All elements of a finite group, rotations first (`index` order); `None` for SO(2), O(2).
    pub fn elements(&self) -> Option<Vec<Element>> {
        let n = self.rotation_order()?;
        let flips: &[bool] = if self.has_flip() {
            &[false, true]
        } else {
            &[false]
        };
        Some(
            flips
                .iter()
                .flat_map(|&f| (0..n).map(move |r| self.element(f, i64::from(r))))
                .collect(),
        )
    }

    /// The position of a finite group's element in [`Group::elements`].
    pub fn index(&self, e: &Element) -> Option<usize> {
        let n = self.rotation_order()? as usize;
        match e.rotation {
            Rotation::Step { r, n: en } if en as usize == n => {
                Some(usize::from(e.flip) * n + r as usize)
            }
            _ => None,
        }
    }

    /// Elements that generate the group (for continuous groups: a rotation by 1 rad, an
    /// irrational multiple of π, so only frequency 0 is fixed by it).
    pub fn generators(&self) -> Vec<Element> {
        let rot = match self.rotation_order() {
            Some(_) => self.element(false, 1),
            None => self.element_at_angle(false, 1.0),
        };
        let mut gens = vec![rot];
        if self.has_flip() {
            gens.push(self.element(true, 0));
        }
        gens
    }

    /// `a · b` (apply b first, then a).
    pub fn compose(&self, a: &Element, b: &Element) -> Element {
        // R^x F^f R^y F^g = R^(x ± y) F^(f+g), since F R^y = R^-y F.
        let flip = a.flip != b.flip;
        match (a.rotation, b.rotation) {
            (Rotation::Step { r: x, n }, Rotation::Step { r: y, .. }) => {
                let y = if a.flip {
                    i64::from(n) - i64::from(y)
                } else {
                    i64::from(y)
                };
                self.element(flip, i64::from(x) + y)
            }
            _ => {
                let y = if a.flip { -b.angle() } else { b.angle() };
                Element {
                    flip,
                    rotation: Rotation::Angle(wrap_angle(a.angle() + y)),
                }
            }
        }
    }

    pub fn inverse(&self, a: &Element) -> Element {
        if a.flip {
            return *a;
        }
        match a.rotation {
            Rotation::Step { r, n } => self.element(false, i64::from(n) - i64::from(r)),
            Rotation::Angle(theta) => Element {
                flip: false,
                rotation: Rotation::Angle(wrap_angle(-theta)),
            },
        }
    }

    /// The trivial representation.
    pub fn trivial(&self) -> Rep {
        Rep {
            group: *self,
            kind: RepKind::Irrep { j: 0, k: 0 },
        }
    }

    /// The regular representation of a finite group (|G| × |G| permutation matrices).
    /// For SO(2)/O(2) it does not exist: use [`Group::irrep`] sums instead.
    pub fn regular(&self) -> Rep {
        Rep {
            group: *self,
            kind: RepKind::Regular,
        }
    }

    /// ρ₁: rotations act by R(θ), the flip by diag(1, −1) — how (dx, dy) transforms.
    pub fn rho1(&self) -> Result<Rep> {
        let j = u8::from(self.has_flip());
        self.irrep(j, 1)
    }

    /// The sign representation of groups with a flip: rotations act as 1, the flip as −1.
    pub fn sign(&self) -> Result<Rep> {
        if !self.has_flip() {
            return Err(EquiError::Unsupported(format!(
                "{self} has no flip, so no sign representation"
            )));
        }
        self.irrep(1, 0)
    }

    /// The irreducible representation with flip index `j` and frequency `k`, named as in
    /// e2cnn: C_N and SO(2) use `j = 0`; D_N and O(2) have (0,0) trivial, (1,0) sign, (1,k)
    /// two-dimensional for 0 < k < N/2, and for even N the one-dimensional (0,N/2), (1,N/2).
    pub fn irrep(&self, j: u8, k: u32) -> Result<Rep> {
        let ok = match *self {
            Group::Cyclic(n) => j == 0 && 2 * k <= n,
            Group::Dihedral(n) => j <= 1 && (k == 0 || 2 * k == n || (j == 1 && 2 * k < n)),
            Group::So2 { max_freq } => j == 0 && k <= max_freq,
            Group::O2 { max_freq } => j <= 1 && k <= max_freq && (k == 0 || j == 1),
        };
        if !ok {
            return Err(EquiError::Unsupported(format!(
                "{self} has no irrep ({j},{k})"
            )));
        }
        Ok(Rep {
            group: *self,
            kind: RepKind::Irrep { j, k },
        })
    }

    /// Every irrep (of continuous groups: up to the maximum frequency).
    pub fn irreps(&self) -> Vec<Rep> {
        let kmax = match *self {
            Group::Cyclic(n) | Group::Dihedral(n) => n / 2,
            Group::So2 { max_freq } | Group::O2 { max_freq } => max_freq,
        };
        (0..=kmax)
            .flat_map(|k| [0u8, 1].into_iter().map(move |j| (j, k)))
            .filter_map(|(j, k)| self.irrep(j, k).ok())
            .collect()
    }
}

/// Which representation of the group.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RepKind {
    /// An irrep, named (j, k) as in [`Group::irrep`].
    Irrep { j: u8, k: u32 },
    /// The regular representation of a finite group: ρ(g) e_h = e_{gh}.
    Regular,
}

/// A representation of a group: a homomorphism into orthogonal matrices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Rep {
    pub group: Group,
    pub kind: RepKind,
}

impl fmt::Display for Rep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            RepKind::Regular => write!(f, "regular"),
            RepKind::Irrep { j: 0, k: 0 } => write!(f, "trivial"),
            RepKind::Irrep { j, k } if self.group.has_flip() => write!(f, "irrep({j},{k})"),
            RepKind::Irrep { k, .. } => write!(f, "irrep({k})"),
        }
    }
}

impl Rep {
    pub fn dim(&self) -> usize {
        match self.kind {
            RepKind::Regular => self.group.order().unwrap_or(0),
            RepKind::Irrep { k: 0, .. } => 1,
            RepKind::Irrep { k, .. } => match self.group.rotation_order() {
                Some(n) if 2 * k == n => 1,
                _ => 2,
            },
        }
    }

    pub fn is_trivial(&self) -> bool {
        self.kind == (RepKind::Irrep { j: 0, k: 0 })
    }

    /// Whether every ρ(g) is a permutation matrix (trivial and regular), so pointwise
    /// nonlinearities and max pooling commute with it.
    pub fn is_permutation(&self) -> bool {
        self.is_trivial() || self.kind == RepKind::Regular
    }

    /// ρ(g) as a row-major `dim × dim` matrix.
    pub fn matrix(&self, g: &Element) -> Vec<f64> {
        let d = self.dim();
        match self.kind {
            RepKind::Regular => {
                let mut m = vec![0.0; d * d];
                if let Some(elements) = self.group.elements() {
                    for (col, h) in elements.iter().enumerate() {
                        if let Some(row) = self.group.index(&self.group.compose(g, h)) {
                            m[row * d + col] = 1.0;
                        }
                    }
                }
                m
            }
            RepKind::Irrep { j, k } => {
                let s = if g.flip { -1.0 } else { 1.0 };
                if k == 0 {
                    return vec![if j == 1 { s } else { 1.0 }];
                }
                let (sn, cs) = (f64::from(k) * g.angle()).sin_cos();
                if d == 1 {
                    // k = N/2: the rotation acts as (−1)^r, the flip as 1 or −1.
                    let rot = cs.round();
                    return vec![if j == 1 { rot * s } else { rot }];
                }
                // R(kθ) · diag(1, s)
                vec![cs, -sn * s, sn, cs * s]
            }
        }
    }

    /// ρ as an orthogonal direct sum of irreps: `(ψ, Q)` pairs with ρ(g) Q = Q ψ(g), each Q a
    /// row-major `dim × ψ.dim()` isometry, the columns of all of them together an orthonormal
    /// basis. An irrep is its own; the regular representation's is its Fourier decomposition,
    /// written down rather than solved for so that it is the same in every process: a copy of
    /// ψ is h ↦ √(dψ/|G|) ψ(h) e_w, for each w of a real-type irrep (all of D_N's) and for
    /// w = 0 only of C_N's two-dimensional irreps (their e₁ copy is a rotation of the e₀ one).
    pub fn irrep_decomposition(&self) -> Vec<(Rep, Vec<f64>)> {
        if self.kind != RepKind::Regular {
            let d = self.dim();
            let eye = (0..d * d)
                .map(|i| if i / d == i % d { 1.0 } else { 0.0 })
                .collect();
            return vec![(*self, eye)];
        }
        let Some(elements) = self.group.elements() else {
            return Vec::new();
        };
        let order = elements.len();
        let mut copies = Vec::new();
        for psi in self.group.irreps() {
            let dp = psi.dim();
            let n_copies = if dp == 2 && !self.group.has_flip() {
                1
            } else {
                dp
            };
            let scale = (dp as f64 / order as f64).sqrt();
            for w in 0..n_copies {
                let mut q = vec![0.0; order * dp];
                for (h, e) in elements.iter().enumerate() {
                    let m = psi.matrix(e);
                    for a in 0..dp {
                        q[h * dp + a] = scale * m[a * dp + w];
                    }
                }
                copies.push((psi, q));
            }
        }
        copies
    }

    /// An orthonormal basis (as rows, each of length `dim`) of the vectors every ρ(g) fixes:
    /// where a bias may live.
    pub fn invariant_basis(&self) -> Vec<Vec<f64>> {
        let d = self.dim();
        match self.kind {
            RepKind::Regular => vec![vec![1.0 / (d as f64).sqrt(); d]],
            _ if self.is_trivial() => vec![vec![1.0]],
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matmul(a: &[f64], b: &[f64], d: usize) -> Vec<f64> {
        let mut c = vec![0.0; d * d];
        for i in 0..d {
            for k in 0..d {
                for j in 0..d {
                    c[i * d + j] += a[i * d + k] * b[k * d + j];
                }
            }
        }
        c
    }

    fn finite_groups() -> Vec<Group> {
        [2, 4, 8]
            .iter()
            .flat_map(|&n| [Group::Cyclic(n), Group::Dihedral(n)])
            .collect()
    }

    #[test]
    fn composition_is_associative_with_identity_and_inverses() {
        for g in finite_groups() {
            let els = g.elements().unwrap();
            assert_eq!(els.len(), g.order().unwrap());
            for a in &els {
                assert_eq!(g.compose(a, &g.inverse(a)), g.identity(), "{g}");
                assert_eq!(g.compose(&g.identity(), a), *a);
                for b in &els {
                    for c in &els {
                        assert_eq!(
                            g.compose(&g.compose(a, b), c),
                            g.compose(a, &g.compose(b, c))
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn composition_matches_the_action_on_the_plane() {
        let p = [0.3, -1.7];
        for g in finite_groups()
            .into_iter()
            .chain([Group::So2 { max_freq: 3 }, Group::O2 { max_freq: 3 }])
        {
            let els = g.elements().unwrap_or_else(|| {
                (0..6)
                    .flat_map(|i| [false, true].map(|f| g.element_at_angle(f, 0.7 * f64::from(i))))
                    .collect()
            });
            for a in &els {
                for b in &els {
                    let lhs = g.compose(a, b).act_on_point(p);
                    let rhs = a.act_on_point(b.act_on_point(p));
                    assert!(
                        (lhs[0] - rhs[0]).abs() < 1e-12 && (lhs[1] - rhs[1]).abs() < 1e-12,
                        "{g}"
                    );
                }
            }
        }
    }

    #[test]
    fn every_irrep_and_the_regular_rep_are_homomorphisms() {
        for g in finite_groups() {
            let els = g.elements().unwrap();
            let mut reps = g.irreps();
            reps.push(g.regular());
            // The regular character is |G| at the identity and 0 elsewhere.
            let reg = g.regular();
            for (i, e) in els.iter().enumerate() {
                let m = reg.matrix(e);
                let trace: f64 = (0..reg.dim()).map(|d| m[d * reg.dim() + d]).sum();
                assert_eq!(trace, if i == 0 { els.len() as f64 } else { 0.0 }, "{g}");
            }
            for rep in reps {
                let d = rep.dim();
                for a in &els {
                    for b in &els {
                        let lhs = rep.matrix(&g.compose(a, b));
                        let rhs = matmul(&rep.matrix(a), &rep.matrix(b), d);
                        for (x, y) in lhs.iter().zip(&rhs) {
                            assert!((x - y).abs() < 1e-12, "{g} {rep}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_regular_rep_decomposes_into_its_irreps() {
        for g in finite_groups() {
            let reg = g.regular();
            let d = reg.dim();
            let copies = reg.irrep_decomposition();
            // Q = [Q₁ | Q₂ | …] is square and orthogonal.
            let width: usize = copies.iter().map(|(psi, _)| psi.dim()).sum();
            assert_eq!(width, d, "{g}");
            let col = |c: usize| -> Vec<f64> {
                let mut at = c;
                for (psi, q) in &copies {
                    if at < psi.dim() {
                        return (0..d).map(|r| q[r * psi.dim() + at]).collect();
                    }
                    at -= psi.dim();
                }
                unreachable!()
            };
            for a in 0..d {
                for b in 0..d {
                    let dot: f64 = col(a).iter().zip(col(b)).map(|(x, y)| x * y).sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-12, "{g}: columns {a}, {b}: {dot}");
                }
            }
            // ρ(g) Q = Q ψ(g) for every element and copy.
            for e in g.elements().unwrap() {
                let rho = reg.matrix(&e);
                for (psi, q) in &copies {
                    let (dp, m) = (psi.dim(), psi.matrix(&e));
                    for r in 0..d {
                        for c in 0..dp {
                            let lhs: f64 = (0..d).map(|k| rho[r * d + k] * q[k * dp + c]).sum();
                            let rhs: f64 = (0..dp).map(|k| q[r * dp + k] * m[k * dp + c]).sum();
                            assert!((lhs - rhs).abs() < 1e-12, "{g} {psi}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn rho1_is_the_plane_action_and_the_flip_negates_b() {
        let d4 = Group::Dihedral(4);
        let rho1 = d4.rho1().unwrap();
        for e in d4.elements().unwrap() {
            let m = rho1.matrix(&e);
            let p = e.act_on_point([1.0, 0.0]);
            assert!((m[0] - p[0]).abs() < 1e-12 && (m[2] - p[1]).abs() < 1e-12);
        }
        let flip = d4.generators()[1];
        assert_eq!(flip.act_on_point([2.0, 3.0]), [2.0, -3.0]);
        assert!(Group::Cyclic(4).sign().is_err());
        assert!(Group::Cyclic(4).irrep(0, 3).is_err());
    }

    #[test]
    fn names_parse() {
        assert_eq!(Group::parse("D4").unwrap(), Group::Dihedral(4));
        assert_eq!(Group::parse("c8").unwrap(), Group::Cyclic(8));
        assert_eq!(Group::parse("so2").unwrap(), Group::So2 { max_freq: 3 });
        assert!(Group::parse("x4").is_err());
        assert!(Group::parse("c0").is_err());
    }
}
