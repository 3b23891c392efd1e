//! Conjugate gradients preconditioned by smoothed-aggregation algebraic
//! multigrid (one V-cycle per application).

use std::fmt::Write as _;

use rayon::prelude::*;

use crate::pcg::{dot, Form, Pcg, Preconditioner, Run, SetUp};
use crate::solver::SetupKey;
use crate::{Cholesky, SolveError, SolveInfo, SolveParams, Solver, SymCsr, Watch};

const NAME: &str = "cg-amg";

/// Rows from which the transfer products and the Galerkin product run on the
/// rayon pool.
const PARALLEL_ROWS: usize = 32_768;

/// Rows per rayon task.
const ROW_CHUNK: usize = 4_096;

/// Coarsest operators up to this size are factored densely; larger ones (when
/// coarsening stalls) with faer's sparse Cholesky.
const DENSE_MAX: usize = 1_500;

/// Marks a row of the tentative prolongator that belongs to no aggregate.
const NONE: usize = usize::MAX;

/// The smoother of each multigrid level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Smoother {
    /// Gauss-Seidel: forward sweeps before the coarse correction, backward
    /// sweeps after it, so that the V-cycle is symmetric.
    GaussSeidel,
    /// Damped Jacobi `x += ω D^{-1}(b - A x)` with
    /// `ω = 4 / (3 ρ)`, `ρ` the Gershgorin bound of `ρ(D^{-1} A)`.
    Jacobi,
}

/// Tuning of the smoothed-aggregation hierarchy and its V-cycle.
#[derive(Clone, Debug, PartialEq)]
pub struct AmgOptions {
    /// Strength threshold `θ`: `j` is a strong neighbour of `i` when
    /// `|a_ij| >= θ sqrt(a_ii a_jj)`. Default 0.08.
    pub strength: f64,
    /// Coarsening stops once a level has at most this many rows. Default 100 (the dense coarsest solve costs `n_c^2` entries per cycle).
    pub max_coarse: usize,
    /// Most levels, the finest included. Default 20.
    pub max_levels: usize,
    /// Smoother. Default [`Smoother::GaussSeidel`].
    pub smoother: Smoother,
    /// Smoothing sweeps before and (as many) after the coarse correction.
    /// Default 1.
    pub sweeps: usize,
    /// The prolongator is `P = (I - ω D^{-1} A) P_tent` with
    /// `ω = prolongator_damping / ρ`, `ρ` the Gershgorin bound of
    /// `ρ(D^{-1} A)`. Default 4/3.
    pub prolongator_damping: f64,
}

impl Default for AmgOptions {
    fn default() -> Self {
        Self {
            strength: 0.08,
            max_coarse: 100,
            max_levels: 20,
            smoother: Smoother::GaussSeidel,
            sweeps: 1,
            prolongator_damping: 4.0 / 3.0,
        }
    }
}

/// Size of one level of the hierarchy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelStats {
    /// Rows (unknowns).
    pub rows: usize,
    /// Stored entries of the level's operator.
    pub nnz: usize,
}

/// Preconditioned CG whose preconditioner is one V-cycle of smoothed
/// aggregation AMG (Vaněk, Mandel, Brezina 1996), warm-started from `x`.
///
/// **Setup** builds the hierarchy: strength of connection
/// (`|a_ij| >= θ sqrt(a_ii a_jj)`), greedy aggregation (seed aggregates of
/// nodes whose strong neighbours are all free, then attach the rest to the
/// neighbouring aggregate they are most strongly coupled to, then aggregate
/// what is left; rows without strong neighbours stay out of every aggregate),
/// tentative prolongator (piecewise constant), smoothed prolongator
/// `P = (I - ω D^{-1} A) P_tent`, restriction `R = P^T`, Galerkin coarse
/// operator `R A P` (symmetrised), until a level has at most
/// [`AmgOptions::max_coarse`] rows; the coarsest level is factored (dense
/// Cholesky, or faer's sparse Cholesky if coarsening stalled above 1500 rows).
///
/// **Numeric rebuild:** when `setup` is called again with a matrix of the same
/// pattern (same [`SymCsr::pattern_fingerprint`], `n`, `nnz`) the strength
/// graphs and aggregates of every level are *reused* — hence every level's
/// size and sparsity pattern and all work vectors — and only the numbers are
/// recomputed: diagonals, smoothed prolongators, Galerkin products and the
/// coarsest factorization (whose symbolic analysis is kept when it is sparse).
/// A changed pattern rebuilds everything.
///
/// **V-cycle** (one per preconditioner application, zero initial guess on each
/// level): forward Gauss-Seidel pre-smoothing, residual, restriction, coarse
/// correction, prolongation, backward Gauss-Seidel post-smoothing (or damped
/// Jacobi both ways). It is a symmetric positive definite operator, as CG
/// needs.
///
/// **Costs:** `matvecs` counts each product with `A` as 1 and each V-cycle as
/// [`CgAmg::cycle_cost`]: the entries each level touches relative to
/// `nnz(A)` — smoothing sweeps (the first forward sweep from zero reads only
/// the lower triangle), the residual, restriction and prolongation (`nnz(P)`
/// each) and both coarsest triangular solves. Stopping rule as for
/// [`crate::CgJacobi`].
#[derive(Debug)]
pub struct CgAmg {
    params: SolveParams,
    options: AmgOptions,
    set_up: SetUp,
    hierarchy: Option<Hierarchy>,
    pcg: Pcg,
    full_builds: usize,
}

impl CgAmg {
    /// AMG-PCG with the default [`AmgOptions`].
    pub fn new(params: SolveParams) -> Self {
        Self::with_options(params, AmgOptions::default())
    }

    /// AMG-PCG with the given options.
    pub fn with_options(params: SolveParams, options: AmgOptions) -> Self {
        Self {
            params,
            options,
            set_up: SetUp::default(),
            hierarchy: None,
            pcg: Pcg::default(),
            full_builds: 0,
        }
    }

    /// Rows and entries of each level's operator, finest first (empty before
    /// setup).
    pub fn levels(&self) -> Vec<LevelStats> {
        self.hierarchy
            .as_ref()
            .map(|h| h.stats.clone())
            .unwrap_or_default()
    }

    /// `sum_l nnz(A_l) / nnz(A_0)` (0 before setup).
    pub fn operator_complexity(&self) -> f64 {
        let stats = self.levels();
        match stats.first() {
            Some(first) if first.nnz > 0 => {
                stats.iter().map(|s| s.nnz as f64).sum::<f64>() / first.nnz as f64
            }
            _ => 0.0,
        }
    }

    /// Cost of one V-cycle in products with the finest operator (0 before
    /// setup).
    pub fn cycle_cost(&self) -> f64 {
        self.hierarchy.as_ref().map_or(0.0, |h| h.cost)
    }

    /// How many setups built the hierarchy from scratch (the others reused
    /// the aggregates).
    pub fn full_builds(&self) -> usize {
        self.full_builds
    }

    /// The solve, offering `watch` an iterate on the way.
    fn run(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: Option<&mut Watch>,
    ) -> Result<SolveInfo, SolveError> {
        let run = Run::new(NAME, &self.params, self.set_up);
        let Some(hierarchy) = self.hierarchy.as_mut() else {
            return Err(crate::solver::not_set_up(NAME));
        };
        self.pcg
            .solve(&run, a, b, x, Form::Explicit(hierarchy), watch)
    }
}

/// Rejects options out of range.
fn check_options(o: &AmgOptions) -> Result<(), SolveError> {
    let bad = |detail: String| {
        Err(SolveError::InvalidParameter {
            solver: NAME.to_owned(),
            detail,
        })
    };
    if !(o.strength >= 0.0 && o.strength < 1.0) {
        return bad(format!("strength must lie in [0, 1), got {}", o.strength));
    }
    if !(o.prolongator_damping >= 0.0 && o.prolongator_damping < 2.0) {
        return bad(format!(
            "prolongator_damping must lie in [0, 2), got {}",
            o.prolongator_damping
        ));
    }
    if o.max_levels == 0 {
        return bad("max_levels must be >= 1".into());
    }
    if o.sweeps == 0 {
        return bad("sweeps must be >= 1".into());
    }
    Ok(())
}

impl Solver for CgAmg {
    fn name(&self) -> &str {
        NAME
    }

    fn params(&self) -> &SolveParams {
        &self.params
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let previous = self.set_up.key;
        let old = self.hierarchy.take();
        let Self {
            params,
            options,
            set_up,
            hierarchy,
            pcg,
            full_builds,
        } = self;
        set_up.run(NAME, params, a, || {
            check_options(options)?;
            let reuse = old.filter(|_| previous == Some(SetupKey::of(a)));
            if reuse.is_none() {
                *full_builds += 1;
            }
            *hierarchy = Some(Hierarchy::build(a, options, reuse)?);
            pcg.prepare(a, false);
            Ok(())
        })
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        self.run(a, b, x, None)
    }

    fn solve_watched(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: &mut Watch<'_>,
    ) -> Result<SolveInfo, SolveError> {
        self.run(a, b, x, Some(watch))
    }

    /// The hierarchy's aggregates are kept from the last set-up of a matrix with the same
    /// pattern.
    fn setup_depends_on_earlier(&self) -> bool {
        true
    }

    fn describe(&self) -> String {
        let Some(h) = self
            .hierarchy
            .as_ref()
            .filter(|_| self.set_up.key.is_some())
        else {
            return String::new();
        };
        let mut s = format!("sa-amg: {} levels, rows", h.stats.len());
        for (k, l) in h.stats.iter().enumerate() {
            let _ = write!(s, "{}{}", if k == 0 { " " } else { "/" }, l.rows);
        }
        let n0 = h.stats.first().map_or(1, |l| l.rows.max(1)) as f64;
        let grid = h.stats.iter().map(|l| l.rows as f64).sum::<f64>() / n0;
        let _ = write!(
            s,
            "; operator complexity {:.3}, grid complexity {:.3}, V-cycle {:.2} matvecs, coarsest {} ({}), {:?} x{}",
            self.operator_complexity(),
            grid,
            h.cost,
            h.stats.last().map_or(0, |l| l.rows),
            match h.coarse {
                Coarse::Dense { .. } => "dense Cholesky",
                Coarse::Sparse(_) => "sparse Cholesky",
            },
            self.options.smoother,
            self.options.sweeps,
        );
        s
    }
}

/// General (rectangular) CSR matrix: prolongators and restrictions.
#[derive(Clone, Debug, Default)]
struct Csr {
    ncols: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    values: Vec<f64>,
}

impl Csr {
    fn nrows(&self) -> usize {
        self.row_ptr.len() - 1
    }

    fn nnz(&self) -> usize {
        self.col_idx.len()
    }

    #[inline]
    fn row_dot(&self, i: usize, x: &[f64]) -> f64 {
        let range = self.row_ptr[i]..self.row_ptr[i + 1];
        self.col_idx[range.clone()]
            .iter()
            .zip(&self.values[range])
            .map(|(&j, &v)| v * x[j])
            .sum()
    }

    /// `y = M x` (`add = false`) or `y += M x` (`add = true`).
    fn apply(&self, x: &[f64], y: &mut [f64], add: bool) {
        let rows = |first: usize, y: &mut [f64]| {
            for (k, yi) in y.iter_mut().enumerate() {
                let v = self.row_dot(first + k, x);
                if add {
                    *yi += v;
                } else {
                    *yi = v;
                }
            }
        };
        if y.len() >= PARALLEL_ROWS {
            y.par_chunks_mut(ROW_CHUNK)
                .enumerate()
                .for_each(|(c, y)| rows(c * ROW_CHUNK, y));
        } else {
            rows(0, y);
        }
    }

    fn transpose(&self) -> Csr {
        let n = self.nrows();
        let mut counts = vec![0usize; self.ncols + 1];
        for &c in &self.col_idx {
            counts[c + 1] += 1;
        }
        for c in 0..self.ncols {
            counts[c + 1] += counts[c];
        }
        let row_ptr = counts.clone();
        let mut next = counts;
        let mut col_idx = vec![0; self.nnz()];
        let mut values = vec![0.0; self.nnz()];
        for i in 0..n {
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                let c = self.col_idx[p];
                let q = next[c];
                next[c] += 1;
                col_idx[q] = i;
                values[q] = self.values[p];
            }
        }
        Csr {
            ncols: n,
            row_ptr,
            col_idx,
            values,
        }
    }
}

/// Builds a CSR matrix of `nrows` rows, row by row, in parallel chunks;
/// `row(i, acc, out_cols, out_vals)` appends row `i`'s entries, using `acc`
/// (a per-thread scratch of its choosing).
fn build_rows<S, F>(nrows: usize, ncols: usize, init: impl Fn() -> S + Sync, row: F) -> Csr
where
    S: Send,
    F: Fn(usize, &mut S, &mut Vec<usize>, &mut Vec<f64>) + Sync,
{
    let chunk = |first: usize, last: usize, state: &mut S| {
        let mut lens = Vec::with_capacity(last - first);
        let (mut cols, mut vals) = (Vec::new(), Vec::new());
        for i in first..last {
            let before = cols.len();
            row(i, state, &mut cols, &mut vals);
            lens.push(cols.len() - before);
        }
        (lens, cols, vals)
    };
    let parts: Vec<(Vec<usize>, Vec<usize>, Vec<f64>)> = if nrows >= PARALLEL_ROWS {
        (0..nrows.div_ceil(ROW_CHUNK))
            .into_par_iter()
            .map_init(&init, |state, c| {
                chunk(c * ROW_CHUNK, ((c + 1) * ROW_CHUNK).min(nrows), state)
            })
            .collect()
    } else {
        vec![chunk(0, nrows, &mut init())]
    };
    let nnz = parts.iter().map(|p| p.1.len()).sum();
    let mut m = Csr {
        ncols,
        row_ptr: Vec::with_capacity(nrows + 1),
        col_idx: Vec::with_capacity(nnz),
        values: Vec::with_capacity(nnz),
    };
    m.row_ptr.push(0);
    for (lens, cols, vals) in parts {
        for len in lens {
            let last = *m.row_ptr.last().unwrap_or(&0);
            m.row_ptr.push(last + len);
        }
        m.col_idx.extend_from_slice(&cols);
        m.values.extend_from_slice(&vals);
    }
    m
}

/// Dense accumulator for sparse products.
struct Accumulator {
    values: Vec<f64>,
    /// `usize::MAX` where the column is not in the current row.
    slot: Vec<usize>,
    cols: Vec<usize>,
}

impl Accumulator {
    fn new(ncols: usize) -> Self {
        Self {
            values: vec![0.0; ncols],
            slot: vec![usize::MAX; ncols],
            cols: Vec::new(),
        }
    }

    #[inline]
    fn add(&mut self, col: usize, v: f64) {
        if self.slot[col] == usize::MAX {
            self.slot[col] = self.cols.len();
            self.cols.push(col);
            self.values[col] = v;
        } else {
            self.values[col] += v;
        }
    }

    /// Appends the row (sorted by column) and resets.
    fn drain(&mut self, out_cols: &mut Vec<usize>, out_vals: &mut Vec<f64>) {
        self.cols.sort_unstable();
        for &c in &self.cols {
            out_cols.push(c);
            out_vals.push(self.values[c]);
            self.slot[c] = usize::MAX;
        }
        self.cols.clear();
    }
}

/// Row access shared by [`SymCsr`] and [`Csr`] in the sparse product.
trait Rows: Sync {
    fn row(&self, i: usize) -> (&[usize], &[f64]);
    fn nrows(&self) -> usize;
}

impl Rows for SymCsr {
    fn row(&self, i: usize) -> (&[usize], &[f64]) {
        let r = self.row_ptr()[i]..self.row_ptr()[i + 1];
        (&self.col_idx()[r.clone()], &self.values()[r])
    }
    fn nrows(&self) -> usize {
        self.n()
    }
}

impl Rows for Csr {
    fn row(&self, i: usize) -> (&[usize], &[f64]) {
        let r = self.row_ptr[i]..self.row_ptr[i + 1];
        (&self.col_idx[r.clone()], &self.values[r])
    }
    fn nrows(&self) -> usize {
        Csr::nrows(self)
    }
}

/// `X Y` for sparse `X`, `Y`.
fn spgemm(x: &dyn Rows, y: &Csr) -> Csr {
    build_rows(
        x.nrows(),
        y.ncols,
        || Accumulator::new(y.ncols),
        |i, acc, cols, vals| {
            let (xc, xv) = x.row(i);
            for (&k, &xik) in xc.iter().zip(xv) {
                let (yc, yv) = y.row(k);
                for (&j, &ykj) in yc.iter().zip(yv) {
                    acc.add(j, xik * ykj);
                }
            }
            acc.drain(cols, vals);
        },
    )
}

/// Gershgorin bound of `ρ(D^{-1} A)`: `max_i sum_j |a_ij| / a_ii`.
fn gershgorin(a: &SymCsr) -> f64 {
    let (rp, v, dp) = (a.row_ptr(), a.values(), a.diag_positions());
    (0..a.n())
        .map(|i| v[rp[i]..rp[i + 1]].iter().map(|x| x.abs()).sum::<f64>() / v[dp[i]])
        .fold(0.0, f64::max)
}

/// Greedy three-phase aggregation on the strength graph; returns the
/// aggregate of each row (`NONE` for rows without strong neighbours) and the
/// number of aggregates.
fn aggregate(a: &SymCsr, theta: f64) -> (Vec<usize>, usize) {
    let n = a.n();
    let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
    let diag: Vec<f64> = dp.iter().map(|&p| v[p]).collect();
    // Strong neighbours as a CSR-like adjacency with strengths.
    let mut s_ptr = Vec::with_capacity(n + 1);
    let mut s_col = Vec::new();
    let mut s_val = Vec::new();
    s_ptr.push(0);
    for i in 0..n {
        for p in rp[i]..rp[i + 1] {
            let j = ci[p];
            if j == i {
                continue;
            }
            let strength = v[p].abs() / (diag[i] * diag[j]).sqrt();
            if v[p] != 0.0 && strength >= theta {
                s_col.push(j);
                s_val.push(strength);
            }
        }
        s_ptr.push(s_col.len());
    }
    let strong = |i: usize| s_ptr[i]..s_ptr[i + 1];

    let mut agg = vec![NONE; n];
    let mut count = 0;
    // Phase 1: a node whose strong neighbours are all free seeds an aggregate.
    for i in 0..n {
        if agg[i] != NONE || strong(i).is_empty() {
            continue;
        }
        if strong(i).all(|p| agg[s_col[p]] == NONE) {
            agg[i] = count;
            for p in strong(i) {
                agg[s_col[p]] = count;
            }
            count += 1;
        }
    }
    // Phase 2: attach free nodes to the phase-1 aggregate they are most
    // strongly coupled to.
    let phase1 = agg.clone();
    for (i, slot) in agg.iter_mut().enumerate() {
        if *slot != NONE {
            continue;
        }
        let mut best = (NONE, 0.0);
        for p in strong(i) {
            let g = phase1[s_col[p]];
            if g != NONE && s_val[p] > best.1 {
                best = (g, s_val[p]);
            }
        }
        *slot = best.0;
    }
    // Phase 3: what is left (with strong neighbours) forms new aggregates.
    for i in 0..n {
        if agg[i] != NONE || strong(i).is_empty() {
            continue;
        }
        agg[i] = count;
        for p in strong(i) {
            if agg[s_col[p]] == NONE {
                agg[s_col[p]] = count;
            }
        }
        count += 1;
    }
    (agg, count)
}

/// Most entries of the smoothed Galerkin operator per entry of the fine one for which a
/// level keeps the smoothed prolongator (else plain aggregation).
const SMOOTHED_FILL_LIMIT: f64 = 1.0;

/// Stored entries of `R A P` (symbolic: distinct columns per row), rows in parallel,
/// without forming `A P`.
fn galerkin_nnz(r: &Csr, a: &SymCsr, p: &Csr) -> usize {
    let (arp, aci) = (a.row_ptr(), a.col_idx());
    (0..r.nrows())
        .into_par_iter()
        .map_init(
            || vec![usize::MAX; p.ncols],
            |seen, row| {
                let mut count = 0;
                for &i in &r.col_idx[r.row_ptr[row]..r.row_ptr[row + 1]] {
                    for &k in &aci[arp[i]..arp[i + 1]] {
                        for &j in &p.col_idx[p.row_ptr[k]..p.row_ptr[k + 1]] {
                            if seen[j] != row {
                                seen[j] = row;
                                count += 1;
                            }
                        }
                    }
                }
                count
            },
        )
        .sum()
}

/// `P = (I - ω D^{-1} A) P_tent` with `P_tent[i, agg[i]] = 1`; `damping = 0` gives
/// `P_tent` itself.
fn smoothed_prolongator(a: &SymCsr, agg: &[usize], nc: usize, damping: f64) -> Csr {
    let rho = gershgorin(a);
    let omega = if rho > 0.0 { damping / rho } else { 0.0 };
    let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
    build_rows(a.n(), nc, Vec::<(usize, f64)>::new, |i, row, cols, vals| {
        row.clear();
        let scale = omega / v[dp[i]];
        for p in rp[i]..rp[i + 1] {
            let j = ci[p];
            let g = agg[j];
            if g == NONE {
                continue;
            }
            let w = if j == i { 1.0 } else { 0.0 } - scale * v[p];
            if w == 0.0 && j != i {
                continue; // damping 0: the tentative prolongator, with its own pattern
            }
            match row.iter_mut().find(|e| e.0 == g) {
                Some(e) => e.1 += w,
                None => row.push((g, w)),
            }
        }
        row.sort_unstable_by_key(|e| e.0);
        for &(g, w) in row.iter() {
            cols.push(g);
            vals.push(w);
        }
    })
}

/// `R A P`, symmetrised (`(c_IJ + c_JI) / 2`) and validated as a [`SymCsr`].
fn galerkin(ap: &Csr, r: &Csr) -> Result<SymCsr, SolveError> {
    let mut c = spgemm(r, ap);
    let n = c.nrows();
    // Ensure a diagonal entry in each row (it is structurally present for
    // any aggregate, but keep the invariant explicit).
    for i in 0..n {
        let (cols, _) = Rows::row(&c, i);
        if cols.binary_search(&i).is_err() {
            return Err(backend(format!(
                "coarse operator row {i} has no diagonal entry"
            )));
        }
    }
    for i in 0..n {
        for q in c.row_ptr[i]..c.row_ptr[i + 1] {
            let j = c.col_idx[q];
            if j <= i {
                continue;
            }
            let start = c.row_ptr[j];
            match c.col_idx[start..c.row_ptr[j + 1]].binary_search(&i) {
                Ok(m) => {
                    let avg = 0.5 * (c.values[q] + c.values[start + m]);
                    c.values[q] = avg;
                    c.values[start + m] = avg;
                }
                Err(_) => {
                    return Err(backend(format!(
                        "coarse operator pattern is not symmetric at ({i}, {j})"
                    )))
                }
            }
        }
    }
    SymCsr::try_new(n, c.row_ptr, c.col_idx, c.values).map_err(|e| match e {
        crate::MatrixError::NonPositiveDiagonal { row, value } => SolveError::NotPositiveDefinite {
            solver: NAME.to_owned(),
            detail: format!("coarse operator diagonal {value:e} at coarse row {row}"),
        },
        other => backend(format!("coarse operator is invalid: {other}")),
    })
}

fn backend(detail: String) -> SolveError {
    SolveError::Backend {
        solver: NAME.to_owned(),
        detail,
    }
}

/// One level above the coarsest: its transfer operators and work vectors.
#[derive(Debug)]
struct Level {
    aggregates: Vec<usize>,
    n_coarse: usize,
    p: Csr,
    r: Csr,
    inv_diag: Vec<f64>,
    jacobi_omega: f64,
    /// Residual on this level (and Jacobi scratch).
    res: Vec<f64>,
}

/// The coarsest level's direct solver.
#[derive(Debug)]
enum Coarse {
    /// Dense `L L^T`, `l` row-major lower triangle `n x n`.
    Dense { n: usize, l: Vec<f64> },
    /// faer sparse Cholesky.
    Sparse(Box<Cholesky>),
}

#[derive(Debug)]
struct Hierarchy {
    levels: Vec<Level>,
    /// Operators of levels `1..`, the last one the coarsest.
    ops: Vec<SymCsr>,
    /// Right-hand side and solution of levels `1..`.
    bs: Vec<Vec<f64>>,
    xs: Vec<Vec<f64>>,
    coarse: Coarse,
    stats: Vec<LevelStats>,
    cost: f64,
    smoother: Smoother,
    sweeps: usize,
}

impl Hierarchy {
    fn build(
        a0: &SymCsr,
        options: &AmgOptions,
        reuse: Option<Hierarchy>,
    ) -> Result<Self, SolveError> {
        let (old_levels, old_coarse) = match reuse {
            Some(h) => (Some(h.levels), Some(h.coarse)),
            None => (None, None),
        };
        let mut old_levels = old_levels.map(|v| v.into_iter());
        let mut levels: Vec<Level> = Vec::new();
        let mut ops: Vec<SymCsr> = Vec::new();
        loop {
            let a = ops.last().unwrap_or(a0);
            let (aggregates, n_coarse) = match old_levels.as_mut() {
                Some(old) => match old.next() {
                    Some(level) => (level.aggregates, level.n_coarse),
                    None => break,
                },
                None => {
                    if a.n() <= options.max_coarse || levels.len() + 1 >= options.max_levels {
                        break;
                    }
                    let (agg, nc) = aggregate(a, options.strength);
                    if nc == 0 || nc as f64 > 0.9 * a.n() as f64 {
                        break; // coarsening stalled
                    }
                    (agg, nc)
                }
            };
            let mut p = smoothed_prolongator(a, &aggregates, n_coarse, options.prolongator_damping);
            let mut r = p.transpose();
            // Smoothing widens P by a ring of neighbours. Where an aggregate touches dozens
            // of others (high dimension, and the planner's adaptive trees, whose cells of
            // different sizes meet), the Galerkin operator R A P then has more entries than
            // the fine one and the cycle costs more than it saves; such a level uses the
            // tentative prolongator (plain aggregation). The size is counted before the
            // product is formed. Measured (set-up + solve, HF1): 6-d 1.3·10^5 leaves
            // 0.20 -> 0.10 s, peg-in-hole 1.2·10^6 23 -> 2.0 s, 4-d window 1.31 -> 0.11 s,
            // 3-d two windows 0.32 -> 0.025 s, at 1-3 more iterations; the 2-d and 3-d
            // test grids keep the smoothed prolongator (their fill stays below 0.65).
            if options.prolongator_damping > 0.0
                && galerkin_nnz(&r, a, &p) as f64 > SMOOTHED_FILL_LIMIT * a.nnz() as f64
            {
                p = smoothed_prolongator(a, &aggregates, n_coarse, 0.0);
                r = p.transpose();
            }
            let ap = spgemm(a, &p);
            let coarse_op = galerkin(&ap, &r)?;
            let inv_diag: Vec<f64> = a.diag().iter().map(|d| 1.0 / d).collect();
            let rho = gershgorin(a);
            levels.push(Level {
                aggregates,
                n_coarse,
                p,
                r,
                inv_diag,
                jacobi_omega: if rho > 0.0 { 4.0 / (3.0 * rho) } else { 1.0 },
                res: vec![0.0; a.n()],
            });
            ops.push(coarse_op);
        }

        let coarsest = ops.last().unwrap_or(a0);
        let coarse = if coarsest.n() <= DENSE_MAX {
            Coarse::Dense {
                n: coarsest.n(),
                l: dense_cholesky(coarsest)?,
            }
        } else {
            let mut chol = match old_coarse {
                Some(Coarse::Sparse(chol)) => chol,
                _ => Box::new(Cholesky::new(SolveParams::default())),
            };
            chol.setup(coarsest).map_err(|e| match e {
                SolveError::NotPositiveDefinite { detail, .. } => SolveError::NotPositiveDefinite {
                    solver: NAME.to_owned(),
                    detail: format!("coarsest level: {detail}"),
                },
                other => backend(format!("coarsest level: {other}")),
            })?;
            Coarse::Sparse(chol)
        };

        let mut stats = vec![LevelStats {
            rows: a0.n(),
            nnz: a0.nnz(),
        }];
        stats.extend(ops.iter().map(|o| LevelStats {
            rows: o.n(),
            nnz: o.nnz(),
        }));
        let bs = ops.iter().map(|o| vec![0.0; o.n()]).collect();
        let xs = ops.iter().map(|o| vec![0.0; o.n()]).collect();
        let mut h = Self {
            levels,
            ops,
            bs,
            xs,
            coarse,
            stats,
            cost: 0.0,
            smoother: options.smoother,
            sweeps: options.sweeps,
        };
        h.cost = h.cycle_cost();
        Ok(h)
    }

    /// Entries touched by one V-cycle, relative to `nnz(A_0)`.
    fn cycle_cost(&self) -> f64 {
        let nnz0 = self.stats[0].nnz.max(1) as f64;
        let mut work = 0.0;
        for (level, s) in self.levels.iter().zip(&self.stats) {
            let (n, nnz) = (s.rows as f64, s.nnz as f64);
            let sweeps = self.sweeps as f64;
            let smoothing = match self.smoother {
                // First forward sweep from zero: lower triangle and diagonal.
                Smoother::GaussSeidel => (nnz + n) / 2.0 + (2.0 * sweeps - 1.0) * nnz,
                // First sweep from zero: a diagonal scaling.
                Smoother::Jacobi => n + (2.0 * sweeps - 1.0) * (nnz + n),
            };
            work += smoothing + nnz + 2.0 * level.p.nnz() as f64;
        }
        work += match &self.coarse {
            Coarse::Dense { n, .. } => (*n * *n) as f64,
            Coarse::Sparse(chol) => 2.0 * chol.factor_nnz().unwrap_or(0) as f64,
        };
        work / nnz0
    }

    /// `x = B b`, one V-cycle with zero initial guess.
    fn vcycle(&mut self, a0: &SymCsr, b0: &[f64], x0: &mut [f64]) {
        let depth = self.levels.len();
        let (smoother, sweeps) = (self.smoother, self.sweeps);
        for l in 0..depth {
            let a = if l == 0 { a0 } else { &self.ops[l - 1] };
            let (done, rest) = self.bs.split_at_mut(l);
            let level = &mut self.levels[l];
            let (b, x): (&[f64], &mut [f64]) = if l == 0 {
                (b0, &mut *x0)
            } else {
                (&done[l - 1], &mut self.xs[l - 1])
            };
            smooth(a, level, b, x, smoother, sweeps, Pass::Pre);
            a.residual_plain(b, x, &mut level.res);
            level.r.apply(&level.res, &mut rest[0], false);
        }
        {
            let x = match self.xs.last_mut() {
                Some(x) => {
                    x.copy_from_slice(self.bs.last().map_or(&[][..], |b| &b[..]));
                    &mut x[..]
                }
                None => {
                    x0.copy_from_slice(b0);
                    &mut *x0
                }
            };
            match &mut self.coarse {
                Coarse::Dense { n, l } => dense_solve(*n, l, x),
                Coarse::Sparse(chol) => {
                    chol.apply_inverse(x);
                }
            }
        }
        for l in (0..depth).rev() {
            let a = if l == 0 { a0 } else { &self.ops[l - 1] };
            let (fine, coarse) = self.xs.split_at_mut(l);
            let level = &mut self.levels[l];
            let (b, x): (&[f64], &mut [f64]) = if l == 0 {
                (b0, &mut *x0)
            } else {
                (&self.bs[l - 1], &mut fine[l - 1])
            };
            level.p.apply(&coarse[0], x, true);
            smooth(a, level, b, x, smoother, sweeps, Pass::Post);
        }
    }
}

impl Preconditioner for Hierarchy {
    fn apply(&mut self, a: &SymCsr, r: &[f64], z: &mut [f64]) -> f64 {
        self.vcycle(a, r, z);
        dot(r, z)
    }

    fn cost(&self) -> f64 {
        self.cost
    }
}

/// Which side of the coarse-grid correction a smoothing pass is on. Before it, `x` starts
/// at zero (the first sweep uses that) and Gauss-Seidel runs forward; after it, from the
/// corrected `x`, Gauss-Seidel runs backward, so that the V-cycle is symmetric (a valid CG
/// preconditioner). Jacobi sweeps are the same on both sides.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pass {
    Pre,
    Post,
}

/// `sweeps` sweeps of `smoother` on `a x = b` for the `pass` (at least one before the
/// correction).
fn smooth(
    a: &SymCsr,
    level: &mut Level,
    b: &[f64],
    x: &mut [f64],
    smoother: Smoother,
    sweeps: usize,
    pass: Pass,
) {
    let more = match pass {
        Pass::Pre => {
            match smoother {
                Smoother::GaussSeidel => gs_forward_from_zero(a, &level.inv_diag, b, x),
                Smoother::Jacobi => {
                    let w = level.jacobi_omega;
                    for ((xi, &bi), &d) in x.iter_mut().zip(b).zip(&level.inv_diag) {
                        *xi = w * bi * d;
                    }
                }
            }
            1..sweeps
        }
        Pass::Post => 0..sweeps,
    };
    for _ in more {
        match (smoother, pass) {
            (Smoother::GaussSeidel, Pass::Pre) => gs_forward(a, &level.inv_diag, b, x),
            (Smoother::GaussSeidel, Pass::Post) => gs_backward(a, &level.inv_diag, b, x),
            (Smoother::Jacobi, _) => {
                jacobi(a, &level.inv_diag, level.jacobi_omega, b, x, &mut level.res)
            }
        }
    }
}

/// Forward Gauss-Seidel from `x = 0` (reads only the lower triangle).
fn gs_forward_from_zero(a: &SymCsr, inv_diag: &[f64], b: &[f64], x: &mut [f64]) {
    let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
    for i in 0..x.len() {
        let mut s = b[i];
        for p in rp[i]..dp[i] {
            s -= v[p] * x[ci[p]];
        }
        x[i] = s * inv_diag[i];
    }
}

fn gs_forward(a: &SymCsr, inv_diag: &[f64], b: &[f64], x: &mut [f64]) {
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    for i in 0..x.len() {
        let mut s = b[i];
        for p in rp[i]..rp[i + 1] {
            s -= v[p] * x[ci[p]];
        }
        x[i] += s * inv_diag[i];
    }
}

fn gs_backward(a: &SymCsr, inv_diag: &[f64], b: &[f64], x: &mut [f64]) {
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    for i in (0..x.len()).rev() {
        let mut s = b[i];
        for p in rp[i]..rp[i + 1] {
            s -= v[p] * x[ci[p]];
        }
        x[i] += s * inv_diag[i];
    }
}

/// `x += ω D^{-1} (b - A x)`, `tmp` as scratch.
fn jacobi(a: &SymCsr, inv_diag: &[f64], omega: f64, b: &[f64], x: &mut [f64], tmp: &mut [f64]) {
    a.residual_plain(b, x, tmp);
    for ((xi, &ri), &d) in x.iter_mut().zip(tmp.iter()).zip(inv_diag) {
        *xi += omega * ri * d;
    }
}

/// Dense `L L^T` of `a` (row-major lower triangle).
fn dense_cholesky(a: &SymCsr) -> Result<Vec<f64>, SolveError> {
    let n = a.n();
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for p in a.row_ptr()[i]..a.row_ptr()[i + 1] {
            let j = a.col_idx()[p];
            if j <= i {
                l[i * n + j] = a.values()[p];
            }
        }
    }
    for j in 0..n {
        let mut d = l[j * n + j];
        for k in 0..j {
            d -= l[j * n + k] * l[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(SolveError::NotPositiveDefinite {
                solver: NAME.to_owned(),
                detail: format!("coarsest level: pivot {d:e} at row {j}"),
            });
        }
        let djj = d.sqrt();
        l[j * n + j] = djj;
        for i in j + 1..n {
            let mut s = l[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = s / djj;
        }
    }
    Ok(l)
}

/// Overwrites `x` with `(L L^T)^{-1} x`.
fn dense_solve(n: usize, l: &[f64], x: &mut [f64]) {
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let xi = x[i] / l[i * n + i];
        x[i] = xi;
        for k in 0..i {
            x[k] -= l[i * n + k] * xi;
        }
    }
}
