//! OMPL's benchmark log format (REFERENCE.md), so that `ompl_benchmark_statistics.py` and
//! Planner Arena read hfguide's solver benchmarks: one experiment, one "planner" per
//! solver, one run per solve.

use std::fmt::Write as _;

use crate::report::bench::BenchRow;

/// The status enum OMPL writes; a run's status is the index of its name after `status`
/// (OMPL's `PlannerStatus` numbering: [`EXACT`], [`APPROXIMATE`], [`TIMEOUT`], [`CRASH`]).
const STATUS: &str = "status|Unknown status|Invalid start|Invalid goal|Unrecognized goal type|Timeout|Approximate solution|Exact solution|Crash";

/// A field that passed the validity check.
const EXACT: u8 = 6;
/// A solve that converged to a field that fails the validity check.
const APPROXIMATE: u8 = 5;
/// A solve that ran out of iterations.
const TIMEOUT: u8 = 4;
/// A solve that failed otherwise (set-up refused the matrix, a non-finite value).
const CRASH: u8 = 7;

/// What the experiment was.
pub struct Experiment<'a> {
    /// A single word naming the experiment.
    pub name: &'a str,
    /// Free text describing the set-up (scenes, settings).
    pub setup: &'a str,
    /// When the data collection started ([`date`]).
    pub started: &'a str,
    /// Seconds spent collecting the data.
    pub total_seconds: f64,
    /// Seed used.
    pub seed: u64,
    /// Runs per solver.
    pub runs: usize,
}

fn host() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// Now, as a UTC date (`2026-12-23 23:36:35 UTC`).
pub fn date() -> String {
    // Seconds since the epoch, written as a UTC date without pulling in a date crate.
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let days = secs / 86_400;
    let (h, m, s) = ((secs / 3600) % 24, (secs / 60) % 60, secs % 60);
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if mo <= 2 { 1 } else { 0 };
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{m:02}:{s:02} UTC")
}

/// The log text for `rows` (grouped by solver, in first-seen order). `T seconds per run`
/// and `M MB per run`, OMPL's limits, hold the largest time and memory measured: a solve
/// has no such limit.
pub fn log(experiment: &Experiment, rows: &[BenchRow]) -> String {
    let mut solvers: Vec<&str> = Vec::new();
    for r in rows {
        if !solvers.contains(&r.solver.as_str()) {
            solvers.push(&r.solver);
        }
    }
    let max_time = rows
        .iter()
        .map(|r| r.setup_s + r.solve_s)
        .fold(0.0, f64::max);
    let max_mb = rows
        .iter()
        .map(|r| r.memory_bytes as f64 / 1048576.0)
        .fold(0.0, f64::max);
    let mut out = String::new();
    // The version line names the library ("hfguide 0.1.0" in the database, not OMPL's).
    let _ = writeln!(out, "hfguide version {}", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(
        out,
        "Experiment {}",
        experiment.name.replace(char::is_whitespace, "_")
    );
    let _ = writeln!(out, "0 experiment properties");
    let _ = writeln!(out, "Running on {}", host());
    let _ = writeln!(out, "Starting at {}", experiment.started);
    let _ = writeln!(out, "<<<|");
    let _ = writeln!(out, "hfguide {}", env!("CARGO_PKG_VERSION"));
    for line in experiment.setup.lines() {
        let _ = writeln!(out, "{line}");
    }
    let _ = writeln!(out, "|>>>");
    let _ = writeln!(out, "{} is the random seed", experiment.seed);
    let _ = writeln!(out, "{max_time} seconds per run");
    let _ = writeln!(out, "{max_mb} MB per run");
    // Runs per planner in this log: every field and scene of a solver counts.
    let runs = solvers
        .iter()
        .map(|s| rows.iter().filter(|r| r.solver == *s).count())
        .max()
        .unwrap_or(experiment.runs);
    let _ = writeln!(out, "{runs} runs per planner");
    let _ = writeln!(
        out,
        "{} seconds spent to collect the data",
        experiment.total_seconds
    );
    let _ = writeln!(out, "1 enum type");
    let _ = writeln!(out, "{STATUS}");
    let _ = writeln!(out, "{} planners", solvers.len());
    for solver in solvers {
        let mine: Vec<&BenchRow> = rows.iter().filter(|r| r.solver == solver).collect();
        let _ = writeln!(out, "{solver}");
        let _ = writeln!(out, "0 common properties");
        let props = [
            "time REAL",
            "memory REAL",
            "solved BOOLEAN",
            "status ENUM",
            "iterations INTEGER",
            "residual REAL",
            "setup time REAL",
            "solve time REAL",
            "matvecs REAL",
            "valid BOOLEAN",
            "same_channel BOOLEAN",
            "cells INTEGER",
            "nnz INTEGER",
        ];
        let _ = writeln!(out, "{} properties for each run", props.len());
        for p in props {
            let _ = writeln!(out, "{p}");
        }
        let _ = writeln!(out, "{} runs", mine.len());
        for r in mine {
            // OMPL's `solved` is an exact solution, which Planner Arena counts as success:
            // here a valid field.
            let status = match (&r.error, r.valid) {
                (_, true) => EXACT,
                (None, false) => APPROXIMATE,
                (Some(_), false) if r.out_of_iterations => TIMEOUT,
                (Some(_), false) => CRASH,
            };
            let real = |x: f64| {
                if x.is_finite() {
                    format!("{x}")
                } else {
                    String::new()
                }
            };
            let _ = writeln!(
                out,
                "{}; {}; {}; {}; {}; {}; {}; {}; {}; {}; {}; {}; {}; ",
                real(r.setup_s + r.solve_s),
                real(r.memory_bytes as f64 / 1048576.0),
                u8::from(r.valid),
                status,
                r.iterations,
                real(r.residual),
                real(r.setup_s),
                real(r.solve_s),
                real(r.matvecs),
                u8::from(r.valid),
                u8::from(r.same_channel),
                r.cells,
                r.nnz
            );
        }
        let _ = writeln!(out, ".");
    }
    out
}
