//! `coordinator bench-compare BASE NEW`: two `bench.json` files side by side. Each headline
//! figure is shown with the NEW/BASE ratio and whether that is better or worse. Each target
//! is shown with both verdicts. A warning comes first when the two ran on different machines,
//! or when one of them does not say which (bench.json names its machine since 2026-12-19).
//!
//! Within one invocation every figure is a ratio to a baseline run at the same time. Between
//! two invocations the machine's own drift is in every ratio: on this VM, cross-process figures
//! moved 2-3x between days (docs/benchmarks.md). So the report puts the same-invocation
//! ratios (x RK45, fraction of the ceiling, overruns against the bare loop) beside the raw
//! times, and these are the figures to read across invocations.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde_json::Value;

/// Which direction of a figure is an improvement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Better {
    Higher,
    Lower,
}

/// One headline figure of both files.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureRow {
    pub label: &'static str,
    pub unit: &'static str,
    pub better: Better,
    pub base: Option<f64>,
    pub new: Option<f64>,
}

impl FigureRow {
    /// NEW / BASE, when both are finite and BASE is not zero; 1 when both are zero (0 overruns
    /// against 0 is the same figure, which a quiet machine gives).
    pub fn ratio(&self) -> Option<f64> {
        match (self.base, self.new) {
            (Some(b), Some(n)) if b != 0.0 => Some(n / b),
            (Some(b), Some(n)) if b == 0.0 && n == 0.0 => Some(1.0),
            _ => None,
        }
    }

    /// "better", "worse" or "~" (within 5 %). From zero to something there is no ratio, but
    /// there is a direction.
    pub fn verdict(&self) -> &'static str {
        match self.ratio() {
            None => match (self.base, self.new) {
                (Some(b), Some(n)) if (n > b) == (self.better == Better::Higher) => "better",
                (Some(_), Some(_)) => "worse",
                _ => "",
            },
            Some(r) if (r - 1.0).abs() <= 0.05 => "~",
            Some(r) if (r > 1.0) == (self.better == Better::Higher) => "better",
            Some(_) => "worse",
        }
    }
}

/// A target of either file with its verdict in each (`None`: not run, or not judged).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetRow {
    pub name: String,
    pub base: Option<bool>,
    pub new: Option<bool>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub base_machine: Option<String>,
    pub new_machine: Option<String>,
    /// `Some(true)`: the same CPU, caches and CPU count; `None`: a file does not say.
    pub same_machine: Option<bool>,
    pub base_commit: Option<String>,
    pub new_commit: Option<String>,
    /// The Cargo profile of each file's binaries (bench.json has it since 2026-12-20).
    pub base_profile: Option<String>,
    pub new_profile: Option<String>,
    pub figures: Vec<FigureRow>,
    pub targets: Vec<TargetRow>,
}

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    let mut cur = v;
    for p in path {
        cur = cur.get(*p)?;
    }
    cur.as_f64().filter(|x| x.is_finite())
}

/// The lockstep row of `areas`, recording `record`, pinned, stepped in callbacks, in the
/// bench's own scheduling class.
fn lockstep_row<'a>(bench: &'a Value, areas: u64, record: &str) -> Option<&'a Value> {
    lockstep_row_in(bench, areas, record, "areas", "inherit")
}

/// A lockstep row stepped in callbacks, placed by `cpu_affinity` ("areas": pinned, "none":
/// unpinned) and in `scheduling` ("inherit" or "fifo"; reports before 2026-12-20 have only
/// "inherit" rows, without the field). A skipped row has no figures.
fn lockstep_row_in<'a>(
    bench: &'a Value,
    areas: u64,
    record: &str,
    cpu_affinity: &str,
    scheduling: &str,
) -> Option<&'a Value> {
    bench["lockstep"].as_array()?.iter().find(|r| {
        r["areas"].as_u64() == Some(areas)
            && r["record"] == record
            && r["cpu_affinity"] == cpu_affinity
            && r["dispatch"] == "auto"
            && r["scheduling"]["setting"].as_str().unwrap_or("inherit") == scheduling
            && r["skipped"].is_null()
    })
}

/// The judged realtime row at `hz` in `scheduling` ("inherit" or "fifo"): not the
/// `dispatch = "thread"` comparison row (reports before 2026-12-20 have no `judged`).
fn realtime_row<'a>(bench: &'a Value, hz: f64, scheduling: &str) -> Option<&'a Value> {
    bench["realtime"].as_array()?.iter().find(|r| {
        r["control_hz"].as_f64() == Some(hz)
            && r["scheduling"]["setting"] == scheduling
            && r["judged"] != false
    })
}

/// What identifies the hardware: the CPU, its caches and how many there are (not the kernel,
/// the memory or the load).
fn hardware(bench: &Value) -> Option<Value> {
    let m = bench.get("machine")?;
    Some(serde_json::json!([
        m["cpu"]["vendor"],
        m["cpu"]["model_name"],
        m["cpu"]["family"],
        m["cpu"]["model"],
        m["caches"],
        m["logical_cpus"],
    ]))
}

type Getter = fn(&Value) -> Option<f64>;

/// The headline figures: label, unit, direction, and where each is in bench.json.
const FIGURES: &[(&str, &str, Better, Getter)] = &[
    (
        "kernel entry and exit (getppid), at the start",
        "ns",
        Better::Lower,
        |b| num(b, &["machine_kernel_entry_ns", "start"]),
    ),
    (
        "in-process GITSMC, paper scenario",
        "ms",
        Better::Lower,
        |b| num(b, &["inprocess", "times", "gitsmc_s"]).map(|s| s * 1e3),
    ),
    ("in-process PI, paper scenario", "ms", Better::Lower, |b| {
        num(b, &["inprocess", "times", "pi_s"]).map(|s| s * 1e3)
    }),
    ("GITSMC faster than scipy RK45", "x", Better::Higher, |b| {
        num(b, &["inprocess", "peer_over_ours", "gitsmc_RK45_over_ours"])
    }),
    ("PI faster than scipy LSODA", "x", Better::Higher, |b| {
        num(b, &["inprocess", "peer_over_ours", "pi_LSODA_over_ours"])
    }),
    ("scaling exponent 64 -> 1024", "", Better::Lower, |b| {
        num(b, &["scaling", "exponent_64_1024_lsq"])
    }),
    (
        "simulate at 1024 areas",
        "ns/area-step",
        Better::Lower,
        |b| {
            b["scaling"]["runs"]
                .as_array()?
                .iter()
                .find(|r| r["areas"].as_u64() == Some(1024))
                .and_then(|r| num(r, &["ns_per_area_step"]))
        },
    ),
    ("recorder, per message", "us", Better::Lower, |b| {
        num(b, &["recorder", "direct_us_per_message"])
    }),
    ("Monte Carlo, all threads", "runs/s", Better::Higher, |b| {
        num(b, &["batch", "runs_per_s_all_threads"])
    }),
    (
        "ping-pong RTT p50, in callbacks, unpinned",
        "us",
        Better::Lower,
        |b| num(b, &["pingpong", "in_callbacks", "rtt_p50_s"]).map(|s| s * 1e6),
    ),
    (
        "ping-pong RTT p50, in callbacks, one CPU",
        "us",
        Better::Lower,
        |b| num(b, &["pingpong", "in_callbacks_same_cpu", "rtt_p50_s"]).map(|s| s * 1e6),
    ),
    (
        "CPU per delivery, zenoh, crowded",
        "us",
        Better::Lower,
        |b| {
            num(
                b,
                &["pingpong", "delivery_cpu_us", "zenoh_in_callbacks_crowded"],
            )
        },
    ),
    (
        "CPU per delivery, raw TCP, crowded",
        "us",
        Better::Lower,
        |b| num(b, &["pingpong", "delivery_cpu_us", "raw_tcp_crowded"]),
    ),
    (
        "lockstep 4 areas, default",
        "steps/s",
        Better::Higher,
        |b| lockstep_row(b, 4, "auto").and_then(over_coordinator_wall),
    ),
    (
        "lockstep 4 areas, default, by the plants' clocks (since 2026-12-24)",
        "steps/s",
        Better::Higher,
        |b| {
            lockstep_row(b, 4, "auto")
                .filter(|r| r.get("control_steps_per_s_over_coordinator_wall").is_some())
                .and_then(|r| num(r, &["control_steps_per_s"]))
        },
    ),
    (
        "lockstep 4 areas, default, of crowded ceiling",
        "",
        Better::Higher,
        |b| lockstep_row(b, 4, "auto").and_then(|r| num(r, &["fraction_of_crowded_zenoh_ceiling"])),
    ),
    (
        "lockstep 4 areas, scheduling = fifo",
        "steps/s",
        Better::Higher,
        |b| lockstep_row_in(b, 4, "auto", "areas", "fifo").and_then(over_coordinator_wall),
    ),
    (
        "lockstep 4 areas, unpinned",
        "steps/s",
        Better::Higher,
        |b| lockstep_row_in(b, 4, "auto", "none", "inherit").and_then(over_coordinator_wall),
    ),
    (
        "lockstep 4 areas, record = all",
        "steps/s",
        Better::Higher,
        |b| lockstep_row(b, 4, "all").and_then(over_coordinator_wall),
    ),
    (
        "lockstep 16 areas, default",
        "steps/s",
        Better::Higher,
        |b| lockstep_row(b, 16, "auto").and_then(over_coordinator_wall),
    ),
    (
        "lockstep 2 areas, default, by the plants' clocks (since 2026-12-25)",
        "steps/s",
        Better::Higher,
        |b| lockstep_row(b, 2, "auto").and_then(|r| num(r, &["control_steps_per_s"])),
    ),
    (
        "lockstep deliveries per second, 4 areas, default (since 2026-12-25)",
        "/s",
        Better::Higher,
        |b| {
            num(
                b,
                &[
                    "lockstep_deliveries_per_s_by_areas",
                    "4",
                    "deliveries_per_s",
                ],
            )
        },
    ),
    (
        "realtime 100 Hz, p99 over paced ping-pong p99",
        "x",
        Better::Lower,
        |b| {
            realtime_row(b, 100.0, "inherit")
                .and_then(|r| num(r, &["latency_p99_ratio_to_paced_pingpong_p99"]))
        },
    ),
    ("realtime 1 kHz, overruns per 10k", "", Better::Lower, |b| {
        realtime_row(b, 1000.0, "inherit").and_then(|r| num(r, &["overruns_per_10k_periods"]))
    }),
    (
        "realtime 1 kHz, bare loop's overruns per 10k",
        "",
        Better::Lower,
        |b| {
            realtime_row(b, 1000.0, "inherit")
                .and_then(|r| num(r, &["bare_sleep_loop", "overruns_per_10k_periods"]))
        },
    ),
    (
        "realtime 1 kHz, p99 over paced ping-pong p99",
        "x",
        Better::Lower,
        |b| {
            realtime_row(b, 1000.0, "inherit")
                .and_then(|r| num(r, &["latency_p99_ratio_to_paced_pingpong_p99"]))
        },
    ),
    (
        "realtime 1 kHz, scheduling = fifo, overruns per 10k",
        "",
        Better::Lower,
        |b| realtime_row(b, 1000.0, "fifo").and_then(|r| num(r, &["overruns_per_10k_periods"])),
    ),
    (
        "realtime 1 kHz, scheduling = fifo, p99 over paced ping-pong p99",
        "x",
        Better::Lower,
        |b| {
            realtime_row(b, 1000.0, "fifo")
                .and_then(|r| num(r, &["latency_p99_ratio_to_paced_pingpong_p99"]))
        },
    ),
    (
        "largest node RSS, lockstep 4 areas",
        "MB",
        Better::Lower,
        |b| num(b, &["cost", "lockstep_4", "peak_rss_max_node_mb"]),
    ),
];

/// A lockstep row's steps/s over the coordinator's wall: the one definition every report has
/// (`control_steps_per_s` was that until 2026-12-24, and is over the plants' stepping since).
fn over_coordinator_wall(row: &Value) -> Option<f64> {
    num(row, &["control_steps_per_s_over_coordinator_wall"])
        .or_else(|| num(row, &["control_steps_per_s"]))
}

/// Both files' figures and targets.
pub fn compare(base: &Value, new: &Value) -> Comparison {
    let figures = FIGURES
        .iter()
        .map(|(label, unit, better, get)| FigureRow {
            label,
            unit,
            better: *better,
            base: get(base),
            new: get(new),
        })
        .collect();
    let verdicts = |bench: &Value| -> Vec<(String, Option<bool>)> {
        bench["targets"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|t| Some((t["target"].as_str()?.to_string(), t["pass"].as_bool())))
            .collect()
    };
    let (base_targets, new_targets) = (verdicts(base), verdicts(new));
    let mut targets: Vec<TargetRow> = base_targets
        .iter()
        .map(|(name, pass)| TargetRow {
            name: name.clone(),
            base: *pass,
            new: new_targets
                .iter()
                .find(|(n, _)| n == name)
                .and_then(|t| t.1),
        })
        .collect();
    for (name, pass) in &new_targets {
        if !targets.iter().any(|t| &t.name == name) {
            targets.push(TargetRow {
                name: name.clone(),
                base: None,
                new: *pass,
            });
        }
    }
    let summary = |b: &Value| b["machine_summary"].as_str().map(str::to_string);
    let commit = |b: &Value| {
        b["build"]["git_commit_of_working_directory"]
            .as_str()
            .map(str::to_string)
    };
    // The profile-guided build is a different build: it is named beside the Cargo profile so
    // that a comparison of one with the other is warned about like release against release-nolto.
    let profile = |b: &Value| {
        b["build"]["profile"]
            .as_str()
            .map(|p| match b["build"]["pgo_profile"].as_str() {
                // A profile that matched none of the binaries' functions made no difference
                // to them, and the comparison should say so (pgo/README.md).
                Some(pgo) if b["build"]["pgo_check"]["status"] == "does not match" => {
                    format!("{p} + PGO ({pgo}, which does not match the binaries)")
                }
                Some(pgo) => format!("{p} + PGO ({pgo})"),
                None => p.to_string(),
            })
    };
    Comparison {
        base_machine: summary(base),
        new_machine: summary(new),
        same_machine: match (hardware(base), hardware(new)) {
            (Some(a), Some(b)) => Some(a == b),
            _ => None,
        },
        base_commit: commit(base),
        new_commit: commit(new),
        base_profile: profile(base),
        new_profile: profile(new),
        figures,
        targets,
    }
}

/// The report as text.
pub fn render(c: &Comparison, base_name: &str, new_name: &str) -> String {
    let mut out = String::new();
    let unknown = "(not recorded: bench.json names its machine since 2026-12-19)";
    match c.same_machine {
        Some(true) => out.push_str(&format!(
            "same machine: {}\n",
            c.new_machine.as_deref().unwrap_or("?")
        )),
        Some(false) => out.push_str(&format!(
            "WARNING: different machines; every ratio below mixes the host with the code\n  \
             base: {}\n  new:  {}\n",
            c.base_machine.as_deref().unwrap_or("?"),
            c.new_machine.as_deref().unwrap_or("?")
        )),
        None => out.push_str(&format!(
            "WARNING: cannot tell whether the machines are the same\n  base: {}\n  new:  {}\n",
            c.base_machine.as_deref().unwrap_or(unknown),
            c.new_machine.as_deref().unwrap_or(unknown)
        )),
    }
    if let (Some(a), Some(b)) = (&c.base_profile, &c.new_profile) {
        if a != b {
            // What differs decides what the difference is known to be worth.
            let cargo_profile = |p: &str| p.split(" + PGO").next().unwrap_or(p).to_string();
            let why = if cargo_profile(a) != cargo_profile(b) {
                "the networked figures move by 10-30 % with the release profile's LTO alone"
            } else {
                "the lockstep figures moved 1.12-1.54x with PGO against none, in alternating \
                 pairs (2026-12-21)"
            };
            out.push_str(&format!(
                "WARNING: different build profiles (base {a}, new {b}); {why}\n"
            ));
        }
    }
    let profile = |p: &Option<String>| {
        p.as_deref()
            .map_or(String::new(), |p| format!(", profile {p}"))
    };
    out.push_str(&format!(
        "base: {base_name} ({}{})\nnew:  {new_name} ({}{})\n\n",
        c.base_commit.as_deref().unwrap_or("commit not recorded"),
        profile(&c.base_profile),
        c.new_commit.as_deref().unwrap_or("commit not recorded"),
        profile(&c.new_profile)
    ));
    let show = |v: Option<f64>| match v {
        None => "-".to_string(),
        Some(x) if x.abs() >= 100.0 => format!("{x:.0}"),
        Some(x) if x.abs() >= 1.0 => format!("{x:.2}"),
        Some(x) => format!("{x:.3}"),
    };
    let labels: Vec<String> = c
        .figures
        .iter()
        .map(|f| {
            if f.unit.is_empty() {
                f.label.to_string()
            } else {
                format!("{} ({})", f.label, f.unit)
            }
        })
        .collect();
    // As wide as the longest label, so that the numbers stay in their columns.
    let width = labels
        .iter()
        .map(|l| l.chars().count())
        .max()
        .unwrap_or(0)
        .max(50);
    out.push_str(&format!(
        "{:<width$} {:>12} {:>12} {:>9}  {}\n",
        "figure", "base", "new", "new/base", ""
    ));
    for (f, label) in c.figures.iter().zip(&labels) {
        out.push_str(&format!(
            "{:<width$} {:>12} {:>12} {:>9}  {}\n",
            label,
            show(f.base),
            show(f.new),
            f.ratio().map_or("-".to_string(), |r| format!("{r:.2}x")),
            f.verdict()
        ));
    }
    out.push_str("\ntargets (base -> new):\n");
    let mark = |p: Option<bool>| match p {
        Some(true) => "PASS",
        Some(false) => "FAIL",
        None => " -  ",
    };
    for t in &c.targets {
        out.push_str(&format!(
            "[{} -> {}] {}\n",
            mark(t.base),
            mark(t.new),
            t.name
        ));
    }
    out
}

fn read_bench(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    match v["schema"].as_str() {
        Some("lfc-bench/1") => Ok(v),
        other => bail!(
            "{}: field schema is {:?}; expected \"lfc-bench/1\" (a bench.json of `coordinator bench`)",
            path.display(),
            other
        ),
    }
}

/// `coordinator bench-compare BASE NEW`.
pub fn cmd_bench_compare(base: &Path, new: &Path) -> Result<()> {
    let (b, n) = (read_bench(base)?, read_bench(new)?);
    crate::out!(
        "{}",
        render(
            &compare(&b, &n),
            &base.display().to_string(),
            &new.display().to_string()
        )
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn bench(gitsmc_s: f64, steps_per_s: f64, l2_kib: u64, pass: bool) -> Value {
        json!({
            "schema": "lfc-bench/1",
            "machine_summary": format!("CPU X, L2 {l2_kib} KiB"),
            "machine": {"cpu": {"vendor": "V", "model_name": "X", "family": 25, "model": 1},
                        "caches": [{"level": 2, "size_kib": l2_kib}], "logical_cpus": 2},
            "build": {"git_commit_of_working_directory": "abc"},
            "inprocess": {"times": {"gitsmc_s": gitsmc_s}},
            "lockstep": [
                {"areas": 4, "record": "all", "cpu_affinity": "areas", "dispatch": "auto",
                 "control_steps_per_s": 1.0},
                {"areas": 4, "record": "auto", "cpu_affinity": "none", "dispatch": "auto",
                 "control_steps_per_s": 2.0},
                {"areas": 4, "record": "auto", "cpu_affinity": "areas", "dispatch": "auto",
                 "scheduling": {"setting": "fifo"}, "control_steps_per_s": 2.0 * steps_per_s},
                {"areas": 4, "record": "auto", "cpu_affinity": "areas", "dispatch": "auto",
                 "scheduling": {"setting": "inherit"}, "control_steps_per_s": steps_per_s},
            ],
            "realtime": [
                {"control_hz": 1000.0, "scheduling": {"setting": "inherit"}, "judged": false,
                 "overruns_per_10k_periods": 500.0},
                {"control_hz": 1000.0, "scheduling": {"setting": "inherit"}, "judged": true,
                 "overruns_per_10k_periods": 100.0},
                {"control_hz": 1000.0, "scheduling": {"setting": "fifo"}, "judged": true,
                 "overruns_per_10k_periods": 10.0,
                 "latency_p99_ratio_to_paced_pingpong_p99": 0.5},
            ],
            "targets": [{"target": "lockstep 4 areas >= 5,000 control steps/s", "pass": pass}],
        })
    }

    fn row<'a>(c: &'a Comparison, label: &str) -> &'a FigureRow {
        c.figures.iter().find(|f| f.label == label).unwrap()
    }

    #[test]
    fn figures_are_paired_with_their_direction_and_the_default_lockstep_row() {
        let c = compare(
            &bench(0.040, 2000.0, 512, false),
            &bench(0.020, 5000.0, 512, true),
        );
        assert_eq!(c.same_machine, Some(true));
        let gitsmc = row(&c, "in-process GITSMC, paper scenario");
        assert_eq!((gitsmc.base, gitsmc.new), (Some(40.0), Some(20.0)));
        assert_eq!(gitsmc.verdict(), "better");
        // The pinned default row, not the unpinned one, "all" or the SCHED_FIFO one.
        let lockstep = row(&c, "lockstep 4 areas, default");
        assert_eq!((lockstep.base, lockstep.new), (Some(2000.0), Some(5000.0)));
        assert_eq!(lockstep.verdict(), "better");
        let fifo = row(&c, "lockstep 4 areas, scheduling = fifo");
        assert_eq!((fifo.base, fifo.new), (Some(4000.0), Some(10000.0)));
        // A report without the field has only rows in the bench's own class; a skipped row
        // has no figure.
        let mut old = bench(0.040, 2000.0, 512, false);
        for r in old["lockstep"].as_array_mut().unwrap() {
            r.as_object_mut().unwrap().remove("scheduling");
        }
        old["lockstep"][2] = json!({"areas": 4, "record": "auto", "cpu_affinity": "areas",
            "dispatch": "auto", "scheduling": {"setting": "fifo"}, "skipped": "EPERM"});
        let c_old = compare(&old, &bench(0.020, 5000.0, 512, true));
        assert_eq!(row(&c_old, "lockstep 4 areas, default").base, Some(2000.0));
        assert_eq!(
            row(&c_old, "lockstep 4 areas, scheduling = fifo").base,
            None
        );
        // Since 2026-12-24 a row's control_steps_per_s is over the plants' stepping: rows
        // compare over the coordinator's wall, the one definition both reports have.
        let mut stepping = bench(0.020, 5000.0, 512, true);
        stepping["lockstep"][3]["control_steps_per_s"] = json!(5200.0);
        stepping["lockstep"][3]["control_steps_per_s_over_coordinator_wall"] = json!(5000.0);
        let c_new = compare(&bench(0.040, 2000.0, 512, false), &stepping);
        let lockstep = row(&c_new, "lockstep 4 areas, default");
        assert_eq!((lockstep.base, lockstep.new), (Some(2000.0), Some(5000.0)));
        let clocks = row(
            &c_new,
            "lockstep 4 areas, default, by the plants' clocks (since 2026-12-24)",
        );
        assert_eq!((clocks.base, clocks.new), (None, Some(5200.0)));
        let unpinned = row(&c, "lockstep 4 areas, unpinned");
        assert_eq!((unpinned.base, unpinned.new), (Some(2.0), Some(2.0)));
        let all = row(&c, "lockstep 4 areas, record = all");
        assert_eq!(all.verdict(), "~");
        // The judged realtime rows, each in its own class: not the node-thread row.
        let rt = row(&c, "realtime 1 kHz, overruns per 10k");
        assert_eq!((rt.base, rt.new), (Some(100.0), Some(100.0)));
        let rt_fifo = row(&c, "realtime 1 kHz, scheduling = fifo, overruns per 10k");
        assert_eq!((rt_fifo.base, rt_fifo.new), (Some(10.0), Some(10.0)));
        let p99_fifo = row(
            &c,
            "realtime 1 kHz, scheduling = fifo, p99 over paced ping-pong p99",
        );
        assert_eq!(p99_fifo.new, Some(0.5));
        // Where the bench may not use SCHED_FIFO the row is skipped: no figure.
        old["realtime"][2] = json!({"control_hz": 1000.0, "scheduling": "fifo",
            "skipped": "EPERM"});
        let c_old = compare(&old, &bench(0.020, 5000.0, 512, true));
        assert_eq!(
            row(
                &c_old,
                "realtime 1 kHz, scheduling = fifo, overruns per 10k"
            )
            .base,
            None
        );
        // Absent on both sides: no ratio, no verdict.
        let rss = row(&c, "largest node RSS, lockstep 4 areas");
        assert_eq!((rss.ratio(), rss.verdict()), (None, ""));
        // Zero against zero is the same figure; from zero to something has a direction only.
        let zero = |base, new| FigureRow {
            label: "overruns",
            unit: "",
            better: Better::Lower,
            base: Some(base),
            new: Some(new),
        };
        assert_eq!(
            (zero(0.0, 0.0).ratio(), zero(0.0, 0.0).verdict()),
            (Some(1.0), "~")
        );
        assert_eq!(
            (zero(0.0, 3.0).ratio(), zero(0.0, 3.0).verdict()),
            (None, "worse")
        );
        assert_eq!(zero(3.0, 0.0).verdict(), "better");
        assert_eq!(
            c.targets,
            vec![TargetRow {
                name: "lockstep 4 areas >= 5,000 control steps/s".into(),
                base: Some(false),
                new: Some(true)
            }]
        );
        let text = render(&c, "a.json", "b.json");
        assert!(
            text.starts_with("same machine: CPU X, L2 512 KiB\n"),
            "{text}"
        );
        assert!(text.contains("[FAIL -> PASS] lockstep 4 areas"), "{text}");
        let slower = compare(
            &bench(0.020, 5000.0, 512, true),
            &bench(0.040, 2000.0, 512, true),
        );
        assert_eq!(
            row(&slower, "in-process GITSMC, paper scenario").verdict(),
            "worse"
        );
        assert_eq!(row(&slower, "lockstep 4 areas, default").verdict(), "worse");
    }

    #[test]
    fn different_or_unnamed_machines_are_warned_about_first() {
        let c = compare(
            &bench(0.04, 2000.0, 2048, true),
            &bench(0.04, 2000.0, 512, true),
        );
        assert_eq!(c.same_machine, Some(false));
        let text = render(&c, "a.json", "b.json");
        assert!(text.starts_with("WARNING: different machines"), "{text}");
        assert!(text.contains("base: CPU X, L2 2048 KiB"), "{text}");
        let mut old = bench(0.04, 2000.0, 512, true);
        old.as_object_mut().unwrap().remove("machine");
        old.as_object_mut().unwrap().remove("machine_summary");
        let c = compare(&old, &bench(0.04, 2000.0, 512, true));
        assert_eq!(c.same_machine, None);
        let text = render(&c, "a.json", "b.json");
        assert!(text.starts_with("WARNING: cannot tell"), "{text}");
        assert!(text.contains("not recorded"), "{text}");
    }

    #[test]
    fn different_build_profiles_are_warned_about_and_each_file_names_its_own() {
        let with_profile = |p: &str| {
            let mut b = bench(0.04, 2000.0, 512, true);
            b["build"]["profile"] = json!(p);
            b
        };
        let c = compare(&with_profile("release-nolto"), &with_profile("release"));
        let text = render(&c, "a.json", "b.json");
        assert!(
            text.contains("WARNING: different build profiles (base release-nolto, new release); the networked figures move by 10-30 % with the release profile's LTO alone"),
            "{text}"
        );
        assert!(
            text.contains("base: a.json (abc, profile release-nolto)"),
            "{text}"
        );
        let same = render(
            &compare(&with_profile("release"), &with_profile("release")),
            "a.json",
            "b.json",
        );
        assert!(!same.contains("different build profiles"), "{same}");
        // A profile-guided build is a different build of the same Cargo profile.
        let mut pgo = with_profile("release");
        pgo["build"]["pgo_profile"] = json!("pgo/lfc.profdata 4eca6277");
        let text = render(&compare(&with_profile("release"), &pgo), "a.json", "b.json");
        assert!(
            text.contains(
                "WARNING: different build profiles (base release, new release + PGO (pgo/lfc.profdata 4eca6277)); the lockstep figures moved 1.12-1.54x with PGO"
            ),
            "{text}"
        );
        // A profile that pgo-check found matching none of the binaries' functions is named so.
        let mut unmatched = pgo.clone();
        unmatched["build"]["pgo_check"] = json!({"status": "does not match", "detail": "0 of 9"});
        let text = render(&compare(&pgo, &unmatched), "a.json", "b.json");
        assert!(
            text.contains(
                "new release + PGO (pgo/lfc.profdata 4eca6277, which does not match the binaries)"
            ),
            "{text}"
        );
        // Files from before 2026-12-20 do not say: no warning, no profile shown.
        let old = render(
            &compare(&bench(0.04, 2000.0, 512, true), &with_profile("release")),
            "a.json",
            "b.json",
        );
        assert!(!old.contains("different build profiles"), "{old}");
        assert!(old.contains("base: a.json (abc)\n"), "{old}");
    }

    #[test]
    fn a_file_that_is_not_a_bench_report_is_refused_with_its_name_and_field() {
        let dir = std::env::temp_dir().join(format!("lfc-bench-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("summary.json");
        std::fs::write(&path, r#"{"schema": "lfc-summary/1"}"#).unwrap();
        let err = read_bench(&path).unwrap_err().to_string();
        assert!(
            err.contains("summary.json") && err.contains("field schema"),
            "{err}"
        );
        assert!(err.contains("lfc-bench/1"), "{err}");
        std::fs::write(&path, "not json").unwrap();
        let err = format!("{:#}", read_bench(&path).unwrap_err());
        assert!(err.contains("summary.json: not JSON"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
