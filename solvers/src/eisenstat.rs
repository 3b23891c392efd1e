//! The split system of a preconditioner of the form
//! `M = (D̃ + L) D̃^{-1} (D̃ + L)^T`, where `L` is the strictly lower part of
//! `A` and `D̃` a positive diagonal, for CG with Eisenstat's trick (the split
//! form of the `pcg` core).
//!
//! SSOR (`D̃ = D / ω`) and the diagonal incomplete Cholesky factorisation DIC
//! (`D̃` chosen so that `diag(M) = diag(A)`) both have this form. Writing
//! `T = D̃ + L`, CG runs on the split system
//!
//! ```text
//! Â x̂ = b̂,   Â = S T^{-1} A T^{-T} S,   S = D̃^{1/2},   x = T^{-T} S x̂,
//! ```
//!
//! whose spectrum is that of `M^{-1} A`. Because `A = T + T^T + (D - 2 D̃)`,
//!
//! ```text
//! Â v = S (t + T^{-1} (S v + (D - 2 D̃) t)),   t = T^{-T} S v,
//! ```
//!
//! one backward and one forward sweep: each step reads every off-diagonal entry
//! of `A` once, where the textbook PCG step reads them twice (one product with
//! `A`, one application of `M^{-1}`). `matvecs` counts a step as 1, and each
//! conversion between `x` and `x̂` (or `r` and `r̂`) as 1/2. The sweeps are
//! sequential, so set-up copies both triangles with 32-bit column indices (12
//! bytes per entry read instead of 16): the lower one by rows for the forward
//! sweep, and the upper one by rows (the lower by columns) for the backward
//! one, which then gathers each row's terms (one store per row) where a
//! column-oriented sweep over the lower triangle would scatter them into the
//! earlier rows (a load and a store per entry), in the order that gives the
//! scattered sums to the bit. The second copy costs 12 bytes per entry (about
//! 70 per unknown in 6-d) and makes the backward sweep ~25 % faster on
//! `window_6d_130k`'s HF2 system. The product forms `q = S (t + u)` and `p · q`
//! in the forward sweep's loop, as each `u_i` is made, instead of in another
//! pass over the vectors.
//!
//! Stopping (the `pcg` core's split form): the split residual `r̂ = S T^{-1} r`
//! gives the cheap estimate `max_j |S_j r̂_j| / a_jj` of the scaled residual
//! (its diagonal part), so [`Split::scales`] is `S`.

use crate::pcg::{Form, Pcg, Run, SetUp, Split};
use crate::solver::SetupKey;
use crate::{SolveError, SolveInfo, SolveParams, SymCsr, Watch};

/// What `cg-ssor` and `cg-dic` share: CG in the `pcg` core's split form on
/// the [`Eisenstat`] split of their preconditioner, which differs only in
/// [`Diagonal`].
#[derive(Clone, Debug)]
pub(crate) struct SplitCg {
    params: SolveParams,
    set_up: SetUp,
    split: Eisenstat,
    pcg: Pcg,
}

impl SplitCg {
    /// Not set up yet.
    pub fn new(params: SolveParams) -> Self {
        Self {
            params,
            set_up: SetUp::default(),
            split: Eisenstat::default(),
            pcg: Pcg::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &SolveParams {
        &self.params
    }

    /// The setup of solver `name` for `a` with `diagonal`, after the check
    /// `parameters` of its own parameters; `bad_entry` names a non-positive
    /// `D̃` entry `(row, value)`.
    pub fn setup(
        &mut self,
        name: &str,
        a: &SymCsr,
        diagonal: Diagonal,
        parameters: Result<(), SolveError>,
        bad_entry: impl FnOnce((usize, f64)) -> SolveError,
    ) -> Result<f64, SolveError> {
        let (split, pcg) = (&mut self.split, &mut self.pcg);
        self.set_up.run(name, &self.params, a, || {
            Eisenstat::fits(name, a)?;
            parameters?;
            split.prepare(a, diagonal).map_err(bad_entry)?;
            pcg.prepare(a, true);
            Ok(())
        })
    }

    /// Solves `a x = b` from the guess in `x`, offering `watch` an iterate on the way.
    pub fn solve(
        &mut self,
        name: &str,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: Option<&mut Watch>,
    ) -> Result<SolveInfo, SolveError> {
        let run = Run::new(name, &self.params, self.set_up);
        self.pcg
            .solve(&run, a, b, x, Form::Split(&mut self.split), watch)
    }

    /// The set-up matrix, if any.
    pub fn key(&self) -> Option<SetupKey> {
        self.set_up.key
    }
}

/// The rows [`Eisenstat::update`] compares with the set-up matrix's.
#[derive(Clone, Copy, Debug)]
enum Rows<'a> {
    All,
    /// These rows (increasing); the others hold the set-up matrix's values.
    Only(&'a [usize]),
}

/// How `D̃` is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Diagonal {
    /// SSOR: `D̃ = D / ω`.
    Ssor(f64),
    /// DIC: `D̃_i = a_ii - Σ_{k<i} a_ik² / D̃_k`.
    Dic,
}

/// `D̃`, `S = D̃^{1/2}` and the work vectors, sized in [`Self::prepare`].
#[derive(Clone, Debug, Default)]
pub(crate) struct Eisenstat {
    /// The strictly lower triangle of `A` by rows, compact (32-bit columns),
    /// which the forward sweep reads.
    lower_ptr: Vec<usize>,
    lower_col: Vec<u32>,
    lower_val: Vec<f64>,
    /// The same entries by columns: the strictly upper triangle of the (symmetric)
    /// `A` by rows, columns increasing, which the backward sweep reads.
    upper_ptr: Vec<usize>,
    upper_col: Vec<u32>,
    upper_val: Vec<f64>,
    /// `a_ii`.
    diag: Vec<f64>,
    /// The pattern, diagonal rule and values (their [`SymCsr::values_id`]) of the last
    /// successful [`Self::prepare`]: a matrix of the same pattern is prepared by
    /// [`Self::update`].
    made_for: Option<(SetupKey, Diagonal, u64)>,
    inv_dt: Vec<f64>,
    /// `a_ii - 2 D̃_i`.
    d_minus_2dt: Vec<f64>,
    s: Vec<f64>,
    /// Scratch of [`Split::add_correction`] and [`Split::product`] (`t` and `u` of
    /// `Â v`).
    e: Vec<f64>,
    t: Vec<f64>,
    u: Vec<f64>,
}

impl Eisenstat {
    /// Whether `a` is small enough for the 32-bit column indices.
    pub fn fits(name: &str, a: &SymCsr) -> Result<(), SolveError> {
        if a.n() <= u32::MAX as usize {
            Ok(())
        } else {
            Err(SolveError::InvalidParameter {
                solver: name.to_owned(),
                detail: format!("{} rows: more than 2^32 - 1", a.n()),
            })
        }
    }

    /// Copies the strictly lower triangle and computes `D̃` for `a` (which
    /// [`Self::fits`]). `Err((row, value))` at a non-positive or non-finite
    /// `D̃` entry (DIC on a matrix that is not an M-matrix).
    ///
    /// When the last successful call was for a matrix of the same pattern with the same
    /// rule, only what `a` changes is done again ([`Self::update`]): the same numbers,
    /// to the bit, as a fresh set-up. Nothing is, when `a` holds that call's values; and
    /// when one [`SymCsr::refix`] made `a` from them, only the rows it wrote are read.
    pub fn prepare(&mut self, a: &SymCsr, diagonal: Diagonal) -> Result<(), (usize, f64)> {
        let key = SetupKey::of(a);
        match self.made_for.take() {
            Some((k, d, id)) if (k, d) == (key, diagonal) => {
                if a.values_id() != id {
                    let rows = a.rows_written_since(id).map_or(Rows::All, Rows::Only);
                    self.update(a, diagonal, rows)?;
                }
            }
            _ => self.build(a, diagonal)?,
        }
        self.made_for = Some((key, diagonal, a.values_id()));
        Ok(())
    }

    /// The set-up from nothing.
    fn build(&mut self, a: &SymCsr, diagonal: Diagonal) -> Result<(), (usize, f64)> {
        let n = a.n();
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        self.lower_ptr.clear();
        self.lower_col.clear();
        self.lower_val.clear();
        self.upper_ptr.clear();
        self.upper_col.clear();
        self.upper_val.clear();
        self.lower_ptr.push(0);
        self.upper_ptr.push(0);
        for i in 0..n {
            self.lower_col
                .extend(ci[rp[i]..dp[i]].iter().map(|&j| j as u32));
            self.lower_val.extend_from_slice(&v[rp[i]..dp[i]]);
            self.lower_ptr.push(self.lower_col.len());
            let upper = dp[i] + 1..rp[i + 1];
            self.upper_col
                .extend(ci[upper.clone()].iter().map(|&j| j as u32));
            self.upper_val.extend_from_slice(&v[upper]);
            self.upper_ptr.push(self.upper_col.len());
        }
        self.diag.clear();
        self.diag.extend(dp.iter().map(|&p| v[p]));
        for w in [
            &mut self.inv_dt,
            &mut self.d_minus_2dt,
            &mut self.s,
            &mut self.e,
            &mut self.t,
            &mut self.u,
        ] {
            w.clear();
            w.resize(n, 0.0);
        }
        for i in 0..n {
            self.pivot(i, diagonal)?;
        }
        Ok(())
    }

    /// The set-up for `a`, whose pattern is that of the set-up matrix: the rows whose
    /// entries changed take the new values, and `D̃` is computed again only at them and,
    /// for DIC, at the later rows coupled to a row whose `1 / D̃` changed, in row order.
    /// Every other row's inputs are the bits it had, so its `D̃` is too. The HF2 systems
    /// of one tree differ in the rows of the cells that change channel and their
    /// neighbours; DIC's changes then reach about a tenth of the rows (`window_6d_130k`).
    /// With [`Rows::All`] every row is compared, which costs about one reading of the
    /// matrix; with [`Rows::Only`] the rows outside the list (whose values are the set-up
    /// matrix's) are visited only when a change reaches them.
    fn update(&mut self, a: &SymCsr, diagonal: Diagonal, rows: Rows) -> Result<(), (usize, f64)> {
        let n = a.n();
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        let propagates = diagonal == Diagonal::Dic;
        // Whether a row is to be compared (`WRITTEN`) and whether it is coupled to an
        // earlier row whose `1 / D̃` changed (`REACHED`): marked when that row changes,
        // through its entries right of the diagonal (the pattern is symmetric), so the
        // rows that changed cost their entries and the others nothing.
        const WRITTEN: u8 = 1;
        const REACHED: u8 = 2;
        let (mut marks, first) = match rows {
            Rows::All => (vec![WRITTEN; n], 0),
            Rows::Only(rows) => {
                let mut marks = vec![0; n];
                for &row in rows {
                    marks[row] = WRITTEN;
                }
                (marks, rows.first().map_or(n, |&row| row))
            }
        };
        for i in first..n {
            if marks[i] == 0 {
                continue;
            }
            let mut redo = false;
            if marks[i] & WRITTEN != 0 {
                let lower = self.lower_ptr[i]..self.lower_ptr[i + 1];
                for (old, &new) in self.lower_val[lower].iter_mut().zip(&v[rp[i]..dp[i]]) {
                    if old.to_bits() != new.to_bits() {
                        *old = new;
                        redo = true;
                    }
                }
                // The row's entries right of the diagonal, for the backward sweep: a
                // changed entry's row and column are both written rows, so every change
                // reaches the upper copy through the row that holds it there.
                let upper = self.upper_ptr[i]..self.upper_ptr[i + 1];
                self.upper_val[upper].copy_from_slice(&v[dp[i] + 1..rp[i + 1]]);
                let aii = v[dp[i]];
                if self.diag[i].to_bits() != aii.to_bits() {
                    self.diag[i] = aii;
                    redo = true;
                }
            }
            if redo || marks[i] & REACHED != 0 {
                let before = self.inv_dt[i].to_bits();
                self.pivot(i, diagonal)?;
                if propagates && self.inv_dt[i].to_bits() != before {
                    for &k in &ci[dp[i] + 1..rp[i + 1]] {
                        marks[k] |= REACHED;
                    }
                }
            }
        }
        Ok(())
    }

    /// `D̃_i` and what derives from it, from `a_ii`, row `i` of the lower triangle and
    /// (DIC) the rows above.
    fn pivot(&mut self, i: usize, diagonal: Diagonal) -> Result<(), (usize, f64)> {
        let aii = self.diag[i];
        let dt = match diagonal {
            Diagonal::Ssor(omega) => aii / omega,
            Diagonal::Dic => {
                let lower = self.lower_ptr[i]..self.lower_ptr[i + 1];
                aii - self.lower_col[lower.clone()]
                    .iter()
                    .zip(&self.lower_val[lower])
                    .map(|(&j, &l)| l * l * self.inv_dt[j as usize])
                    .sum::<f64>()
            }
        };
        // NaN fails the comparison too.
        if !(dt > 0.0 && dt.is_finite()) {
            return Err((i, dt));
        }
        self.inv_dt[i] = 1.0 / dt;
        self.d_minus_2dt[i] = aii - 2.0 * dt;
        self.s[i] = dt.sqrt();
        Ok(())
    }

    /// `out = T^{-1} y`, `y_i = rhs(i)` (forward sweep, row-oriented), handing each
    /// `out_i` to `made(i, out_i)` as soon as it is made.
    fn forward(
        &self,
        out: &mut [f64],
        rhs: impl Fn(usize) -> f64,
        mut made: impl FnMut(usize, f64),
    ) {
        let (lp, lc, lv) = (&self.lower_ptr, &self.lower_col, &self.lower_val);
        for i in 0..out.len() {
            let row = lp[i]..lp[i + 1];
            let mut s = rhs(i);
            for (&j, &l) in lc[row.clone()].iter().zip(&lv[row]) {
                s -= l * out[j as usize];
            }
            let oi = s * self.inv_dt[i];
            out[i] = oi;
            made(i, oi);
        }
    }

    /// `out = T^{-T} S y` (backward sweep, row-oriented over the upper
    /// triangle). Each row's terms are subtracted from the last column to the
    /// first, the order in which a column-oriented sweep over the lower
    /// triangle would subtract them.
    fn backward(&self, y: &[f64], out: &mut [f64]) {
        let (up, uc, uv) = (&self.upper_ptr, &self.upper_col, &self.upper_val);
        for i in (0..out.len()).rev() {
            let row = up[i]..up[i + 1];
            let mut s = self.s[i] * y[i];
            for (&j, &u) in uc[row.clone()].iter().zip(&uv[row]).rev() {
                s -= u * out[j as usize];
            }
            out[i] = s * self.inv_dt[i];
        }
    }
}

impl Split for Eisenstat {
    /// `rh = S T^{-1} r`.
    fn split_residual(&mut self, r: &[f64], rh: &mut [f64]) {
        self.forward(rh, |i| r[i], |_, _| {});
        for (o, &si) in rh.iter_mut().zip(&self.s) {
            *o *= si;
        }
    }

    /// `x += T^{-T} S xh`.
    fn add_correction(&mut self, xh: &[f64], x: &mut [f64]) {
        let mut e = std::mem::take(&mut self.e);
        self.backward(xh, &mut e);
        for (xi, ei) in x.iter_mut().zip(&e) {
            *xi += ei;
        }
        self.e = e;
    }

    /// `q = Â p`; returns `p · q`.
    fn product(&mut self, p: &[f64], q: &mut [f64]) -> f64 {
        // t = T^{-T} S p.
        let (mut t, mut u) = (std::mem::take(&mut self.t), std::mem::take(&mut self.u));
        self.backward(p, &mut t);
        // u = T^{-1} (S p + (D - 2 D̃) t), and q = S (t + u) row by row behind it.
        let mut pq = 0.0;
        let (s, d_minus_2dt) = (&self.s, &self.d_minus_2dt);
        self.forward(
            &mut u,
            |i| s[i] * p[i] + d_minus_2dt[i] * t[i],
            |i, ui| {
                let qi = s[i] * (t[i] + ui);
                q[i] = qi;
                pq += p[i] * qi;
            },
        );
        self.t = t;
        self.u = u;
        pq
    }

    fn scales(&self) -> &[f64] {
        &self.s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csr::irregular_grid;

    fn same_bits(a: &Eisenstat, b: &Eisenstat) -> Result<(), String> {
        let arrays = |e: &Eisenstat| {
            [
                e.lower_val.clone(),
                e.upper_val.clone(),
                e.diag.clone(),
                e.inv_dt.clone(),
                e.d_minus_2dt.clone(),
                e.s.clone(),
            ]
        };
        for (k, (u, v)) in arrays(a).iter().zip(&arrays(b)).enumerate() {
            if let Some(i) = (0..u.len()).find(|&i| u[i].to_bits() != v[i].to_bits()) {
                return Err(format!("array {k}, row {i}: {} against {}", u[i], v[i]));
            }
        }
        Ok(())
    }

    #[test]
    fn a_set_up_after_an_in_place_refix_equals_a_fresh_one_to_the_bit() {
        let side = 24;
        let n = side * side;
        let base = irregular_grid(side, 0.5);
        let channel = |first: usize, len: usize| {
            let mut fixed = vec![false; n];
            fixed[first..first + len].iter_mut().for_each(|f| *f = true);
            fixed
        };
        // Channels that move, grow, vanish and come back; each one written over the last.
        let channels = [(100, 30), (110, 30), (300, 50), (0, 0), (100, 30), (5, 1)];
        let mut was = channel(channels[0].0, channels[0].1);
        let (mut m, mut rhs) = base.with_fixed(&was, -1.0);
        for diagonal in [Diagonal::Dic, Diagonal::Ssor(1.2)] {
            let mut reused = Eisenstat::default();
            reused.prepare(&m, diagonal).unwrap();
            for &(first, len) in &channels[1..] {
                let fixed = channel(first, len);
                let before = m.values_id();
                m.refix(&mut rhs, &base, &was, &fixed, -1.0);
                let written = m.rows_written_since(before).expect("one refix since");
                assert!(written.len() < n / 2, "{} rows written", written.len());
                reused.prepare(&m, diagonal).unwrap();
                let mut fresh = Eisenstat::default();
                fresh.prepare(&m, diagonal).unwrap();
                if let Err(e) = same_bits(&reused, &fresh) {
                    panic!("{diagonal:?}, channel {first}+{len}: {e}");
                }
                was = fixed;
            }
            // Set up for values two refixes back: every row is compared.
            let old = m.clone();
            let mut behind = Eisenstat::default();
            behind.prepare(&old, diagonal).unwrap();
            for &(first, len) in &channels[..2] {
                let fixed = channel(first, len);
                m.refix(&mut rhs, &base, &was, &fixed, -1.0);
                was = fixed;
            }
            assert!(m.rows_written_since(old.values_id()).is_none());
            behind.prepare(&m, diagonal).unwrap();
            let mut fresh = Eisenstat::default();
            fresh.prepare(&m, diagonal).unwrap();
            same_bits(&behind, &fresh).unwrap();
        }
    }

    /// `T^{-T} S y` by the definition's column-oriented sweep: each row's terms scattered
    /// into the earlier rows of a copy of `S y`, from the last row to the first.
    fn backward_by_columns(e: &Eisenstat, y: &[f64]) -> Vec<f64> {
        let mut out: Vec<f64> = y.iter().zip(&e.s).map(|(&yi, &si)| si * yi).collect();
        for i in (0..out.len()).rev() {
            let ti = out[i] * e.inv_dt[i];
            out[i] = ti;
            for k in e.lower_ptr[i]..e.lower_ptr[i + 1] {
                out[e.lower_col[k] as usize] -= e.lower_val[k] * ti;
            }
        }
        out
    }

    /// `Â p` and `p · Â p` step by step: `t = T^{-T} S p`, `u = T^{-1} (S p + (D - 2 D̃) t)`,
    /// then `q = S (t + u)` and the dot product in row order.
    fn product_by_steps(e: &Eisenstat, p: &[f64]) -> (Vec<f64>, f64) {
        let t = backward_by_columns(e, p);
        let mut u = vec![0.0; p.len()];
        e.forward(
            &mut u,
            |i| e.s[i] * p[i] + e.d_minus_2dt[i] * t[i],
            |_, _| {},
        );
        let q: Vec<f64> = (0..p.len()).map(|i| e.s[i] * (t[i] + u[i])).collect();
        let pq = p.iter().zip(&q).map(|(a, b)| a * b).sum();
        (q, pq)
    }

    #[test]
    fn the_sweeps_equal_their_definitions_to_the_bit_before_and_after_a_refix() {
        let side = 24;
        let n = side * side;
        let base = irregular_grid(side, 0.5);
        let mut fixed = vec![false; n];
        fixed[100..130].iter_mut().for_each(|f| *f = true);
        let (mut m, mut rhs) = base.with_fixed(&fixed, -1.0);
        // Values of every sign and size, none of them round.
        let p: Vec<f64> = (0..n)
            .map(|i| ((i * 7919 % 1009) as f64 - 504.0) / 97.0)
            .collect();
        for diagonal in [Diagonal::Dic, Diagonal::Ssor(1.2)] {
            let mut e = Eisenstat::default();
            e.prepare(&m, diagonal).unwrap();
            for round in 0..2 {
                let mut q = vec![0.0; n];
                let pq = e.product(&p, &mut q);
                let (q_ref, pq_ref) = product_by_steps(&e, &p);
                assert_eq!(
                    pq.to_bits(),
                    pq_ref.to_bits(),
                    "{diagonal:?}, round {round}"
                );
                for i in 0..n {
                    assert_eq!(q[i].to_bits(), q_ref[i].to_bits(), "{diagonal:?}, row {i}");
                }
                let mut x = vec![0.25; n];
                e.add_correction(&p, &mut x);
                let t = backward_by_columns(&e, &p);
                for i in 0..n {
                    assert_eq!(
                        x[i].to_bits(),
                        (0.25 + t[i]).to_bits(),
                        "{diagonal:?}, row {i}"
                    );
                }
                // Another channel written over the first: the set-up is updated in place,
                // its upper triangle with it.
                let moved: Vec<bool> = (0..n).map(|i| (300..340).contains(&i)).collect();
                m.refix(&mut rhs, &base, &fixed, &moved, -1.0);
                e.prepare(&m, diagonal).unwrap();
                let mut fresh = Eisenstat::default();
                fresh.prepare(&m, diagonal).unwrap();
                same_bits(&e, &fresh).unwrap();
                fixed = moved;
            }
            // Back to the first channel for the other rule.
            let first: Vec<bool> = (0..n).map(|i| (100..130).contains(&i)).collect();
            m.refix(&mut rhs, &base, &fixed, &first, -1.0);
            fixed = first;
        }
    }
}
