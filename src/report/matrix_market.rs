//! Matrix Market files, so that external solvers (scipy, SuiteSparse, PETSc) can be run
//! on exactly the systems hfguide solves.
//!
//! Matrices are written as `coordinate real symmetric` (lower triangle, 1-based), vectors
//! as `array real general` (one column). Values use the shortest round-trip exponent form,
//! so reading a file back gives the very numbers hfguide solved with.

use std::io::{self, Write};

use hfguide_solvers::SymCsr;

/// Writes the Matrix Market text of a symmetric sparse matrix (lower triangle), each line
/// of `comment` as a `%` comment line after the header.
pub fn write_symmetric_matrix(
    out: &mut (impl Write + ?Sized),
    a: &SymCsr,
    comment: &str,
) -> io::Result<()> {
    let (rows, cols, vals) = (a.row_ptr(), a.col_idx(), a.values());
    let entries: usize = (0..a.n())
        .map(|i| {
            cols[rows[i]..rows[i + 1]]
                .iter()
                .filter(|&&j| j <= i)
                .count()
        })
        .sum();
    writeln!(out, "%%MatrixMarket matrix coordinate real symmetric")?;
    write_comment(out, comment)?;
    writeln!(out, "{} {} {}", a.n(), a.n(), entries)?;
    for i in 0..a.n() {
        for k in rows[i]..rows[i + 1] {
            let j = cols[k];
            if j <= i {
                writeln!(out, "{} {} {:e}", i + 1, j + 1, vals[k])?;
            }
        }
    }
    Ok(())
}

/// Writes the Matrix Market text of a dense column vector.
pub fn write_vector(out: &mut (impl Write + ?Sized), v: &[f64], comment: &str) -> io::Result<()> {
    writeln!(out, "%%MatrixMarket matrix array real general")?;
    write_comment(out, comment)?;
    writeln!(out, "{} 1", v.len())?;
    for x in v {
        writeln!(out, "{x:e}")?;
    }
    Ok(())
}

fn write_comment(out: &mut (impl Write + ?Sized), comment: &str) -> io::Result<()> {
    for line in comment.lines() {
        writeln!(out, "% {line}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(write: impl FnOnce(&mut Vec<u8>) -> io::Result<()>) -> String {
        let mut buf = Vec::new();
        write(&mut buf).unwrap();
        String::from_utf8(buf).unwrap()
    }

    #[test]
    fn lower_triangle_round_trips() {
        let a = SymCsr::try_new(
            2,
            vec![0, 2, 4],
            vec![0, 1, 0, 1],
            vec![4.0, -1.0, -1.0, 3.0e-300],
        )
        .unwrap();
        let text_a = text(|out| write_symmetric_matrix(out, &a, "test\nsecond line"));
        let lines: Vec<&str> = text_a.lines().collect();
        assert_eq!(lines[0], "%%MatrixMarket matrix coordinate real symmetric");
        assert_eq!(&lines[1..3], &["% test", "% second line"]);
        assert_eq!(lines[3], "2 2 3");
        assert_eq!(&lines[4..], &["1 1 4e0", "2 1 -1e0", "2 2 3e-300"]);
        let parsed: f64 = lines[6].split(' ').nth(2).unwrap().parse().unwrap();
        assert_eq!(parsed, 3.0e-300);
        let v = [0.1, -2.5, 1.0 / 3.0, 5e-324];
        let text_v = text(|out| write_vector(out, &v, ""));
        let lines: Vec<&str> = text_v.lines().collect();
        assert_eq!(
            lines[..3],
            ["%%MatrixMarket matrix array real general", "4 1", "1e-1"]
        );
        let back: Vec<f64> = lines[2..].iter().map(|l| l.parse().unwrap()).collect();
        assert_eq!(back, v, "exact round trip");
    }
}
