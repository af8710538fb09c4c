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
    /// Every area at the end: |df| < 1e-4 pu and |dP_tie| < 1e-3 pu. It judges the end
    /// state only: read it with `areas_on_command_fallback_at_end`.
    pub regulated: bool,
    /// Areas (1-based) whose plant stepped with the mu = 0 command fallback at the last step:
    /// their controller was out of the loop at the end (its commands timed out or were refused
    /// by the plant's bound), so `regulated` then describes the grid without it.
    pub areas_on_command_fallback_at_end: Vec<usize>,
    pub duration_s: f64,
    pub indices: Indices,
    pub areas: Vec<AreaFigures>,
    pub wall_s: f64,
    /// The preset the areas' parameters started from (`system.preset`).
    pub preset: String,
    /// The grid's tie lines as run: the preset's, or the scenario's `[[system.tie_line]]`.
    pub tie_lines: Vec<crate::scenario::TieLineSpec>,
    pub step_s: f64,
    /// Steps in the trace: `steps_planned` unless the run ended early.
    pub steps: u64,
    pub steps_planned: u64,
    /// False when the run ended before its last step (Ctrl-C, a node lost): `stable`,
    /// `regulated` and the indices then judge only the part that ran.
    pub complete: bool,
    /// Why an incomplete run ended ("interrupted", or the failure).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<String>,
    /// Spectral radius of the linearised discrete closed loop (< 1: asymptotically stable).
    pub linear_spectral_radius: Option<f64>,
    pub integration: &'static str,
    /// The crate version (also in `provenance`, kept here for readers of `lfc-summary/1`).
    pub version: &'static str,
    /// Build, command line, start time, `--set` and noise seed (crate::provenance).
    pub provenance: crate::provenance::Provenance,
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
    let areas_on_command_fallback_at_end = trace
        .network
        .iter()
        .enumerate()
        .filter(|(_, a)| {
            a.fallback_episodes
                .last()
                .is_some_and(|(_, end)| end.is_none())
        })
        .map(|(i, _)| i + 1)
        .collect();
    Summary {
        schema: SUMMARY_SCHEMA,
        scenario: scenario.name().to_string(),
        controller: trace.controller.clone(),
        mode: mode.to_string(),
        stable: is_stable(trace),
        regulated,
        areas_on_command_fallback_at_end,
        duration_s: t_end,
        indices: indices(trace),
        areas,
        wall_s,
        preset: scenario.system.preset.clone(),
        tie_lines: crate::scenario::tie_line_specs_of(&scenario.system.tie_lines),
        step_s: scenario.step_s(),
        steps: trace.len().saturating_sub(1) as u64,
        steps_planned: scenario.steps,
        complete: trace.len().saturating_sub(1) as u64 == scenario.steps,
        stop_reason: None,
        linear_spectral_radius,
        integration: INTEGRATION,
        version: env!("CARGO_PKG_VERSION"),
        provenance: crate::provenance::Provenance::of(scenario),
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

/// Writes the time series. Values are in Rust's shortest round-trip form with an exponent only
/// where it is shorter (`0.8`, `-0.00481527538148623`, `2.08e-38`, and `0` for either zero),
/// which pandas, numpy, MATLAB and Excel read: equal runs give equal bytes and the file reloads
/// to the same f64 values. Rust's `{}` never uses an exponent, so a value near 1e-38 took 56
/// characters; `{:e}` everywhere made `0.8` read `8e-1` and the file no smaller. The time is the step index times
/// `step_s`, printed with the decimals `step_s` needs (`0.35`, not `0.35000000000000003`).
pub fn write_csv(path: &Path, trace: &RunTrace) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "{}", csv_header(trace.areas.len()))?;
    let decimals = time_decimals(trace.step_s);
    let mut line = String::with_capacity(24 * 11 * trace.areas.len());
    for k in 0..trace.len() {
        line.clear();
        push_time(&mut line, trace.time_s[k], decimals);
        for a in &trace.areas {
            for v in a.states[k] {
                push_value(&mut line, v);
            }
            for v in [
                a.command_pu[k],
                a.load_pu[k],
                a.pv_input_pu[k],
                a.wind_input_pu[k],
            ] {
                push_value(&mut line, v);
            }
        }
        writeln!(w, "{line}")?;
    }
    w.flush()
}

/// The decimals of `step_s` in its shortest form (0.01: 2), None when it is not a usable step.
fn time_decimals(step_s: f64) -> Option<usize> {
    if !(step_s.is_finite() && step_s > 0.0) {
        return None;
    }
    let text = format!("{step_s}");
    Some(text.split_once('.').map_or(0, |(_, f)| f.len()))
}

/// A time stamp with `decimals` decimals, trailing zeros trimmed (`0.35`, `1`).
fn push_time(line: &mut String, t: f64, decimals: Option<usize>) {
    let Some(decimals) = decimals.filter(|_| t.is_finite()) else {
        let _ = write!(line, "{t:e}");
        return;
    };
    let start = line.len();
    let _ = write!(line, "{t:.decimals$}");
    if line[start..].contains('.') {
        let end = line.trim_end_matches('0').trim_end_matches('.').len();
        line.truncate(end);
    }
    if &line[start..] == "-0" {
        line.truncate(start);
        line.push('0');
    }
}

/// `,value`: shortest round-trip form (`{:?}`: an exponent below 1e-4 and from 1e16), `0` for
/// -0 and 0.
fn push_value(line: &mut String, v: f64) {
    if v == 0.0 {
        line.push_str(",0");
    } else {
        let _ = write!(line, ",{v:?}");
    }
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
    // A grid whose areas run different laws says which ran where.
    let mixed = summary
        .areas
        .windows(2)
        .any(|w| w[0].controller != w[1].controller);
    let law = |name: &str| {
        if mixed {
            format!(" {name:<7}")
        } else {
            String::new()
        }
    };
    let _ = writeln!(
        s,
        "{:<5}{} {:>11} {:>11} {:>11} {:>11} {:>10} {:>10}",
        "area",
        law("law"),
        "max|df|",
        "max|tie|",
        "final df",
        "final tie",
        "settle s",
        "TV(mu)"
    );
    for a in &summary.areas {
        // On the step grid: to the step's precision (the JSON keeps the f64).
        let settle = a
            .settling_s
            .map(|v| format!("{v:.*}", crate::output::decimals_for(summary.step_s)))
            .unwrap_or_else(|| "-".into());
        let _ = writeln!(
            s,
            "{:<5}{} {:>11.4e} {:>11.4e} {:>11.3e} {:>11.3e} {:>10} {:>10.4}",
            a.area,
            law(&a.controller),
            a.max_abs_df,
            a.max_abs_tie,
            a.final_df,
            a.final_tie,
            settle,
            a.control_tv
        );
    }
    if !summary.areas_on_command_fallback_at_end.is_empty() {
        let list: Vec<String> = summary
            .areas_on_command_fallback_at_end
            .iter()
            .map(|a| a.to_string())
            .collect();
        let _ = writeln!(
            s,
            "controller out of the loop at the end (the plant's mu = 0 command fallback) in area{} {}",
            if list.len() > 1 { "s" } else { "" },
            list.join(", ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_values_are_short_and_round_trip() {
        for v in [
            2.08e-38,
            -4.81527538148623e-3,
            0.8,
            1.0,
            -1.5e300,
            f64::MIN_POSITIVE,
        ] {
            let mut s = String::new();
            push_value(&mut s, v);
            assert_eq!(s[1..].parse::<f64>().unwrap().to_bits(), v.to_bits(), "{s}");
        }
        let mut s = String::new();
        push_value(&mut s, -0.0);
        push_value(&mut s, 2.08e-38);
        push_value(&mut s, 0.8);
        push_value(&mut s, -4.81527538148623e-3);
        assert_eq!(s, ",0,2.08e-38,0.8,-0.00481527538148623");
    }

    #[test]
    fn csv_time_has_the_decimals_of_the_step() {
        let stamp = |k: u32, h: f64| {
            let mut s = String::new();
            push_time(&mut s, f64::from(k) * h, time_decimals(h));
            s
        };
        assert_eq!(f64::from(35) * 0.01, 0.35000000000000003);
        assert_eq!(stamp(35, 0.01), "0.35");
        assert_eq!(stamp(0, 0.01), "0");
        assert_eq!(stamp(100, 0.01), "1");
        assert_eq!(stamp(40_000, 0.01), "400");
        assert_eq!(stamp(3, 0.25), "0.75");
        assert_eq!(stamp(7, 2.0), "14");
        assert_eq!(stamp(3, 1e-7), "0.0000003");
    }
}
