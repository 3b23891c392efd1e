//! Matrix Market files, so that external solvers (scipy, SuiteSparse, PETSc) can be run
//! on exactly the systems hfguide solves.
//!
//! Matrices are written as `coordinate real symmetric` (lower triangle, 1-based), vectors
//! as `array real general` (one column). Values use the shortest round-trip exponent form.

use std::fmt::Write as _;

use hfguide_solvers::SymCsr;

/// The Matrix Market text of a symmetric sparse matrix (lower triangle).
pub fn symmetric_matrix(a: &SymCsr, comment: &str) -> String {
    let (rows, cols, vals) = (a.row_ptr(), a.col_idx(), a.values());
    let mut entries = 0;
    for i in 0..a.n() {
        entries += cols[rows[i]..rows[i + 1]]
            .iter()
            .filter(|&&j| j <= i)
            .count();
    }
    let mut out = String::with_capacity(entries * 40 + 128);
    out.push_str("%%MatrixMarket matrix coordinate real symmetric\n");
    for line in comment.lines() {
        let _ = writeln!(out, "% {line}");
    }
    let _ = writeln!(out, "{} {} {}", a.n(), a.n(), entries);
    for i in 0..a.n() {
        for k in rows[i]..rows[i + 1] {
            let j = cols[k];
            if j <= i {
                let _ = writeln!(out, "{} {} {:e}", i + 1, j + 1, vals[k]);
            }
        }
    }
    out
}

/// The Matrix Market text of a dense column vector.
pub fn vector(v: &[f64], comment: &str) -> String {
    let mut out = String::with_capacity(v.len() * 24 + 128);
    out.push_str("%%MatrixMarket matrix array real general\n");
    for line in comment.lines() {
        let _ = writeln!(out, "% {line}");
    }
    let _ = writeln!(out, "{} 1", v.len());
    for x in v {
        let _ = writeln!(out, "{x:e}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lower_triangle_round_trips() {
        let a = SymCsr::try_new(
            2,
            vec![0, 2, 4],
            vec![0, 1, 0, 1],
            vec![4.0, -1.0, -1.0, 3.0e-300],
        )
        .unwrap();
        let text = symmetric_matrix(&a, "test");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "%%MatrixMarket matrix coordinate real symmetric");
        assert_eq!(lines[1], "% test");
        assert_eq!(lines[2], "2 2 3");
        assert_eq!(&lines[3..], &["1 1 4e0", "2 1 -1e0", "2 2 3e-300"]);
        let parsed: f64 = lines[5].split(' ').nth(2).unwrap().parse().unwrap();
        assert_eq!(parsed, 3.0e-300);
        assert_eq!(
            vector(&[0.1, -2.5], "").lines().collect::<Vec<_>>()[2..],
            ["1e-1", "-2.5e0"]
        );
    }
}
