//! Symmetric sparse matrices in compressed sparse row form.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use rayon::prelude::*;

/// Row count from which [`SymCsr::matvec`] and [`SymCsr::scaled_residual`]
/// split their rows over the rayon thread pool.
const PARALLEL_ROWS: usize = 32_768;

/// Rows per rayon task in the parallel kernels.
const ROW_CHUNK: usize = 4_096;

/// A residual's product is summed over the nonzero entries of `x` alone when at
/// most one entry in this many is nonzero ([`SymCsr::residual_into`]).
const SPARSE_GUESS: usize = 16;

/// Symmetric sparse matrix stored as full CSR (both triangles), column indices
/// strictly increasing per row, diagonal present in every row.
///
/// Because the matrix is symmetric, the same arrays also describe it in
/// compressed sparse *column* form, which is how it is handed to faer.
///
/// A `SymCsr` can only be built through [`SymCsr::try_new`], which checks every
/// invariant; the solvers rely on them.
///
/// The sparsity pattern is shared (reference-counted) between matrices made
/// from one another with [`SymCsr::with_values`]: systems that differ only in
/// their numbers cost no copy of the pattern and no second validation of it.
///
/// Each set of values carries an identity: a set-up prepared for one set
/// of values can tell from it that the matrix still holds them, or which rows
/// [`SymCsr::refix`] has written since.
#[derive(Clone, Debug)]
pub struct SymCsr {
    pattern: Arc<Pattern>,
    values: Vec<f64>,
    revision: Revision,
}

/// Equal pattern and values; the revision is only where the values came from.
impl PartialEq for SymCsr {
    fn eq(&self, other: &Self) -> bool {
        self.pattern == other.pattern && self.values == other.values
    }
}

/// The identity of a [`SymCsr`]'s values: unique to the values it was given with (a clone
/// has the same values, so the same identity), and, after an in-place change, the
/// identity of the values before it with the rows the change wrote.
#[derive(Clone, Debug)]
struct Revision {
    id: u64,
    since: Option<(u64, Arc<[usize]>)>,
}

impl Revision {
    fn fresh() -> Self {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        Self {
            id: NEXT.fetch_add(1, Ordering::Relaxed),
            since: None,
        }
    }
}

/// The validated sparsity pattern of a [`SymCsr`].
#[derive(Debug, PartialEq)]
struct Pattern {
    n: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    /// Position of the diagonal entry of each row in `col_idx` / `values`.
    diag_pos: Vec<usize>,
    fingerprint: u64,
}

impl Pattern {
    /// The rows of the unknowns `near` marks and of their neighbours, in increasing order
    /// (the pattern is symmetric, so these are the rows with an entry in a marked column).
    fn rows_near(&self, near: impl Fn(usize) -> bool) -> Vec<usize> {
        let mut rows: Vec<usize> = Vec::new();
        for row in (0..self.n).filter(|&row| near(row)) {
            rows.extend_from_slice(&self.col_idx[self.row_ptr[row]..self.row_ptr[row + 1]]);
        }
        rows.sort_unstable();
        rows.dedup();
        rows
    }

    /// Fixes row `row` of `values` (the base matrix's row) and `rhs` (zero there) for the
    /// unknowns `fixed` held at `value`: a fixed row becomes the identity's with `value`
    /// on the right, another moves its couplings to fixed unknowns to the right-hand side
    /// (in row order) and keeps them as explicit zeros.
    fn fix_row(&self, values: &mut [f64], rhs: &mut [f64], row: usize, fixed: &[bool], value: f64) {
        let entries = self.row_ptr[row]..self.row_ptr[row + 1];
        if fixed[row] {
            for q in entries {
                values[q] = if q == self.diag_pos[row] { 1.0 } else { 0.0 };
            }
            rhs[row] = value;
            return;
        }
        for q in entries {
            if fixed[self.col_idx[q]] {
                rhs[row] += -values[q] * value;
                values[q] = 0.0;
            }
        }
    }
}

/// Why [`SymCsr::try_new`] rejected its input.
#[derive(Clone, Debug, PartialEq)]
pub enum MatrixError {
    /// `row_ptr` does not have `n + 1` entries.
    RowPtrLength {
        /// `n + 1`.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// `row_ptr` does not start at 0, decreases, or does not end at the
    /// number of stored entries.
    RowPtrInvalid {
        /// The first row whose pointer is wrong (`n` for the final entry).
        row: usize,
        /// What is wrong with it.
        detail: String,
    },
    /// `col_idx` and `values` have different lengths.
    ValuesLength {
        /// `col_idx.len()`.
        expected: usize,
        /// `values.len()`.
        got: usize,
    },
    /// A column index is `>= n`.
    ColumnOutOfRange {
        /// The row holding the entry.
        row: usize,
        /// The offending column index.
        col: usize,
        /// The matrix dimension.
        n: usize,
    },
    /// Column indices of a row are not strictly increasing (unsorted or
    /// duplicated).
    ColumnsNotSorted {
        /// The row holding the entries.
        row: usize,
        /// The column index that is not greater than its predecessor.
        col: usize,
    },
    /// A row has no diagonal entry.
    MissingDiagonal {
        /// The row.
        row: usize,
    },
    /// A diagonal entry is zero or negative.
    NonPositiveDiagonal {
        /// The row.
        row: usize,
        /// The diagonal value.
        value: f64,
    },
    /// A stored value is NaN or infinite.
    NonFinite {
        /// The row holding the entry.
        row: usize,
        /// The column of the entry.
        col: usize,
    },
    /// Entry `(row, col)` is stored but `(col, row)` is not.
    AsymmetricPattern {
        /// The row holding the entry.
        row: usize,
        /// The column of the entry.
        col: usize,
    },
    /// `a[row][col] != a[col][row]` (compared exactly).
    AsymmetricValues {
        /// The row holding the entry.
        row: usize,
        /// The column of the entry.
        col: usize,
        /// `a[row][col]`.
        value: f64,
        /// `a[col][row]`.
        mirror: f64,
    },
}

impl fmt::Display for MatrixError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::RowPtrLength { expected, got } => {
                write!(f, "row_ptr has {got} entries, expected n + 1 = {expected}")
            }
            Self::RowPtrInvalid { row, detail } => {
                write!(f, "row_ptr is invalid at row {row}: {detail}")
            }
            Self::ValuesLength { expected, got } => {
                write!(f, "values has {got} entries but col_idx has {expected}")
            }
            Self::ColumnOutOfRange { row, col, n } => write!(
                f,
                "row {row}: column index {col} is out of range for a {n}x{n} matrix"
            ),
            Self::ColumnsNotSorted { row, col } => write!(
                f,
                "row {row}: column indices are not strictly increasing (at column {col})"
            ),
            Self::MissingDiagonal { row } => write!(f, "row {row}: no diagonal entry"),
            Self::NonPositiveDiagonal { row, value } => {
                write!(f, "row {row}: diagonal entry {value} is not positive")
            }
            Self::NonFinite { row, col } => {
                write!(f, "row {row}, column {col}: value is not finite")
            }
            Self::AsymmetricPattern { row, col } => write!(
                f,
                "pattern is not symmetric: ({row}, {col}) is stored but ({col}, {row}) is not"
            ),
            Self::AsymmetricValues {
                row,
                col,
                value,
                mirror,
            } => write!(
                f,
                "values are not symmetric: a[{row}][{col}] = {value} but a[{col}][{row}] = {mirror}"
            ),
        }
    }
}

impl std::error::Error for MatrixError {}

impl SymCsr {
    /// Validates and wraps full-CSR arrays of a symmetric matrix.
    ///
    /// Checks that `row_ptr` has length `n + 1`, starts at 0, is monotone and
    /// ends at `col_idx.len() == values.len()`; that each row's columns are in
    /// range and strictly increasing; that every value is finite; that every
    /// row has a diagonal entry and it is `> 0`; and that both the pattern and
    /// the values are (exactly) symmetric. The error names the offending row
    /// (and column).
    pub fn try_new(
        n: usize,
        row_ptr: Vec<usize>,
        col_idx: Vec<usize>,
        values: Vec<f64>,
    ) -> Result<Self, MatrixError> {
        check_row_ptr(n, &row_ptr, col_idx.len())?;
        if values.len() != col_idx.len() {
            return Err(MatrixError::ValuesLength {
                expected: col_idx.len(),
                got: values.len(),
            });
        }
        let diag_pos = check_rows(n, &row_ptr, &col_idx, &values)?;
        check_symmetry(n, &row_ptr, &col_idx, &values, &diag_pos)?;
        let fingerprint = fingerprint(n, &row_ptr, &col_idx);
        Ok(Self {
            pattern: Arc::new(Pattern {
                n,
                row_ptr,
                col_idx,
                diag_pos,
                fingerprint,
            }),
            values,
            revision: Revision::fresh(),
        })
    }

    /// The matrix with this one's sparsity pattern (shared, not copied) and
    /// new `values`, one per stored entry in the same order. Checks what
    /// [`Self::try_new`] checks of the values: the length, that every value is
    /// finite, every diagonal entry `> 0`, and exact symmetry.
    pub fn with_values(&self, values: Vec<f64>) -> Result<Self, MatrixError> {
        let p = &*self.pattern;
        if values.len() != p.col_idx.len() {
            return Err(MatrixError::ValuesLength {
                expected: p.col_idx.len(),
                got: values.len(),
            });
        }
        for row in 0..p.n {
            let entries = p.row_ptr[row]..p.row_ptr[row + 1];
            if let Some(k) = values[entries.clone()].iter().position(|v| !v.is_finite()) {
                return Err(MatrixError::NonFinite {
                    row,
                    col: p.col_idx[entries.start + k],
                });
            }
            let d = values[p.diag_pos[row]];
            if d <= 0.0 {
                return Err(MatrixError::NonPositiveDiagonal { row, value: d });
            }
        }
        check_symmetry(p.n, &p.row_ptr, &p.col_idx, &values, &p.diag_pos)?;
        Ok(Self {
            pattern: Arc::clone(&self.pattern),
            values,
            revision: Revision::fresh(),
        })
    }

    /// Whether `self` and `other` share one pattern object (made from one
    /// another with [`Self::with_values`]).
    pub fn shares_pattern_with(&self, other: &SymCsr) -> bool {
        Arc::ptr_eq(&self.pattern, &other.pattern)
    }

    /// The dimension `n` of the `n x n` matrix.
    pub fn n(&self) -> usize {
        self.pattern.n
    }

    /// The number of stored entries (both triangles and the diagonal).
    pub fn nnz(&self) -> usize {
        self.pattern.col_idx.len()
    }

    /// Row pointers: the entries of row `i` are at `row_ptr[i]..row_ptr[i + 1]`.
    pub fn row_ptr(&self) -> &[usize] {
        &self.pattern.row_ptr
    }

    /// Column index of each stored entry.
    pub fn col_idx(&self) -> &[usize] {
        &self.pattern.col_idx
    }

    /// Value of each stored entry.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Position of each row's diagonal entry in [`Self::col_idx`] /
    /// [`Self::values`]: entries before it in the row are the strictly lower
    /// triangle, entries after it the strictly upper triangle.
    pub fn diag_positions(&self) -> &[usize] {
        &self.pattern.diag_pos
    }

    /// The diagonal entries `a_ii` (all `> 0`).
    pub fn diag(&self) -> Vec<f64> {
        self.pattern
            .diag_pos
            .iter()
            .map(|&p| self.values[p])
            .collect()
    }

    /// The diagonal entry `a_ii` alone (no copy of the whole diagonal).
    pub fn diag_entry(&self, i: usize) -> f64 {
        self.values[self.pattern.diag_pos[i]]
    }

    /// Computes `y = A x`.
    ///
    /// Rows are split over the rayon pool for large matrices; each row is
    /// summed in storage order either way, so the result is deterministic.
    ///
    /// # Panics
    /// Panics if `x.len()` or `y.len()` differs from [`Self::n`]. The solvers
    /// check lengths before calling it.
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        assert_eq!(
            x.len(),
            self.pattern.n,
            "SymCsr::matvec: x has the wrong length"
        );
        assert_eq!(
            y.len(),
            self.pattern.n,
            "SymCsr::matvec: y has the wrong length"
        );
        if self.pattern.n >= PARALLEL_ROWS {
            y.par_chunks_mut(ROW_CHUNK)
                .enumerate()
                .for_each(|(chunk, y)| self.matvec_rows(chunk * ROW_CHUNK, x, y));
        } else {
            self.matvec_rows(0, x, y);
        }
    }

    /// `y = A x` as a sum over the columns of `x`'s nonzero entries (in
    /// increasing order): the cost of those columns, not of the matrix.
    fn matvec_sparse(&self, x: &[f64], y: &mut [f64]) {
        let p = &*self.pattern;
        y.fill(0.0);
        for (j, &xj) in x.iter().enumerate().filter(|(_, &v)| v != 0.0) {
            // Column j is row j: a_ij = a_ji exactly.
            let range = p.row_ptr[j]..p.row_ptr[j + 1];
            for (&i, &a) in p.col_idx[range.clone()].iter().zip(&self.values[range]) {
                y[i] += a * xj;
            }
        }
    }

    /// `y[k] = (A x)[first + k]` for the rows covered by `y`.
    fn matvec_rows(&self, first: usize, x: &[f64], y: &mut [f64]) {
        for (k, yi) in y.iter_mut().enumerate() {
            *yi = self.row_dot(first + k, x);
        }
    }

    /// `(A x)_i`.
    #[inline]
    pub(crate) fn row_dot(&self, i: usize, x: &[f64]) -> f64 {
        let range = self.pattern.row_ptr[i]..self.pattern.row_ptr[i + 1];
        self.pattern.col_idx[range.clone()]
            .iter()
            .zip(&self.values[range])
            .map(|(&j, &a)| a * x[j])
            .sum()
    }

    /// `max_j |b_j - (A x)_j| / a_jj`, the "scaled residual".
    ///
    /// For the planner's systems this equals the violation of the paper's
    /// equation 6 at cell `j`. Returns NaN if any row's residual is NaN, and 0
    /// for an empty matrix.
    ///
    /// # Panics
    /// Panics if `b.len()` or `x.len()` differs from [`Self::n`].
    pub fn scaled_residual(&self, b: &[f64], x: &[f64]) -> f64 {
        assert_eq!(
            b.len(),
            self.pattern.n,
            "SymCsr::scaled_residual: b has the wrong length"
        );
        assert_eq!(
            x.len(),
            self.pattern.n,
            "SymCsr::scaled_residual: x has the wrong length"
        );
        let row =
            |i: usize| (b[i] - self.row_dot(i, x)).abs() / self.values[self.pattern.diag_pos[i]];
        if self.pattern.n >= PARALLEL_ROWS {
            (0..self.pattern.n)
                .into_par_iter()
                .map(row)
                .reduce(|| 0.0, nan_max)
        } else {
            (0..self.pattern.n).map(row).fold(0.0, nan_max)
        }
    }

    /// Writes `r = b - A x` and returns the scaled residual
    /// `max_j |r_j| / a_jj` (NaN-propagating). Lengths must be `n`.
    ///
    /// When `x` is mostly zero (at most one entry in [`SPARSE_GUESS`] nonzero: a
    /// solve from zero with some unknowns fixed, say), `A x` is summed from the
    /// rows of the nonzero entries alone, which by symmetry are their columns:
    /// each row's terms still come in increasing column order, and the terms
    /// left out are zeros, so the result is the full product's to the bit (up
    /// to the sign of a zero).
    pub(crate) fn residual_into(&self, b: &[f64], x: &[f64], r: &mut [f64]) -> f64 {
        let nonzero = x.iter().filter(|&&v| v != 0.0).count();
        if nonzero * SPARSE_GUESS <= self.pattern.n {
            self.matvec_sparse(x, r);
        } else {
            self.matvec(x, r);
        }
        // A plain comparison and a flag for NaN keep the chain through `largest` short.
        let (mut largest, mut nan) = (0.0, false);
        for ((ri, &bi), &p) in r.iter_mut().zip(b).zip(&self.pattern.diag_pos) {
            *ri = bi - *ri;
            let term = ri.abs() / self.values[p];
            if term > largest {
                largest = term;
            }
            nan |= term.is_nan();
        }
        if nan {
            f64::NAN
        } else {
            largest
        }
    }

    /// Writes `r = b - A x` (lengths must be `n`).
    pub(crate) fn residual_plain(&self, b: &[f64], x: &[f64], r: &mut [f64]) {
        self.matvec(x, r);
        for (ri, &bi) in r.iter_mut().zip(b) {
            *ri = bi - *ri;
        }
    }

    /// The same equations with the unknowns `fixed` held at `value`, on the same pattern:
    /// a fixed row becomes the identity's (its other entries explicit zeros), every
    /// coupling to a fixed unknown an explicit zero, and what it contributed moves to the
    /// right-hand side. Returns the matrix (sharing `self`'s pattern) and that right-hand
    /// side: `value` in a fixed row, `Σ_{j fixed} -a_ij value` (summed in row order) in
    /// the others. Symmetric with a positive finite diagonal and finite entries as `self`
    /// is, so, unlike [`Self::with_values`], nothing is checked again.
    ///
    /// # Panics
    /// Panics if `fixed.len()` differs from [`Self::n`].
    pub fn with_fixed(&self, fixed: &[bool], value: f64) -> (SymCsr, Vec<f64>) {
        let p = &*self.pattern;
        assert_eq!(
            fixed.len(),
            p.n,
            "SymCsr::with_fixed: fixed has the wrong length"
        );
        let mut values = self.values.clone();
        let mut rhs = vec![0.0; p.n];
        for row in p.rows_near(|row| fixed[row]) {
            p.fix_row(&mut values, &mut rhs, row, fixed, value);
        }
        let matrix = SymCsr {
            pattern: Arc::clone(&self.pattern),
            values,
            revision: Revision::fresh(),
        };
        (matrix, rhs)
    }

    /// Turns `self`, which with `rhs` is `base.with_fixed(was, value)`, into
    /// `base.with_fixed(fixed, value)` in place: only the rows of the unknowns fixed in
    /// either and their neighbours' rows are written again, from `base`, so the cost is
    /// what is fixed, not the whole matrix. The result is `with_fixed`'s to the bit, as
    /// long as `self` and `rhs` were what the caller says. The rows written are kept
    /// with the matrix, so that a solver set up for the values before redoes only them.
    ///
    /// # Panics
    /// Panics if `self` does not share `base`'s pattern or a length differs from
    /// [`Self::n`].
    pub fn refix(
        &mut self,
        rhs: &mut [f64],
        base: &SymCsr,
        was: &[bool],
        fixed: &[bool],
        value: f64,
    ) {
        assert!(
            self.shares_pattern_with(base),
            "SymCsr::refix: the matrix does not share the base's pattern"
        );
        let p = &*base.pattern;
        assert!(
            rhs.len() == p.n && was.len() == p.n && fixed.len() == p.n,
            "SymCsr::refix: a length differs from n"
        );
        let rows = p.rows_near(|row| was[row] || fixed[row]);
        for &row in &rows {
            let entries = p.row_ptr[row]..p.row_ptr[row + 1];
            self.values[entries.clone()].copy_from_slice(&base.values[entries]);
            rhs[row] = 0.0;
            p.fix_row(&mut self.values, rhs, row, fixed, value);
        }
        let before = self.revision.id;
        self.revision = Revision {
            since: Some((before, rows.into())),
            ..Revision::fresh()
        };
    }

    /// The identity of the values (see [`SymCsr`]).
    pub(crate) fn values_id(&self) -> u64 {
        self.revision.id
    }

    /// The rows, in increasing order, outside which the values are those of identity
    /// `id`, when the matrix was made from values `id` by one [`Self::refix`].
    pub(crate) fn rows_written_since(&self, id: u64) -> Option<&[usize]> {
        match &self.revision.since {
            Some((before, rows)) if *before == id => Some(rows),
            _ => None,
        }
    }

    /// The principal submatrix on `rows` (strictly increasing row indices), and the
    /// coupling of those rows to the others applied to `x`: returns `(A_RR, c)` with
    /// `c_k = Σ_{j ∉ R} a_{r_k j} x_j`, so that `A_RR x_R = b_R - c` is what `A x = b`
    /// says about the rows `R` with every other unknown held at its value in `x`. A
    /// principal submatrix of a symmetric matrix with positive diagonal is one too; of a
    /// positive definite one, positive definite.
    ///
    /// # Panics
    /// Panics if `rows` is not strictly increasing, or holds an index `>= n`, or if
    /// `x.len()` differs from [`Self::n`].
    pub fn principal(&self, rows: &[usize], x: &[f64]) -> (SymCsr, Vec<f64>) {
        let p = &*self.pattern;
        assert_eq!(x.len(), p.n, "SymCsr::principal: x has the wrong length");
        assert!(
            rows.windows(2).all(|w| w[0] < w[1]) && rows.last().is_none_or(|&r| r < p.n),
            "SymCsr::principal: rows must be strictly increasing and below n"
        );
        let mut index = vec![usize::MAX; p.n];
        for (k, &r) in rows.iter().enumerate() {
            index[r] = k;
        }
        let mut row_ptr = Vec::with_capacity(rows.len() + 1);
        let mut col_idx = Vec::new();
        let mut values = Vec::new();
        let mut diag_pos = Vec::with_capacity(rows.len());
        let mut coupling = vec![0.0; rows.len()];
        row_ptr.push(0);
        for (k, &r) in rows.iter().enumerate() {
            for e in p.row_ptr[r]..p.row_ptr[r + 1] {
                let j = p.col_idx[e];
                match index[j] {
                    usize::MAX => coupling[k] += self.values[e] * x[j],
                    kj => {
                        if kj == k {
                            diag_pos.push(col_idx.len());
                        }
                        col_idx.push(kj);
                        values.push(self.values[e]);
                    }
                }
            }
            row_ptr.push(col_idx.len());
        }
        let fingerprint = fingerprint(rows.len(), &row_ptr, &col_idx);
        let sub = SymCsr {
            pattern: Arc::new(Pattern {
                n: rows.len(),
                row_ptr,
                col_idx,
                diag_pos,
                fingerprint,
            }),
            values,
            revision: Revision::fresh(),
        };
        (sub, coupling)
    }

    /// A cheap 64-bit fingerprint of the sparsity pattern (`n`, `row_ptr`,
    /// `col_idx`), used to decide whether a symbolic analysis can be reused.
    ///
    /// Computed once by [`Self::try_new`]; equal patterns always give equal
    /// fingerprints.
    pub fn pattern_fingerprint(&self) -> u64 {
        self.pattern.fingerprint
    }
}

/// Maximum that propagates NaN (so a NaN residual is never mistaken for 0).
pub(crate) fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

fn check_row_ptr(n: usize, row_ptr: &[usize], nnz: usize) -> Result<(), MatrixError> {
    if row_ptr.len() != n + 1 {
        return Err(MatrixError::RowPtrLength {
            expected: n + 1,
            got: row_ptr.len(),
        });
    }
    if row_ptr[0] != 0 {
        return Err(MatrixError::RowPtrInvalid {
            row: 0,
            detail: format!("row_ptr[0] = {}, expected 0", row_ptr[0]),
        });
    }
    if let Some(i) = (0..n).find(|&i| row_ptr[i + 1] < row_ptr[i]) {
        return Err(MatrixError::RowPtrInvalid {
            row: i,
            detail: format!(
                "row_ptr decreases from {} to {}",
                row_ptr[i],
                row_ptr[i + 1]
            ),
        });
    }
    if row_ptr[n] != nnz {
        return Err(MatrixError::RowPtrInvalid {
            row: n,
            detail: format!("row_ptr[n] = {}, but col_idx has {nnz} entries", row_ptr[n]),
        });
    }
    Ok(())
}

/// Checks column order and range, finiteness and the diagonal of every row;
/// returns the diagonal positions.
fn check_rows(
    n: usize,
    row_ptr: &[usize],
    col_idx: &[usize],
    values: &[f64],
) -> Result<Vec<usize>, MatrixError> {
    // The rows in parallel; on any failure the sequential pass names the first bad row.
    if n >= PARALLEL_ROWS {
        let diag_pos: Option<Vec<usize>> = (0..n)
            .into_par_iter()
            .map(|row| check_row(n, row, row_ptr, col_idx, values).ok())
            .collect();
        if let Some(diag_pos) = diag_pos {
            return Ok(diag_pos);
        }
    }
    (0..n)
        .map(|row| check_row(n, row, row_ptr, col_idx, values))
        .collect()
}

/// [`check_rows`] for one row: the position of its diagonal entry.
fn check_row(
    n: usize,
    row: usize,
    row_ptr: &[usize],
    col_idx: &[usize],
    values: &[f64],
) -> Result<usize, MatrixError> {
    let mut diag = None;
    let mut prev = None;
    for p in row_ptr[row]..row_ptr[row + 1] {
        let col = col_idx[p];
        if col >= n {
            return Err(MatrixError::ColumnOutOfRange { row, col, n });
        }
        if prev.is_some_and(|prev| col <= prev) {
            return Err(MatrixError::ColumnsNotSorted { row, col });
        }
        prev = Some(col);
        if !values[p].is_finite() {
            return Err(MatrixError::NonFinite { row, col });
        }
        if col == row {
            diag = Some(p);
        }
    }
    let p = diag.ok_or(MatrixError::MissingDiagonal { row })?;
    if values[p] <= 0.0 {
        return Err(MatrixError::NonPositiveDiagonal {
            row,
            value: values[p],
        });
    }
    Ok(p)
}

/// Checks that every stored `(i, j)` has a stored mirror `(j, i)` with the
/// identical value. Assumes [`check_rows`] passed (sorted, in-range columns,
/// `diag_pos` the diagonal positions).
///
/// One pass, O(nnz): rows are visited in order, and the strictly upper
/// entries `(i, j)` of row `i` meet the strictly lower entries of row `j` in
/// their (sorted) order, so a cursor per row pairs each with its mirror.
fn check_symmetry(
    n: usize,
    row_ptr: &[usize],
    col_idx: &[usize],
    values: &[f64],
    diag_pos: &[usize],
) -> Result<(), MatrixError> {
    // cursor[j]: the next strictly lower entry of row j still to be mirrored.
    let mut cursor: Vec<usize> = row_ptr[..n].to_vec();
    for row in 0..n {
        for p in diag_pos[row] + 1..row_ptr[row + 1] {
            let col = col_idx[p];
            let q = cursor[col];
            let lower_end = diag_pos[col];
            if q < lower_end && col_idx[q] < row {
                // Row col holds (col, col_idx[q]) whose mirror row col_idx[q] lacks.
                return Err(MatrixError::AsymmetricPattern {
                    row: col,
                    col: col_idx[q],
                });
            }
            if q == lower_end || col_idx[q] != row {
                return Err(MatrixError::AsymmetricPattern { row, col });
            }
            if values[p] != values[q] {
                return Err(MatrixError::AsymmetricValues {
                    row,
                    col,
                    value: values[p],
                    mirror: values[q],
                });
            }
            cursor[col] = q + 1;
        }
    }
    for row in 0..n {
        if cursor[row] < diag_pos[row] {
            return Err(MatrixError::AsymmetricPattern {
                row,
                col: col_idx[cursor[row]],
            });
        }
    }
    Ok(())
}

/// FNV-1a over the pattern's words, finished with a splitmix64 mix.
fn fingerprint(n: usize, row_ptr: &[usize], col_idx: &[usize]) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let words = std::iter::once(n)
        .chain(std::iter::once(col_idx.len()))
        .chain(row_ptr.iter().copied())
        .chain(col_idx.iter().copied());
    let mut h = OFFSET;
    for w in words {
        h = (h ^ w as u64).wrapping_mul(PRIME);
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// A `side` x `side` grid with irregular weights and `leak` added to each diagonal: an
/// M-matrix whose rows round differently with the order of their terms, for tests.
#[cfg(test)]
pub(crate) fn irregular_grid(side: usize, leak: f64) -> SymCsr {
    let n = side * side;
    let weight = |a: usize, b: usize| 0.1 + ((a.min(b) * 7 + a.max(b) * 13) % 17) as f64 / 7.0;
    let (mut row_ptr, mut col_idx, mut values) = (vec![0], Vec::new(), Vec::new());
    for i in 0..n {
        let (r, c) = (i / side, i % side);
        let mut row = vec![i];
        row.extend((r > 0).then(|| i - side));
        row.extend((c > 0).then(|| i - 1));
        row.extend((c + 1 < side).then_some(i + 1));
        row.extend((r + 1 < side).then_some(i + side));
        row.sort_unstable();
        let sum: f64 = row.iter().filter(|&&j| j != i).map(|&j| weight(i, j)).sum();
        for j in row {
            col_idx.push(j);
            values.push(if j == i { sum + leak } else { -weight(i, j) });
        }
        row_ptr.push(col_idx.len());
    }
    SymCsr::try_new(n, row_ptr, col_idx, values).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 3x3 path Laplacian plus identity, in full CSR.
    fn path3() -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        (
            vec![0, 2, 5, 7],
            vec![0, 1, 0, 1, 2, 1, 2],
            vec![2.0, -1.0, -1.0, 3.0, -1.0, -1.0, 2.0],
        )
    }

    #[test]
    fn the_scaled_residual_is_the_largest_row_and_nan_for_any_nan_row() {
        let a = irregular_grid(20, 0.5);
        let n = a.n();
        let x: Vec<f64> = (0..n)
            .map(|k| ((k * 31 % 101) as f64 - 50.0) / 7.0)
            .collect();
        let b: Vec<f64> = (0..n)
            .map(|k| ((k * 17 % 89) as f64 - 44.0) / 3.0)
            .collect();
        let mut r = vec![0.0; n];
        let largest = a.residual_into(&b, &x, &mut r);
        let mut ax = vec![0.0; n];
        a.matvec(&x, &mut ax);
        let want = (0..n)
            .map(|i| (b[i] - ax[i]).abs() / a.diag_entry(i))
            .fold(0.0, nan_max);
        assert_eq!(largest.to_bits(), want.to_bits());
        for row in [0, n / 2, n - 1] {
            let mut b = b.clone();
            b[row] = f64::NAN;
            assert!(a.residual_into(&b, &x, &mut r).is_nan(), "NaN in row {row}");
        }
    }

    #[test]
    fn fixed_unknowns_become_identity_rows_and_move_to_the_right_hand_side() {
        let (rp, ci, v) = path3();
        let a = SymCsr::try_new(3, rp, ci, v).unwrap();
        let (fixed, rhs) = a.with_fixed(&[false, true, false], -1.0);
        assert!(fixed.shares_pattern_with(&a));
        // The same values through the checked constructor: symmetric, positive diagonal.
        let checked = a.with_values(fixed.values().to_vec()).unwrap();
        assert_eq!(checked, fixed);
        assert_eq!(fixed.values(), &[2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0]);
        assert_eq!(rhs, vec![-1.0, -1.0, -1.0]);
        // Solving it gives the fixed value and, elsewhere, A x = 0 with x_1 = -1.
        let x = [-0.5, -1.0, -0.5];
        let mut ax = vec![0.0; 3];
        fixed.matvec(&x, &mut ax);
        assert_eq!(ax, rhs);
        let mut full = vec![0.0; 3];
        a.matvec(&x, &mut full);
        assert_eq!([full[0], full[2]], [0.0, 0.0]);
    }

    #[test]
    fn a_residual_from_a_mostly_zero_guess_equals_the_full_products_to_the_bit() {
        // Irregular weights, so that the order of each row's terms shows in its rounding.
        let side = 30;
        let n = side * side;
        let a = irregular_grid(side, 1.0);
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        // A 6 x 6 block of nonzeros: 36 of 900, within the sparse path's share.
        let mut x = vec![0.0; n];
        for r in 10..16 {
            for c in 10..16 {
                x[r * side + c] = ((r * side + c) as f64 * 1.3).cos() / 3.0;
            }
        }
        assert!(x.iter().filter(|&&v| v != 0.0).count() * SPARSE_GUESS <= n);
        let mut full = vec![0.0; n];
        a.residual_plain(&b, &x, &mut full);
        let mut sparse = vec![0.0; n];
        let largest = a.residual_into(&b, &x, &mut sparse);
        for (i, (s, f)) in sparse.iter().zip(&full).enumerate() {
            assert!(
                s.to_bits() == f.to_bits() || (*s == 0.0 && *f == 0.0),
                "row {i}: {s} != {f}"
            );
        }
        let expected = (0..n)
            .map(|i| full[i].abs() / a.values()[a.diag_positions()[i]])
            .fold(0.0, nan_max);
        assert_eq!(largest.to_bits(), expected.to_bits());
    }

    #[test]
    fn refixing_in_place_gives_what_fixing_the_base_gives_to_the_bit() {
        // A ring of 40 with chords, irregular weights: rows share fixed neighbours.
        let n = 40;
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        let mut link = |i: usize, j: usize, w: f64| {
            rows[i].push((j, -w));
            rows[j].push((i, -w));
        };
        for i in 0..n {
            link(i, (i + 1) % n, 0.3 + (i % 7) as f64 / 9.0);
            if i % 3 == 0 {
                link(i, (i + 7) % n, 0.1 + (i % 5) as f64 / 11.0);
            }
        }
        let (mut row_ptr, mut col_idx, mut values) = (vec![0], Vec::new(), Vec::new());
        for (i, row) in rows.iter_mut().enumerate() {
            let sum: f64 = row.iter().map(|&(_, w)| -w).sum();
            row.push((i, sum + 0.5));
            row.sort_by_key(|&(j, _)| j);
            for &(j, w) in row.iter() {
                col_idx.push(j);
                values.push(w);
            }
            row_ptr.push(col_idx.len());
        }
        let base = SymCsr::try_new(n, row_ptr, col_idx, values).unwrap();
        let mask = |cells: &[usize]| {
            let mut m = vec![false; n];
            for &c in cells {
                m[c] = true;
            }
            m
        };
        // Channels that overlap, move, vanish and come back.
        let sets = [
            mask(&[3, 4, 5, 6]),
            mask(&[5, 6, 7, 8, 20]),
            mask(&[]),
            mask(&[0, 39, 21, 22, 23]),
            mask(&[3, 4, 5, 6]),
        ];
        let (mut matrix, mut rhs) = base.with_fixed(&sets[0], -1.0);
        for pair in sets.windows(2) {
            matrix.refix(&mut rhs, &base, &pair[0], &pair[1], -1.0);
            let (fresh, fresh_rhs) = base.with_fixed(&pair[1], -1.0);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(matrix.values()), bits(fresh.values()));
            assert_eq!(bits(&rhs), bits(&fresh_rhs));
            assert!(matrix.shares_pattern_with(&base));
        }
    }

    #[test]
    fn a_principal_submatrix_keeps_its_rows_entries_and_moves_the_rest_to_the_coupling() {
        let (rp, ci, v) = path3();
        let a = SymCsr::try_new(3, rp, ci, v).unwrap();
        let x = [5.0, 7.0, 11.0];
        let (sub, coupling) = a.principal(&[0, 2], &x);
        // Rows 0 and 2 are not linked: two diagonal entries, each row coupled to x_1.
        let direct = SymCsr::try_new(2, vec![0, 1, 2], vec![0, 1], vec![2.0, 2.0]).unwrap();
        assert_eq!(sub, direct);
        assert_eq!(coupling, vec![-7.0, -7.0]);
        let (sub, coupling) = a.principal(&[1, 2], &x);
        let direct = SymCsr::try_new(
            2,
            vec![0, 2, 4],
            vec![0, 1, 0, 1],
            vec![3.0, -1.0, -1.0, 2.0],
        )
        .unwrap();
        assert_eq!(sub, direct);
        assert_eq!(coupling, vec![-5.0, 0.0]);
        // What A x = b says about the rows, with the others held: A_RR x_R = b_R - c.
        let mut ax = vec![0.0; 3];
        a.matvec(&x, &mut ax);
        let mut sx = vec![0.0; 2];
        sub.matvec(&[7.0, 11.0], &mut sx);
        assert_eq!([sx[0] + coupling[0], sx[1] + coupling[1]], [ax[1], ax[2]]);
    }

    #[test]
    fn new_values_share_the_pattern_and_are_checked() {
        let (rp, ci, v) = path3();
        let a = SymCsr::try_new(3, rp, ci, v.clone()).unwrap();
        let doubled: Vec<f64> = v.iter().map(|x| 2.0 * x).collect();
        let b = a.with_values(doubled.clone()).unwrap();
        assert!(b.shares_pattern_with(&a));
        assert_eq!(b.values(), &doubled[..]);
        assert_eq!(b.pattern_fingerprint(), a.pattern_fingerprint());
        assert_eq!(
            a.with_values(vec![1.0; 3]).unwrap_err(),
            MatrixError::ValuesLength {
                expected: 7,
                got: 3
            }
        );
        let mut nan = v.clone();
        nan[4] = f64::NAN; // a[1][2]
        assert_eq!(
            a.with_values(nan).unwrap_err(),
            MatrixError::NonFinite { row: 1, col: 2 }
        );
        let mut zero_diag = v.clone();
        zero_diag[6] = 0.0; // a[2][2]
        assert!(matches!(
            a.with_values(zero_diag).unwrap_err(),
            MatrixError::NonPositiveDiagonal { row: 2, .. }
        ));
        let mut asym = v;
        asym[1] = -0.5; // a[0][1] but not a[1][0]
        assert!(matches!(
            a.with_values(asym).unwrap_err(),
            MatrixError::AsymmetricValues { row: 0, col: 1, .. }
        ));
    }

    #[test]
    fn accepts_valid_matrix() {
        let (rp, ci, v) = path3();
        let a = SymCsr::try_new(3, rp, ci, v).unwrap();
        assert_eq!(a.n(), 3);
        assert_eq!(a.nnz(), 7);
        assert_eq!(a.diag(), vec![2.0, 3.0, 2.0]);
        assert_eq!(
            (0..3).map(|i| a.diag_entry(i)).collect::<Vec<_>>(),
            a.diag()
        );
        let mut y = vec![0.0; 3];
        a.matvec(&[1.0, 2.0, 3.0], &mut y);
        assert_eq!(y, vec![0.0, 2.0, 4.0]);
        // residual of b = y - (0, 3, 0): row 1 is off by 3 / a_11 = 1.
        assert_eq!(a.scaled_residual(&[0.0, 5.0, 4.0], &[1.0, 2.0, 3.0]), 1.0);
    }

    #[test]
    fn rejects_asymmetric_values_naming_the_row() {
        let (rp, ci, mut v) = path3();
        v[4] = -0.5; // a[1][2]
        let err = SymCsr::try_new(3, rp, ci, v).unwrap_err();
        assert!(
            matches!(err, MatrixError::AsymmetricValues { row: 1, col: 2, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("a[1][2]"), "{err}");
    }

    #[test]
    fn every_single_missing_mirror_is_found() {
        // A dense symmetric 5x5 pattern; dropping any one off-diagonal entry
        // must be reported as exactly that entry's asymmetry.
        let n = 5;
        for drop in (0..n * n).filter(|k| k / n != k % n) {
            let (mut rp, mut ci, mut v) = (vec![0], Vec::new(), Vec::new());
            for i in 0..n {
                for j in 0..n {
                    if i * n + j != drop {
                        ci.push(j);
                        v.push(if i == j { 10.0 } else { -1.0 });
                    }
                }
                rp.push(ci.len());
            }
            let err = SymCsr::try_new(n, rp, ci, v).unwrap_err();
            let (row, col) = (drop % n, drop / n);
            assert_eq!(
                err,
                MatrixError::AsymmetricPattern { row, col },
                "drop {drop}"
            );
        }
    }

    #[test]
    fn rejects_asymmetric_pattern() {
        // (2, 0) stored, (0, 2) not.
        let err = SymCsr::try_new(
            3,
            vec![0, 1, 2, 4],
            vec![0, 1, 0, 2],
            vec![1.0, 1.0, 0.5, 1.0],
        )
        .unwrap_err();
        assert_eq!(err, MatrixError::AsymmetricPattern { row: 2, col: 0 });
        // (0, 2) stored, (2, 0) not.
        let err = SymCsr::try_new(
            3,
            vec![0, 2, 3, 4],
            vec![0, 2, 1, 2],
            vec![1.0, 0.5, 1.0, 1.0],
        )
        .unwrap_err();
        assert_eq!(err, MatrixError::AsymmetricPattern { row: 0, col: 2 });
    }

    #[test]
    fn rejects_unsorted_columns_naming_the_row() {
        let (rp, mut ci, mut v) = path3();
        ci.swap(2, 3); // row 1 becomes [1, 0, 2]
        v.swap(2, 3);
        let err = SymCsr::try_new(3, rp, ci, v).unwrap_err();
        assert_eq!(err, MatrixError::ColumnsNotSorted { row: 1, col: 0 });
        assert!(err.to_string().contains("row 1"), "{err}");
    }

    #[test]
    fn rejects_duplicate_columns() {
        let err = SymCsr::try_new(1, vec![0, 2], vec![0, 0], vec![1.0, 1.0]).unwrap_err();
        assert_eq!(err, MatrixError::ColumnsNotSorted { row: 0, col: 0 });
    }

    #[test]
    fn rejects_missing_diagonal_naming_the_row() {
        // Row 1 stores only (1, 0); row 0 stores (0, 0), (0, 1).
        let err =
            SymCsr::try_new(2, vec![0, 2, 3], vec![0, 1, 0], vec![2.0, -1.0, -1.0]).unwrap_err();
        assert_eq!(err, MatrixError::MissingDiagonal { row: 1 });
        assert!(err.to_string().contains("row 1"), "{err}");
    }

    #[test]
    fn rejects_bad_diagonal_and_non_finite_values() {
        let err = SymCsr::try_new(1, vec![0, 1], vec![0], vec![0.0]).unwrap_err();
        assert!(matches!(
            err,
            MatrixError::NonPositiveDiagonal { row: 0, .. }
        ));
        let err = SymCsr::try_new(1, vec![0, 1], vec![0], vec![f64::NAN]).unwrap_err();
        assert_eq!(err, MatrixError::NonFinite { row: 0, col: 0 });
    }

    #[test]
    fn rejects_malformed_arrays() {
        let (rp, ci, v) = path3();
        assert!(matches!(
            SymCsr::try_new(4, rp.clone(), ci.clone(), v.clone()),
            Err(MatrixError::RowPtrLength {
                expected: 5,
                got: 4
            })
        ));
        assert!(matches!(
            SymCsr::try_new(3, vec![0, 2, 1, 7], ci.clone(), v.clone()),
            Err(MatrixError::RowPtrInvalid { row: 1, .. })
        ));
        assert!(matches!(
            SymCsr::try_new(3, vec![0, 2, 5, 6], ci.clone(), v.clone()),
            Err(MatrixError::RowPtrInvalid { row: 3, .. })
        ));
        assert!(matches!(
            SymCsr::try_new(3, rp.clone(), ci.clone(), v[..6].to_vec()),
            Err(MatrixError::ValuesLength {
                expected: 7,
                got: 6
            })
        ));
        let mut bad = ci;
        bad[6] = 3;
        assert!(matches!(
            SymCsr::try_new(3, rp, bad, v),
            Err(MatrixError::ColumnOutOfRange {
                row: 2,
                col: 3,
                n: 3
            })
        ));
    }

    #[test]
    fn fingerprint_depends_on_pattern_only() {
        let (rp, ci, v) = path3();
        let a = SymCsr::try_new(3, rp.clone(), ci.clone(), v.clone()).unwrap();
        let scaled: Vec<f64> = v.iter().map(|x| 2.0 * x).collect();
        let b = SymCsr::try_new(3, rp, ci, scaled).unwrap();
        assert_eq!(a.pattern_fingerprint(), b.pattern_fingerprint());
        let diag = SymCsr::try_new(3, vec![0, 1, 2, 3], vec![0, 1, 2], vec![1.0; 3]).unwrap();
        assert_ne!(a.pattern_fingerprint(), diag.pattern_fingerprint());
    }
}
