//! `coordinator export-model` and `coordinator bench` (issue 6): the model as data for peer
//! tools, and one invocation that measures every speed figure beside its baseline.
//!
//! - [`export_model`]: per area the continuous-time `A` (7x7), `B`, `E`, the neighbours with
//!   `2 pi T_ij`, the step, the disturbance schedule as change points per step, and both laws'
//!   parameters (PI gains; the GITSMC surface row and everything `Gitsmc::command` uses), plus
//!   the indices of our own `simulate` for the agreement check. Before writing, the export
//!   replays the scenario from the exported numbers alone (its own loop, below) and refuses if
//!   that replay does not reproduce `simulate`'s indices: a scenario with a feature the export
//!   does not describe (nonlinearities, delays, loss, sampled AGC ...) is refused, not
//!   misdescribed.
//! - [`cmd_bench`]: in-process paper scenario (GITSMC, PI) against the scipy/numpy peers
//!   (`scripts/peers/scipy_baseline.py`, same invocation), in-process scaling on
//!   `sparse-random-<N>` grids, the recorder's cost per message, a Monte Carlo batch on one
//!   thread and on every CPU, the bare Zenoh ping-pong (`lfc-pingpong`: Zenoh and a raw TCP
//!   socket, lone and crowded as each lockstep run crowds its CPUs) beside the same exchange in
//!   eclipse-zenoh's Python API (`scripts/peers/zenoh_pingpong.py`), lockstep steps/s for
//!   4 and 16 areas as a fraction of 1/RTT and of what the CPUs allow at a delivery's cost,
//!   realtime at 100 Hz and 1 kHz beside a bare sleep-to-deadline loop run at the same time,
//!   peak RSS and CPU of every node process (polled from /proc). Writes
//!   `results/bench/bench.json` with the machine it ran on ([`crate::machine`]) and prints a
//!   table with pass/fail per target.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use controller_node::laws::Gitsmc;
use controller_node::ControllerKind;
use plant_node::model::{signed_power, state_index, STATE_DIM};
use serde_json::{json, Value};
use transport::sched::Scheduling;

use crate::experiments::config_for;
use crate::indices::{indices, Indices};
use crate::output::{create_dir, write_file};
use crate::scenario::{Dispatch, Scenario};
use crate::sim::{laws, simulate, simulate_with, steppers};

/// Arguments of `coordinator export-model`.
#[derive(clap::Args, Debug, Clone)]
pub struct ExportArgs {
    /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
    pub scenario: PathBuf,
    /// Output JSON file (`coordinator bench` writes its own to results/bench/model.json).
    #[arg(long, default_value = "results/model.json")]
    pub out: PathBuf,
}

/// The parts of `coordinator bench`, in the order they run.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchPart {
    /// The paper scenario in-process, and the scipy/numpy peers.
    InProcess,
    /// In-process time against the number of areas, 64 to 1024 (target: ~ N^1.1 at most).
    Scaling,
    /// The MCAP recorder's write rate on synthetic messages.
    Recorder,
    /// `montecarlo` runs per second on one thread and on all.
    Batch,
    /// 4-area lockstep over Zenoh in control steps/s, beside a bare Zenoh ping-pong.
    Lockstep,
    /// 100 Hz and 1 kHz realtime: overruns and latency beside a bare sleep loop and ping-pong.
    Realtime,
}

impl BenchPart {
    /// The name `--only` takes and bench.json lists (clap's, so the two cannot differ).
    pub fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .map(|v| v.get_name().to_string())
            .unwrap_or_default()
    }
}

/// Arguments of `coordinator bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// The paper scenario (other parts derive from it with overrides).
    #[arg(default_value = "deploy/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Results directory (bench.json, model.json, peers.json, recorder-bench.mcap).
    #[arg(long, default_value = "results/bench")]
    pub out: PathBuf,
    /// Shorter runs everywhere (about 3 minutes instead of 7-12 on the 2-vCPU VM).
    #[arg(long)]
    pub quick: bool,
    /// Skip the Python peers.
    #[arg(long)]
    pub no_python: bool,
    /// Skip the distributed parts (ping-pong, lockstep, realtime).
    #[arg(long)]
    pub no_network: bool,
    /// Run only these parts (comma-separated; default all): in-process (with the peers),
    /// scaling, recorder, batch, lockstep, realtime. The ping-pong runs with lockstep or
    /// realtime, whose figures are ratios to it.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub only: Vec<BenchPart>,
    /// Alternating rounds of the 4-area lockstep runs: the default, `record = "all"`,
    /// `scheduling = "fifo"` (where permitted) and unpinned, each reported as its median run
    /// (default 3, 1 with --quick).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub lockstep_rounds: Option<u32>,
    /// Alternating rounds of the judged 1 kHz realtime runs (the default and, where permitted,
    /// `scheduling = "fifo"`), each with its own bare loop and paced ping-pong beside it; the
    /// overruns are judged summed over the rounds and the latency on the median round
    /// (default 3, 1 with --quick).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub realtime_rounds: Option<u32>,
    /// Python interpreter used to start the peer script (it makes its own venv if needed).
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Directory of the coordinator, node and lfc-pingpong binaries (default: next to this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// The user's `--set`s (the global option), which every networked child run gets before
    /// its row's own: filled by [`cmd_bench`].
    #[arg(skip)]
    pub scenario_overrides: Vec<String>,
}

fn mat_rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|r| (0..C).map(|c| m[(r, c)]).collect())
        .collect()
}

fn indices_json(i: &Indices) -> Value {
    json!({"ISE": i.ise, "IAE": i.iae, "ITSE": i.itse, "ITAE": i.itae})
}

/// Parameters of one area's law, as exported.
#[derive(Debug, Clone)]
enum LawParams {
    Pi {
        kp: f64,
        ki: f64,
        beta: f64,
        period_s: f64,
    },
    Gitsmc {
        row: [f64; STATE_DIM],
        row_a: [f64; STATE_DIM],
        inv_row_b: f64,
        lambda1: f64,
        lambda2: f64,
        alpha: f64,
        eta1: f64,
        eta2: f64,
        boundary_layer: f64,
        period_s: f64,
    },
}

impl LawParams {
    fn to_json(&self) -> Value {
        match self {
            LawParams::Pi {
                kp,
                ki,
                beta,
                period_s,
            } => json!({"kp": kp, "ki": ki, "beta": beta, "period_s": period_s}),
            LawParams::Gitsmc {
                row,
                row_a,
                inv_row_b,
                lambda1,
                lambda2,
                alpha,
                eta1,
                eta2,
                boundary_layer,
                period_s,
            } => json!({
                "row": row, "row_a": row_a, "inv_row_b": inv_row_b, "lambda1": lambda1,
                "lambda2": lambda2, "alpha": alpha, "eta1": eta1, "eta2": eta2,
                "boundary_layer": boundary_layer, "period_s": period_s,
            }),
        }
    }
}

/// A law from exported parameters alone: the reference the Python peers re-implement.
struct ReplayLaw {
    p: LawParams,
    integral: f64,
}

impl ReplayLaw {
    fn command(&mut self, x: &[f64; STATE_DIM]) -> f64 {
        match &self.p {
            LawParams::Pi {
                kp,
                ki,
                beta,
                period_s,
            } => {
                let ace = beta * x[state_index::FREQUENCY] + x[state_index::TIE_LINE];
                let mu = -(kp * ace + ki * self.integral);
                self.integral += period_s * ace;
                mu
            }
            LawParams::Gitsmc {
                row,
                row_a,
                inv_row_b,
                lambda1,
                lambda2,
                alpha,
                eta1,
                eta2,
                boundary_layer,
                period_s,
            } => {
                let dot =
                    |r: &[f64; STATE_DIM]| -> f64 { (0..STATE_DIM).map(|k| r[k] * x[k]).sum() };
                let s = dot(row);
                let terminal: f64 = (0..STATE_DIM)
                    .filter(|&k| row[k] != 0.0)
                    .map(|k| row[k] * signed_power(x[k], *alpha))
                    .sum();
                let theta = s + self.integral;
                let integrand = lambda1 * s + lambda2 * terminal;
                let equivalent = dot(row_a) + integrand;
                let sw = if *boundary_layer > 0.0 {
                    (theta / boundary_layer).clamp(-1.0, 1.0)
                } else if theta == 0.0 {
                    0.0
                } else {
                    theta.signum()
                };
                let reaching = eta1 * theta + eta2 * sw;
                self.integral += period_s * integrand;
                -inv_row_b * (equivalent + reaching)
            }
        }
    }
}

fn law_params(scenario: &Scenario, kind: ControllerKind) -> Result<Vec<LawParams>> {
    let cfg = config_for(scenario, kind);
    let h = scenario.step_s();
    scenario
        .system
        .model
        .areas
        .iter()
        .map(|m| {
            Ok(match kind {
                ControllerKind::Pi => LawParams::Pi {
                    kp: cfg.pi.kp,
                    ki: cfg.pi.ki,
                    beta: m.bias_beta_pu,
                    period_s: h,
                },
                ControllerKind::Gitsmc => {
                    let g = Gitsmc::new(&cfg.gitsmc, m, h)?;
                    let row = *g.surface();
                    let row_a = m.a.transpose() * row;
                    let row_b = row.dot(&m.b);
                    LawParams::Gitsmc {
                        row: row.into(),
                        row_a: row_a.into(),
                        inv_row_b: 1.0 / row_b,
                        lambda1: cfg.gitsmc.lambda1,
                        lambda2: cfg.gitsmc.lambda2,
                        alpha: cfg.gitsmc.alpha,
                        eta1: cfg.gitsmc.eta1,
                        eta2: cfg.gitsmc.eta2,
                        boundary_layer: cfg.gitsmc.boundary_layer,
                        period_s: h,
                    }
                }
                ControllerKind::None => bail!("no export for controller none"),
            })
        })
        .collect()
}

/// Disturbances as change points: per area `[[k, load, pv_in, wind_in], ...]`, the values
/// held from step `k` until the next change point.
fn disturbance_changes(scenario: &Scenario) -> Vec<Vec<[f64; 4]>> {
    (0..scenario.area_count())
        .map(|i| {
            let mut out: Vec<[f64; 4]> = Vec::new();
            for k in 0..=scenario.steps {
                let d = scenario.disturbances.at_step(i, k);
                let v = [k as f64, d.load_pu, d.pv_input_pu, d.wind_input_pu];
                if out.last().is_none_or(|l| l[1..] != v[1..]) {
                    out.push(v);
                }
            }
            out
        })
        .collect()
}

/// The exported hybrid system replayed from the exported numbers (the stepper's own `Phi`,
/// `Gamma`); returns the four indices.
fn replay(scenario: &Scenario, params: &[LawParams]) -> Result<Indices> {
    let st = steppers(scenario)?;
    let n = st.len();
    let h = scenario.step_s();
    let changes = disturbance_changes(scenario);
    let mut cursor = vec![0usize; n];
    let mut laws: Vec<ReplayLaw> = params
        .iter()
        .map(|p| ReplayLaw {
            p: p.clone(),
            integral: 0.0,
        })
        .collect();
    let mut z = vec![[0.0f64; 8]; n];
    let steps = scenario.steps as usize;
    let mut abs_sum = vec![0.0; steps + 1];
    let mut sq_sum = vec![0.0; steps + 1];
    for k in 0..=steps {
        for zi in &z {
            let (f, p) = (zi[state_index::FREQUENCY], zi[state_index::TIE_LINE]);
            abs_sum[k] += f.abs() + p.abs();
            sq_sum[k] += f * f + p * p;
        }
        if k == steps {
            break;
        }
        let old = z.clone();
        for i in 0..n {
            while cursor[i] + 1 < changes[i].len() && changes[i][cursor[i] + 1][0] as usize <= k {
                cursor[i] += 1;
            }
            let d = changes[i][cursor[i]];
            let mut x = [0.0; STATE_DIM];
            x.copy_from_slice(&old[i][..STATE_DIM]);
            let mu = laws[i].command(&x);
            let model = st[i].model();
            let coupling: f64 = model
                .neighbours
                .iter()
                .map(|nb| nb.coupling_per_s * old[nb.area][state_index::FREQUENCY])
                .sum();
            let angle_coupling: f64 = model
                .neighbours
                .iter()
                .map(|nb| nb.coupling_per_s * old[nb.area][7])
                .sum();
            let mut zi = old[i];
            if !model.neighbours.is_empty() {
                zi[state_index::TIE_LINE] = st[i].own_coupling() * zi[7] - angle_coupling;
            }
            let u = [mu, d[1], d[2], d[3], coupling];
            let (phi, gamma) = st[i].discretisation();
            for r in 0..8 {
                let mut acc = 0.0;
                for c in 0..8 {
                    acc += phi[(r, c)] * zi[c];
                }
                for c in 0..5 {
                    acc += gamma[(r, c)] * u[c];
                }
                z[i][r] = acc;
            }
        }
    }
    let t: Vec<f64> = (0..=steps).map(|k| k as f64 * h).collect();
    let w = |y: &[f64]| -> Vec<f64> { y.iter().zip(&t).map(|(y, t)| y * t).collect() };
    use crate::indices::trapezoid;
    Ok(Indices {
        itae: trapezoid(&t, &w(&abs_sum)),
        iae: trapezoid(&t, &abs_sum),
        itse: trapezoid(&t, &w(&sq_sum)),
        ise: trapezoid(&t, &sq_sum),
    })
}

/// The same stepper and law calls as `sim::simulate_with` without its recording and channel
/// layers (no impairments, no trace; only the per-step index sums are kept): a diagnostic of
/// how much of the in-process time and of its scaling is the physics and the laws themselves.
pub fn kernel_loop(
    scenario: &Scenario,
    st: &[plant_node::AreaStepper],
    laws: &mut [Box<dyn controller_node::ControlLaw>],
) -> f64 {
    use plant_node::stepper::PlantState;
    use plant_node::StepInput;
    let n = st.len();
    let mut state = vec![PlantState::default(); n];
    let mut next = state.clone();
    let mut ise = 0.0;
    for k in 0..=scenario.steps {
        for i in 0..n {
            let x = &state[i].x;
            ise += x[0] * x[0] + x[1] * x[1];
            if k == scenario.steps {
                continue;
            }
            let d = scenario.disturbances.at_step(i, k);
            let mu = st[i].applied_command(laws[i].command_at(k, &state[i].x));
            let model = st[i].model();
            next[i] = st[i].step(
                &state[i],
                &StepInput {
                    command_pu: mu,
                    load_pu: d.load_pu,
                    pv_input_pu: d.pv_input_pu,
                    wind_input_pu: d.wind_input_pu,
                    neighbour_coupling: model
                        .neighbour_coupling(|j| state[j].x[state_index::FREQUENCY]),
                    neighbour_angle_coupling: model.neighbour_coupling(|j| state[j].angle_pu_s),
                },
            );
        }
        std::mem::swap(&mut state, &mut next);
    }
    ise * scenario.step_s()
}

/// A prototype of a cache-compact in-process loop (not the product path): per area one
/// contiguous `[Phi | Gamma]` block, neighbours in CSR arrays, the laws as plain structs from
/// the exported parameters, disturbances as change-point cursors. Returns the ISE, which must
/// equal `simulate`'s: evidence for what a data-layout change in `sim`/`stepper` would give.
pub fn compact_kernel(scenario: &Scenario, kind: ControllerKind) -> Result<(f64, f64)> {
    let st = steppers(scenario)?;
    let n = st.len();
    let params = law_params(scenario, kind)?;
    let changes = disturbance_changes(scenario);
    let mut pg: Vec<[f64; 104]> = Vec::with_capacity(n);
    let mut own = Vec::with_capacity(n);
    let mut offs = vec![0u32];
    let (mut nbr, mut cpl) = (Vec::new(), Vec::new());
    for s in &st {
        let (phi, gamma) = s.discretisation();
        let mut b = [0.0; 104];
        for r in 0..8 {
            for c in 0..8 {
                b[r * 13 + c] = phi[(r, c)];
            }
            for c in 0..5 {
                b[r * 13 + 8 + c] = gamma[(r, c)];
            }
        }
        pg.push(b);
        own.push(s.own_coupling());
        for nb in &s.model().neighbours {
            nbr.push(nb.area as u32);
            cpl.push(nb.coupling_per_s);
        }
        offs.push(nbr.len() as u32);
    }
    let mut laws: Vec<ReplayLaw> = params
        .into_iter()
        .map(|p| ReplayLaw { p, integral: 0.0 })
        .collect();
    let started = Instant::now();
    let mut cursor = vec![0usize; n];
    let mut z = vec![[0.0f64; 8]; n];
    let mut next = z.clone();
    let steps = scenario.steps as usize;
    let mut ise = 0.0;
    for k in 0..=steps {
        let mut sq = 0.0;
        for zi in &z {
            sq += zi[0] * zi[0] + zi[1] * zi[1];
        }
        ise += if k == 0 || k == steps { 0.5 * sq } else { sq };
        if k == steps {
            break;
        }
        for i in 0..n {
            let ch = &changes[i];
            while cursor[i] + 1 < ch.len() && ch[cursor[i] + 1][0] as usize <= k {
                cursor[i] += 1;
            }
            let d = ch[cursor[i]];
            let mut x = [0.0; STATE_DIM];
            x.copy_from_slice(&z[i][..STATE_DIM]);
            let mu = laws[i].command(&x);
            let (lo, hi) = (offs[i] as usize, offs[i + 1] as usize);
            let (mut c_df, mut c_angle) = (0.0, 0.0);
            for e in lo..hi {
                let j = nbr[e] as usize;
                c_df += cpl[e] * z[j][state_index::FREQUENCY];
                c_angle += cpl[e] * z[j][7];
            }
            let mut v = [0.0; 13];
            v[..8].copy_from_slice(&z[i]);
            if hi > lo {
                v[state_index::TIE_LINE] = own[i] * z[i][7] - c_angle;
            }
            v[8..].copy_from_slice(&[mu, d[1], d[2], d[3], c_df]);
            let b = &pg[i];
            for r in 0..8 {
                let row = &b[r * 13..r * 13 + 13];
                next[i][r] = row.iter().zip(&v).map(|(a, x)| a * x).sum();
            }
        }
        std::mem::swap(&mut z, &mut next);
    }
    Ok((ise * scenario.step_s(), started.elapsed().as_secs_f64()))
}

fn max_rel(a: &Indices, b: &Indices) -> f64 {
    [
        (a.ise, b.ise),
        (a.iae, b.iae),
        (a.itse, b.itse),
        (a.itae, b.itae),
    ]
    .iter()
    .map(|(x, y)| (x - y).abs() / y.abs().max(1e-300))
    .fold(0.0, f64::max)
}

/// The exported model of `scenario` as JSON (schema `lfc-model/2`; /1 named the neighbours'
/// 0-based index `area`), self-checked.
pub fn export_model(scenario: &Scenario) -> Result<Value> {
    let st = steppers(scenario)?;
    let mut areas = Vec::new();
    for s in &st {
        let m = s.model();
        let (phi, gamma) = s.discretisation();
        areas.push(json!({
            "a": mat_rows(&m.a),
            "b": m.b.as_slice(),
            "e": mat_rows(&m.e),
            "bias_beta_pu": m.bias_beta_pu,
            "own_coupling_per_s": s.own_coupling(),
            "neighbours": m.neighbours.iter().map(|n| json!({"area_index": n.area, "coupling_per_s": n.coupling_per_s})).collect::<Vec<_>>(),
            "phi8": mat_rows(&phi),
            "gamma8": mat_rows(&gamma),
        }));
    }
    let mut controllers = serde_json::Map::new();
    for kind in [ControllerKind::Gitsmc, ControllerKind::Pi] {
        let params = law_params(scenario, kind)?;
        let started = Instant::now();
        let trace = simulate(scenario, &config_for(scenario, kind))?;
        let wall = started.elapsed().as_secs_f64();
        let ours = indices(&trace);
        let replayed = replay(scenario, &params)?;
        let rel = max_rel(&replayed, &ours);
        if rel > 1e-9 {
            bail!(
                "{}: the exported model does not reproduce simulate (indices differ by {rel:.2e} \
                 relative); the scenario uses a feature the export does not describe \
                 (nonlinearities, delay, loss, sampled AGC, limits, impairments)",
                kind.name()
            );
        }
        controllers.insert(
            kind.name().to_string(),
            json!({
                "kind": kind.name(),
                "areas": params.iter().map(|p| p.to_json()).collect::<Vec<_>>(),
                "reference_indices": indices_json(&ours),
                "reference_wall_s": wall,
                "replay_max_rel_diff": rel,
            }),
        );
    }
    Ok(json!({
        "schema": "lfc-model/2",
        "scenario": scenario.name(),
        "step_s": scenario.step_s(),
        "steps": scenario.steps,
        "state_names": state_index::NAMES,
        "input_names": ["command", "load", "pv_input", "wind_input", "neighbour_coupling"],
        "description": "Per area x' = A x + B mu + E d - e_tie * sum_j c_j df_j (c_j = 2 pi T_ij, \
            areas by 0-based area_index), plus the angle' = df. Each step k: record x(k); each law maps its own \
            x(k) to mu(k); re-anchor the tie-line flow x[0] := own_coupling*angle_i - sum_j \
            c_j angle_j (k) (areas with neighbours); integrate the 8 states over [kh, (k+1)h] with \
            mu(k), d(k) and sum_j c_j df_j(k) held (ZOH). phi8/gamma8 are our exact ZOH of \
            [[A, 0], [e_freq^T, 0]] and [B E -e_tie]. Indices: trapezoid over k=0..steps of \
            sum_i |df_i|+|tie_i| (IAE), squares (ISE), times t (ITAE, ITSE).",
        "areas": areas,
        "disturbance_changes": disturbance_changes(scenario),
        "controllers": controllers,
    }))
}

/// `coordinator export-model`.
pub fn cmd_export(args: &ExportArgs, set: &[String]) -> Result<()> {
    let scenario = Scenario::load(&args.scenario, set).map_err(anyhow::Error::new)?;
    let model = export_model(&scenario)?;
    if let Some(dir) = args.out.parent() {
        create_dir(dir)?;
    }
    write_file(&args.out, serde_json::to_string(&model)?)?;
    crate::outln!(
        "model of {} ({} areas, {} steps) written to {}",
        scenario.name(),
        scenario.area_count(),
        scenario.steps,
        args.out.display()
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// bench

fn best_time<F: FnMut()>(runs: usize, mut f: F) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

/// The recorder's cost per message for the per-step mix of a `record = "all"` run (per area and
/// step one measurement, one command, one frequency share), written as the coordinator writes
/// them (JSON, zstd chunks, flushed), through the direct writers and through the
/// `serde_json::Value` reference path, interleaved, best of 3 each; same bytes either way.
fn bench_recorder(out: &Path, steps: u64) -> Result<Value> {
    use crate::record::{Recorder, RecorderOptions, RunMetadata};
    use proto::{
        CommandStatus, FrequencyShare, GovernorCommand, Header, Measurement, MessageKind, Role,
    };
    let areas = 4u16;
    let mut messages: Vec<(String, Vec<u8>)> = Vec::new();
    for k in 0..steps {
        for area in 1..=areas {
            let t = k as f64 * 0.01;
            let x = |i: usize| (t * 0.3 + i as f64 + area as f64).sin() * 1e-3;
            let header = |kind, role| Header::new(kind, role, area, k, k, t);
            let meas = Measurement {
                header: header(MessageKind::Measurement, Role::Plant),
                state: std::array::from_fn(x),
                sent_wall_ns: 1_797_000_000_000_000_000 + k * 100_000,
                applied_command_pu: x(9),
                command_status: CommandStatus::Fresh,
            };
            let cmd = GovernorCommand::reply_to(&meas, Role::Controller, k, x(8));
            let share = FrequencyShare {
                header: header(MessageKind::FrequencyShare, Role::Plant),
                frequency_pu: x(1),
                angle_pu_s: x(7),
            };
            messages.push((format!("lfc/bench/area/{area}/meas"), proto::encode(&meas)));
            messages.push((format!("lfc/bench/area/{area}/cmd"), proto::encode(&cmd)));
            messages.push((format!("lfc/bench/area/{area}/freq"), proto::encode(&share)));
        }
    }
    create_dir(out)?;
    let path = out.join("recorder-bench.mcap");
    let run = |generic_json: bool| -> Result<(f64, u64)> {
        let options = RecorderOptions {
            generic_json,
            ..RecorderOptions::default()
        };
        let started = Instant::now();
        let mut recorder = Recorder::create_with_options(&path, RunMetadata::default(), options)?;
        for (key, payload) in &messages {
            recorder.record(key, payload, 1)?;
        }
        recorder.finish()?;
        let wall = started.elapsed().as_secs_f64();
        Ok((wall, std::fs::metadata(&path)?.len()))
    };
    let (mut direct, mut generic) = (f64::INFINITY, f64::INFINITY);
    let mut file_bytes = 0;
    for _ in 0..3 {
        let (d, bytes) = run(false)?;
        let (g, _) = run(true)?;
        direct = direct.min(d);
        generic = generic.min(g);
        file_bytes = bytes;
    }
    let _ = std::fs::remove_file(&path);
    let n = messages.len() as f64;
    Ok(json!({
        "messages": messages.len(),
        "mix": "per area and step: Measurement, GovernorCommand, FrequencyShare (4 areas)",
        "direct_us_per_message": direct / n * 1e6,
        "generic_us_per_message": generic / n * 1e6,
        "generic_over_direct": generic / direct,
        "file_bytes_per_message": file_bytes as f64 / n,
    }))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Least-squares slope of log t against log n.
pub fn loglog_slope(points: &[(f64, f64)]) -> f64 {
    let xs: Vec<f64> = points.iter().map(|p| p.0.ln()).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
    let n = xs.len() as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    sxy / sxx
}

/// The Cargo profile a target directory belongs to: the name of target/<profile>.
pub fn profile_of(bin_dir: &Path) -> Option<String> {
    bin_dir
        .canonicalize()
        .ok()?
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
}

/// `scripts/pgo-check.sh` on the committed profile and the node binaries in `bin_dir`:
/// `{"status": "matches" | "does not match" | "not checked", "detail": its message}`.
fn pgo_check(bin_dir: &Path, built_with: &str) -> Value {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let profile = workspace.join("pgo/lfc.profdata");
    // pgo-check reads the checkout's profile now; if it was remade since the build, that is
    // not the profile the binaries were compiled with, and a verdict on it would describe
    // another file.
    let built_hash = built_with.rsplit(' ').next().unwrap_or("");
    let checkout_hash = Command::new("sha256sum")
        .arg(&profile)
        .stdin(Stdio::null())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| {
            String::from_utf8_lossy(&o.stdout)
                .chars()
                .take(8)
                .collect::<String>()
        });
    if let Some(hash) = &checkout_hash {
        if hash != built_hash {
            return json!({
                "status": "not checked",
                "detail": format!(
                    "the binaries were built with {built_with}, but the checkout's {} is now {hash}: \
                     rebuild (scripts/build.sh) to check them against it",
                    profile.display()
                ),
            });
        }
    }
    let binaries = ["coordinator", "plant-node", "controller-node"].map(|b| bin_dir.join(b));
    let out = Command::new("bash")
        .arg(workspace.join("scripts/pgo-check.sh"))
        .arg(&profile)
        .args(&binaries)
        .stdin(Stdio::null())
        .output();
    let (code, detail) = match out {
        Ok(o) => (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).trim().to_string(),
        ),
        Err(e) => (None, format!("bash scripts/pgo-check.sh: {e}")),
    };
    let status = match code {
        Some(0) => "matches",
        Some(1) => "does not match",
        _ => "not checked",
    };
    json!({"status": status, "detail": detail})
}

fn bin_dir(args: &BenchArgs) -> PathBuf {
    args.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("target/release"))
    })
}

/// Per-process figures polled from /proc while a child runs.
#[derive(Debug, Clone, Default)]
struct ProcFigures {
    name: String,
    vm_hwm_kb: u64,
    cpu_ticks: u64,
}

fn read_proc(pid: u32) -> Option<(u32, String, u64, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let close = stat.rfind(')')?;
    let name = stat[stat.find('(')? + 1..close].to_string();
    let fields: Vec<&str> = stat[close + 2..].split_whitespace().collect();
    // After the comm: state(0) ppid(1) ... utime(11) stime(12).
    let ppid = fields.get(1)?.parse().ok()?;
    let ticks = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let hwm = status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    Some((ppid, name, ticks, hwm))
}

/// Runs `cmd`, polling its direct children's VmHWM and CPU every 50 ms; returns stdout and the
/// figures per child pid (last values seen before each exited).
fn run_polled(mut cmd: Command) -> Result<(String, Vec<ProcFigures>, f64)> {
    let started = Instant::now();
    let stdout_path = std::env::temp_dir().join(format!("lfc-bench-{}.out", std::process::id()));
    let file = std::fs::File::create(&stdout_path)
        .with_context(|| format!("creating {}", stdout_path.display()))?;
    // A bench that is killed takes its runs with it: SIGTERM, so that the run stops its nodes.
    crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
    let mut child = cmd
        .stdout(Stdio::from(file))
        .stderr(Stdio::inherit())
        .spawn()
        .context("spawning the coordinator")?;
    let root = child.id();
    let mut figures: BTreeMap<u32, ProcFigures> = BTreeMap::new();
    loop {
        if let Ok(dir) = std::fs::read_dir("/proc") {
            for entry in dir.flatten() {
                let Some(pid) = entry
                    .file_name()
                    .to_str()
                    .and_then(|s| s.parse::<u32>().ok())
                else {
                    continue;
                };
                if let Some((ppid, name, ticks, hwm)) = read_proc(pid) {
                    if ppid == root || pid == root {
                        let f = figures.entry(pid).or_default();
                        f.name = name;
                        f.cpu_ticks = f.cpu_ticks.max(ticks);
                        f.vm_hwm_kb = f.vm_hwm_kb.max(hwm);
                    }
                }
            }
        }
        if child.try_wait()?.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let wall = started.elapsed().as_secs_f64();
    let out = std::fs::read_to_string(&stdout_path).unwrap_or_default();
    let _ = std::fs::remove_file(&stdout_path);
    Ok((out, figures.into_values().collect(), wall))
}

fn clk_tck() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

struct DistRun {
    summary: Value,
    procs: Vec<ProcFigures>,
}

fn run_distributed_child(
    args: &BenchArgs,
    mode: &str,
    speed: Option<f64>,
    sets: &[String],
    out: &Path,
) -> Result<DistRun> {
    let exe = bin_dir(args).join("coordinator");
    let mut cmd = Command::new(&exe);
    cmd.arg("run")
        .arg(&args.scenario)
        .args(["--mode", mode, "--json", "--no-plots", "--out"])
        .arg(out);
    if let Some(s) = speed {
        cmd.arg("--speed").arg(s.to_string());
    }
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    // The bench shortens the paper scenario on purpose: the child's warnings that its later
    // disturbances fall after the end (six per run, dozens per bench) would bury its own lines.
    // The bench itself loaded the user's scenario with the user's overrides, and warned once.
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn,coordinator::scenario=error");
    }
    let (stdout, procs, _wall) = run_polled(cmd)?;
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("{} run {mode}: no JSON summary on stdout", exe.display()))?;
    Ok(DistRun {
        summary: serde_json::from_str(line)?,
        procs,
    })
}

/// User + system CPU seconds of every child this process has waited for.
fn children_cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) } != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(usage.ru_utime) + tv(usage.ru_stime)
}

fn proc_json(procs: &[ProcFigures], areas: usize, sim_s: f64) -> Value {
    let tck = clk_tck();
    let nodes: Vec<&ProcFigures> = procs
        .iter()
        .filter(|p| p.name.starts_with("plant-node") || p.name.starts_with("controller-nod"))
        .collect();
    let max_hwm = nodes.iter().map(|p| p.vm_hwm_kb).max().unwrap_or(0);
    let by_role = |prefix: &str| -> (u64, f64) {
        let sel: Vec<&&ProcFigures> = nodes
            .iter()
            .filter(|p| p.name.starts_with(prefix))
            .collect();
        (
            sel.iter().map(|p| p.vm_hwm_kb).max().unwrap_or(0),
            sel.iter().map(|p| p.cpu_ticks as f64 / tck).sum(),
        )
    };
    let (plant_hwm, plant_cpu) = by_role("plant-node");
    let (ctrl_hwm, ctrl_cpu) = by_role("controller-nod");
    let total_cpu = plant_cpu + ctrl_cpu;
    let coordinator_cpu: f64 = procs
        .iter()
        .filter(|p| p.name.starts_with("coordinator"))
        .map(|p| p.cpu_ticks as f64 / tck)
        .sum();
    json!({
        "node_processes_seen": nodes.len(),
        "peak_rss_max_node_mb": max_hwm as f64 / 1024.0,
        "peak_rss_max_plant_mb": plant_hwm as f64 / 1024.0,
        "peak_rss_max_controller_mb": ctrl_hwm as f64 / 1024.0,
        "cpu_s_plants": plant_cpu,
        "cpu_s_controllers": ctrl_cpu,
        "cpu_s_coordinator": coordinator_cpu,
        "cpu_s_per_area_per_sim_s": if areas > 0 && sim_s > 0.0 { total_cpu / (areas as f64 * sim_s) } else { 0.0 },
        "per_process": procs.iter().map(|p| json!({"name": p.name, "vm_hwm_mb": p.vm_hwm_kb as f64 / 1024.0, "cpu_s": p.cpu_ticks as f64 / tck})).collect::<Vec<_>>(),
    })
}

/// A bare sleep-to-deadline loop with the plant's overrun rule (late by more than one period
/// counts, the schedule then slips), `threads` of them at once, `periods` each, each thread in
/// the scheduling class `scheduling`.
fn bare_sleep_loops(
    period: Duration,
    periods: u64,
    threads: usize,
    scheduling: Scheduling,
) -> Value {
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            std::thread::spawn(move || {
                // (Permitted: the caller asked before it started the run.)
                let _ = transport::sched::apply_to_this_thread(scheduling);
                let mut deadline = Instant::now() + period;
                let mut overruns = 0u64;
                let mut late = Vec::with_capacity(periods as usize);
                for _ in 0..periods {
                    let now = Instant::now();
                    if deadline > now {
                        std::thread::sleep(deadline - now);
                    }
                    let started = Instant::now();
                    let l = started.saturating_duration_since(deadline);
                    late.push(l.as_secs_f64());
                    if l > period {
                        overruns += 1;
                        deadline = started;
                    }
                    deadline += period;
                }
                (overruns, late)
            })
        })
        .collect();
    let mut overruns = 0;
    let mut late_all = Vec::new();
    for h in handles {
        let (o, l) = h.join().expect("bare loop thread");
        overruns += o;
        late_all.extend(l);
    }
    late_all.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let q = |p: f64| late_all[((late_all.len() - 1) as f64 * p) as usize];
    json!({
        "period_s": period.as_secs_f64(),
        "threads": threads,
        "periods_per_thread": periods,
        "overruns": overruns,
        "overruns_per_10k_periods": overruns as f64 * 1e4 / (periods as f64 * threads as f64),
        "lateness_p50_s": q(0.5),
        "lateness_p99_s": q(0.99),
        "lateness_p999_s": q(0.999),
    })
}

/// The 1, 5 and 15 minute load averages (/proc/loadavg).
fn loadavg() -> Vec<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .filter_map(|v| v.parse().ok())
        .collect()
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64().unwrap_or(f64::NAN)
}

struct Target {
    name: String,
    value: String,
    pass: Option<bool>,
}

fn target(name: &str, value: String, pass: Option<bool>) -> Target {
    Target {
        name: name.to_string(),
        value,
        pass,
    }
}

impl BenchArgs {
    /// The parts this invocation runs: `--only` (all when empty) without the network ones under
    /// `--no-network`.
    pub fn parts(&self) -> Vec<BenchPart> {
        use clap::ValueEnum;
        BenchPart::value_variants()
            .iter()
            .copied()
            .filter(|p| self.only.is_empty() || self.only.contains(p))
            .filter(|p| {
                !(self.no_network && matches!(p, BenchPart::Lockstep | BenchPart::Realtime))
            })
            .collect()
    }
}

/// The networked parts start these beside the coordinator; checked before anything runs, so
/// that a bench after `scripts/paper.sh` (which builds only the coordinator and the nodes) says
/// what is missing at once rather than failing minutes in.
fn check_network_binaries(args: &BenchArgs) -> Result<()> {
    let parts = args.parts();
    if !parts.contains(&BenchPart::Lockstep) && !parts.contains(&BenchPart::Realtime) {
        return Ok(());
    }
    let dir = bin_dir(args);
    let missing: Vec<&str> = [
        "coordinator",
        "plant-node",
        "controller-node",
        "lfc-pingpong",
    ]
    .into_iter()
    .filter(|name| !dir.join(name).is_file())
    .collect();
    if missing.is_empty() {
        return Ok(());
    }
    bail!(
        "the lockstep and realtime parts run {} from {}, where {} not there: build every \
         binary with scripts/build.sh (scripts/paper.sh builds only the coordinator and the \
         nodes), point --bin-dir at them, or leave those parts out with --no-network",
        missing.join(", "),
        dir.display(),
        if missing.len() == 1 {
            "it is"
        } else {
            "they are"
        }
    )
}

/// `coordinator bench`.
pub fn cmd_bench(args: &BenchArgs, set: &[String]) -> Result<()> {
    let started = Instant::now();
    let args = &BenchArgs {
        scenario_overrides: set.to_vec(),
        ..args.clone()
    };
    create_dir(&args.out)?;
    let scenario = Scenario::load(&args.scenario, set).map_err(anyhow::Error::new)?;
    check_network_binaries(args)?;
    let quick = args.quick;
    let mut report = serde_json::Map::new();
    let mut targets: Vec<Target> = Vec::new();
    report.insert("schema".into(), json!("lfc-bench/1"));
    report.insert("quick".into(), json!(quick));
    report.insert("scenario".into(), json!(scenario.name()));
    // Other work on the machine slows every wall-clock figure: record how busy it was.
    report.insert("loadavg_start".into(), json!(loadavg()));
    // The VM does not always land on the same host: figures from two hosts are not one series.
    let machine = crate::machine::Machine::probe();
    eprintln!("[bench] machine: {}", machine.summary_line());
    report.insert("machine_summary".into(), json!(machine.summary_line()));
    report.insert("machine".into(), json!(machine));
    // The kernel boundary's price, at the start and again at the end: it moved 2x between
    // boots of the project's VM (docs/benchmarks.md), and every delivery pays it about 8 times.
    const KERNEL_ENTRY_CALLS: u32 = 100_000;
    const KERNEL_ENTRY_ROUNDS: u32 = 5;
    let kernel_entry_start_ns =
        crate::machine::kernel_entry_ns(KERNEL_ENTRY_CALLS, KERNEL_ENTRY_ROUNDS);
    let checkout = crate::machine::checkout_commit();
    report.insert(
        "build".into(),
        json!({
            "package_version": env!("CARGO_PKG_VERSION"),
            "debug_assertions": cfg!(debug_assertions),
            "git_commit_of_working_directory": checkout.as_ref().map(|c| &c.0),
            "git_uncommitted_changes": checkout.as_ref().map(|c| c.1),
            // The Cargo profile the node binaries were built in, by the name of their directory
            // (target/<profile>): `release` links with fat LTO, `release-nolto` (the tests')
            // does not, and the networked figures differ by 10-30 % between them.
            "profile": profile_of(&bin_dir(args)),
            // scripts/build.sh sets this when it builds with profile-guided optimisation
            // (pgo/README.md): the profile's file and the first bytes of its SHA-256. The nodes
            // are built in the same invocation, so they share it unless --bin-dir points
            // elsewhere. Lockstep ran 1.12-1.54x faster with it in 14 pairs (2026-12-21).
            "pgo_profile": option_env!("LFC_PGO_PROFILE"),
            // Whether the node binaries define the profile's functions (scripts/pgo-check.sh):
            // a build unlike the training build compiles with the profile and gains nothing.
            "pgo_check": option_env!("LFC_PGO_PROFILE").map(|built| pgo_check(&bin_dir(args), built)),
        }),
    );

    let parts = args.parts();
    report.insert(
        "parts".into(),
        json!(parts.iter().map(|p| p.name()).collect::<Vec<_>>()),
    );
    let wants = |part| parts.contains(&part);
    // The machine's CPU time over each part and the whole invocation, steal included: what the
    // hypervisor gave to other guests while a part ran.
    let bench_cpu_start = crate::machine::CpuTimes::read();
    let mut cpu_by_part = serde_json::Map::new();
    let mut part_cpu_start = bench_cpu_start;
    let mut end_part = |name: &str| {
        let now = crate::machine::CpuTimes::read();
        if let (Some(a), Some(b)) = (part_cpu_start, now) {
            cpu_by_part.insert(name.to_string(), b.since(&a).to_json());
        }
        part_cpu_start = now;
    };

    // 1-2. In-process paper scenario, and the peers.
    let single_run_s = if wants(BenchPart::InProcess) {
        let t = bench_inprocess(args, &scenario, &mut report, &mut targets)?;
        end_part("in-process");
        Some(t)
    } else {
        None
    };

    // 3. Scaling.
    if wants(BenchPart::Scaling) {
        bench_scaling(args, set, quick, &mut report, &mut targets)?;
        end_part("scaling");
    }

    // 4. The recorder: what the coordinator spends per recorded message.
    if wants(BenchPart::Recorder) {
        let recorder = bench_recorder(&args.out, if quick { 20_000 } else { 60_000 })?;
        eprintln!(
            "[bench] recorder: {:.2} us per message direct, {:.2} us through serde_json::Value ({:.2}x)",
            f(&recorder, &["direct_us_per_message"]),
            f(&recorder, &["generic_us_per_message"]),
            f(&recorder, &["generic_over_direct"])
        );
        report.insert("recorder".into(), recorder);
        end_part("recorder");
    }

    // 5. Batch studies: a Monte Carlo on one thread and on every CPU.
    if wants(BenchPart::Batch) {
        let batch = bench_batch(&scenario, quick, single_run_s)?;
        eprintln!(
            "[bench] batch: {:.1} runs/s on 1 thread, {:.1} on {} ({:.2}x, identical results: {})",
            f(&batch, &["runs_per_s_one_thread"]),
            f(&batch, &["runs_per_s_all_threads"]),
            batch["threads"],
            f(&batch, &["speedup"]),
            batch["identical_results"]
        );
        report.insert("batch".into(), batch);
        end_part("batch");
    }

    // 6. Network: ping-pong, then lockstep and realtime, with the cost of their processes.
    let (lockstep, realtime) = (wants(BenchPart::Lockstep), wants(BenchPart::Realtime));
    if lockstep || realtime {
        let which = (lockstep, realtime);
        bench_network(args, &scenario, quick, which, &mut report, &mut targets)?;
        end_part("network");
    } else {
        eprintln!("[bench] network parts skipped");
    }

    report.insert("wall_s".into(), json!(started.elapsed().as_secs_f64()));
    report.insert("loadavg_end".into(), json!(loadavg()));
    report.insert(
        "machine_kernel_entry_ns".into(),
        json!({
            "syscall": "getppid",
            "calls": KERNEL_ENTRY_CALLS,
            "best_of": KERNEL_ENTRY_ROUNDS,
            "start": kernel_entry_start_ns,
            "end": crate::machine::kernel_entry_ns(KERNEL_ENTRY_CALLS, KERNEL_ENTRY_ROUNDS),
        }),
    );
    let whole = match (bench_cpu_start, crate::machine::CpuTimes::read()) {
        (Some(a), Some(b)) => b.since(&a).to_json(),
        _ => Value::Null,
    };
    report.insert(
        "machine_cpu_time".into(),
        json!({"whole_invocation": whole, "by_part": cpu_by_part}),
    );
    report.insert(
        "targets".into(),
        Value::Array(
            targets
                .iter()
                .map(|t| json!({"target": t.name, "measured": t.value, "pass": t.pass}))
                .collect(),
        ),
    );
    let path = args.out.join("bench.json");
    write_file(
        &path,
        serde_json::to_string_pretty(&Value::Object(report.clone()))?,
    )?;
    print_table(&Value::Object(report), &targets)?;
    crate::outln!(
        "\nwritten: {} ({:.0} s)",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Parts 1 and 2: the paper scenario in-process (GITSMC, PI, none), and the scipy/numpy peers on
/// the exported model; returns the time of one GITSMC run.
fn bench_inprocess(
    args: &BenchArgs,
    scenario: &Scenario,
    report: &mut serde_json::Map<String, Value>,
    targets: &mut Vec<Target>,
) -> Result<f64> {
    let quick = args.quick;
    let runs = if quick { 5 } else { 15 };
    eprintln!("[bench] in-process paper scenario, best of {runs}");
    let mut inproc = serde_json::Map::new();
    for kind in [
        ControllerKind::Gitsmc,
        ControllerKind::Pi,
        ControllerKind::None,
    ] {
        let cfg = config_for(scenario, kind);
        let t = best_time(runs, || {
            std::hint::black_box(simulate(scenario, &cfg).expect("simulate"));
        });
        inproc.insert(format!("{}_s", kind.name()), json!(t));
    }
    let (g_s, p_s) = (
        inproc["gitsmc_s"].as_f64().unwrap(),
        inproc["pi_s"].as_f64().unwrap(),
    );

    // 2. Peers.
    let model_path = args.out.join("model.json");
    let model = export_model(scenario)?;
    write_file(&model_path, serde_json::to_string(&model)?)?;
    let peers = if args.no_python {
        eprintln!("[bench] python peers skipped (--no-python)");
        None
    } else {
        eprintln!("[bench] python peers (scipy RK45, LSODA, numpy expm loop): a few minutes");
        let peers_out = args.out.join("peers.json");
        let script =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/peers/scipy_baseline.py");
        let mut cmd = Command::new(&args.python);
        cmd.arg(&script)
            .arg("--model")
            .arg(&model_path)
            .arg("--out")
            .arg(&peers_out);
        if quick {
            cmd.arg("--quick");
        }
        // A killed bench left this running for a minute (2026-12-21).
        crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
        match cmd.status() {
            Ok(s) if s.success() => Some(serde_json::from_str::<Value>(&std::fs::read_to_string(
                &peers_out,
            )?)?),
            Ok(s) => {
                eprintln!("[bench] python peers failed ({s}); skipped");
                None
            }
            Err(e) => {
                eprintln!(
                    "[bench] cannot start {} ({e}); python peers skipped",
                    args.python
                );
                None
            }
        }
    };
    let mut ratios = serde_json::Map::new();
    if let Some(p) = &peers {
        for ctrl in ["gitsmc", "pi"] {
            let ours = if ctrl == "gitsmc" { g_s } else { p_s };
            for method in ["RK45", "LSODA", "numpy_expm"] {
                let t = f(p, &["runs", ctrl, method, "wall_s"]);
                if t.is_finite() {
                    ratios.insert(format!("{ctrl}_{method}_over_ours"), json!(t / ours));
                }
            }
        }
        let rk = f(p, &["runs", "gitsmc", "RK45", "wall_s"]);
        let rk_agree = f(p, &["runs", "gitsmc", "RK45", "max_rel_diff"]);
        targets.push(target(
            "GITSMC in-process >= 100x faster than scipy RK45 (indices agree 1e-4)",
            format!(
                "{:.0}x (ours {:.1} ms, RK45 {:.1} s, agreement {:.1e})",
                rk / g_s,
                g_s * 1e3,
                rk,
                rk_agree
            ),
            Some(rk / g_s >= 100.0 && rk_agree <= 1e-4),
        ));
        let ls = f(p, &["runs", "pi", "LSODA", "wall_s"]);
        let ls_agree = f(p, &["runs", "pi", "LSODA", "max_rel_diff"]);
        targets.push(target(
            "PI in-process no slower than scipy LSODA (indices agree 1e-4)",
            format!(
                "{:.0}x faster (ours {:.1} ms, LSODA {:.1} s, agreement {:.1e})",
                ls / p_s,
                p_s * 1e3,
                ls,
                ls_agree
            ),
            Some(ls >= p_s && ls_agree <= 1e-4),
        ));
    } else {
        targets.push(target(
            "GITSMC >= 100x faster than scipy RK45",
            "not measured (no python peers)".into(),
            None,
        ));
        targets.push(target(
            "PI no slower than scipy LSODA",
            "not measured (no python peers)".into(),
            None,
        ));
    }
    report.insert(
        "inprocess".into(),
        json!({"best_of": runs, "steps": scenario.steps, "times": inproc, "peers": peers, "peer_over_ours": ratios}),
    );

    Ok(g_s)
}

/// Part 3: GITSMC on `sparse-random-<N>` grids and the fitted exponent of time against N.
fn bench_scaling(
    args: &BenchArgs,
    set: &[String],
    quick: bool,
    report: &mut serde_json::Map<String, Value>,
    targets: &mut Vec<Target>,
) -> Result<()> {
    let scale_duration = if quick { 5.0 } else { 10.0 };
    let sizes = [4usize, 16, 64, 256, 1024];
    eprintln!("[bench] scaling on sparse-random-N, {scale_duration} s simulated");
    let mut scaling = Vec::new();
    let mut fit_points = Vec::new();
    let mut kernel_points = Vec::new();
    let mut compact_points = Vec::new();
    struct SizeRun {
        n: usize,
        scenario: Scenario,
        cfg: controller_node::ControllerConfig,
        steppers: Vec<plant_node::AreaStepper>,
        setup_s: f64,
        reps: usize,
        loop_times: Vec<f64>,
        stable: bool,
        kernel_best: f64,
        compact_best: f64,
        compact_ise: f64,
    }
    let mut runs_by_size = Vec::new();
    for &n in &sizes {
        let mut sets: Vec<String> = set.to_vec();
        sets.push(format!("system.preset=\"sparse-random-{n}\""));
        sets.push(format!("time.duration_s={scale_duration}"));
        let s = Scenario::load_quietly(&args.scenario, &sets).map_err(anyhow::Error::new)?;
        let cfg = config_for(&s, ControllerKind::Gitsmc);
        let setup_t = Instant::now();
        let st = steppers(&s)?;
        let _ = laws(&s, &cfg)?;
        let setup_s = setup_t.elapsed().as_secs_f64();
        // Best of several: this VM's stalls and neighbours only ever make a run slower. Its
        // slow spells last seconds, so the full bench gives every size enough rounds for one of
        // them to land in a quiet moment (best of 5 at 1024 areas still gave exponents of
        // 1.04-1.11 within an hour on 2026-12-19).
        let reps = match (n, quick) {
            (..=64, false) => 15,
            (..=256, false) => 13,
            (_, false) => 11,
            (..=64, true) => 9,
            (..=256, true) => 7,
            (_, true) => 5,
        };
        runs_by_size.push(SizeRun {
            n,
            scenario: s,
            cfg,
            steppers: st,
            setup_s,
            reps,
            loop_times: Vec::new(),
            stable: true,
            kernel_best: f64::INFINITY,
            compact_best: f64::INFINITY,
            compact_ise: 0.0,
        });
    }
    // Rounds interleave the sizes (4, 16, ..., 1024, 4, 16, ...): a slow spell of the machine
    // then lands on every size instead of biasing the one that happened to run during it, which
    // is what moved single-pass exponents by +-0.1.
    let max_reps = runs_by_size.iter().map(|r| r.reps).max().unwrap_or(0);
    for round in 0..max_reps {
        for r in runs_by_size.iter_mut().filter(|r| round < r.reps) {
            let mut l = laws(&r.scenario, &r.cfg)?;
            let t = Instant::now();
            let trace = simulate_with(&r.scenario, &r.steppers, &mut l, "gitsmc");
            r.loop_times.push(t.elapsed().as_secs_f64());
            r.stable = crate::indices::is_stable(&trace);
            drop(trace);
            let mut l = laws(&r.scenario, &r.cfg)?;
            let t = Instant::now();
            std::hint::black_box(kernel_loop(&r.scenario, &r.steppers, &mut l));
            r.kernel_best = r.kernel_best.min(t.elapsed().as_secs_f64());
            let (ise, t) = compact_kernel(&r.scenario, ControllerKind::Gitsmc)?;
            r.compact_best = r.compact_best.min(t);
            r.compact_ise = ise;
        }
    }
    for r in runs_by_size {
        let (n, s) = (r.n, &r.scenario);
        let best = r.loop_times.iter().cloned().fold(f64::INFINITY, f64::min);
        let (kernel_best, compact_best) = (r.kernel_best, r.compact_best);
        let sim_ise = indices(&simulate(s, &r.cfg)?).ise;
        let area_steps = n as f64 * s.steps as f64;
        if n >= 64 {
            fit_points.push((n as f64, best));
            kernel_points.push((n as f64, kernel_best));
            compact_points.push((n as f64, compact_best));
        }
        scaling.push(json!({
            "areas": n, "tie_lines": s.system.tie_lines.len(), "steps": s.steps,
            "setup_s": r.setup_s, "reps_interleaved": r.reps,
            "loop_best_s": best, "loop_median_s": median(r.loop_times),
            "ns_per_area_step": best / area_steps * 1e9, "stable": r.stable,
            "kernel_best_s": kernel_best, "kernel_ns_per_area_step": kernel_best / area_steps * 1e9,
            "compact_prototype_best_s": compact_best, "compact_ns_per_area_step": compact_best / area_steps * 1e9,
            "compact_ise_rel_diff_to_simulate": (r.compact_ise - sim_ise).abs() / sim_ise,
        }));
    }
    let exponent = loglog_slope(&fit_points);
    let kernel_exponent = loglog_slope(&kernel_points);
    let compact_exponent = loglog_slope(&compact_points);
    let exponent_2pt =
        (fit_points.last().unwrap().1 / fit_points[0].1).ln() / (1024f64 / 64.0).ln();
    targets.push(target(
        "scaling exponent 64..1024 areas <= 1.1",
        format!("{exponent:.3} (least squares over 64, 256, 1024; two-point 64->1024 {exponent_2pt:.3})"),
        Some(exponent <= 1.1),
    ));
    report.insert(
        "scaling".into(),
        json!({"simulated_s": scale_duration, "controller": "gitsmc", "runs": scaling,
               "exponent_64_1024_lsq": exponent, "exponent_64_1024_two_point": exponent_2pt,
               "kernel_exponent_64_1024_lsq": kernel_exponent,
               "compact_prototype_exponent_64_1024_lsq": compact_exponent}),
    );

    Ok(())
}

/// Throughput of a batch study: `coordinator montecarlo` of the paper scenario (GITSMC, +-10 %
/// parameters), on one thread and on every CPU, in alternating rounds (best of 2 each). The two
/// must give the same numbers (the CSV byte for byte); a run's cost is also set against one
/// plain `simulate` of the nominal scenario (`single_run_s`: part 1's, or timed here, best of 3,
/// when part 1 did not run).
fn bench_batch(scenario: &Scenario, quick: bool, single_run_s: Option<f64>) -> Result<Value> {
    use crate::experiments::montecarlo::{run_montecarlo, MonteCarloSpec};
    let single_run_s = match single_run_s {
        Some(t) => t,
        None => {
            let cfg = config_for(scenario, ControllerKind::Gitsmc);
            best_time(3, || {
                std::hint::black_box(simulate(scenario, &cfg).expect("simulate"));
            })
        }
    };
    let threads = crate::experiments::jobs_or_default(None)?;
    let samples = if quick { 16 } else { 64 };
    eprintln!(
        "[bench] batch: Monte Carlo of {samples} paper runs (GITSMC), 1 thread and {threads}"
    );
    let spec = |jobs| MonteCarloSpec {
        samples,
        spread_percent: 10.0,
        controllers: vec![ControllerKind::Gitsmc.into()],
        seed: 1,
        jobs,
        vary_seeds: false,
    };
    let bar = indicatif::ProgressBar::hidden();
    let (mut one, mut all) = (f64::INFINITY, f64::INFINITY);
    let mut csvs = Vec::new();
    for _round in 0..2 {
        for (jobs, best) in [(1, &mut one), (threads, &mut all)] {
            let started = Instant::now();
            let result = run_montecarlo(scenario, &spec(jobs), &bar)?;
            let wall = started.elapsed().as_secs_f64();
            *best = best.min(wall);
            csvs.push(result.csv());
        }
    }
    let per_run_one = one / samples as f64;
    Ok(json!({
        "study": "montecarlo, paper scenario, GITSMC, +-10 % plant parameters, seed 1",
        "samples": samples,
        "threads": threads,
        "best_of": 2,
        "wall_s_one_thread": one,
        "wall_s_all_threads": all,
        "runs_per_s_one_thread": samples as f64 / one,
        "runs_per_s_all_threads": samples as f64 / all,
        "speedup": one / all,
        "parallel_efficiency": one / all / threads as f64,
        // The study's own work per run (perturbing, discretising, the nominal runs) beside a
        // bare simulate of the nominal scenario.
        "per_run_s_one_thread": per_run_one,
        "per_run_over_single_simulate": per_run_one / single_run_s,
        // Every run of the study, on either thread count, gave the same CSV.
        "identical_results": csvs.windows(2).all(|w| w[0] == w[1]),
    }))
}

/// Part 6: the bare Zenoh ping-pong, then (as asked) lockstep and realtime, which are judged
/// against it, and the cost of their processes.
fn bench_network(
    args: &BenchArgs,
    scenario: &Scenario,
    quick: bool,
    (lockstep, realtime): (bool, bool),
    report: &mut serde_json::Map<String, Value>,
    targets: &mut Vec<Target>,
) -> Result<()> {
    // Ping-pong: as the scheduler places the two processes, and both on one CPU as
    // `runtime.cpu_affinity = "areas"` places a plant and its controller; each with the answer
    // handed to a thread (as the nodes did before `runtime.dispatch`) and given inside the
    // callbacks (as lockstep nodes now do). The lockstep figures are judged against the fastest.
    // The same round trip over a raw TCP socket (no Zenoh) is the operating system's floor: the
    // share of a delivery that is Zenoh's own, and the ceiling a cheaper transport could reach.
    let count = if quick { 5000 } else { 20000 };
    let run_pingpong = |pin: Option<usize>, way: Way| -> Result<Value> {
        eprintln!(
            "[bench] bare {} ping-pong, {count} round trips{}{}",
            match way {
                Way::RawTcp => "TCP socket",
                Way::RawUnix => "Unix socket",
                _ => "zenoh",
            },
            pin.map_or(String::new(), |c| format!(", both processes on CPU {c}")),
            if way == Way::InCallbacks {
                ", in callbacks"
            } else {
                ""
            }
        );
        let children_cpu_before = children_cpu_s();
        let mut cmd = Command::new(bin_dir(args).join("lfc-pingpong"));
        cmd.args(["--count", &count.to_string(), "--json"])
            .stderr(Stdio::inherit());
        cmd.args(way.arg());
        if let Some(c) = pin {
            crate::launch::pin_command(&mut cmd, c);
        }
        crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
        let pp = cmd.output().context("running lfc-pingpong")?;
        // Both processes (the pinger waits for its ponger), start-up included: an upper bound.
        let cpu_s = children_cpu_s() - children_cpu_before;
        if !pp.status.success() {
            bail!("lfc-pingpong failed: {}", pp.status);
        }
        let mut v: Value = serde_json::from_slice(&pp.stdout).context("lfc-pingpong JSON")?;
        v["cpu_s_both_processes"] = json!(cpu_s);
        v["cpu_us_per_round_trip"] = json!(cpu_s / count as f64 * 1e6);
        v["pinned_cpu"] = json!(pin);
        v["in_callbacks"] = json!(way == Way::InCallbacks);
        Ok(v)
    };
    let mut pingpong = run_pingpong(None, Way::Thread)?;
    let first_cpu = crate::launch::allowed_cpus().first().copied().unwrap_or(0);
    let pinned = run_pingpong(Some(first_cpu), Way::Thread)?;
    let callbacks = run_pingpong(None, Way::InCallbacks)?;
    let callbacks_pinned = run_pingpong(Some(first_cpu), Way::InCallbacks)?;
    let raw = run_pingpong(None, Way::RawTcp)?;
    let raw_pinned = run_pingpong(Some(first_cpu), Way::RawTcp)?;
    let raw_unix = run_pingpong(None, Way::RawUnix)?;
    let raw_unix_pinned = run_pingpong(Some(first_cpu), Way::RawUnix)?;
    // The peer: the same exchange written against eclipse-zenoh's Python API (PyPI), unpinned
    // and on one CPU, so our ping-pong is read against a second implementation too.
    let python_peer = if args.no_python {
        Value::Null
    } else {
        let peer_count = if quick { 2000 } else { 5000 };
        let unpinned = python_pingpong(args, None, peer_count);
        let same_cpu = python_pingpong(args, Some(first_cpu), peer_count);
        match (unpinned, same_cpu) {
            (Ok(unpinned), Ok(same_cpu)) => {
                let ours_over =
                    |peer: &Value, ours: &Value| f(ours, &["rtt_p50_s"]) / f(peer, &["rtt_p50_s"]);
                json!({
                    "placed_by_scheduler": unpinned,
                    "same_cpu": same_cpu,
                    // Both answered in callbacks: ours / the peer's p50 RTT (below 1: ours is
                    // faster).
                    "ours_over_peer_rtt_p50_placed": ours_over(&unpinned, &callbacks),
                    "ours_over_peer_rtt_p50_same_cpu": ours_over(&same_cpu, &callbacks_pinned),
                })
            }
            (Err(e), _) | (_, Err(e)) => {
                eprintln!("[bench] python zenoh ping-pong failed ({e:#}); skipped");
                json!({"skipped": format!("{e:#}")})
            }
        }
    };
    // A lone pair has its CPU's caches to itself; a lockstep run's nodes share each CPU with
    // others. The like-for-like baseline: pairs on every CPU at once, as many per CPU as
    // `cpu_affinity = "areas"` puts plant-controller pairs on one: in the 4-area run and, when
    // lockstep runs, in the 16-area one (8 per CPU on two CPUs, where a 2-per-CPU baseline
    // would flatter its ceiling).
    let cpus = crate::launch::allowed_cpus();
    let mut densities = vec![(4, pairs_per_cpu(4, cpus.len()))];
    if lockstep {
        for areas in [16, 2] {
            let pairs = pairs_per_cpu(areas, cpus.len());
            if densities.iter().all(|&(_, p)| p != pairs) {
                densities.push((areas, pairs));
            }
        }
    }
    // CPU per delivery (half a round trip, both processes, timed round trips only).
    let delivery_us = |v: &Value| f(v, &["cpu_us_per_round_trip_timed"]) / 2.0;
    let mut crowded_costs = Vec::new();
    let mut crowded_runs = Vec::new();
    for &(areas, pairs) in &densities {
        // The same round trips per CPU at every density (a denser run's pairs each make fewer).
        let round_trips = (count * PAIRS_PER_CPU / pairs.max(PAIRS_PER_CPU)).max(1000);
        let zenoh = crowded_pingpong(args, &cpus, pairs, round_trips, Way::InCallbacks)?;
        let raw = crowded_pingpong(args, &cpus, pairs, round_trips, Way::RawTcp)?;
        crowded_costs.push(CrowdedCost {
            pairs_per_cpu: pairs,
            zenoh_us: delivery_us(&zenoh),
            raw_us: delivery_us(&raw),
        });
        crowded_runs.push((areas, pairs, zenoh, raw));
    }
    let delivery_cost = DeliveryCost {
        zenoh_same_cpu_us: delivery_us(&callbacks_pinned),
        zenoh_placed_us: delivery_us(&callbacks),
        raw_same_cpu_us: delivery_us(&raw_pinned),
        raw_placed_us: delivery_us(&raw),
        raw_unix_same_cpu_us: delivery_us(&raw_unix_pinned),
        raw_unix_placed_us: delivery_us(&raw_unix),
        crowded: crowded_costs,
    };
    let rtt_p99 = f(&pingpong, &["rtt_p99_s"]);
    let rtt_p50 = [&pingpong, &pinned, &callbacks, &callbacks_pinned]
        .iter()
        .map(|v| f(v, &["rtt_p50_s"]))
        .fold(f64::INFINITY, f64::min);
    let inv_rtt = 1.0 / rtt_p50;
    // The unpinned baseline of the same kind as the nodes' lockstep path (in callbacks).
    let inv_rtt_unpinned = 1.0 / f(&callbacks, &["rtt_p50_s"]);
    pingpong["same_cpu"] = pinned;
    pingpong["in_callbacks"] = callbacks;
    pingpong["in_callbacks_same_cpu"] = callbacks_pinned;
    pingpong["raw_socket"] = raw;
    pingpong["raw_socket_same_cpu"] = raw_pinned;
    pingpong["raw_unix_socket"] = raw_unix;
    pingpong["raw_unix_socket_same_cpu"] = raw_unix_pinned;
    let mut crowded_runs = crowded_runs.into_iter();
    if let Some((_, _, zenoh, raw)) = crowded_runs.next() {
        // The 4-area run's density.
        pingpong["crowded_in_callbacks"] = zenoh;
        pingpong["crowded_raw_socket"] = raw;
    }
    // The other densities: the 16-area run's (denser) and the 2-area run's (sparser).
    let four_pairs = densities[0].1;
    let (denser, sparser): (Vec<_>, Vec<_>) = crowded_runs
        .map(|(areas, pairs, zenoh, raw)| {
            (
                pairs > four_pairs,
                json!({"for_areas": areas, "pairs_per_cpu": pairs, "in_callbacks": zenoh, "raw_socket": raw}),
            )
        })
        .partition(|(denser, _)| *denser);
    pingpong["crowded_denser"] = denser.into_iter().map(|(_, v)| v).collect();
    pingpong["crowded_sparser"] = sparser.into_iter().map(|(_, v)| v).collect();
    pingpong["python_peer"] = python_peer;
    pingpong["inv_rtt_p50_best_per_s"] = json!(inv_rtt);
    pingpong["delivery_cpu_us"] = delivery_cost.to_json();
    report.insert("pingpong".into(), pingpong.clone());

    let mut cost = serde_json::Map::new();
    if lockstep {
        let baselines = (inv_rtt, inv_rtt_unpinned);
        bench_lockstep(
            args,
            scenario,
            quick,
            baselines,
            delivery_cost,
            &mut cost,
            report,
            targets,
        )?;
    }
    if realtime {
        bench_realtime(args, scenario, quick, rtt_p99, &mut cost, report, targets)?;
    }
    report.insert("cost".into(), Value::Object(cost));
    Ok(())
}

/// `scripts/peers/zenoh_pingpong.py --json` (eclipse-zenoh's Python API, answered in
/// callbacks) with `args.python`, pinned to `pin` (both processes) or not, bounded in time.
fn python_pingpong(args: &BenchArgs, pin: Option<usize>, count: usize) -> Result<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/peers/zenoh_pingpong.py");
    eprintln!(
        "[bench] peer: eclipse-zenoh (Python) ping-pong, {count} round trips{}",
        pin.map_or(String::new(), |c| format!(", both processes on CPU {c}"))
    );
    let mut cmd = Command::new(&args.python);
    cmd.arg(&script)
        .args([
            "--count",
            &count.to_string(),
            "--json",
            "--timeout-s",
            "120",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::inherit());
    if let Some(c) = pin {
        crate::launch::pin_command(&mut cmd, c);
    }
    crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
    let out = cmd
        .output()
        .with_context(|| format!("starting {} {}", args.python, script.display()))?;
    if !out.status.success() {
        bail!("{} exited with {}", script.display(), out.status);
    }
    serde_json::from_slice(&out.stdout).context("zenoh_pingpong.py JSON")
}

/// How `lfc-pingpong` answers: Zenoh with the answer handed to a thread, Zenoh answered in
/// the callbacks, or the raw TCP socket.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Way {
    Thread,
    InCallbacks,
    RawTcp,
    RawUnix,
}

impl Way {
    fn arg(self) -> Option<&'static str> {
        match self {
            Way::Thread => None,
            Way::InCallbacks => Some("--in-callbacks"),
            Way::RawTcp => Some("--raw-tcp"),
            Way::RawUnix => Some("--raw-unix"),
        }
    }
}

/// Ping-pong pairs per CPU of the crowded baseline on a two-CPU machine for the 4-area run, and
/// the density whose round trips per pair are the full count (denser baselines make fewer per
/// pair, so that every density makes as many per CPU).
const PAIRS_PER_CPU: usize = 2;

/// Plant-controller pairs on the busiest CPU when `cpu_affinity = "areas"` places `areas` areas
/// on `cpus` CPUs ([`crate::launch::area_cpus`]: consecutive areas per CPU; everything on one CPU
/// when there are fewer than two).
fn pairs_per_cpu(areas: usize, cpus: usize) -> usize {
    if cpus < 2 {
        return areas.max(1);
    }
    let placed = crate::launch::area_cpus(areas, &(0..cpus).collect::<Vec<_>>());
    (0..cpus)
        .map(|c| placed.iter().filter(|p| **p == Some(c)).count())
        .max()
        .unwrap_or(1)
        .max(1)
}

/// `pairs_per_cpu` ping-pongs (`lfc-pingpong --json`, answered `way`) pinned to every allowed
/// CPU, all at once; the pairs' figures and their means.
fn crowded_pingpong(
    args: &BenchArgs,
    cpus: &[usize],
    pairs_per_cpu: usize,
    count: usize,
    way: Way,
) -> Result<Value> {
    /// Kills and reaps whatever pinger is still running when the bench leaves early.
    struct Pingers(Vec<std::process::Child>);
    impl Drop for Pingers {
        fn drop(&mut self) {
            for child in &mut self.0 {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
    let cpus: Vec<usize> = if cpus.is_empty() {
        vec![0]
    } else {
        cpus.to_vec()
    };
    eprintln!(
        "[bench] {} ping-pong pairs ({way:?}) at once, {pairs_per_cpu} on each of CPUs \
         {cpus:?}, {count} round trips each",
        pairs_per_cpu * cpus.len()
    );
    let mut pingers = Pingers(Vec::new());
    for &cpu in cpus.iter().cycle().take(pairs_per_cpu * cpus.len()) {
        let mut cmd = Command::new(bin_dir(args).join("lfc-pingpong"));
        cmd.args(["--count", &count.to_string(), "--json"])
            .args(way.arg())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        crate::launch::pin_command(&mut cmd, cpu);
        crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
        pingers
            .0
            .push(cmd.spawn().context("spawning lfc-pingpong")?);
    }
    let mut pairs = Vec::new();
    while let Some(child) = pingers.0.pop() {
        let out = child
            .wait_with_output()
            .context("waiting for lfc-pingpong")?;
        if !out.status.success() {
            bail!("crowded lfc-pingpong ({way:?}) failed: {}", out.status);
        }
        let v: Value = serde_json::from_slice(&out.stdout).context("lfc-pingpong JSON")?;
        pairs.push(v);
    }
    let mean = |field: &str| pairs.iter().map(|v| f(v, &[field])).sum::<f64>() / pairs.len() as f64;
    Ok(json!({
        "pairs": pairs.len(),
        "pairs_per_cpu": pairs_per_cpu,
        "cpus": cpus,
        "raw_tcp": way == Way::RawTcp,
        "round_trips": count,
        "rtt_p50_s": mean("rtt_p50_s"),
        "rtt_p99_s": mean("rtt_p99_s"),
        "cpu_us_per_round_trip_timed": mean("cpu_us_per_round_trip_timed"),
        "each_pair": pairs,
    }))
}

/// CPU per delivery (one message from one process to another, both ends' CPU) of the bare
/// ping-pongs, in microseconds: Zenoh answered in callbacks (the lockstep nodes' path) and the
/// raw TCP socket, each with both processes on one CPU, as the scheduler placed them, and
/// crowded (pairs on every CPU at once, as many per CPU as a lockstep run has).
#[derive(Clone, Debug)]
struct DeliveryCost {
    zenoh_same_cpu_us: f64,
    zenoh_placed_us: f64,
    raw_same_cpu_us: f64,
    raw_placed_us: f64,
    /// A raw Unix stream socket (the OS's floor for the link the nodes use by default).
    raw_unix_same_cpu_us: f64,
    raw_unix_placed_us: f64,
    /// The 4-area run's density first.
    crowded: Vec<CrowdedCost>,
}

/// The crowded ping-pongs' CPU per delivery at one density.
#[derive(Clone, Copy, Debug)]
struct CrowdedCost {
    pairs_per_cpu: usize,
    zenoh_us: f64,
    raw_us: f64,
}

impl CrowdedCost {
    fn to_json(self) -> Value {
        json!({
            "pairs_per_cpu": self.pairs_per_cpu,
            "zenoh_in_callbacks": self.zenoh_us,
            "raw_tcp": self.raw_us,
            "zenoh_over_raw": self.zenoh_us / self.raw_us,
        })
    }
}

impl DeliveryCost {
    /// The crowded cost measured at `pairs_per_cpu`, or else at the nearest density measured.
    fn crowded_at(&self, pairs_per_cpu: usize) -> CrowdedCost {
        *self
            .crowded
            .iter()
            .min_by_key(|c| c.pairs_per_cpu.abs_diff(pairs_per_cpu))
            .expect("at least the 4-area density is measured")
    }

    fn to_json(&self) -> Value {
        let four = self.crowded[0];
        json!({
            "zenoh_in_callbacks_same_cpu": self.zenoh_same_cpu_us,
            "zenoh_in_callbacks_placed_by_scheduler": self.zenoh_placed_us,
            "zenoh_in_callbacks_crowded": four.zenoh_us,
            "raw_tcp_same_cpu": self.raw_same_cpu_us,
            "raw_tcp_placed_by_scheduler": self.raw_placed_us,
            "raw_tcp_crowded": four.raw_us,
            "raw_unix_same_cpu": self.raw_unix_same_cpu_us,
            "raw_unix_placed_by_scheduler": self.raw_unix_placed_us,
            "zenoh_over_raw_same_cpu": self.zenoh_same_cpu_us / self.raw_same_cpu_us,
            "zenoh_over_raw_placed_by_scheduler": self.zenoh_placed_us / self.raw_placed_us,
            "zenoh_over_raw_crowded": four.zenoh_us / four.raw_us,
            "crowded_by_density": self.crowded.iter().map(|c| c.to_json()).collect::<Vec<_>>(),
        })
    }
}

/// Messages from one process to another in one lockstep control step: each area's measurement
/// to its controller and command back, each plant's frequency share to each neighbour, and what
/// the recorder subscribes to (`record_in_run`: the resolved recording).
pub fn deliveries_per_step(system: &plant_node::PlantSystem, record_in_run: &str) -> f64 {
    let areas = system.model.areas.len() as f64;
    let shares: usize = system.model.areas.iter().map(|a| a.neighbours.len()).sum();
    let recorder = match record_in_run {
        // Measurements, commands and one share publication per area.
        "all" => 3.0 * areas,
        "measurements" => areas,
        // One block per area per up to 128 steps.
        "blocks" => areas / 128.0,
        _ => f64::NAN,
    };
    2.0 * areas + shares as f64 + recorder
}

/// Why this process may not put a thread in `SCHED_FIFO` at `priority`, or None if it may.
/// Asked on a thread of its own, which then ends: the bench stays in its own class.
fn fifo_refusal(priority: u8) -> Option<String> {
    std::thread::spawn(move || {
        transport::sched::apply_to_this_thread(Scheduling::Fifo { priority })
    })
    .join()
    .expect("scheduling probe")
    .err()
    .map(|e| e.to_string())
}

/// Lockstep runs, as fractions of the ping-pong's 1/RTT (the fastest and the unpinned
/// in-callbacks one), and of the steps/s the machine's CPUs allow at the ping-pongs' cost per
/// delivery.
#[allow(clippy::too_many_arguments)]
fn bench_lockstep(
    args: &BenchArgs,
    scenario: &Scenario,
    quick: bool,
    (inv_rtt, inv_rtt_unpinned): (f64, f64),
    delivery_cost: DeliveryCost,
    cost: &mut serde_json::Map<String, Value>,
    report: &mut serde_json::Map<String, Value>,
    targets: &mut Vec<Target>,
) -> Result<()> {
    // Lockstep 4 (paper) and 16 areas as configured by default (`record = "auto"`, which is
    // "blocks" in lockstep; first on the node threads for the ratio), then the recordings of
    // every message ("all") and of every measurement ("measurements"), and the default again
    // unpinned. The default, "all", the default in `SCHED_FIFO` and the default unpinned on 4
    // areas, the target row and its most-asked-for comparisons, run in alternating rounds and
    // are reported as the median run: a single run moves by 1.5x with the machine's slow spells
    // (docs/benchmarks.md). The unpinned row is in the rounds because it is what
    // `cpu_affinity = "auto"` is chosen against: as one run, on 2026-12-21, it came out above
    // the pinned median while four alternating pairs by hand had pinned ahead in every pair.
    // The `SCHED_FIFO` row is skipped, and says why, where the bench may not use that class.
    // --quick: 5,000 steps a run, a few seconds each; the rate is timed from x(0) to the last
    // x(k) by the plants' clocks, so the start-up of nine processes does not dilute it.
    let paper_duration = if quick { 50.0 } else { 400.0 };
    let sixteen = if quick { 20.0 } else { 100.0 };
    let rounds = args.lockstep_rounds.unwrap_or(if quick { 1 } else { 3 });
    let fifo_priority = crate::scenario::DEFAULT_FIFO_PRIORITY as u8;
    let fifo_refused = fifo_refusal(fifo_priority);
    let mut plan = lockstep_plan(scenario.area_count(), paper_duration, sixteen, rounds);
    let mut lockstep = Vec::new();
    if let Some(e) = &fifo_refused {
        let areas = scenario.area_count();
        eprintln!("[bench] lockstep {areas} areas, scheduling = fifo: skipped ({e})");
        lockstep.push(json!({
            "areas": areas, "record": "auto", "cpu_affinity": "areas", "dispatch": "auto",
            "scheduling": {"setting": "fifo"}, "skipped": e,
        }));
        plan.retain(|row| !row.fifo);
    }
    // Per configuration, in the order first run: (steps/s, row, cost) of each of its runs.
    type Runs = Vec<(LockstepRow, Vec<(f64, Value, Value)>)>;
    let mut runs: Runs = Vec::new();
    for config in plan {
        let LockstepRow {
            areas,
            simulated_s: duration,
            record,
            dispatch,
            fifo,
            tcp,
            ..
        } = config;
        // The user's overrides first; the row's own settings win over them.
        let mut sets = args.scenario_overrides.clone();
        sets.extend(config.sets(fifo_priority));
        sets.extend(fold_disturbances(scenario, areas));
        let system = match Scenario::load_quietly(&args.scenario, &sets) {
            Ok(s) => s.system,
            // A scenario another grid cannot take (an area's parameters or impairments set for
            // an area it does not have) skips that row and says why; the bench goes on.
            Err(e) if config.preset.is_some() => {
                eprintln!("[bench] lockstep {areas} areas: skipped ({e})");
                lockstep.push(json!({
                    "areas": areas, "record": record, "cpu_affinity": config.cpu_affinity(),
                    "dispatch": dispatch, "scheduling": {"setting": "inherit"},
                    "skipped": e.to_string(),
                }));
                continue;
            }
            Err(e) => return Err(anyhow::Error::new(e)),
        };
        let affinity = config.cpu_affinity();
        eprintln!(
            "[bench] lockstep {areas} areas, {duration} s simulated, runtime.record = {record}, \
             cpu_affinity = {affinity}, dispatch = {dispatch}{}{}",
            if fifo { ", scheduling = fifo" } else { "" },
            if tcp { ", link = tcp" } else { "" }
        );
        let out = args.out.join(config.directory_name());
        let run = run_distributed_child(args, "lockstep", None, &sets, &out)?;
        let t = &run.summary["transport"];
        let sps = f(t, &["control_steps_per_s"]);
        let procs = proc_json(&run.procs, areas, duration);
        let all_cpu_s = f(&procs, &["cpu_s_plants"])
            + f(&procs, &["cpu_s_controllers"])
            + f(&procs, &["cpu_s_coordinator"]);
        // What the CPUs allow if every delivery cost what a ping-pong delivery costs and
        // nothing else did: the transport's ceiling, with Zenoh and with a raw socket, for a
        // lone pair on one CPU and for pairs crowded as the run's nodes are.
        let deliveries = deliveries_per_step(&system, t["record"].as_str().unwrap_or("?"));
        let allowed = crate::launch::allowed_cpus().len();
        let cpus = allowed.max(1) as f64;
        let ceiling = |per_delivery_us: f64| cpus * 1e6 / (deliveries * per_delivery_us);
        let crowded = delivery_cost.crowded_at(pairs_per_cpu(areas, allowed));
        let cpu_us_per_step = all_cpu_s / (duration / scenario.step_s()) * 1e6;
        let row = json!({
            "areas": areas, "simulated_s": duration, "record": record,
            "record_in_run": t["record"], "cpu_affinity": affinity,
            "dispatch": dispatch, "dispatch_in_run": t["dispatch"],
            "scheduling": t["scheduling"],
            "link": t["link"],
            "control_steps_per_s": sps,
            // The run's rate over the coordinator's wall (the figure before 2026-12-24).
            "control_steps_per_s_over_coordinator_wall": t["control_steps_per_s_over_coordinator_wall"],
            "cpu_us_per_step_all_processes": cpu_us_per_step,
            "deliveries_per_step": deliveries,
            "cpu_us_per_delivery": cpu_us_per_step / deliveries,
            "steps_per_s_ceiling_at_zenoh_delivery_cost": ceiling(delivery_cost.zenoh_same_cpu_us),
            "steps_per_s_ceiling_at_raw_tcp_delivery_cost": ceiling(delivery_cost.raw_same_cpu_us),
            "steps_per_s_ceiling_at_raw_unix_delivery_cost": ceiling(delivery_cost.raw_unix_same_cpu_us),
            "fraction_of_zenoh_ceiling": sps / ceiling(delivery_cost.zenoh_same_cpu_us),
            "crowded_pairs_per_cpu": crowded.pairs_per_cpu,
            "steps_per_s_ceiling_at_crowded_zenoh_delivery_cost": ceiling(crowded.zenoh_us),
            "steps_per_s_ceiling_at_crowded_raw_tcp_delivery_cost": ceiling(crowded.raw_us),
            "fraction_of_crowded_zenoh_ceiling": sps / ceiling(crowded.zenoh_us),
            "fraction_of_inv_rtt_p50": sps / inv_rtt,
            "fraction_of_inv_rtt_p50_unpinned_pingpong": sps / inv_rtt_unpinned,
            "latency_measurement_to_command_s": t["latency_measurement_to_command_s"],
            "wall_s": t["wall_s"], "cost": procs,
            // Every `--set` of the child run, in order: the user's, then the row's.
            "overrides": run.summary["provenance"]["overrides"],
            // The summary's cost (the kernel's figures at exit of each node the coordinator
            // reaped, and the nodes' own last reports under reported_by_nodes), beside the
            // polling.
            "cost_in_summary": t["cost"],
        });
        match runs.iter_mut().find(|(c, _)| *c == config) {
            Some((_, of_config)) => of_config.push((sps, row, procs)),
            None => runs.push((config, vec![(sps, row, procs)])),
        }
    }
    // Steps/s of the 4-area pinned in-callbacks rows (the target row and its comparisons).
    let mut pinned_4: BTreeMap<&str, f64> = BTreeMap::new();
    // The default configuration's deliveries per second at each grid size: steps/s times
    // deliveries per step.
    let mut deliveries_per_s = serde_json::Map::new();
    let mut fifo_4 = None;
    let mut unpinned_4 = None;
    let mut tcp_4 = None;
    for (config, mut of_config) in runs {
        let LockstepRow {
            areas,
            record,
            pinned,
            dispatch,
            fifo,
            tcp,
            ..
        } = config;
        let all_runs: Vec<f64> = of_config.iter().map(|(sps, _, _)| *sps).collect();
        // The median run (the lower middle one of an even count) stands for the configuration.
        of_config.sort_by(|x, y| x.0.total_cmp(&y.0));
        let (sps, mut row, procs) = of_config.swap_remove((of_config.len() - 1) / 2);
        row["runs_control_steps_per_s"] = json!(all_runs);
        let zenoh_ceiling = f(&row, &["steps_per_s_ceiling_at_zenoh_delivery_cost"]);
        let crowded_ceiling = f(
            &row,
            &["steps_per_s_ceiling_at_crowded_zenoh_delivery_cost"],
        );
        let default_recording = record == "auto";
        if default_recording && pinned && dispatch == "auto" && !fifo && !tcp {
            deliveries_per_s.insert(
                areas.to_string(),
                json!({
                    "deliveries_per_s": sps * f(&row, &["deliveries_per_step"]),
                    "deliveries_per_step": row["deliveries_per_step"],
                    "control_steps_per_s": sps,
                    "fraction_of_inv_rtt_p50": row["fraction_of_inv_rtt_p50"],
                }),
            );
        }
        lockstep.push(row);
        if tcp && areas == 4 {
            tcp_4 = Some(sps);
        } else if fifo && areas == 4 {
            fifo_4 = Some(sps);
        } else if pinned && dispatch == "auto" && areas == 4 {
            pinned_4.insert(record, sps);
        } else if !pinned && default_recording && dispatch == "auto" && areas == 4 {
            unpinned_4 = Some(sps);
        }
        let role = config.role();
        if let RowRole::Variant(variant) = role {
            targets.push(target(
                &format!("({variant}) lockstep 4 areas >= 5,000 control steps/s"),
                format!(
                    "{sps:.0} steps/s (median of the runs {all_runs:.0?}) = {:.0} % of 1/RTT p50 \
                     (same CPU), {:.0} % of the unpinned one",
                    100.0 * sps / inv_rtt,
                    100.0 * sps / inv_rtt_unpinned
                ),
                Some(sps >= 5000.0),
            ));
            targets.push(target(
                &format!("({variant}) lockstep 4 areas >= 50 % of bare ping-pong 1/RTT"),
                format!(
                    "{:.0} % of the fastest 1/RTT p50 = {inv_rtt:.0}/s",
                    100.0 * sps / inv_rtt
                ),
                Some(sps >= 0.5 * inv_rtt),
            ));
        } else if role == RowRole::Target {
            // What the transport leaves room for: the CPUs' steps/s if every delivery cost
            // what the cheapest ping-pong delivery costs and nothing else cost anything.
            let ceiling = zenoh_ceiling;
            targets.push(target(
                "lockstep 4 areas >= 5,000 control steps/s",
                format!(
                    "{sps:.0} steps/s (median of the runs {all_runs:.0?}); the CPUs allow \
                     {ceiling:.0} at a lone same-CPU zenoh delivery's cost, \
                     {crowded_ceiling:.0} at a crowded one's"
                ),
                Some(sps >= 5000.0),
            ));
            targets.push(target(
                "lockstep 4 areas >= 50 % of bare ping-pong 1/RTT",
                format!(
                    "{:.0} % of 1/RTT p50 = {inv_rtt:.0}/s; the CPUs allow {:.0} % at a \
                     lone same-CPU zenoh delivery's cost, {:.0} % at a crowded one's",
                    100.0 * sps / inv_rtt,
                    100.0 * ceiling / inv_rtt,
                    100.0 * crowded_ceiling / inv_rtt
                ),
                Some(sps >= 0.5 * inv_rtt),
            ));
            let mb = procs["peak_rss_max_node_mb"].as_f64().unwrap_or(f64::NAN);
            targets.push(target(
                "each node process < 30 MB resident (lockstep 4 areas)",
                format!(
                    "largest VmHWM {mb:.1} MB over {} node processes",
                    procs["node_processes_seen"]
                ),
                Some(mb < 30.0 && procs["node_processes_seen"].as_u64().unwrap_or(0) > 0),
            ));
            cost.insert("lockstep_4".into(), procs.clone());
        } else if role == RowRole::OtherGrid && default_recording {
            cost.insert(format!("lockstep_{areas}"), procs.clone());
        }
    }
    // The recording's price: the default (blocks) against every message on the wire, medians
    // of alternating runs.
    if let (Some(default), Some(all)) = (pinned_4.get("auto"), pinned_4.get("all")) {
        report.insert("lockstep_4_default_over_all".into(), json!(default / all));
    }
    // What `SCHED_FIFO` (nodes at fifo_priority, the coordinator one below) gives lockstep.
    if let (Some(fifo), Some(default)) = (fifo_4, pinned_4.get("auto")) {
        report.insert("lockstep_4_fifo_over_default".into(), json!(fifo / default));
    }
    // What `cpu_affinity = "auto"` (pinned in lockstep) gives over leaving placement to the
    // scheduler, medians of alternating runs.
    if let (Some(default), Some(unpinned)) = (pinned_4.get("auto"), unpinned_4) {
        report.insert(
            "lockstep_4_pinned_over_unpinned".into(),
            json!(default / unpinned),
        );
    }
    // What `runtime.link = "auto"` (Unix sockets between the nodes the coordinator starts)
    // gives over TCP loopback, medians of alternating runs.
    if let (Some(default), Some(tcp)) = (pinned_4.get("auto"), tcp_4) {
        report.insert("lockstep_4_unix_over_tcp".into(), json!(default / tcp));
    }
    report.insert("lockstep".into(), Value::Array(lockstep));
    report.insert(
        "lockstep_deliveries_per_s_by_areas".into(),
        Value::Object(deliveries_per_s),
    );

    Ok(())
}

/// The lockstep part's runs in order (see [`bench_lockstep`]): the scenario's own grid of
/// `scenario_areas` (the paper's 4 unless the user's overrides chose another) in `rounds`
/// alternating rounds, and once each the smaller and larger grids beside it.
fn lockstep_plan(
    scenario_areas: usize,
    paper_duration: f64,
    sixteen_s: f64,
    rounds: u32,
) -> Vec<LockstepRow> {
    let default_row = LockstepRow {
        // The paper's 4, unless the user's overrides chose another grid: the rows are labelled,
        // and judged against the 4-area targets, by the grid they ran.
        areas: scenario_areas,
        preset: None,
        simulated_s: paper_duration,
        record: "auto",
        pinned: true,
        dispatch: "auto",
        fifo: false,
        tcp: false,
    };
    let mut plan = vec![LockstepRow {
        dispatch: "thread",
        ..default_row
    }];
    for round in 0..rounds {
        plan.push(default_row);
        plan.push(LockstepRow {
            record: "all",
            ..default_row
        });
        plan.push(LockstepRow {
            fifo: true,
            ..default_row
        });
        plan.push(LockstepRow {
            pinned: false,
            ..default_row
        });
        plan.push(LockstepRow {
            tcp: true,
            ..default_row
        });
        if round == 0 {
            // Two areas (five processes, six deliveries a step) beside four and sixteen: how
            // the steps/s fall as the deliveries per step grow, with the transport the same.
            // A grid the scenario's own rows already run is not run again under a preset (its
            // rows would share their directory and their entry by grid size).
            if scenario_areas != 2 {
                plan.push(LockstepRow {
                    areas: 2,
                    preset: Some(TWO_AREA_PRESET),
                    ..default_row
                });
            }
            if scenario_areas != 16 {
                let sixteen_areas = LockstepRow {
                    areas: 16,
                    preset: Some("sparse-random-16"),
                    simulated_s: sixteen_s,
                    ..default_row
                };
                plan.extend([
                    sixteen_areas,
                    LockstepRow {
                        record: "all",
                        ..sixteen_areas
                    },
                ]);
            }
            plan.push(LockstepRow {
                record: "measurements",
                ..default_row
            });
        }
    }
    plan
}

/// The bench's smallest lockstep grid.
const TWO_AREA_PRESET: &str = "two-area-textbook";

/// `--set`s that move each disturbance of `scenario` given for an area beyond `areas` onto area
/// ((a - 1) mod areas) + 1, so that a row on a smaller grid than the scenario's runs its whole
/// schedule (the paper's loads of areas 3 and 4 fall on areas 1 and 2 of the two-area grid).
fn fold_disturbances(scenario: &Scenario, areas: usize) -> Vec<String> {
    let d = &scenario.file.disturbances;
    let mut sets = Vec::new();
    for (kind, events) in [("load", &d.load), ("pv", &d.pv), ("wind", &d.wind)] {
        for (i, event) in events.iter().enumerate() {
            if let crate::scenario::AreaSelector::One(a) = event.area {
                if a > areas as i64 {
                    let folded = (a - 1).rem_euclid(areas as i64) + 1;
                    sets.push(format!("disturbances.{kind}.{i}.area={folded}"));
                }
            }
        }
    }
    sets
}

/// One row of the lockstep part: what its run sets in the scenario (see [`bench_lockstep`]).
#[derive(Clone, Copy, PartialEq)]
struct LockstepRow {
    areas: usize,
    /// `system.preset`, where the row is not the paper's 4 areas.
    preset: Option<&'static str>,
    simulated_s: f64,
    /// `runtime.record`.
    record: &'static str,
    /// `runtime.cpu_affinity = "areas"` if true, `"none"` if not.
    pinned: bool,
    /// `runtime.dispatch`.
    dispatch: &'static str,
    /// `runtime.scheduling = "fifo"` at the default priority.
    fifo: bool,
    /// `runtime.link = "tcp"` instead of the default (Unix sockets here).
    tcp: bool,
}

/// What a lockstep row is for: the targets are for the paper's 4 areas, so a row on another
/// grid is reported and never judged.
#[derive(Clone, Debug, PartialEq)]
enum RowRole {
    /// The default configuration on 4 areas, judged against the targets.
    Target,
    /// Another recording or `SCHED_FIFO` on 4 areas, judged beside the target row (not the
    /// default: FIFO takes root or CAP_SYS_NICE, and would starve the machine's other work).
    Variant(String),
    /// A setting compared with the default (unpinned, on the node threads, TCP), not judged.
    Comparison,
    /// The default or a recording on a grid other than 4 areas, reported only.
    OtherGrid,
}

impl LockstepRow {
    fn role(&self) -> RowRole {
        let four = self.areas == 4;
        let in_callbacks_pinned = self.pinned && self.dispatch == "auto";
        if self.fifo && four {
            RowRole::Variant("scheduling = fifo".into())
        } else if in_callbacks_pinned && !self.tcp && !self.fifo && self.record != "auto" && four {
            RowRole::Variant(format!("record = {}", self.record))
        } else if !in_callbacks_pinned || self.tcp || self.fifo {
            RowRole::Comparison
        } else if four {
            RowRole::Target
        } else {
            RowRole::OtherGrid
        }
    }

    fn cpu_affinity(&self) -> &'static str {
        if self.pinned {
            "areas"
        } else {
            "none"
        }
    }

    /// The `--set` overrides of the run.
    fn sets(&self, fifo_priority: u8) -> Vec<String> {
        let mut sets = vec![format!("time.duration_s={}", self.simulated_s)];
        if let Some(p) = self.preset {
            sets.push(format!("system.preset=\"{p}\""));
        }
        sets.push(format!("runtime.record=\"{}\"", self.record));
        sets.push(format!("runtime.dispatch=\"{}\"", self.dispatch));
        sets.push(format!("runtime.cpu_affinity=\"{}\"", self.cpu_affinity()));
        if self.fifo {
            sets.push("runtime.scheduling=\"fifo\"".into());
            sets.push(format!("runtime.fifo_priority={fifo_priority}"));
        }
        if self.tcp {
            sets.push("runtime.link=\"tcp\"".into());
        }
        sets
    }

    /// The run's output directory under the bench's: `lockstep-<areas>` and a suffix per
    /// setting that differs from the default.
    fn directory_name(&self) -> String {
        format!(
            "lockstep-{}{}{}{}{}{}",
            self.areas,
            if self.record == "auto" {
                String::new()
            } else {
                format!("-{}", self.record)
            },
            if self.pinned { "" } else { "-unpinned" },
            if self.dispatch == "auto" {
                ""
            } else {
                "-thread"
            },
            if self.fifo { "-fifo" } else { "" },
            if self.tcp { "-tcp" } else { "" }
        )
    }
}

/// One realtime run with its bare sleep loop and paced ping-pong beside it (see
/// [`bench_realtime`]).
struct RealtimeRound {
    /// The row as one round reports it (the figures of this run and its baselines).
    entry: Value,
    overruns: f64,
    node_periods: f64,
    bare_overruns: f64,
    bare_periods: f64,
    p99_s: f64,
    paced_p99_s: f64,
}

/// One row of the realtime part: its control rate, the run's scheduling and dispatch.
#[derive(Clone, Copy)]
struct RealtimeRow {
    hz: f64,
    speed: f64,
    sim_s: f64,
    scheduling: Scheduling,
    dispatch: Dispatch,
}

impl RealtimeRow {
    fn fifo(&self) -> bool {
        self.scheduling != Scheduling::Inherit
    }

    /// The rows that are judged against the targets; the `"thread"` row is for the ratio.
    fn judged(&self) -> bool {
        self.dispatch == Dispatch::Auto
    }

    fn label(&self, fifo_priority: u8) -> String {
        match (self.hz < 500.0, self.fifo(), self.judged()) {
            (true, _, _) => "100 Hz".to_string(),
            (false, false, true) => "1 kHz".to_string(),
            (false, false, false) => format!("1 kHz, dispatch = {}", self.dispatch.name()),
            (false, true, _) => format!("1 kHz, scheduling = fifo (priority {fifo_priority})"),
        }
    }
}

fn realtime_round(
    args: &BenchArgs,
    scenario: &Scenario,
    row: RealtimeRow,
    round: u32,
    rtt_p99: f64,
) -> Result<RealtimeRound> {
    let RealtimeRow {
        hz,
        speed,
        sim_s,
        scheduling,
        dispatch,
    } = row;
    let areas = scenario.area_count();
    let period = Duration::from_secs_f64(scenario.step_s() / speed);
    let periods = (sim_s / scenario.step_s()).round() as u64;
    // The bare loop and a ping-pong paced at the control period run during the realtime
    // run, so all three see the same VM stalls, and in the run's scheduling class (the
    // loop's threads and the ping-pong's processes inherit it from the spawning thread).
    let bare = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500)); // past the node start-up
        bare_sleep_loops(period, periods, 4, scheduling)
    });
    let wall_s = sim_s / speed;
    let paced_count = ((wall_s - 3.0).max(1.0) / period.as_secs_f64()) as usize;
    let pp_exe = bin_dir(args).join("lfc-pingpong");
    let period_us = period.as_micros() as u64;
    let paced = std::thread::spawn(move || -> Result<Value> {
        transport::sched::apply_to_this_thread(scheduling)?;
        let mut cmd = Command::new(pp_exe);
        cmd.args([
            "--count",
            &paced_count.to_string(),
            "--period-us",
            &period_us.to_string(),
            "--json",
        ])
        .stderr(Stdio::inherit());
        crate::launch::end_with_parent(&mut cmd, libc::SIGTERM);
        let out = cmd.output()?;
        if !out.status.success() {
            bail!("paced lfc-pingpong failed: {}", out.status);
        }
        Ok(serde_json::from_slice(&out.stdout)?)
    });
    let out = args.out.join(format!(
        "realtime-{}hz{}{}{}",
        hz as u64,
        if row.fifo() { "-fifo" } else { "" },
        if row.judged() { "" } else { "-thread" },
        if round > 1 {
            format!("-round{round}")
        } else {
            String::new()
        }
    ));
    // The user's overrides first; the row's own settings win over them.
    let mut sets = args.scenario_overrides.clone();
    sets.extend([
        format!("time.duration_s={sim_s}"),
        format!("runtime.dispatch=\"{}\"", dispatch.name()),
    ]);
    if let Scheduling::Fifo { priority } = scheduling {
        sets.push("runtime.scheduling=\"fifo\"".into());
        sets.push(format!("runtime.fifo_priority={priority}"));
    }
    let run = run_distributed_child(args, "realtime", Some(speed), &sets, &out)?;
    let bare = bare.join().expect("bare loop");
    let paced = paced.join().expect("paced ping-pong thread")?;
    let paced_p99 = f(&paced, &["rtt_p99_s"]);
    let t = &run.summary["transport"];
    let overruns = f(t, &["deadline_overruns"]);
    let per10k = overruns * 1e4 / (periods as f64 * areas as f64);
    let bare10k = f(&bare, &["overruns_per_10k_periods"]);
    let lat = &t["latency_measurement_to_command_s"];
    let p99 = f(lat, &["p99_max_over_areas"]);
    let bare_overruns = f(&bare, &["overruns"]);
    let bare_periods = f(&bare, &["periods_per_thread"]) * f(&bare, &["threads"]);
    let entry = json!({
        "control_hz": hz, "speed_factor": speed, "simulated_s": sim_s, "periods_per_area": periods,
        "scheduling": run.summary["transport"]["scheduling"],
        "dispatch": dispatch.name(), "judged": row.judged(),
        "dispatch_in_run": t["dispatch"],
        "overruns": overruns, "overruns_per_10k_periods": per10k,
        "bare_sleep_loop": bare,
        "overruns_ratio_to_bare": per10k / bare10k.max(1e-9),
        "latency_measurement_to_command_s": lat,
        "latency_p99_ratio_to_pingpong_p99": p99 / rtt_p99,
        "paced_pingpong": paced,
        "latency_p99_ratio_to_paced_pingpong_p99": p99 / paced_p99,
        "effective_speed_factor": t["effective_speed_factor"],
        "loop_delay": t["loop_delay"],
        "ise": run.summary["indices"]["ISE"],
        "cost": proc_json(&run.procs, areas, sim_s),
        // Every `--set` of the child run, in order: the user's, then the row's.
        "overrides": run.summary["provenance"]["overrides"],
    });
    Ok(RealtimeRound {
        entry,
        overruns,
        node_periods: periods as f64 * areas as f64,
        bare_overruns,
        bare_periods,
        p99_s: p99,
        paced_p99_s: paced_p99,
    })
}

/// The row of several rounds of one realtime configuration. The overrun counts and their
/// exposures are summed (counts of independent runs add, and their pooled rate is what a
/// ratio of single rounds, each a few hundred events or none, estimates poorly); the latency
/// ratio is the median round's. Every other field is that median round's
/// (`representative_round`, 1-based), and the per-round figures are listed beside.
fn pool_realtime_rounds(rounds: &[RealtimeRound]) -> PooledRounds {
    let n = rounds.len();
    let ratios: Vec<f64> = rounds.iter().map(|r| r.p99_s / r.paced_p99_s).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| ratios[a].total_cmp(&ratios[b]));
    // The lower middle one of an even count, as the lockstep rows take their median.
    let median_round = order[(n - 1) / 2];
    let mut entry = rounds[median_round].entry.clone();
    let overruns: f64 = rounds.iter().map(|r| r.overruns).sum();
    let node_periods: f64 = rounds.iter().map(|r| r.node_periods).sum();
    let bare_overruns: f64 = rounds.iter().map(|r| r.bare_overruns).sum();
    let bare_periods: f64 = rounds.iter().map(|r| r.bare_periods).sum();
    let per10k = overruns * 1e4 / node_periods;
    let bare10k = bare_overruns * 1e4 / bare_periods;
    entry["rounds"] = json!(n);
    entry["representative_round"] = json!(median_round + 1);
    entry["overruns"] = json!(overruns);
    entry["node_periods"] = json!(node_periods.round() as u64);
    entry["overruns_per_10k_periods"] = json!(per10k);
    entry["overruns_ratio_to_bare"] = json!(per10k / bare10k.max(1e-9));
    let bare = &mut entry["bare_sleep_loop"];
    bare["overruns"] = json!(bare_overruns);
    bare["periods_per_thread"] =
        json!((bare_periods / f(bare, &["threads"]).max(1.0)).round() as u64);
    bare["overruns_per_10k_periods"] = json!(bare10k);
    entry["rounds_overruns"] = json!(rounds.iter().map(|r| r.overruns).collect::<Vec<_>>());
    entry["rounds_bare_overruns"] =
        json!(rounds.iter().map(|r| r.bare_overruns).collect::<Vec<_>>());
    entry["rounds_latency_p99_s"] = json!(rounds.iter().map(|r| r.p99_s).collect::<Vec<_>>());
    entry["rounds_latency_p99_ratio_to_paced_pingpong_p99"] = json!(ratios);
    PooledRounds {
        entry,
        overruns,
        node_periods,
        bare_overruns,
        bare_periods,
        median_round,
    }
}

/// What [`pool_realtime_rounds`] makes of a row's rounds: the row, and the sums it reports.
struct PooledRounds {
    entry: Value,
    overruns: f64,
    node_periods: f64,
    bare_overruns: f64,
    bare_periods: f64,
    /// 0-based.
    median_round: usize,
}

/// Realtime runs beside a bare sleep loop and a paced ping-pong running at the same time.
fn bench_realtime(
    args: &BenchArgs,
    scenario: &Scenario,
    quick: bool,
    rtt_p99: f64,
    cost: &mut serde_json::Map<String, Value>,
    report: &mut serde_json::Map<String, Value>,
    targets: &mut Vec<Target>,
) -> Result<()> {
    // Realtime at 100 Hz (speed 1) and 1 kHz (speed 10), a bare sleep loop alongside.
    // The default (every process in the bench's own class) at 100 Hz and 1 kHz, and 1 kHz with
    // `runtime.scheduling = "fifo"`, whose baselines then run in SCHED_FIFO too.
    let fifo_priority = crate::scenario::DEFAULT_FIFO_PRIORITY as u8;
    let fifo = Scheduling::Fifo {
        priority: fifo_priority,
    };
    // The 1 kHz row on the node threads (`dispatch = "thread"`, the path before 2026-12-20)
    // runs just before the default one, for the ratio; it is not judged.
    let sim_1khz = if quick { 50.0 } else { 100.0 };
    let row = |hz, speed, sim_s, scheduling, dispatch| RealtimeRow {
        hz,
        speed,
        sim_s,
        scheduling,
        dispatch,
    };
    let rows = [
        row(
            100.0,
            1.0,
            if quick { 20.0 } else { 100.0 },
            Scheduling::Inherit,
            Dispatch::Auto,
        ),
        row(
            1000.0,
            10.0,
            sim_1khz,
            Scheduling::Inherit,
            Dispatch::Thread,
        ),
        row(1000.0, 10.0, sim_1khz, Scheduling::Inherit, Dispatch::Auto),
        row(1000.0, 10.0, sim_1khz, fifo, Dispatch::Auto),
    ];
    // The judged 1 kHz rows run in alternating rounds (a 100 Hz round is 100 s of wall time,
    // and its overruns are none or a few, judged by their counts): a single pair of runs
    // moved the 1 kHz overruns ratio between 1.08x and 2.15x from one invocation to the next.
    let rounds = args.realtime_rounds.unwrap_or(if quick { 1 } else { 3 });
    let repeated = |r: &RealtimeRow| r.hz > 500.0 && r.judged();
    let mut plan: Vec<(usize, u32)> = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        if !repeated(r) {
            plan.push((i, 1));
        }
    }
    for round in 1..=rounds {
        for (i, r) in rows.iter().enumerate() {
            if repeated(r) {
                plan.push((i, round));
            }
        }
    }
    let mut done: Vec<Vec<RealtimeRound>> = rows.iter().map(|_| Vec::new()).collect();
    let mut skipped: Vec<Option<String>> = vec![None; rows.len()];
    for (i, round) in plan {
        let row = rows[i];
        let label = row.label(fifo_priority);
        if skipped[i].is_some() {
            continue;
        }
        if row.fifo() {
            if let Some(e) = fifo_refusal(fifo_priority) {
                eprintln!("[bench] realtime {label}: skipped ({e})");
                skipped[i] = Some(e);
                continue;
            }
        }
        let of_rounds = if repeated(&row) {
            format!(", round {round} of {rounds}")
        } else {
            String::new()
        };
        eprintln!(
            "[bench] realtime {label} ({} s simulated at speed {}{of_rounds}) + bare sleep loop",
            row.sim_s, row.speed
        );
        done[i].push(realtime_round(args, scenario, row, round, rtt_p99)?);
    }

    let mut realtime = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let label = row.label(fifo_priority);
        if let Some(e) = &skipped[i] {
            realtime.push(json!({"control_hz": row.hz, "scheduling": "fifo", "skipped": e}));
            continue;
        }
        let PooledRounds {
            mut entry,
            overruns,
            node_periods,
            bare_overruns,
            bare_periods,
            median_round,
        } = pool_realtime_rounds(&done[i]);
        let n = done[i].len();
        let per10k = overruns * 1e4 / node_periods;
        let bare10k = bare_overruns * 1e4 / bare_periods;
        let (p99, paced_p99) = (
            done[i][median_round].p99_s,
            done[i][median_round].paced_p99_s,
        );
        // A handful of overruns in tens of thousands of periods cannot tell a rate twice the
        // bare loop's from an equal one (1 against 0 is no ratio at all). Where the bare loop
        // had fewer than FEW_OVERRUNS, the target counts as missed only when an exact test of
        // the two counts says so at the 5 % level; with more, the ratio itself is the verdict,
        // and the test's p-value is printed beside it.
        const FEW_OVERRUNS: f64 = 10.0;
        let p_value = p_rate_at_most(overruns, node_periods, bare_overruns, bare_periods, 2.0);
        let within_ratio = per10k <= 2.0 * bare10k;
        let judged_by_counts = bare_overruns < FEW_OVERRUNS;
        let ov_pass = within_ratio || (judged_by_counts && p_value >= 0.05);
        entry["overruns_p_value_ratio_at_most_2"] = json!(p_value);
        entry["overruns_judged_by_counts"] = json!(judged_by_counts);
        if !row.judged() {
            realtime.push(entry);
            continue;
        }
        let pooled = if n > 1 {
            format!(
                ", summed over {n} rounds ({})",
                done[i]
                    .iter()
                    .map(|r| format!("{:.0} vs {:.0}", r.overruns, r.bare_overruns))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            String::new()
        };
        targets.push(target(
            &format!("realtime {label}: overruns/10k <= 2x bare sleep loop"),
            format!(
                "{per10k:.1} vs bare {bare10k:.1} per 10k periods ({overruns:.0} vs \
                 {bare_overruns:.0}{pooled}){}",
                match (within_ratio, judged_by_counts) {
                    (true, _) => String::new(),
                    (false, true) => format!(
                        "; too few for a ratio, judged on the counts: at twice the bare \
                         loop's rate this many or more come with p = {p_value:.2}"
                    ),
                    (false, false) => format!(
                        "; {:.2}x (at twice the bare loop's rate this many or more come with \
                         p = {p_value:.2})",
                        per10k / bare10k
                    ),
                }
            ),
            Some(ov_pass),
        ));
        let median_of = if n > 1 {
            format!(
                " (the median of {n} rounds: {})",
                done[i]
                    .iter()
                    .map(|r| format!("{:.2}x", r.p99_s / r.paced_p99_s))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            String::new()
        };
        targets.push(target(
            &format!("realtime {label}: p99 meas->cmd latency <= 2x ping-pong p99 RTT (paced at the control period, same time window)"),
            format!(
                "{:.3} ms vs paced ping-pong p99 {:.3} ms ({:.2}x{median_of}); vs back-to-back ping-pong p99 {:.3} ms ({:.1}x)",
                p99 * 1e3,
                paced_p99 * 1e3,
                p99 / paced_p99,
                rtt_p99 * 1e3,
                p99 / rtt_p99
            ),
            Some(p99 <= 2.0 * paced_p99),
        ));
        if row.hz < 500.0 && !row.fifo() {
            cost.insert("realtime_100hz".into(), entry["cost"].clone());
        }
        realtime.push(entry);
    }
    report.insert("realtime".into(), Value::Array(realtime));
    Ok(())
}

/// One-sided exact test of two event counts (`events` over `exposure` periods against
/// `baseline_events` over `baseline_exposure`): the p-value of seeing at least `events` if the
/// rate were `ratio` times the baseline's. Conditioned on the total, the first count is then
/// binomial with p = ratio * exposure / (ratio * exposure + baseline_exposure). Small p: the
/// rate is above `ratio` times the baseline's.
pub fn p_rate_at_most(
    events: f64,
    exposure: f64,
    baseline_events: f64,
    baseline_exposure: f64,
    ratio: f64,
) -> f64 {
    let (x, n) = (
        events.round() as u64,
        (events + baseline_events).round() as u64,
    );
    if x == 0 {
        return 1.0;
    }
    let p = ratio * exposure / (ratio * exposure + baseline_exposure);
    if !(p > 0.0 && p < 1.0) {
        return if p >= 1.0 { 1.0 } else { 0.0 };
    }
    // P(X >= x) = sum over k = x..=n of C(n, k) p^k (1-p)^(n-k), each term in logs.
    let ln_choose = |k: u64| -> f64 {
        (0..k)
            .map(|i| ((n - i) as f64).ln() - ((i + 1) as f64).ln())
            .sum()
    };
    let mut ln_term = ln_choose(x) + x as f64 * p.ln() + (n - x) as f64 * (1.0 - p).ln();
    let mut tail = 0.0;
    for k in x..=n {
        tail += ln_term.exp();
        // C(n, k+1) / C(n, k) = (n - k) / (k + 1).
        if k < n {
            ln_term += ((n - k) as f64).ln() - ((k + 1) as f64).ln() + p.ln() - (1.0 - p).ln();
        }
    }
    tail.min(1.0)
}

/// "1 pair" or "N pairs".
fn pairs(n: &Value) -> String {
    match n.as_u64() {
        Some(1) => "1 pair".into(),
        _ => format!("{n} pairs"),
    }
}

/// The in-process part's section of the table.
fn print_inprocess(p: &Value) -> Result<()> {
    crate::outln!("\n== in-process, paper scenario ({} steps) ==", p["steps"]);
    let t = &p["times"];
    crate::outln!(
        "ours: GITSMC {:.2} ms  PI {:.2} ms  none {:.2} ms (best of {})",
        f(t, &["gitsmc_s"]) * 1e3,
        f(t, &["pi_s"]) * 1e3,
        f(t, &["none_s"]) * 1e3,
        p["best_of"]
    );
    if let Some(runs) = p["peers"]["runs"].as_object() {
        crate::outln!(
            "{:<8} {:<11} {:>10} {:>12} {:>12}",
            "law",
            "peer",
            "wall s",
            "x ours",
            "max rel diff"
        );
        for (ctrl, methods) in runs {
            let ours = f(t, &[&format!("{ctrl}_s")]);
            if let Some(m) = methods.as_object() {
                for (name, v) in m {
                    crate::outln!(
                        "{:<8} {:<11} {:>10.3} {:>12.0} {:>12.1e}",
                        ctrl,
                        name,
                        f(v, &["wall_s"]),
                        f(v, &["wall_s"]) / ours,
                        f(v, &["max_rel_diff"])
                    );
                }
            }
        }
    }
    Ok(())
}

/// The scaling part's section of the table.
fn print_scaling(scaling: &Value) -> Result<()> {
    crate::outln!("\n== scaling (GITSMC, sparse-random-N) ==");
    if let Some(runs) = scaling["runs"].as_array() {
        for run in runs {
            crate::outln!(
                "N={:<5} lines {:<5} simulate loop {:>9.2} ms  {:>7.1} ns/area-step  stable {} | kernel {:>6.1} | compact {:>6.1} ns/area-step (ISE diff {:.0e})",
                run["areas"],
                run["tie_lines"],
                f(run, &["loop_best_s"]) * 1e3,
                f(run, &["ns_per_area_step"]),
                run["stable"],
                f(run, &["kernel_ns_per_area_step"]),
                f(run, &["compact_ns_per_area_step"]),
                f(run, &["compact_ise_rel_diff_to_simulate"])
            );
        }
        crate::outln!(
            "exponent 64..1024: simulate {:.3}; kernel (same calls, no trace/channel layer) {:.3}; compact prototype {:.3}",
            f(scaling, &["exponent_64_1024_lsq"]),
            f(scaling, &["kernel_exponent_64_1024_lsq"]),
            f(scaling, &["compact_prototype_exponent_64_1024_lsq"])
        );
    }
    Ok(())
}

fn print_table(r: &Value, targets: &[Target]) -> Result<()> {
    // A section per part that ran: `--only batch` prints no in-process or scaling heading.
    if r["inprocess"].is_object() {
        print_inprocess(&r["inprocess"])?;
    }
    if r["scaling"].is_object() {
        print_scaling(&r["scaling"])?;
    }
    if r["recorder"].is_object() {
        let rec = &r["recorder"];
        crate::outln!(
            "\n== recorder ({} messages: measurement, command, frequency share) ==",
            rec["messages"]
        );
        crate::outln!(
            "direct {:.2} us/message, serde_json::Value path {:.2} us/message ({:.2}x); {:.0} B/message in the file",
            f(rec, &["direct_us_per_message"]),
            f(rec, &["generic_us_per_message"]),
            f(rec, &["generic_over_direct"]),
            f(rec, &["file_bytes_per_message"])
        );
    }
    if r["batch"].is_object() {
        let b = &r["batch"];
        crate::outln!(
            "\n== batch ({} Monte Carlo runs of the paper scenario, GITSMC) ==",
            b["samples"]
        );
        crate::outln!(
            "1 thread {:.1} runs/s ({:.1} ms per run, {:.2}x a bare simulate); {} threads {:.1} runs/s: \
             {:.2}x, efficiency {:.0} %; identical results: {}",
            f(b, &["runs_per_s_one_thread"]),
            f(b, &["per_run_s_one_thread"]) * 1e3,
            f(b, &["per_run_over_single_simulate"]),
            b["threads"],
            f(b, &["runs_per_s_all_threads"]),
            f(b, &["speedup"]),
            f(b, &["parallel_efficiency"]) * 100.0,
            b["identical_results"]
        );
    }
    if r["pingpong"].is_object() {
        let p = &r["pingpong"];
        crate::outln!(
            "\n== bare zenoh ping-pong ({} B payload) ==",
            p["payload_bytes"]
        );
        for (label, v) in [
            ("placed by the scheduler".to_string(), p),
            (
                format!("both on CPU {}", p["same_cpu"]["pinned_cpu"]),
                &p["same_cpu"],
            ),
            (
                "in callbacks, placed by the scheduler".to_string(),
                &p["in_callbacks"],
            ),
            (
                format!(
                    "in callbacks, both on CPU {}",
                    p["in_callbacks_same_cpu"]["pinned_cpu"]
                ),
                &p["in_callbacks_same_cpu"],
            ),
            (
                "raw TCP socket (no zenoh), placed by the scheduler".to_string(),
                &p["raw_socket"],
            ),
            (
                format!(
                    "raw TCP socket (no zenoh), both on CPU {}",
                    p["raw_socket_same_cpu"]["pinned_cpu"]
                ),
                &p["raw_socket_same_cpu"],
            ),
            (
                "raw Unix socket (no zenoh), placed by the scheduler".to_string(),
                &p["raw_unix_socket"],
            ),
            (
                format!(
                    "raw Unix socket (no zenoh), both on CPU {}",
                    p["raw_unix_socket_same_cpu"]["pinned_cpu"]
                ),
                &p["raw_unix_socket_same_cpu"],
            ),
        ] {
            if !v.is_object() {
                continue;
            }
            crate::outln!(
                "{label}: RTT p50 {:.1} us  p99 {:.1} us  p99.9 {:.1} us  1/RTT(p50) {:.0}/s  CPU {:.0} us per round trip (both processes)",
                f(v, &["rtt_p50_s"]) * 1e6,
                f(v, &["rtt_p99_s"]) * 1e6,
                f(v, &["rtt_p999_s"]) * 1e6,
                1.0 / f(v, &["rtt_p50_s"]),
                f(v, &["cpu_us_per_round_trip_timed"])
            );
        }
        let peer = &p["python_peer"];
        if peer["same_cpu"].is_object() {
            crate::outln!(
                "peer, eclipse-zenoh (Python) in callbacks: RTT p50 {:.1} us placed by the scheduler, {:.1} us on one CPU (ours {:.2}x / {:.2}x of it)",
                f(peer, &["placed_by_scheduler", "rtt_p50_s"]) * 1e6,
                f(peer, &["same_cpu", "rtt_p50_s"]) * 1e6,
                f(peer, &["ours_over_peer_rtt_p50_placed"]),
                f(peer, &["ours_over_peer_rtt_p50_same_cpu"])
            );
        }
        let d = &p["delivery_cpu_us"];
        if d.is_object() {
            crate::outln!(
                "CPU per delivery: zenoh in callbacks {:.1} us on one CPU, {:.1} us placed by the scheduler, {:.1} us crowded ({} pairs per CPU on every CPU); raw TCP {:.1} / {:.1} / {:.1} us (zenoh {:.2}x / {:.2}x / {:.2}x the raw socket)",
                f(d, &["zenoh_in_callbacks_same_cpu"]),
                f(d, &["zenoh_in_callbacks_placed_by_scheduler"]),
                f(d, &["zenoh_in_callbacks_crowded"]),
                p["crowded_in_callbacks"]["pairs_per_cpu"],
                f(d, &["raw_tcp_same_cpu"]),
                f(d, &["raw_tcp_placed_by_scheduler"]),
                f(d, &["raw_tcp_crowded"]),
                f(d, &["zenoh_over_raw_same_cpu"]),
                f(d, &["zenoh_over_raw_placed_by_scheduler"]),
                f(d, &["zenoh_over_raw_crowded"])
            );
            for c in d["crowded_by_density"]
                .as_array()
                .into_iter()
                .flatten()
                .skip(1)
            {
                crate::outln!(
                    "  crowded at {} per CPU: zenoh {:.1} us, raw TCP {:.1} us per delivery ({:.2}x)",
                    pairs(&c["pairs_per_cpu"]),
                    f(c, &["zenoh_in_callbacks"]),
                    f(c, &["raw_tcp"]),
                    f(c, &["zenoh_over_raw"])
                );
            }
        }
    }
    if let Some(ls) = r["lockstep"].as_array() {
        crate::outln!("\n== lockstep ==");
        for l in ls {
            if let Some(why) = l["skipped"].as_str() {
                crate::outln!(
                    "{} areas, scheduling = {}: skipped ({why})",
                    l["areas"],
                    l["scheduling"]["setting"].as_str().unwrap_or("?")
                );
                continue;
            }
            crate::outln!(
                "{} areas, record = {} ({}){}{}{}: {:.0} steps/s{} = {:.0} % of 1/RTT ({:.0} % of the unpinned ping-pong's); {:.0} us CPU per step (all processes), {:.1} us per delivery ({:.0} per step); the CPUs allow {:.0}/s at a lone zenoh delivery's cost, {:.0}/s at a crowded one's ({} per CPU; reached: {:.0} %), {:.0}/s at a crowded raw socket's; peak RSS node {:.1} MB; CPU {:.2e} s per area per sim s",
                l["areas"],
                l["record"].as_str().unwrap_or("?"),
                l["record_in_run"].as_str().unwrap_or("?"),
                match (l["cpu_affinity"] == "none", l["link"] == "tcp") {
                    (true, _) => " (unpinned)",
                    (false, true) => " (over TCP)",
                    _ => "",
                },
                match (
                    l["dispatch_in_run"]["plants_in_callbacks"].as_bool(),
                    l["dispatch_in_run"]["controllers_in_callbacks"].as_bool()
                ) {
                    (Some(true), _) => ", stepped in callbacks",
                    (_, Some(true)) => ", controllers in callbacks",
                    _ => ", node threads",
                },
                if l["scheduling"]["setting"] == "fifo" {
                    ", scheduling = fifo"
                } else {
                    ""
                },
                f(l, &["control_steps_per_s"]),
                match l["runs_control_steps_per_s"].as_array() {
                    Some(runs) if runs.len() > 1 => format!(
                        " (median of {})",
                        runs.iter()
                            .map(|r| format!("{:.0}", r.as_f64().unwrap_or(f64::NAN)))
                            .collect::<Vec<_>>()
                            .join(" / ")
                    ),
                    _ => String::new(),
                },
                100.0 * f(l, &["fraction_of_inv_rtt_p50"]),
                100.0 * f(l, &["fraction_of_inv_rtt_p50_unpinned_pingpong"]),
                f(l, &["cpu_us_per_step_all_processes"]),
                f(l, &["cpu_us_per_delivery"]),
                f(l, &["deliveries_per_step"]),
                f(l, &["steps_per_s_ceiling_at_zenoh_delivery_cost"]),
                f(l, &["steps_per_s_ceiling_at_crowded_zenoh_delivery_cost"]),
                pairs(&l["crowded_pairs_per_cpu"]),
                100.0 * f(l, &["fraction_of_crowded_zenoh_ceiling"]),
                f(l, &["steps_per_s_ceiling_at_crowded_raw_tcp_delivery_cost"]),
                f(&l["cost"], &["peak_rss_max_node_mb"]),
                f(&l["cost"], &["cpu_s_per_area_per_sim_s"])
            );
        }
    }
    if let Some(by_areas) = r["lockstep_deliveries_per_s_by_areas"].as_object() {
        let mut sizes: Vec<(u64, &Value)> = by_areas
            .iter()
            .filter_map(|(areas, v)| Some((areas.parse().ok()?, v)))
            .collect();
        sizes.sort_by_key(|(areas, _)| *areas);
        if !sizes.is_empty() {
            crate::outln!(
                "deliveries per second (default configuration): {}",
                sizes
                    .iter()
                    .map(|(areas, v)| format!(
                        "{areas} areas {:.0}/s ({:.0} steps/s x {:.1} per step; {:.0} % of 1/RTT)",
                        f(v, &["deliveries_per_s"]),
                        f(v, &["control_steps_per_s"]),
                        f(v, &["deliveries_per_step"]),
                        100.0 * f(v, &["fraction_of_inv_rtt_p50"])
                    ))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    if let Some(ratio) = r["lockstep_4_default_over_all"].as_f64() {
        crate::outln!(
            "4 areas: the default recording gives {ratio:.2}x the steps/s of record = all"
        );
    }
    if let Some(ratio) = r["lockstep_4_fifo_over_default"].as_f64() {
        crate::outln!("4 areas: scheduling = fifo gives {ratio:.2}x the steps/s of the default");
    }
    if let Some(ratio) = r["lockstep_4_unix_over_tcp"].as_f64() {
        crate::outln!(
            "4 areas: runtime.link = auto (Unix sockets) gives {ratio:.2}x the steps/s of TCP loopback"
        );
    }
    if let Some(ratio) = r["lockstep_4_pinned_over_unpinned"].as_f64() {
        crate::outln!(
            "4 areas: cpu_affinity = auto (pinned) gives {ratio:.2}x the steps/s of unpinned"
        );
    }
    if let Some(rt) = r["realtime"].as_array() {
        crate::outln!("\n== realtime ==");
        for e in rt {
            if let Some(why) = e["skipped"].as_str() {
                crate::outln!(
                    "{} Hz, scheduling = {}: skipped ({why})",
                    e["control_hz"],
                    e["scheduling"]
                );
                continue;
            }
            let lat = &e["latency_measurement_to_command_s"];
            let rounds = e["rounds"].as_u64().unwrap_or(1);
            if rounds > 1 {
                crate::outln!(
                    "{} Hz, scheduling = {}: {rounds} rounds, overruns {} vs bare {} (summed below), p99 ratios {} (the median round below)",
                    e["control_hz"],
                    e["scheduling"]["setting"].as_str().unwrap_or("?"),
                    e["rounds_overruns"],
                    e["rounds_bare_overruns"],
                    e["rounds_latency_p99_ratio_to_paced_pingpong_p99"]
                );
            }
            crate::outln!(
                "{} Hz, scheduling = {}, dispatch = {}: overruns/10k {:.1} (bare {:.1}); meas->cmd p50 {:.3} p99 {:.3} p99.9 {:.3} ms (p99 {} steps of command delay, margin {}); paced ping-pong RTT p50 {:.3} p99 {:.3} p99.9 {:.3} ms; p99 ratio {:.2}; CPU per area per simulated s {:.4} s",
                e["control_hz"],
                e["scheduling"]["setting"].as_str().unwrap_or("?"),
                e["dispatch"].as_str().unwrap_or("auto"),
                f(e, &["overruns_per_10k_periods"]),
                f(&e["bare_sleep_loop"], &["overruns_per_10k_periods"]),
                f(lat, &["p50_max_over_areas"]) * 1e3,
                f(lat, &["p99_max_over_areas"]) * 1e3,
                f(lat, &["p999_max_over_areas"]) * 1e3,
                e["loop_delay"]["command_delay_steps_p99"],
                e["loop_delay"]["delay_margin_steps"],
                f(&e["paced_pingpong"], &["rtt_p50_s"]) * 1e3,
                f(&e["paced_pingpong"], &["rtt_p99_s"]) * 1e3,
                f(&e["paced_pingpong"], &["rtt_p999_s"]) * 1e3,
                f(e, &["latency_p99_ratio_to_paced_pingpong_p99"]),
                f(&e["cost"], &["cpu_s_per_area_per_sim_s"])
            );
        }
    }
    crate::outln!(
        "\nload average at start {} and end {} (2 vCPUs: above 2 means other work competed)",
        r["loadavg_start"],
        r["loadavg_end"]
    );
    let cpu = &r["machine_cpu_time"]["whole_invocation"];
    if cpu.is_object() {
        crate::outln!(
            "machine CPU time during the bench: busy {:.0} s, idle {:.0} s, stolen by the hypervisor {:.1} s ({:.2} %){}",
            f(cpu, &["busy_s"]),
            f(cpu, &["idle_s"]),
            f(cpu, &["steal_s"]),
            100.0 * f(cpu, &["steal_fraction"]),
            r["machine_cpu_time"]["by_part"]
                .as_object()
                .map(|parts| {
                    parts
                        .iter()
                        .filter(|(_, v)| f(v, &["steal_s"]) > 0.0)
                        .map(|(k, v)| format!("{k} {:.2} %", 100.0 * f(v, &["steal_fraction"])))
                        .collect::<Vec<_>>()
                })
                .filter(|l| !l.is_empty())
                .map_or(String::new(), |l| format!("; by part: {}", l.join(", ")))
        );
    }
    let entry = &r["machine_kernel_entry_ns"];
    if let (Some(start), Some(end)) = (entry["start"].as_f64(), entry["end"].as_f64()) {
        crate::outln!(
            "a kernel entry and exit (getppid, best of {}): {start:.0} ns at the start, \
             {end:.0} ns at the end",
            entry["best_of"]
        );
    }
    crate::outln!(
        "machine: {}; code: {} {}; binaries: profile {}, {}",
        r["machine_summary"].as_str().unwrap_or("?"),
        r["build"]["git_commit_of_working_directory"]
            .as_str()
            .unwrap_or("(not a git checkout)"),
        if r["build"]["git_uncommitted_changes"] == json!(true) {
            "with uncommitted changes"
        } else {
            ""
        },
        r["build"]["profile"].as_str().unwrap_or("?"),
        r["build"]["pgo_profile"]
            .as_str()
            .map_or("no PGO".to_string(), |p| format!(
                "PGO from {p} ({})",
                r["build"]["pgo_check"]["status"]
                    .as_str()
                    .unwrap_or("not checked")
            ))
    );
    if r["build"]["pgo_check"]["status"] == json!("does not match") {
        crate::outln!(
            "WARNING: the binaries were built with a PGO profile that does not match them: {}",
            r["build"]["pgo_check"]["detail"].as_str().unwrap_or("")
        );
    }
    crate::outln!("\n== targets ==");
    if targets.is_empty() {
        crate::outln!("(none among the parts run: {})", r["parts"]);
    }
    for t in targets {
        let mark = match t.pass {
            Some(true) => "PASS",
            Some(false) => "FAIL",
            None => "n/a ",
        };
        crate::outln!("[{mark}] {}: {}", t.name, t.value);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        Scenario::load(&path, &["time.duration_s=20".to_string()]).unwrap()
    }

    #[test]
    fn pgo_check_does_not_judge_binaries_by_a_profile_they_were_not_built_with() {
        // Binaries built with another profile than the checkout's: pgo-check would read the
        // checkout's file, so the bench must not pass its verdict off as theirs.
        let check = pgo_check(Path::new("/nonexistent"), "pgo/lfc.profdata 00000000");
        assert_eq!(check["status"], "not checked", "{check}");
        let detail = check["detail"].as_str().unwrap();
        assert!(
            detail.contains("built with pgo/lfc.profdata 00000000") && detail.contains("rebuild"),
            "{detail}"
        );
    }

    #[test]
    fn rare_overruns_are_judged_by_their_counts_not_by_a_ratio_to_zero() {
        // 1 against 0 in equal periods: under a ratio of 2 the one event is the node's with
        // probability 2/3.
        let p = p_rate_at_most(1.0, 4e4, 0.0, 4e4, 2.0);
        assert!((p - 2.0 / 3.0).abs() < 1e-12, "{p}");
        // 10 against 0: (2/3)^10 = 0.017, a rate above twice the baseline's.
        let p = p_rate_at_most(10.0, 4e4, 0.0, 4e4, 2.0);
        assert!((p - (2.0f64 / 3.0).powi(10)).abs() < 1e-12, "{p}");
        // No events: nothing to judge. Twice the baseline exactly: far from significant.
        assert_eq!(p_rate_at_most(0.0, 4e4, 5.0, 4e4, 2.0), 1.0);
        assert!(p_rate_at_most(200.0, 4e4, 100.0, 4e4, 2.0) > 0.4);
        // 400 against 100 is four times the baseline: significant.
        assert!(p_rate_at_most(400.0, 4e4, 100.0, 4e4, 2.0) < 1e-6);
        // The exposures count: 2 events in a tenth of the periods is 20x the rate.
        assert!(p_rate_at_most(20.0, 4e3, 1.0, 4e4, 2.0) < 1e-6);
    }

    #[test]
    fn realtime_rounds_sum_their_overruns_and_keep_the_median_round() {
        // Three rounds of 4 areas x 10,000 periods, the bare loop 4 threads x 10,000 each.
        let round =
            |overruns: f64, bare: f64, p99_ms: f64, paced_ms: f64, ise: f64| RealtimeRound {
                entry: json!({
                    "overruns": overruns,
                    "overruns_per_10k_periods": overruns / 4.0,
                    "bare_sleep_loop": {
                        "threads": 4, "periods_per_thread": 10_000, "overruns": bare,
                        "overruns_per_10k_periods": bare / 4.0, "lateness_p99_s": p99_ms,
                    },
                    "ise": ise,
                }),
                overruns,
                node_periods: 40_000.0,
                bare_overruns: bare,
                bare_periods: 40_000.0,
                p99_s: p99_ms * 1e-3,
                paced_p99_s: paced_ms * 1e-3,
            };
        let rounds = [
            round(300.0, 100.0, 3.0, 1.0, 1.0), // p99 ratio 3
            round(100.0, 100.0, 1.0, 1.0, 2.0), // 1
            round(20.0, 0.0, 4.0, 2.0, 3.0),    // 2
        ];
        let e = pool_realtime_rounds(&rounds).entry;
        assert_eq!(e["rounds"], 3);
        // The counts and exposures add up: 420 in 120,000 periods against 200 in 120,000.
        assert_eq!(e["overruns"], 420.0);
        assert_eq!(e["node_periods"], 120_000);
        assert!(
            (f(&e, &["overruns_per_10k_periods"]) - 35.0).abs() < 1e-9,
            "{e}"
        );
        let bare = &e["bare_sleep_loop"];
        assert_eq!(bare["overruns"], 200.0);
        assert_eq!(bare["periods_per_thread"], 30_000);
        assert!((f(bare, &["overruns_per_10k_periods"]) - 200.0 / 12.0).abs() < 1e-9);
        // The pooled ratio, not a mean of the rounds' ratios (3, 1 and an infinite one).
        assert!(
            (f(&e, &["overruns_ratio_to_bare"]) - 2.1).abs() < 1e-9,
            "{e}"
        );
        // The median p99 ratio is round 3's (ratios 3, 1, 2), and the rest of the row is its.
        assert_eq!(e["representative_round"], 3);
        assert_eq!(e["ise"], 3.0);
        assert_eq!(bare["lateness_p99_s"], 4.0);
        assert_eq!(e["rounds_overruns"], json!([300.0, 100.0, 20.0]));
        assert_eq!(e["rounds_bare_overruns"], json!([100.0, 100.0, 0.0]));
        assert_eq!(
            e["rounds_latency_p99_ratio_to_paced_pingpong_p99"],
            json!([3.0, 1.0, 2.0])
        );
        // An even count keeps the lower middle round; a single round is itself.
        let e = pool_realtime_rounds(&rounds[..2]).entry;
        assert_eq!(e["representative_round"], 2);
        let e = pool_realtime_rounds(&rounds[..1]).entry;
        assert_eq!(e["rounds"], 1);
        assert_eq!(e["overruns"], 300.0);
        assert_eq!(e["representative_round"], 1);
    }

    #[test]
    fn the_crowded_baseline_has_as_many_pairs_per_cpu_as_the_busiest_cpu_of_the_run() {
        assert_eq!(pairs_per_cpu(4, 2), 2);
        assert_eq!(pairs_per_cpu(16, 2), 8);
        assert_eq!(pairs_per_cpu(5, 2), 3);
        assert_eq!(pairs_per_cpu(4, 4), 1);
        assert_eq!(pairs_per_cpu(16, 3), 6);
        // Fewer than two CPUs: nothing is pinned and every pair shares the one CPU.
        assert_eq!(pairs_per_cpu(4, 1), 4);
        assert_eq!(pairs_per_cpu(4, 0), 4);
    }

    #[test]
    fn a_lockstep_step_is_counted_in_deliveries_between_processes() {
        // Paper: 4 areas, tie lines T13, T23, T24, T34, so 8 share ends.
        let system = paper().system;
        assert_eq!(deliveries_per_step(&system, "blocks"), 16.0 + 4.0 / 128.0);
        assert_eq!(deliveries_per_step(&system, "measurements"), 20.0);
        assert_eq!(deliveries_per_step(&system, "all"), 28.0);
        assert!(deliveries_per_step(&system, "auto").is_nan());
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        let sixteen = Scenario::load(&path, &["system.preset=\"sparse-random-16\"".to_string()])
            .unwrap()
            .system;
        let ends: usize = sixteen.model.areas.iter().map(|a| a.neighbours.len()).sum();
        assert_eq!(ends, 2 * sixteen.tie_lines.len());
        assert_eq!(
            deliveries_per_step(&sixteen, "measurements"),
            (3 * 16 + ends) as f64
        );
    }

    #[test]
    fn lockstep_rows_are_judged_only_on_the_four_areas_the_targets_are_for() {
        use std::collections::BTreeSet;
        let roles = |plan: &[LockstepRow]| -> Vec<(usize, RowRole)> {
            plan.iter().map(|row| (row.areas, row.role())).collect()
        };
        // Each configuration has its own directory; a configuration run in several rounds
        // reuses its own.
        let directories_are_per_configuration = |plan: &[LockstepRow]| {
            let mut configs: Vec<LockstepRow> = Vec::new();
            for row in plan {
                if !configs.contains(row) {
                    configs.push(*row);
                }
            }
            let dirs: BTreeSet<String> = configs.iter().map(|c| c.directory_name()).collect();
            dirs.len() == configs.len()
        };

        // The paper's grid: the default judged once per round, FIFO and the other recordings
        // beside it, 2 and 16 areas reported.
        let plan = lockstep_plan(4, 50.0, 20.0, 3);
        let r = roles(&plan);
        assert_eq!(r.iter().filter(|(_, x)| *x == RowRole::Target).count(), 3);
        assert!(r.contains(&(4, RowRole::Variant("scheduling = fifo".into()))));
        assert!(r.contains(&(4, RowRole::Variant("record = all".into()))));
        assert!(r.contains(&(4, RowRole::Variant("record = measurements".into()))));
        assert!(r.contains(&(2, RowRole::OtherGrid)));
        assert!(r.contains(&(16, RowRole::OtherGrid)));
        assert!(
            r.iter()
                .all(|(areas, x)| *areas == 4
                    || matches!(x, RowRole::OtherGrid | RowRole::Comparison))
        );
        assert!(directories_are_per_configuration(&plan));

        // A 16-area scenario (`--set system.preset=...`): its own rows are labelled 16 and
        // nothing is judged; the 16-area preset rows are not run beside them again.
        let plan = lockstep_plan(16, 50.0, 20.0, 3);
        assert!(plan.iter().all(|row| row.areas == 16 || row.areas == 2));
        assert!(plan
            .iter()
            .all(|row| row.preset != Some("sparse-random-16")));
        assert!(roles(&plan)
            .iter()
            .all(|(_, x)| matches!(x, RowRole::OtherGrid | RowRole::Comparison)));
        assert!(directories_are_per_configuration(&plan));

        // A 2-area scenario is not run a second time under the 2-area preset.
        let plan = lockstep_plan(2, 50.0, 20.0, 1);
        assert!(plan.iter().all(|row| row.preset != Some(TWO_AREA_PRESET)));
        assert!(plan.iter().any(|row| row.areas == 16));
        assert!(directories_are_per_configuration(&plan));
    }

    #[test]
    fn a_smaller_grid_runs_the_whole_schedule_folded_onto_its_areas() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        let two = format!("system.preset=\"{TWO_AREA_PRESET}\"");
        // The paper's loads of areas 3 and 4 name areas the two-area grid does not have.
        assert!(Scenario::load(&path, std::slice::from_ref(&two)).is_err());
        let paper = paper();
        let folds = fold_disturbances(&paper, 2);
        assert_eq!(
            folds,
            ["disturbances.load.2.area=1", "disturbances.load.3.area=2"]
        );
        assert!(fold_disturbances(&paper, 4).is_empty());
        assert!(fold_disturbances(&paper, 16).is_empty());
        let mut sets = vec![two];
        sets.extend(folds);
        let folded = Scenario::load(&path, &sets).unwrap();
        assert_eq!(folded.area_count(), 2);
        let areas = |s: &Scenario| -> Vec<String> {
            let d = &s.file.disturbances;
            d.load
                .iter()
                .chain(&d.pv)
                .chain(&d.wind)
                .map(|e| format!("{:?}", e.area))
                .collect()
        };
        assert_eq!(
            areas(&folded),
            [
                "One(1)",
                "One(2)",
                "One(1)",
                "One(2)",
                "Named(\"all\")",
                "Named(\"all\")",
                "Named(\"all\")"
            ]
        );
        // Only the areas moved: every time and value is the paper's.
        let when = |s: &Scenario| -> Vec<(f64, Option<f64>, f64)> {
            let d = &s.file.disturbances;
            d.load
                .iter()
                .chain(&d.pv)
                .chain(&d.wind)
                .map(|e| (e.from_s, e.until_s, e.value_pu))
                .collect()
        };
        assert_eq!(when(&folded), when(&paper));
    }

    #[test]
    fn exported_model_replays_simulate_and_refuses_what_it_cannot_describe() {
        let m = export_model(&paper()).unwrap();
        assert_eq!(m["areas"].as_array().unwrap().len(), 4);
        for c in ["gitsmc", "pi"] {
            let rel = m["controllers"][c]["replay_max_rel_diff"].as_f64().unwrap();
            assert!(rel <= 1e-9, "{c}: {rel}");
        }
        // Sampled AGC (the law runs every 10 steps) is not in the exported model: refused.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        let sampled = Scenario::load(
            &path,
            &[
                "time.duration_s=20".into(),
                "controller.sample_period_s=0.1".into(),
            ],
        )
        .unwrap();
        assert!(export_model(&sampled).is_err());
    }

    #[test]
    fn compact_prototype_computes_what_simulate_computes() {
        let s = paper();
        let cfg = config_for(&s, ControllerKind::Gitsmc);
        let (ise, _) = compact_kernel(&s, ControllerKind::Gitsmc).unwrap();
        let want = indices(&simulate(&s, &cfg).unwrap()).ise;
        assert!((ise - want).abs() <= 1e-9 * want, "{ise} vs {want}");
    }

    #[test]
    fn loglog_slope_recovers_a_power_law() {
        let pts: Vec<(f64, f64)> = [64.0, 256.0, 1024.0]
            .iter()
            .map(|&n: &f64| (n, 3e-6 * n.powf(1.25)))
            .collect();
        assert!((loglog_slope(&pts) - 1.25).abs() < 1e-12);
    }
}
