//! `hfguide monitor [--name NAME] [--once] [--json]`: live status of an instance — the
//! planner's state, generation and goal, and the haptic loop's generation, tick rate, late
//! ticks, lateness and force. Creating its node also cleans up the resources of dead
//! processes; the nodes of the instance are listed with their state.

use std::time::{Duration, Instant};

use crate::ipc::{self, Names, Status, Telemetry};

use super::CliError;

/// Arguments of `hfguide monitor`.
#[derive(clap::Args, Debug)]
pub struct MonitorArgs {
    /// Instance name.
    #[arg(long, default_value = ipc::DEFAULT_NAME)]
    pub name: String,
    /// Print one snapshot and exit (waits up to --wait seconds for data).
    #[arg(long)]
    pub once: bool,
    /// Seconds to wait for data before the first snapshot (with --once, the only one).
    #[arg(long, default_value_t = 2.0)]
    pub wait: f64,
    /// Seconds between lines.
    #[arg(long, default_value_t = 0.5)]
    pub interval: f64,
    /// Stop after this many seconds (default: until SIGINT).
    #[arg(long)]
    pub duration: Option<f64>,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
}

fn dims(v: &[f64], d: u32) -> Vec<f64> {
    v[..(d as usize).min(v.len())].to_vec()
}

/// The snapshot as JSON.
fn snapshot_json(
    names: &Names,
    status: Option<&Status>,
    tel: Option<&Telemetry>,
    nodes: &[ipc::NodeInfo],
    cleaned: u64,
) -> serde_json::Value {
    let now = ipc::unix_ns();
    let age = |ns: u64| (now.saturating_sub(ns)) as f64 / 1e6;
    serde_json::json!({
        "name": names.name,
        "planner": status.map(|s| serde_json::json!({
            "state": ipc::state_name(s.state),
            "generation": s.generation,
            "goal": dims(&s.goal, s.dimension),
            "scene": ipc::get_text(&s.scene),
            "cells": s.cells,
            "plan_seconds": s.plan_seconds,
            "reason": ipc::get_text(&s.reason),
            "last_result": match s.last_result { ipc::RESULT_OK => "ok", ipc::RESULT_FAILED => "failed", _ => "none" },
            "heartbeat_age_ms": age(s.unix_ns),
            "pid": s.pid,
        })),
        "haptic": tel.map(|t| serde_json::json!({
            "generation": t.generation,
            "tick": t.tick,
            "tick_rate_hz": t.tick_rate_hz,
            "late_ticks": t.late_ticks,
            "lateness_p50_us": t.lateness_p50_ns as f64 / 1e3,
            "lateness_p99_us": t.lateness_p99_ns as f64 / 1e3,
            "lateness_max_us": t.lateness_max_ns as f64 / 1e3,
            "force": t.force_norm,
            "wrench": t.wrench,
            "gain": t.gain,
            "field_state": ipc::field_state_name(t.field_state),
            "position": dims(&t.position, t.dimension),
            "refused": t.refused,
            "age_ms": age(t.unix_ns),
            "pid": t.pid,
        })),
        "nodes": nodes.iter().map(|n| serde_json::json!({"name": n.name, "alive": n.alive})).collect::<Vec<_>>(),
        "dead_nodes_cleaned": cleaned,
    })
}

fn snapshot_text(names: &Names, status: Option<&Status>, tel: Option<&Telemetry>) -> String {
    let now = ipc::unix_ns();
    let planner = match status {
        None => "planner: none".to_string(),
        Some(s) => {
            let age = now.saturating_sub(s.unix_ns) as f64 / 1e6;
            let reason = ipc::get_text(&s.reason);
            format!(
                "planner: {} gen {} goal {:?}{} (heartbeat {age:.0} ms ago)",
                ipc::state_name(s.state),
                s.generation,
                dims(&s.goal, s.dimension),
                if reason.is_empty() {
                    String::new()
                } else {
                    format!(", last failure: {reason}")
                }
            )
        }
    };
    let haptic = match tel {
        None => "haptic: none".to_string(),
        Some(t) => format!(
            "haptic: gen {} tick {} {:.1} Hz, late {} (p99 {:.0} µs, max {:.0} µs), |F| {:.3} N, gain {:.2}, field {}",
            t.generation,
            t.tick,
            t.tick_rate_hz,
            t.late_ticks,
            t.lateness_p99_ns as f64 / 1e3,
            t.lateness_max_ns as f64 / 1e3,
            t.force_norm,
            t.gain,
            ipc::field_state_name(t.field_state)
        ),
    };
    format!("{}: {planner} | {haptic}", names.name)
}

/// Runs `hfguide monitor`.
pub fn run(args: MonitorArgs) -> Result<(), CliError> {
    let names = Names::new(&args.name).map_err(CliError::input)?;
    for (flag, v) in [("--wait", args.wait), ("--interval", args.interval)] {
        super::check_range(flag, v, 0.0, 86_400.0, "s")?;
    }
    if let Some(d) = args.duration {
        super::check_range("--duration", d, 1e-3, 86_400.0 * 365.0, "s")?;
    }
    let ipc_err = |e: ipc::IpcError| CliError::failed(e.0);
    let node = ipc::node(&names, "monitor").map_err(ipc_err)?;
    let (cleaned, _) = ipc::cleanup_dead_nodes(&node);
    let (status_sub, tel_sub) = ipc::watch(&node, &names).map_err(ipc_err)?;
    let mut status: Option<Status> = None;
    let mut tel: Option<Telemetry> = None;
    let started = Instant::now();
    let mut last_print = Instant::now() - Duration::from_secs(3600);
    let mut printed = false;
    loop {
        if let Some(s) = ipc::newest(&status_sub) {
            status = Some(*s.payload());
        }
        if let Some(t) = ipc::newest(&tel_sub) {
            tel = Some(*t.payload());
        }
        let elapsed = started.elapsed().as_secs_f64();
        // The first snapshot waits for both sides (or --wait): a planner and a haptic loop
        // that are running are not shown as absent just because no sample has come yet.
        // A --duration that ends first still shows one snapshot.
        let ending = args.duration.is_some_and(|d| elapsed >= d);
        let ready =
            printed || (status.is_some() && tel.is_some()) || elapsed >= args.wait || ending;
        let print_now = ready
            && (args.once
                || last_print.elapsed().as_secs_f64() >= args.interval
                || (ending && !printed));
        if print_now {
            printed = true;
            last_print = Instant::now();
            if args.json {
                let nodes = ipc::list_nodes(&names).unwrap_or_default();
                println!(
                    "{}",
                    snapshot_json(&names, status.as_ref(), tel.as_ref(), &nodes, cleaned)
                );
            } else {
                println!("{}", snapshot_text(&names, status.as_ref(), tel.as_ref()));
            }
            if args.once {
                return if status.is_none() && tel.is_none() {
                    Err(CliError::failed(format!(
                        "nothing was heard under --name {:?} within {:.3} s (nothing runs \
                         under that name, or give it a longer --wait)",
                        names.name, elapsed
                    )))
                } else {
                    Ok(())
                };
            }
        }
        if args.duration.is_some_and(|d| elapsed >= d) {
            return Ok(());
        }
        if node.wait(Duration::from_millis(5)).is_err() {
            return Ok(());
        }
    }
}
