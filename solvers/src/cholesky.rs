//! Sparse direct solvers: Cholesky factorization via faer, with iterative
//! refinement.
//!
//! Two factorizations share the code: `L L^T` (`cholesky`) and `L D L^T`
//! (`ldlt`, faer's low-level `sparse::linalg::cholesky` API, no square
//! roots).

use std::time::Instant;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::{LdltError, LdltRegularization};
use faer::linalg::cholesky::llt::factor::LltError;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LdltRef, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};

use crate::solver::{check_solve_inputs, check_tolerance, non_finite, not_set_up, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr};

/// Which factorization a [`Cholesky`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Factorization {
    /// `A = L L^T` (name `cholesky`).
    Llt,
    /// `A = L D L^T` with unit `L` (name `ldlt`). Every pivot of `D` must
    /// come out positive, else setup fails with
    /// [`SolveError::NotPositiveDefinite`].
    Ldlt,
}

impl Factorization {
    fn name(self) -> &'static str {
        match self {
            Self::Llt => "cholesky",
            Self::Ldlt => "ldlt",
        }
    }
}

/// Most iterative-refinement steps after the triangular solves.
const MAX_REFINEMENT_STEPS: usize = 3;

/// Direct solver: sparse `L L^T` factorization (faer, AMD fill-reducing
/// ordering, sequential) followed by iterative refinement.
///
/// [`Solver::setup`] runs the symbolic analysis only when the matrix pattern
/// (its [`SymCsr::pattern_fingerprint`], dimension and entry count) differs
/// from the previous one; otherwise it only refactors the values. The analysis
/// takes an elimination order offered with [`Solver::suggest_order`] instead of
/// computing the AMD ordering (which costs about four times the rest of the
/// analysis) when its factor has at most `FILL_SLACK` (1.25) times the entries per
/// matrix entry of the reference ordering's (the last AMD ordering, or the first
/// offer when it came before any); otherwise it orders afresh.
///
/// [`Solver::solve`] ignores the initial `x`. After the triangular solves it
/// refines `x <- x + A^{-1}(b - A x)` while the scaled residual is above the
/// tolerance and still improving, at most 3 times, and returns the best
/// iterate. It does not fail when the tolerance is not reached;
/// `SolveInfo::residual` reports what was achieved.
///
/// Costs: `iterations = 1 +` refinement steps; `matvecs` counts each pair of
/// triangular solves as `2 nnz(L) / nnz(A)` and each residual as 1.
///
/// [`Cholesky::ldlt`] computes `L D L^T` instead (same ordering, symbolic
/// reuse, refinement and costs; checked for positive pivots).
#[derive(Debug)]
pub struct Cholesky {
    kind: Factorization,
    params: SolveParams,
    symbolic: Option<Symbolic>,
    /// The matrix the current numeric factor belongs to.
    factored: Option<SetupKey>,
    symbolic_analyses: usize,
    /// How many of those computed the AMD ordering.
    amd_orderings: usize,
    /// An elimination order offered for the next symbolic analysis.
    suggested: Option<Vec<usize>>,
    /// nnz(L) / nnz(A's lower triangle) of the last AMD ordering, or of the first
    /// offered order when it came before any: the fill that offers are held to.
    reference_fill: Option<f64>,
    setup_s: f64,
}

/// How much more fill than the reference ordering's (factor entries per entry of the
/// matrix's lower triangle) an offered elimination order may cause and still be used.
pub const FILL_SLACK: f64 = 1.25;

/// A symbolic analysis, the numeric factor stored in its layout, and the
/// workspaces it needs.
struct Symbolic {
    kind: Factorization,
    key: SetupKey,
    inner: SymbolicCholesky<usize>,
    /// Whether the ordering is AMD's (else an offered one).
    amd: bool,
    /// Stored entries of `L` (diagonal included, structural zeros excluded).
    nnz_l: usize,
    l_values: Vec<f64>,
    factor_scratch: MemBuffer,
    solve_scratch: MemBuffer,
}

impl Cholesky {
    /// A Cholesky solver; only `params.tolerance` is used (as the target of
    /// iterative refinement).
    pub fn new(params: SolveParams) -> Self {
        Self::with_factorization(params, Factorization::Llt)
    }

    /// An `L D L^T` solver, named `ldlt`.
    pub fn ldlt(params: SolveParams) -> Self {
        Self::with_factorization(params, Factorization::Ldlt)
    }

    /// A direct solver computing `kind`.
    pub fn with_factorization(params: SolveParams, kind: Factorization) -> Self {
        Self {
            kind,
            params,
            symbolic: None,
            factored: None,
            symbolic_analyses: 0,
            amd_orderings: 0,
            suggested: None,
            reference_fill: None,
            setup_s: 0.0,
        }
    }

    /// How many symbolic analyses (orderings + elimination trees) this solver
    /// has run; repeated setups with one pattern run only one.
    pub fn symbolic_analyses(&self) -> usize {
        self.symbolic_analyses
    }

    /// How many of the symbolic analyses computed the AMD ordering (the others used
    /// an offered order, [`Solver::suggest_order`]).
    pub fn amd_orderings(&self) -> usize {
        self.amd_orderings
    }

    /// Stored entries of the Cholesky factor `L` (lower triangle with
    /// diagonal), or `None` before the first setup.
    pub fn factor_nnz(&self) -> Option<usize> {
        self.symbolic.as_ref().map(|s| s.nnz_l)
    }

    /// The factorization computed.
    pub fn factorization(&self) -> Factorization {
        self.kind
    }

    /// Overwrites `rhs` with `A^{-1} rhs` using the current factor (no
    /// refinement); `false` when there is no factor. Used as a coarse solve.
    pub(crate) fn apply_inverse(&mut self, rhs: &mut [f64]) -> bool {
        match (self.factored, self.symbolic.as_mut()) {
            (Some(_), Some(symbolic)) if symbolic.key.n == rhs.len() => {
                symbolic.apply_inverse(rhs);
                true
            }
            _ => false,
        }
    }
}

impl Solver for Cholesky {
    fn name(&self) -> &str {
        self.kind.name()
    }

    fn params(&self) -> &SolveParams {
        &self.params
    }

    fn is_direct(&self) -> bool {
        true
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.factored = None;
        let name = self.kind.name();
        check_tolerance(name, &self.params)?;
        let key = SetupKey::of(a);
        let suggested = self.suggested.take();
        if self.symbolic.as_ref().map(|s| s.key) != Some(key) {
            self.symbolic = None; // free the old factor before allocating anew
            self.symbolic = Some(self.analyse(a, suggested)?);
            self.symbolic_analyses += 1;
        }
        if let Some(symbolic) = self.symbolic.as_mut() {
            symbolic.factorize(a)?;
        }
        self.factored = Some(key);
        self.setup_s = start.elapsed().as_secs_f64();
        Ok(self.setup_s)
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        let start = Instant::now();
        let name = self.kind.name();
        check_solve_inputs(name, self.factored, a, b, x)?;
        let Some(symbolic) = self.symbolic.as_mut() else {
            return Err(not_set_up(name));
        };
        let n = a.n();
        let solve_cost = if a.nnz() == 0 {
            0.0
        } else {
            2.0 * symbolic.nnz_l as f64 / a.nnz() as f64
        };

        x.copy_from_slice(b);
        symbolic.apply_inverse(x);
        let mut r = vec![0.0; n];
        let mut residual = a.residual_into(b, x, &mut r);
        let mut matvecs = solve_cost + 1.0;

        let mut steps = 0;
        let mut trial = vec![0.0; n];
        let mut trial_r = vec![0.0; n];
        while residual.is_finite()
            && residual > self.params.tolerance
            && steps < MAX_REFINEMENT_STEPS
        {
            // trial = x + A^{-1} r
            trial.copy_from_slice(&r);
            symbolic.apply_inverse(&mut trial);
            for (t, &xi) in trial.iter_mut().zip(x.iter()) {
                *t += xi;
            }
            let trial_residual = a.residual_into(b, &trial, &mut trial_r);
            steps += 1;
            matvecs += solve_cost + 1.0;
            if trial_residual.is_nan() || trial_residual >= residual {
                break;
            }
            x.copy_from_slice(&trial);
            std::mem::swap(&mut r, &mut trial_r);
            residual = trial_residual;
        }
        if !residual.is_finite() {
            return Err(non_finite(name));
        }
        Ok(SolveInfo {
            iterations: 1 + steps,
            residual,
            setup_s: self.setup_s,
            solve_s: start.elapsed().as_secs_f64(),
            matvecs,
        })
    }

    fn describe(&self) -> String {
        match (&self.symbolic, self.factored) {
            (Some(s), Some(_)) => format!(
                "{}: nnz(L) {} ({:.2} x nnz of A's lower triangle), {} ordering, {} symbolic \
                 analyses ({} with AMD)",
                self.kind.name(),
                s.nnz_l,
                s.fill(),
                if s.amd { "AMD" } else { "offered" },
                self.symbolic_analyses,
                self.amd_orderings
            ),
            _ => String::new(),
        }
    }

    fn elimination_order(&self) -> Option<Vec<usize>> {
        let s = self.symbolic.as_ref()?;
        match s.inner.perm() {
            Some(perm) => Some(perm.arrays().0.to_vec()),
            None => Some((0..s.key.n).collect()),
        }
    }

    fn suggest_order(&mut self, order: Vec<usize>) {
        self.suggested = Some(order);
    }
}

impl Cholesky {
    /// The symbolic analysis of `a` with the offered elimination order when it is a
    /// permutation of `a`'s rows whose fill is within [`FILL_SLACK`] of the reference
    /// fill (the first offer, made before any ordering, sets it), else with AMD (which
    /// sets it).
    fn analyse(&mut self, a: &SymCsr, offered: Option<Vec<usize>>) -> Result<Symbolic, SolveError> {
        if let Some(order) = offered {
            if let Some(inverse) = inverse_permutation(&order, a.n()) {
                let perm = PermRef::new_checked(&order, &inverse, a.n());
                let symbolic = Symbolic::analyse(a, self.kind, SymmetricOrdering::Custom(perm))?;
                match self.reference_fill {
                    Some(reference) if symbolic.fill() > reference * FILL_SLACK => {}
                    Some(_) => return Ok(symbolic),
                    None => {
                        self.reference_fill = Some(symbolic.fill());
                        return Ok(symbolic);
                    }
                }
            }
        }
        let symbolic = Symbolic::analyse(a, self.kind, SymmetricOrdering::Amd)?;
        self.amd_orderings += 1;
        self.reference_fill = Some(symbolic.fill());
        Ok(symbolic)
    }
}

/// The inverse of `order` when it is a permutation of `0..n`.
fn inverse_permutation(order: &[usize], n: usize) -> Option<Vec<usize>> {
    if order.len() != n {
        return None;
    }
    let mut inverse = vec![usize::MAX; n];
    for (k, &row) in order.iter().enumerate() {
        if row >= n || inverse[row] != usize::MAX {
            return None;
        }
        inverse[row] = k;
    }
    Some(inverse)
}

/// `a`'s pattern as a faer column-major structure (the same arrays, since `a`
/// is symmetric).
fn pattern(a: &SymCsr) -> SymbolicSparseColMatRef<'_, usize> {
    // `SymCsr` guarantees sorted, in-range indices and a consistent
    // `row_ptr`, so the checks inside cannot fail.
    SymbolicSparseColMatRef::new_checked(a.n(), a.n(), a.row_ptr(), None, a.col_idx())
}

impl std::fmt::Debug for Symbolic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Symbolic")
            .field("key", &self.key)
            .field("inner", &self.inner)
            .field("nnz_l", &self.nnz_l)
            .finish_non_exhaustive()
    }
}

impl Symbolic {
    /// Factor entries per entry of the matrix's lower triangle (diagonal included).
    fn fill(&self) -> f64 {
        self.nnz_l as f64 / ((self.key.nnz + self.key.n) / 2).max(1) as f64
    }

    /// Symbolic analysis (the ordering, elimination tree, supernodes) of
    /// `a`'s pattern, with storage for the factor and workspaces.
    fn analyse(
        a: &SymCsr,
        kind: Factorization,
        ordering: SymmetricOrdering<'_, usize>,
    ) -> Result<Self, SolveError> {
        let name = kind.name();
        let amd = matches!(ordering, SymmetricOrdering::Amd);
        let inner = factorize_symbolic_cholesky(
            pattern(a),
            Side::Lower,
            ordering,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| backend(name, format!("symbolic analysis failed: {e:?}")))?;
        let factor_req = match kind {
            Factorization::Llt => {
                inner.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())
            }
            Factorization::Ldlt => {
                inner.factorize_numeric_ldlt_scratch::<f64>(Par::Seq, Default::default())
            }
        };
        let factor_scratch = MemBuffer::try_new(factor_req)
            .map_err(|_| backend(name, "cannot allocate the factorization workspace".into()))?;
        let solve_scratch = MemBuffer::try_new(inner.solve_in_place_scratch::<f64>(1, Par::Seq))
            .map_err(|_| backend(name, "cannot allocate the solve workspace".into()))?;
        let mut l_values = Vec::new();
        l_values
            .try_reserve_exact(inner.len_val())
            .map_err(|_| backend(name, "cannot allocate the factor".into()))?;
        l_values.resize(inner.len_val(), 0.0);
        Ok(Self {
            kind,
            key: SetupKey::of(a),
            amd,
            nnz_l: factor_nnz(&inner),
            inner,
            l_values,
            factor_scratch,
            solve_scratch,
        })
    }

    /// Numeric `L L^T` or `L D L^T` factorization of `a`, which must have the analysed
    /// pattern.
    fn factorize(&mut self, a: &SymCsr) -> Result<(), SolveError> {
        let matrix = SparseColMatRef::new(pattern(a), a.values());
        let not_pd = |detail: String| SolveError::NotPositiveDefinite {
            solver: self.kind.name().to_owned(),
            detail,
        };
        match self.kind {
            Factorization::Llt => self
                .inner
                .factorize_numeric_llt(
                    &mut self.l_values,
                    matrix,
                    Side::Lower,
                    Default::default(),
                    Par::Seq,
                    MemStack::new(&mut self.factor_scratch),
                    Default::default(),
                )
                .map(|_| ())
                .map_err(|LltError::NonPositivePivot { index }| {
                    not_pd(format!(
                        "non-positive pivot at elimination step {index} (fill-reducing order)"
                    ))
                }),
            Factorization::Ldlt => {
                self.inner
                    .factorize_numeric_ldlt(
                        &mut self.l_values,
                        matrix,
                        Side::Lower,
                        LdltRegularization::default(),
                        Par::Seq,
                        MemStack::new(&mut self.factor_scratch),
                        Default::default(),
                    )
                    .map_err(|LdltError::ZeroPivot { index }| {
                        not_pd(format!(
                            "zero pivot at elimination step {index} (fill-reducing order)"
                        ))
                    })?;
                // faer's sparse LDL^T does not report pivot signs: check D.
                match smallest_pivot(&self.inner, &self.l_values) {
                    Some((index, d)) if d.is_nan() || d <= 0.0 => Err(not_pd(format!(
                        "pivot {d:e} in D at elimination step {index} (fill-reducing order)"
                    ))),
                    _ => Ok(()),
                }
            }
        }
    }

    /// Overwrites `rhs` with `A^{-1} rhs`.
    fn apply_inverse(&mut self, rhs: &mut [f64]) {
        let n = rhs.len();
        let rhs = MatMut::from_column_major_slice_mut(rhs, n, 1);
        let stack = MemStack::new(&mut self.solve_scratch);
        match self.kind {
            Factorization::Llt => LltRef::new(&self.inner, &self.l_values)
                .solve_in_place_with_conj(Conj::No, rhs, Par::Seq, stack),
            Factorization::Ldlt => LdltRef::new(&self.inner, &self.l_values)
                .solve_in_place_with_conj(Conj::No, rhs, Par::Seq, stack),
        }
    }
}

/// The smallest entry of `D` in an `L D L^T` factor and its elimination step
/// (`None` for an empty matrix). faer keeps `D` on the diagonal of `L`'s
/// storage: first in each simplicial column, on the diagonal of each
/// supernode's column-major block.
fn smallest_pivot(symbolic: &SymbolicCholesky<usize>, values: &[f64]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    let mut consider = |k: usize, d: f64| {
        if best.is_none_or(|(_, b)| d < b || d.is_nan()) {
            best = Some((k, d));
        }
    };
    match symbolic.raw() {
        SymbolicCholeskyRaw::Simplicial(s) => {
            for (k, &p) in s.col_ptr()[..s.nrows()].iter().enumerate() {
                consider(k, values[p]);
            }
        }
        SymbolicCholeskyRaw::Supernodal(s) => {
            for (sn, ((&begin, &end), &below)) in s
                .supernode_begin()
                .iter()
                .zip(s.supernode_end())
                .zip(s.nnz_per_super())
                .enumerate()
            {
                let (width, base) = (end - begin, s.col_ptr_for_val()[sn]);
                let rows = width + below;
                for k in 0..width {
                    consider(begin + k, values[base + k * rows + k]);
                }
            }
        }
    }
    best
}

/// Stored entries of `L`: the simplicial length, or for supernodes their
/// lower-trapezoidal blocks (the dense storage also holds the strictly upper
/// part of each diagonal block, which is not counted).
fn factor_nnz(symbolic: &SymbolicCholesky<usize>) -> usize {
    match symbolic.raw() {
        SymbolicCholeskyRaw::Simplicial(s) => s.len_val(),
        SymbolicCholeskyRaw::Supernodal(s) => s
            .supernode_begin()
            .iter()
            .zip(s.supernode_end())
            .zip(s.nnz_per_super())
            .map(|((&begin, &end), &below)| {
                let width = end - begin;
                width * (width + 1) / 2 + width * below
            })
            .sum(),
    }
}

fn backend(name: &str, detail: String) -> SolveError {
    SolveError::Backend {
        solver: name.to_owned(),
        detail,
    }
}
