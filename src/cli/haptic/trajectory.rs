//! `haptic --trajectory FILE`: a scripted HIP in place of the simulated operator and
//! device. The file lists rows `t, x_1, …, x_d` (seconds, then unit-cube C-space
//! coordinates, the `position` of the telemetry; commas or white space between numbers,
//! `#` to the end of a line is a comment). Between two rows the HIP moves on the straight
//! segment at constant velocity (the segment's slope: zero where two rows hold the same
//! configuration); two rows at the same time are a jump, after which the HIP is placed
//! anew, not moved. Before the first row's time the HIP rests at its configuration, after
//! the last row's at that one.

use std::path::Path;

use crate::guidance::Hip;
use crate::space::MAX_DIM;

/// A parsed trajectory (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    d: usize,
    times: Vec<f64>,
    points: Vec<[f64; MAX_DIM]>,
}

/// Where a replay stands: the segment of the last sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cursor {
    row: usize,
}

impl Trajectory {
    /// Reads and parses `path` for a C-space of dimension `d`.
    pub fn load(path: &Path, d: usize) -> Result<Trajectory, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("--trajectory {}: cannot read: {e}", path.display()))?;
        Trajectory::parse(&text, d).map_err(|e| format!("--trajectory {}: {e}", path.display()))
    }

    /// Parses the rows of `text` (module docs): at least one row, times finite, >= 0 and
    /// non-decreasing, exactly `d` coordinates per row, each finite and in [0, 1].
    pub fn parse(text: &str, d: usize) -> Result<Trajectory, String> {
        if d == 0 || d > MAX_DIM {
            return Err(format!("dimension {d} is outside 1..={MAX_DIM}"));
        }
        let mut times = Vec::new();
        let mut points = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            let data = line.split('#').next().unwrap_or("");
            let words =
                crate::cli::number_fields(data).map_err(|e| format!("line {line_no}: {e}"))?;
            if words.is_empty() {
                continue;
            }
            if words.len() != d + 1 {
                return Err(format!(
                    "line {line_no}: {} numbers, but a row is the time and {d} coordinates",
                    words.len()
                ));
            }
            let mut row = [0.0; MAX_DIM + 1];
            for (k, w) in words.iter().enumerate() {
                let v: f64 = w
                    .parse()
                    .map_err(|_| format!("line {line_no}: {w:?} is not a number"))?;
                if !v.is_finite() {
                    return Err(format!("line {line_no}: {w:?} is not finite"));
                }
                row[k] = v;
            }
            let t = row[0];
            if t < 0.0 {
                return Err(format!("line {line_no}: time {t} is negative"));
            }
            if let Some(&last) = times.last() {
                if t < last {
                    return Err(format!(
                        "line {line_no}: time {t} is earlier than the row before ({last})"
                    ));
                }
            }
            let mut x = [0.0; MAX_DIM];
            x[..d].copy_from_slice(&row[1..=d]);
            if let Some(k) = x[..d].iter().position(|v| !(0.0..=1.0).contains(v)) {
                return Err(format!(
                    "line {line_no}: coordinate {k} = {} lies outside the unit cube [0, 1]",
                    x[k]
                ));
            }
            times.push(t);
            points.push(x);
        }
        if times.is_empty() {
            return Err("no rows".to_string());
        }
        Ok(Trajectory { d, times, points })
    }

    /// How many rows it has.
    pub fn rows(&self) -> usize {
        self.times.len()
    }

    /// The time of the last row (s).
    pub fn end(&self) -> f64 {
        self.times[self.times.len() - 1]
    }

    /// The HIP at time `t` (s), for times that do not decrease from call to call (the
    /// cursor only moves on), and whether a jump lies between the cursor's last sample and
    /// `t`. No allocation.
    pub fn sample(&self, cursor: &mut Cursor, t: f64) -> (Hip, bool) {
        let n = self.times.len();
        let mut jumped = false;
        while cursor.row + 1 < n && self.times[cursor.row + 1] <= t {
            let (a, b) = (cursor.row, cursor.row + 1);
            if self.times[a] == self.times[b]
                && self.points[a][..self.d] != self.points[b][..self.d]
            {
                jumped = true;
            }
            cursor.row = b;
        }
        let i = cursor.row;
        let mut hip = Hip::at(&self.points[i][..self.d]);
        if i + 1 < n && t > self.times[i] {
            let span = self.times[i + 1] - self.times[i];
            let s = (t - self.times[i]) / span;
            let (a, b) = (&self.points[i], &self.points[i + 1]);
            for k in 0..self.d {
                let delta = b[k] - a[k];
                hip.position[k] = a[k] + s * delta;
                hip.velocity[k] = delta / span;
            }
        }
        (hip, jumped)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_with_commas_spaces_and_comments_and_bad_rows_are_named() {
        let t = Trajectory::parse("# t x y\n0, 0.1 0.2\n\n1.0,0.1,0.2 # hold\n", 2).unwrap();
        assert_eq!(t.rows(), 2);
        assert_eq!(t.end(), 1.0);
        for (text, what) in [
            ("0 0.1\n", "line 1: 2 numbers"),
            ("0 0.1 x\n", "line 1: \"x\" is not a number"),
            ("1 0.1 0.2\n0.5 0.1 0.2\n", "line 2: time 0.5 is earlier"),
            ("-1 0.1 0.2\n", "line 1: time -1 is negative"),
            ("0 0.1 1.5\n", "coordinate 1 = 1.5 lies outside"),
            ("0 0.1 inf\n", "not finite"),
            ("# nothing\n", "no rows"),
        ] {
            let e = Trajectory::parse(text, 2).unwrap_err();
            assert!(e.contains(what), "{text:?}: {e}");
        }
    }

    #[test]
    fn holds_are_exact_and_at_rest_segments_move_at_their_slope_and_jumps_are_reported() {
        let t = Trajectory::parse("0 0.2 0.4\n1 0.2 0.4\n3 0.6 0.4\n3 0.9 0.1\n4 0.9 0.1\n", 2)
            .unwrap();
        let mut c = Cursor::default();
        let (h, j) = t.sample(&mut c, 0.5);
        assert_eq!(
            (&h.position[..2], &h.velocity[..2], j),
            (&[0.2, 0.4][..], &[0.0, 0.0][..], false)
        );
        let (h, j) = t.sample(&mut c, 2.0);
        assert!(
            (h.position[0] - 0.4).abs() < 1e-15 && h.position[1] == 0.4,
            "{h:?}"
        );
        assert!(
            (h.velocity[0] - 0.2).abs() < 1e-15 && h.velocity[1] == 0.0,
            "{h:?}"
        );
        assert!(!j);
        let (h, j) = t.sample(&mut c, 3.25);
        assert_eq!(
            (&h.position[..2], &h.velocity[..2], j),
            (&[0.9, 0.1][..], &[0.0, 0.0][..], true)
        );
        let (h, j) = t.sample(&mut c, 3.5);
        assert!(!j, "a jump is reported once");
        assert_eq!(&h.position[..2], &[0.9, 0.1]);
        // After the end: at rest at the last row.
        let (h, j) = t.sample(&mut c, 10.0);
        assert_eq!(
            (&h.position[..2], &h.velocity[..2], j),
            (&[0.9, 0.1][..], &[0.0, 0.0][..], false)
        );
    }
}
