//! Conjugate gradients preconditioned by a zero-fill incomplete Cholesky
//! factorization, IC(0).

use crate::pcg::{breakdown, dot, Form, Pcg, Preconditioner, Run, SetUp};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr, Watch};

const NAME: &str = "cg-ic0";

/// Preconditioned CG with `M = L L^T`, where `L` is the IC(0) factor of `A`:
/// lower triangular with exactly the pattern of `A`'s lower triangle (natural
/// row order, no fill), and `(L L^T)_ij = a_ij` on that pattern.
///
/// For the planner's matrices (diagonally dominant M-matrices) IC(0) exists
/// and every pivot is positive (Meijerink & van der Vorst). For other SPD
/// matrices it can break down: [`Solver::setup`] then fails with
/// [`SolveError::NotPositiveDefinite`] naming the row, and the caller should
/// pick another solver (no silent diagonal shift is applied).
///
/// [`Solver::setup`] refactors on every call (the pattern is `A`'s own, so
/// there is no separate symbolic phase). Applying `M^{-1}` is a forward and a
/// backward triangular solve: `matvecs` counts it as `2 nnz(L) / nnz(A)`
/// (about `1 + n / nnz(A)`).
#[derive(Clone, Debug)]
pub struct CgIc0 {
    params: SolveParams,
    set_up: SetUp,
    pre: Ic0,
    pcg: Pcg,
}

/// `L` in CSR, row `i` holding columns `<= i`, the diagonal last.
#[derive(Clone, Debug, Default)]
struct Ic0 {
    row_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    values: Vec<f64>,
    inv_diag: Vec<f64>,
    cost: f64,
}

impl CgIc0 {
    /// IC(0)-PCG using `params.tolerance` and `params.max_iterations`.
    pub fn new(params: SolveParams) -> Self {
        Self {
            params,
            set_up: SetUp::default(),
            pre: Ic0::default(),
            pcg: Pcg::default(),
        }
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
        self.pcg
            .solve(&run, a, b, x, Form::Explicit(&mut self.pre), watch)
    }

    /// Stored entries of the incomplete factor `L` (diagonal included), or
    /// `None` before a successful setup.
    pub fn factor_nnz(&self) -> Option<usize> {
        self.set_up.key.map(|_| self.pre.values.len())
    }
}

impl Ic0 {
    /// Computes the IC(0) factor of `a`; `Err(row)` at a non-positive or
    /// non-finite pivot.
    fn factor(&mut self, a: &SymCsr) -> Result<(), (usize, f64)> {
        let n = a.n();
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        self.row_ptr.clear();
        self.col_idx.clear();
        self.values.clear();
        self.inv_diag.clear();
        self.row_ptr.push(0);
        for i in 0..n {
            self.col_idx.extend_from_slice(&ci[rp[i]..=dp[i]]);
            self.values.extend_from_slice(&v[rp[i]..=dp[i]]);
            self.row_ptr.push(self.col_idx.len());
        }
        let (lp, lc, lv) = (&self.row_ptr, &self.col_idx, &mut self.values);
        for i in 0..n {
            let (start, diag) = (lp[i], lp[i + 1] - 1);
            for p in start..diag {
                let k = lc[p];
                // l_ik = (a_ik - sum_{j < k} l_ij l_kj) / l_kk over the
                // common pattern of rows i and k.
                let (mut s, mut pi, mut pk) = (lv[p], start, lp[k]);
                let k_diag = lp[k + 1] - 1;
                while pi < p && pk < k_diag {
                    let (ji, jk) = (lc[pi], lc[pk]);
                    if ji == jk {
                        s -= lv[pi] * lv[pk];
                        pi += 1;
                        pk += 1;
                    } else if ji < jk {
                        pi += 1;
                    } else {
                        pk += 1;
                    }
                }
                lv[p] = s * self.inv_diag[k];
            }
            let d = lv[diag] - lv[start..diag].iter().map(|l| l * l).sum::<f64>();
            // NaN fails the comparison too.
            if !(d > 0.0 && d.is_finite()) {
                return Err((i, d));
            }
            let l = d.sqrt();
            lv[diag] = l;
            self.inv_diag.push(1.0 / l);
        }
        self.cost = if a.nnz() == 0 {
            0.0
        } else {
            2.0 * self.values.len() as f64 / a.nnz() as f64
        };
        Ok(())
    }
}

impl Preconditioner for Ic0 {
    fn apply(&mut self, _a: &SymCsr, r: &[f64], z: &mut [f64]) -> f64 {
        let (lp, lc, lv) = (&self.row_ptr, &self.col_idx, &self.values);
        // L y = r.
        for i in 0..z.len() {
            let mut s = r[i];
            for p in lp[i]..lp[i + 1] - 1 {
                s -= lv[p] * z[lc[p]];
            }
            z[i] = s * self.inv_diag[i];
        }
        // L^T z = y, column-oriented on the rows of L, in place.
        for i in (0..z.len()).rev() {
            let zi = z[i] * self.inv_diag[i];
            z[i] = zi;
            for p in lp[i]..lp[i + 1] - 1 {
                z[lc[p]] -= lv[p] * zi;
            }
        }
        dot(r, z)
    }

    fn cost(&self) -> f64 {
        self.cost
    }
}

impl Solver for CgIc0 {
    fn name(&self) -> &str {
        NAME
    }

    fn params(&self) -> &SolveParams {
        &self.params
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let (pre, pcg) = (&mut self.pre, &mut self.pcg);
        self.set_up.run(NAME, &self.params, a, || {
            pre.factor(a)
                .map_err(|e| breakdown(NAME, "incomplete Cholesky IC(0)", e))?;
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

    fn describe(&self) -> String {
        match self.set_up.key {
            Some(key) => format!(
                "ic0: nnz(L) {} (A: n {}, nnz {})",
                self.pre.values.len(),
                key.n,
                key.nnz
            ),
            None => String::new(),
        }
    }
}
