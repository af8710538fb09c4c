//! Results of a run: the JSON summary (schema `lfc-summary/1`), the CSV time series and the
//! index table.

use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

use plant_node::model::state_index;
use serde::Serialize;

use crate::indices::{area_figures, indices, is_stable, AreaFigures, Indices};
use crate::scenario::Scenario;
use crate::trace::RunTrace;

pub const SUMMARY_SCHEMA: &str = "lfc-summary/1";

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub schema: &'static str,
    pub scenario: String,
    pub controller: String,
    /// "inprocess", "lockstep" or "realtime".
    pub mode: String,
    pub stable: bool,
    /// Every area at the end: |df| < 1e-4 pu and |dP_tie| < 1e-3 pu.
    pub regulated: bool,
    pub duration_s: f64,
    pub indices: Indices,
    pub areas: Vec<AreaFigures>,
    pub wall_s: f64,
    pub preset: String,
    pub step_s: f64,
    pub steps: u64,
    /// Spectral radius of the linearised discrete closed loop (< 1: asymptotically stable).
    pub linear_spectral_radius: Option<f64>,
    pub integration: &'static str,
    pub version: &'static str,
    /// Seeded impairments and what they did (present when one is configured).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub impairments: Option<serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nodes: Option<serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transport: Option<serde_json::Value>,
}

pub const INTEGRATION: &str = "exact zero-order-hold discretisation per area at step_s, \
neighbours' df held over the step (RK4 substeps when a nonlinearity is on)";

pub fn summarize(
    scenario: &Scenario,
    trace: &RunTrace,
    mode: &str,
    wall_s: f64,
    linear_spectral_radius: Option<f64>,
) -> Summary {
    let t_end = trace.time_s.last().copied().unwrap_or(0.0);
    let settle_from = scenario
        .disturbances
        .event_times()
        .into_iter()
        .filter(|t| *t <= t_end)
        .fold(0.0, f64::max);
    let areas = area_figures(
        trace,
        settle_from,
        scenario.file.report.settling_band_fraction,
        scenario.file.report.settling_floor_pu,
    );
    let regulated = areas
        .iter()
        .all(|a| a.final_df.abs() < 1e-4 && a.final_tie.abs() < 1e-3);
    Summary {
        schema: SUMMARY_SCHEMA,
        scenario: scenario.name().to_string(),
        controller: trace.controller.clone(),
        mode: mode.to_string(),
        stable: is_stable(trace),
        regulated,
        duration_s: t_end,
        indices: indices(trace),
        areas,
        wall_s,
        preset: scenario.system.preset.clone(),
        step_s: scenario.step_s(),
        steps: scenario.steps,
        linear_spectral_radius,
        integration: INTEGRATION,
        version: env!("CARGO_PKG_VERSION"),
        impairments: impairments(scenario, trace),
        nodes: None,
        transport: None,
    }
}

fn impairments(scenario: &Scenario, trace: &RunTrace) -> Option<serde_json::Value> {
    let imp = &scenario.file.impairments;
    let areas = trace.areas.len();
    let any_fallback = trace
        .network
        .iter()
        .any(|a| a.fallback_steps > 0 || a.stale_steps > 0);
    if imp.is_transparent(areas) && !any_fallback {
        return None;
    }
    let channel = |kind: proto::ChannelKind| {
        let per_area: Vec<&proto::ChannelCounters> = trace
            .network
            .iter()
            .map(|a| &a.channels[kind.index()])
            .collect();
        let mut total = proto::ChannelCounters::default();
        for c in &per_area {
            transport::channel::add_counters(&mut total, c);
        }
        serde_json::json!({
            "spec_all_areas": match kind {
                proto::ChannelKind::Measurement => &imp.measurement,
                proto::ChannelKind::Command => &imp.command,
                proto::ChannelKind::Frequency => &imp.frequency,
            },
            "total": counters_json(&total),
            "per_area": per_area.iter().map(|c| counters_json(c)).collect::<Vec<_>>(),
            "drop_fraction": if total.offered > 0 { total.dropped as f64 / total.offered as f64 } else { 0.0 },
        })
    };
    Some(serde_json::json!({
        "measurement": channel(proto::ChannelKind::Measurement),
        "command": channel(proto::ChannelKind::Command),
        "frequency": channel(proto::ChannelKind::Frequency),
        "per_area_overrides": imp.area.keys().collect::<Vec<_>>(),
        "resilience": scenario.file.resilience,
        "fallbacks": trace.network.iter().enumerate().map(|(i, a)| serde_json::json!({
            "area": i + 1,
            "fallback_steps": a.fallback_steps,
            "episodes": a.fallback_episodes.iter().map(|(s, e)| serde_json::json!({
                "start_s": *s as f64 * trace.step_s,
                "end_s": e.map(|e| e as f64 * trace.step_s),
            })).collect::<Vec<_>>(),
            "controller_stale_steps": a.stale_steps,
            "controller_stale_spells": a.stale_spells,
            "controller_steps_without_data": a.steps_without_data,
        })).collect::<Vec<_>>(),
    }))
}

/// One channel's counters as JSON (field names as in the wire format).
pub fn counters_json(c: &proto::ChannelCounters) -> serde_json::Value {
    serde_json::json!({
        "offered": c.offered,
        "dropped": c.dropped,
        "duplicated": c.duplicated,
        "delayed": c.delayed,
        "delivered": c.delivered,
        "discarded_duplicate": c.discarded_duplicate,
        "discarded_out_of_order": c.discarded_out_of_order,
        "applied_late": c.applied_late,
    })
}

/// The CSV header of a run with `areas` areas.
pub fn csv_header(areas: usize) -> String {
    let mut h = String::from("time_s");
    for i in 1..=areas {
        for name in state_index::NAMES {
            let _ = write!(h, ",a{i}_{name}");
        }
        for name in ["command_pu", "load_pu", "pv_input_pu", "wind_input_pu"] {
            let _ = write!(h, ",a{i}_{name}");
        }
    }
    h
}

/// Writes the time series; floats in Rust's shortest round-trip form, so equal runs give equal
/// bytes and the file reloads to the same f64 values.
pub fn write_csv(path: &Path, trace: &RunTrace) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "{}", csv_header(trace.areas.len()))?;
    let mut line = String::with_capacity(64 * 11 * trace.areas.len());
    for k in 0..trace.len() {
        line.clear();
        let _ = write!(line, "{}", trace.time_s[k]);
        for a in &trace.areas {
            for v in a.states[k] {
                let _ = write!(line, ",{v}");
            }
            for v in [
                a.command_pu[k],
                a.load_pu[k],
                a.pv_input_pu[k],
                a.wind_input_pu[k],
            ] {
                let _ = write!(line, ",{v}");
            }
        }
        writeln!(w, "{line}")?;
    }
    w.flush()
}

/// The index table of one or more summaries, as plain text.
pub fn index_table(summaries: &[&Summary]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<16} {:>6} {:>13} {:>13} {:>13} {:>13} {:>11}",
        "controller", "stable", "ITAE", "IAE", "ITSE", "ISE", "max|df| pu"
    );
    for sm in summaries {
        let max_df = sm.areas.iter().fold(0.0f64, |m, a| m.max(a.max_abs_df));
        let _ = writeln!(
            s,
            "{:<16} {:>6} {:>13.6e} {:>13.6e} {:>13.6e} {:>13.6e} {:>11.4e}",
            sm.controller,
            if sm.stable { "yes" } else { "NO" },
            sm.indices.itae,
            sm.indices.iae,
            sm.indices.itse,
            sm.indices.ise,
            max_df
        );
    }
    s
}

/// Per-area figures of one summary, as plain text.
pub fn area_table(summary: &Summary) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<5} {:>11} {:>11} {:>11} {:>11} {:>10} {:>10}",
        "area", "max|df|", "max|tie|", "final df", "final tie", "settle s", "TV(mu)"
    );
    for a in &summary.areas {
        let settle = a
            .settling_s
            .map(|v| format!("{v:.2}"))
            .unwrap_or_else(|| "-".into());
        let _ = writeln!(
            s,
            "{:<5} {:>11.4e} {:>11.4e} {:>11.3e} {:>11.3e} {:>10} {:>10.4}",
            a.area, a.max_abs_df, a.max_abs_tie, a.final_df, a.final_tie, settle, a.control_tv
        );
    }
    s
}
