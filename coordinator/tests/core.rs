//! The numerical core against analytic results and against the paper's claims.

use std::path::PathBuf;

use controller_node::design::closed_loop_spectral_radius;
use controller_node::laws::{Gitsmc, GitsmcConfig};
use controller_node::{ControlLaw, ControllerConfig, ControllerKind};
use coordinator::indices::{indices, is_stable};
use coordinator::report::summarize;
use coordinator::scenario::Scenario;
use coordinator::sim::{laws, linear_spectral_radius, simulate, steppers};
use nalgebra::DVector;
use plant_node::analysis::CoupledReference;
use plant_node::model::{state_index, AreaModel, AreaState};
use plant_node::stepper::PlantState;
use plant_node::{AreaStepper, Nonlinearities, Preset, StepInput};

fn paper() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml")
}

fn load(set: &[&str]) -> Scenario {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    Scenario::load(&paper(), &set).expect("paper scenario loads")
}

fn cfg(s: &Scenario, kind: ControllerKind) -> ControllerConfig {
    coordinator::experiments::config_for(s, kind)
}

#[test]
fn primary_only_steady_state_matches_the_analytic_value() {
    // No secondary loop at all (K_E = 0, mu = 0): df_ss = -dP_L / sum_i (D_i + 1/R_i).
    let s = load(&[
        "system.area.all.ace_integral_gain=0",
        "time.duration_s=1500",
        "time.step_s=0.05",
        "disturbances.pv=[]",
        "disturbances.wind=[]",
        "disturbances.load=[{ area = 2, from_s = 1.0, value_pu = 0.3 }]",
    ]);
    let trace = simulate(&s, &cfg(&s, ControllerKind::None)).unwrap();
    let params = s.system.params.as_ref().unwrap();
    let stiffness: f64 = params
        .iter()
        .map(|p| p.damping_d_pu + 1.0 / p.droop_r_pu)
        .sum();
    let expected = -0.3 / stiffness;
    for area in &trace.areas {
        let df = area.states.last().unwrap()[state_index::FREQUENCY];
        assert!(
            ((df - expected) / expected).abs() < 1e-6,
            "df_ss {df} vs analytic {expected}"
        );
    }
    // The tie-line flows still sum to zero (conserved by a symmetric topology).
    let total: f64 = trace
        .areas
        .iter()
        .map(|a| a.states.last().unwrap()[0])
        .sum();
    assert!(total.abs() < 1e-9, "sum of tie-line flows {total}");
}

#[test]
fn per_area_discretisation_converges_to_the_coupled_reference_at_second_order() {
    // Per-area exact ZOH with the neighbours' df held over a step, against the exact ZOH of the
    // whole coupled system at a 1000x finer step (mu = 0; K_E loop on).
    let sys = Preset::Ieee39FourArea.system();
    let horizon_s = 20.0;
    let load = |i: usize| if i == 1 { 0.5 } else { 0.0 };
    let run_per_area = |h: f64| -> Vec<AreaState> {
        let st: Vec<AreaStepper> = sys
            .model
            .areas
            .iter()
            .map(|m| AreaStepper::new(m.clone(), h, Nonlinearities::default()).unwrap())
            .collect();
        let mut x = vec![PlantState::default(); 4];
        for _ in 0..(horizon_s / h).round() as usize {
            let next: Vec<PlantState> = (0..4)
                .map(|i| {
                    let m = st[i].model();
                    st[i].step(
                        &x[i],
                        &StepInput {
                            load_pu: load(i),
                            neighbour_coupling: m
                                .neighbour_coupling(|j| x[j].x[state_index::FREQUENCY]),
                            neighbour_angle_coupling: m.neighbour_coupling(|j| x[j].angle_pu_s),
                            ..Default::default()
                        },
                    )
                })
                .collect();
            x = next;
        }
        // The flow the next step would start from (both ends agree on it).
        (0..4)
            .map(|i| {
                let mut s = x[i].x;
                s[state_index::TIE_LINE] = st[i].anchored_tie_line(
                    x[i].angle_pu_s,
                    st[i].model().neighbour_coupling(|j| x[j].angle_pu_s),
                );
                s
            })
            .collect()
    };
    let fine_h = 1e-5;
    let reference = CoupledReference::new(&sys.model, fine_h);
    let mut d = DVector::<f64>::zeros(12);
    d[3] = 0.5; // area 2 load
    let mut xr = DVector::<f64>::zeros(28);
    for _ in 0..(horizon_s / fine_h).round() as usize {
        xr = reference.step(&xr, &d);
    }
    let err = |x: &[AreaState]| -> f64 {
        (0..4)
            .flat_map(|i| (0..7).map(move |k| (i, k)))
            .map(|(i, k)| (x[i][k] - xr[7 * i + k]).abs())
            .fold(0.0, f64::max)
    };
    let scale = xr.amax();
    let e1 = err(&run_per_area(0.01)) / scale;
    let e2 = err(&run_per_area(0.005)) / scale;
    eprintln!(
        "relative max error: h = 10 ms {e1:.3e}, h = 5 ms {e2:.3e}, ratio {:.2}",
        e1 / e2
    );
    assert!(e1 < 1e-6, "relative error at the default step {e1}");
    // Holding the neighbours' df is first order per step, but re-anchoring the flow to the
    // shared angles cancels the leading term: the observed order is two.
    let order = (e1 / e2).log2();
    assert!((1.7..2.3).contains(&order), "observed order {order}");
}

#[test]
fn sliding_variable_reaches_zero_in_finite_time_on_a_nominal_isolated_area() {
    // One area, no neighbours, no disturbance, nominal model = plant, pure sign (no boundary
    // layer): Theta reaches a band of O(eta2 * h) no later than the continuous-time bound
    // t_r = ln(1 + eta1 |Theta0| / eta2) / eta1, and stays there.
    let params = Preset::Ieee39FourArea.params().unwrap();
    let model = AreaModel::from_params(0, &params[0], &[]);
    let h = 0.001;
    let stepper = AreaStepper::new(model.clone(), h, Nonlinearities::default()).unwrap();
    let mut config = GitsmcConfig {
        boundary_layer: 0.0,
        eta1: 5.0,
        eta2: 0.05,
        ..Default::default()
    };
    // An isolated area has no tie line: its flow is neither controllable nor worth weighting.
    config.design.q_tie_line = 0.0;
    let mut law = Gitsmc::new(&config, &model, h).unwrap();
    let mut x = PlantState::default();
    x.x[state_index::FREQUENCY] = 0.01;
    x.x[state_index::MECHANICAL] = -0.02;
    let theta0 = law.surface().dot(&x.x);
    let t_reach = (1.0 + config.eta1 * theta0.abs() / config.eta2).ln() / config.eta1;
    let band = 3.0 * config.eta2 * h;
    let mut first_inside = None;
    for k in 0..((t_reach + 2.0) / h) as usize {
        let mu = law.command(&x.x);
        let theta = law.diagnostic();
        let t = k as f64 * h;
        if theta.abs() <= band && first_inside.is_none() {
            first_inside = Some(t);
        }
        if let Some(t0) = first_inside {
            assert!(
                theta.abs() <= band,
                "left the band at t = {t} (entered {t0})"
            );
        }
        x = stepper.step(
            &x,
            &StepInput {
                command_pu: mu,
                ..Default::default()
            },
        );
    }
    let t_in = first_inside.expect("Theta never reached the band");
    assert!(
        t_in > 0.0 && t_in <= t_reach * 1.05 + 5.0 * h,
        "reached at {t_in}, bound {t_reach}, Theta0 {theta0}"
    );
}

#[test]
fn paper_scenario_gitsmc_regulates_every_area() {
    let s = load(&[]);
    let trace = simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap();
    assert!(is_stable(&trace));
    for (i, a) in trace.areas.iter().enumerate() {
        let x = a.states.last().unwrap();
        assert!(
            x[state_index::FREQUENCY].abs() < 1e-4,
            "area {} df {}",
            i + 1,
            x[1]
        );
        assert!(
            x[state_index::TIE_LINE].abs() < 1e-3,
            "area {} tie {}",
            i + 1,
            x[0]
        );
    }
    let rho = linear_spectral_radius(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap();
    assert!(rho < 1.0, "linear closed-loop spectral radius {rho}");
}

#[test]
fn paper_claim_gitsmc_ise_and_itse_at_most_ten_percent_of_paper_style_pi() {
    let s = load(&[]);
    let g = indices(&simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap());
    let p = indices(&simulate(&s, &cfg(&s, ControllerKind::Pi)).unwrap());
    assert!(g.ise <= 0.1 * p.ise, "ISE {} vs PI {}", g.ise, p.ise);
    assert!(g.itse <= 0.1 * p.itse, "ITSE {} vs PI {}", g.itse, p.itse);
}

#[test]
fn gitsmc_beats_the_ise_optimal_pi() {
    let s = load(&[]);
    let search = coordinator::compare::ise_optimal_pi(&s, &s.file.controller).unwrap();
    let g = indices(&simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap());
    eprintln!(
        "ISE-optimal PI kp = {:.4} ki = {:.4} ISE = {:.4e}; GITSMC ISE = {:.4e}",
        search.kp, search.ki, search.ise, g.ise
    );
    assert!(search.ise.is_finite());
    assert!(g.ise < search.ise);
    // The optimum must be interior, or the search range would be what decided it.
    assert!(search.kp < search.kp_range[1] && search.ki < search.ki_range[1]);
}

#[test]
fn paper_literal_surface_does_not_regulate() {
    let s = load(&["controller.gitsmc.surface=paper-literal"]);
    let c = cfg(&s, ControllerKind::Gitsmc);
    let trace = simulate(&s, &c).unwrap();
    let summary = summarize(&s, &trace, "inprocess", 0.0, linear_spectral_radius(&s, &c));
    // Its commands diverge; past the plants' bound (|mu| <= 1e3, the wire's plausibility limit,
    // applied in every mode) they are refused, and a plant that gets no valid command falls
    // back to mu = 0 after its timeout. So either it does not regulate, or the plants had to
    // take it out of the loop to regulate.
    let fell_back: u64 = trace.network.iter().map(|a| a.fallback_steps).sum();
    assert!(
        !summary.regulated || fell_back > 0,
        "regulated without a fallback"
    );
    // A regulated end state here is the grid without some of its controllers, and the summary
    // must say which.
    assert!(
        !summary.regulated || !summary.areas_on_command_fallback_at_end.is_empty(),
        "regulated with every controller in the loop"
    );
    eprintln!(
        "paper-literal: regulated {}, on the fallback at the end: {:?}\n{}",
        summary.regulated,
        summary.areas_on_command_fallback_at_end,
        coordinator::report::area_table(&summary)
    );
    assert!(!summary.stable || fell_back > 0);
    assert!(summary.linear_spectral_radius.unwrap() >= 1.0 - 1e-9);

    // The designed surface regulates with every controller in the loop.
    let s = load(&[]);
    let c = cfg(&s, ControllerKind::Gitsmc);
    let designed = summarize(&s, &simulate(&s, &c).unwrap(), "inprocess", 0.0, None);
    assert!(designed.regulated && designed.stable);
    assert_eq!(
        designed.areas_on_command_fallback_at_end,
        Vec::<usize>::new()
    );
}

/// The scenario's steppers and its laws' linearisations.
fn linearised(
    s: &Scenario,
    c: &ControllerConfig,
) -> (Vec<AreaStepper>, Vec<controller_node::laws::LinearLaw>) {
    let lin = laws(s, c)
        .unwrap()
        .iter()
        .map(|l| l.linearization().unwrap())
        .collect();
    (steppers(s).unwrap(), lin)
}

#[test]
fn designed_closed_loop_is_stable_on_the_textbook_preset_too() {
    let s = load(&["system.preset=two-area-textbook", "disturbances.load=[]"]);
    let (st, lin) = linearised(&s, &cfg(&s, ControllerKind::Gitsmc));
    assert!(closed_loop_spectral_radius(&st, &lin) < 1.0);
}

#[test]
fn simulation_is_deterministic() {
    let s = load(&["disturbances.noise.enabled=true"]);
    let a = simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap();
    let b = simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_scenarios_name_file_line_field_and_range() {
    let text = std::fs::read_to_string(paper()).unwrap();
    let bad = text.replace("step_s = 0.01", "step_s = -0.5");
    let err = Scenario::from_str(&bad, "bad.toml", &[]).unwrap_err();
    let line = text.lines().position(|l| l.starts_with("step_s")).unwrap() + 1;
    assert_eq!(err.file, "bad.toml");
    assert_eq!(err.field, "time.step_s");
    assert_eq!(err.line, Some(line));
    let msg = err.to_string();
    assert!(msg.contains("bad.toml:") && msg.contains("(0, 1]"), "{msg}");

    let err =
        Scenario::from_str(&text, "p.toml", &["controller.gitsmc.alpha=3".into()]).unwrap_err();
    assert_eq!(err.field, "controller.gitsmc.alpha");
    assert!(err.to_string().contains("(0, 2]"));

    let err =
        Scenario::from_str(&text, "p.toml", &["disturbances.load.0.area=9".into()]).unwrap_err();
    assert_eq!(err.field, "disturbances.load.0.area");
    // The value came from the override, not from a line of the file.
    assert_eq!(err.line, None);
    assert_eq!(err.set.as_deref(), Some("disturbances.load.0.area=9"));

    let err = Scenario::from_str(&text, "p.toml", &["system.preset=nope".into()]).unwrap_err();
    assert!(err.to_string().contains("ieee39-4area"), "{err}");

    // Impairment and resilience fields: the field path and the allowed range.
    for (set, field, range) in [
        (
            "impairments.command.loss_probability=1.5",
            "impairments.command.loss_probability",
            "0 <= p <= 1",
        ),
        (
            "impairments.area.2.measurement.delay_s=-1",
            "impairments.area.2.measurement.delay_s",
            "0 <= s <= 3600",
        ),
        (
            "impairments.area.9.command.delay_s=0.1",
            "impairments.area.9",
            "1..=4",
        ),
        (
            "resilience.command_timeout_s=-0.1",
            "resilience.command_timeout_s",
            "0 <= s <= 3600",
        ),
        (
            "resilience.max_commands_per_step=0",
            "resilience.max_commands_per_step",
            "1..=1000",
        ),
        (
            "runtime.fifo_priority=1",
            "runtime.fifo_priority",
            "[2, 99]",
        ),
    ] {
        let err = Scenario::from_str(&text, "p.toml", &[set.into()]).unwrap_err();
        assert_eq!(err.field, field, "{set}: {err}");
        assert!(err.to_string().contains(range), "{set}: {err}");
    }

    // Values the type cannot hold, and unknown choices, name the field and what is allowed.
    let err =
        Scenario::from_str(&text, "p.toml", &["runtime.fifo_priority=300".into()]).unwrap_err();
    assert_eq!(err.field, "runtime.fifo_priority");
    assert!(err.to_string().contains("[2, 99]"), "{err}");
    let err =
        Scenario::from_str(&text, "p.toml", &["runtime.scheduling=\"rt\"".into()]).unwrap_err();
    assert_eq!(err.field, "runtime.scheduling");
    let msg = err.to_string();
    assert!(msg.contains("inherit") && msg.contains("fifo"), "{msg}");

    let unknown = text.replace("[time]", "[time]\nstep_size = 3");
    let err = Scenario::from_str(&unknown, "u.toml", &[]).unwrap_err();
    assert!(err.to_string().contains("step_size"), "{err}");
    assert!(err.line.is_some());
}

#[test]
fn overrides_reach_nested_fields() {
    let s = load(&[
        "controller.pi.kp=0.7",
        "disturbances.load.1.value_pu=0.25",
        "runtime.speed_factor=20",
    ]);
    assert_eq!(s.file.controller.pi.kp, 0.7);
    assert_eq!(s.file.disturbances.load[1].value_pu, 0.25);
    assert_eq!(s.file.runtime.speed_factor, 20.0);
}

#[test]
fn delay_margins_match_direct_runs_and_trade_off_against_ise() {
    // The shipped (balanced) GITSMC keeps a delay margin of a tenth of a second; the fast
    // tuning (paper-aggressive.toml) and the ISE-optimal PI have less than two steps.
    let s = load(&[]);
    let c = cfg(&s, ControllerKind::Gitsmc);
    let m = coordinator::compare::delay_margin(&s, &c, 200).unwrap();
    let stable = m.stable_steps.expect("stable without delay");
    let unstable = m.unstable_steps.expect("unstable at some delay");
    assert_eq!(unstable, stable + 1);
    assert!(stable as f64 * s.step_s() >= 0.1, "margin {stable} steps");
    // Checked against direct runs just below and just above.
    let h = s.step_s();
    let below = load(&[&format!(
        "impairments.command.delay_s={}",
        stable as f64 * h
    )]);
    let above = load(&[&format!(
        "impairments.command.delay_s={}",
        unstable as f64 * h
    )]);
    assert!(is_stable(&simulate(&below, &c).unwrap()));
    assert!(!is_stable(&simulate(&above, &c).unwrap()));

    let aggressive = Scenario::load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/scenarios/paper-aggressive.toml"),
        &[],
    )
    .unwrap();
    let ca = cfg(&aggressive, ControllerKind::Gitsmc);
    let ma = coordinator::compare::delay_margin(&aggressive, &ca, 200).unwrap();
    assert!(ma.stable_steps.unwrap() < 2, "{ma:?}");
    let fast = indices(&simulate(&aggressive, &ca).unwrap()).ise;
    let balanced = indices(&simulate(&s, &c).unwrap()).ise;
    assert!(
        fast < balanced,
        "the fast tuning buys its fragility with a lower ISE"
    );
}

#[test]
fn sampled_agc_holds_the_command_over_each_cycle_and_still_regulates() {
    // AGC practice: a 2 s cycle on the sampled ACE, sample and hold in between.
    let s = load(&["controller.sample_period_s=2.0"]);
    let trace = simulate(&s, &cfg(&s, ControllerKind::Pi)).unwrap();
    assert!(is_stable(&trace));
    let every = (2.0 / s.step_s()).round() as usize;
    for area in &trace.areas {
        let mu = &area.command_pu[..area.command_pu.len() - 1];
        for (block, chunk) in mu.chunks(every).enumerate() {
            assert!(
                chunk.iter().all(|m| *m == chunk[0]),
                "command changed inside AGC cycle {block}"
            );
        }
        // And it does change from cycle to cycle once disturbances act.
        assert!(mu.chunks(every).any(|c| c[0] != mu[0]));
    }
}

#[test]
fn the_noisy_paper_variant_runs_and_differs_from_the_clean_one() {
    let noisy = Scenario::load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-noisy.toml"),
        &[],
    )
    .unwrap();
    assert!(noisy.file.disturbances.noise.enabled);
    let clean = load(&[]);
    let n = simulate(&noisy, &cfg(&noisy, ControllerKind::Gitsmc)).unwrap();
    let c = simulate(&clean, &cfg(&clean, ControllerKind::Gitsmc)).unwrap();
    assert!(is_stable(&n));
    assert_ne!(n.areas[0].load_pu, c.areas[0].load_pu);
    // Zero-mean noise: the mean load over the run stays close to the clean schedule's.
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!((mean(&n.areas[0].load_pu) - mean(&c.areas[0].load_pu)).abs() < 2e-3);
}

#[test]
fn spectral_radius_is_computed_up_to_the_dense_limit_and_skipped_beyond() {
    use controller_node::design::{closed_loop_dimension, DENSE_SPECTRUM_MAX_STATES};
    for (areas, computed) in [(16usize, true), (1024, false)] {
        let preset = format!("system.preset=\"sparse-random-{areas}\"");
        let s = load(&[&preset, "time.duration_s=1"]);
        let c = cfg(&s, ControllerKind::Gitsmc);
        let (st, lin) = linearised(&s, &c);
        let dim = closed_loop_dimension(&st, &lin);
        assert_eq!(
            dim > DENSE_SPECTRUM_MAX_STATES,
            !computed,
            "{areas} areas: {dim} states"
        );
        let rho = linear_spectral_radius(&s, &c);
        assert_eq!(rho.is_some(), computed, "{areas} areas: {rho:?}");
        if let Some(rho) = rho {
            assert!(rho.is_finite() && rho > 0.0, "{rho}");
        }
    }
}

/// The in-process fast path (an area whose channels are all transparent skips them) against
/// the channel path on the same run: a loss probability of 1e-300 makes every channel
/// non-transparent without ever dropping a message. Same trace bit for bit, same counters; with
/// a command bound that refuses commands mid-run, the areas leave the fast path at the first
/// refusal and still agree.
#[test]
fn transparent_fast_path_equals_the_channel_path_in_trace_and_counters() {
    let through_channels = [
        "impairments.measurement.loss_probability=1e-300",
        "impairments.command.loss_probability=1e-300",
        "impairments.frequency.loss_probability=1e-300",
    ];
    let run = |set: &[&str], kind: ControllerKind| {
        let s = load(set);
        simulate(&s, &cfg(&s, kind)).unwrap()
    };
    let free = run(&[], ControllerKind::Gitsmc);
    let largest = free
        .areas
        .iter()
        .flat_map(|a| a.command_pu.iter())
        .fold(0.0f64, |m, mu| m.max(mu.abs()));
    assert!(largest > 0.0);
    let bound = format!("resilience.command_bound_pu={}", largest / 2.0);
    for (set, kind) in [
        (vec![], ControllerKind::Gitsmc),
        (vec![], ControllerKind::Pi),
        (vec![bound.as_str()], ControllerKind::Gitsmc),
    ] {
        let fast = run(&set, kind);
        let mut slow_set = set.clone();
        slow_set.extend(through_channels);
        let slow = run(&slow_set, kind);
        assert_eq!(fast.areas, slow.areas, "{set:?} {kind:?}: trace");
        assert_eq!(fast.network, slow.network, "{set:?} {kind:?}: counters");
        let offered = fast.network[0].channels[proto::ChannelKind::Command.index()].offered;
        if set.is_empty() {
            assert_eq!(
                offered,
                fast.time_s.len() as u64 - 1,
                "one command per step"
            );
        } else {
            // The bound took effect: commands were refused (not offered), and the run differs.
            assert!(fast.areas != free.areas);
            let refused: u64 = fast
                .network
                .iter()
                .map(|a| {
                    fast.time_s.len() as u64
                        - 1
                        - a.channels[proto::ChannelKind::Command.index()].offered
                })
                .sum();
            assert!(refused > 0, "no command was refused");
        }
    }
}

#[test]
fn the_default_recording_is_the_plants_blocks_in_lockstep_and_the_wire_in_realtime() {
    use coordinator::distributed::{write_node_configs, TimeMode};
    use coordinator::scenario::RecordSelection;
    // What the node configurations written for a run say, for the default and for an explicit
    // "all" in both time modes: (record_blocks, recorder_window_steps) of plant 1.
    let plant_1 = |set: &[&str], mode: TimeMode| {
        let s = load(set);
        let dir = std::env::temp_dir().join(format!(
            "lfc-record-default-{}-{}-{}",
            std::process::id(),
            mode.name(),
            set.len()
        ));
        let configs = write_node_configs(&s, &cfg(&s, ControllerKind::Gitsmc), "r1", mode, &dir)
            .expect("node configs");
        let plant: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&configs[0].0).unwrap()).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        (
            s.file.runtime.record,
            plant["record_blocks"].as_bool().unwrap(),
            plant["recorder_window_steps"].as_u64().unwrap(),
        )
    };
    let all = ["runtime.record=\"all\""];
    assert_eq!(
        plant_1(&[], TimeMode::Lockstep),
        (RecordSelection::Auto, true, 0)
    );
    assert_eq!(
        plant_1(&[], TimeMode::Realtime),
        (RecordSelection::Auto, false, 0)
    );
    // An explicit "all" in lockstep is paced by the recorder (the plants step in callbacks).
    assert_eq!(
        plant_1(&all, TimeMode::Lockstep),
        (RecordSelection::All, false, 32)
    );
    assert_eq!(
        plant_1(&all, TimeMode::Realtime),
        (RecordSelection::All, false, 0)
    );
    // An outside plant need not send blocks: its lockstep run records the wire.
    assert_eq!(
        RecordSelection::Auto.resolve(true, true),
        RecordSelection::All
    );
}

#[test]
fn realtime_controllers_answer_in_callbacks_except_to_an_outside_plant() {
    use coordinator::distributed::{write_node_configs_with_outside, TimeMode};
    // (realtime_in_callbacks of plant i, of controller i, batched_puts of controller i).
    let written = |mode: TimeMode, outside: &[String], set: &[&str]| {
        let s = load(set);
        let dir = std::env::temp_dir().join(format!(
            "lfc-dispatch-{}-{}-{}-{}",
            std::process::id(),
            mode.name(),
            outside.len(),
            set.len()
        ));
        let configs = write_node_configs_with_outside(
            &s,
            &cfg(&s, ControllerKind::Gitsmc),
            "r1",
            mode,
            &dir,
            outside,
        )
        .expect("node configs");
        let read = |path: &std::path::Path| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
        };
        let flags = configs
            .iter()
            .map(|(p, c)| {
                let (p, c) = (read(p), read(c));
                (
                    p["realtime_in_callbacks"].as_bool().unwrap(),
                    c["realtime_in_callbacks"].as_bool().unwrap(),
                    c["batched_puts"].as_bool().unwrap(),
                )
            })
            .collect::<Vec<_>>();
        let _ = std::fs::remove_dir_all(&dir);
        flags
    };
    let all_in = vec![(true, true, true); 4];
    assert_eq!(written(TimeMode::Realtime, &[], &[]), all_in);
    assert_eq!(written(TimeMode::Lockstep, &[], &[]), all_in);
    let outside = vec!["plant-2".to_string(), "controller-3".to_string()];
    let mut expected = all_in.clone();
    expected[1].1 = false;
    assert_eq!(written(TimeMode::Realtime, &outside, &[]), expected);
    assert_eq!(
        written(TimeMode::Realtime, &[], &["runtime.dispatch=\"thread\""]),
        vec![(false, false, false); 4]
    );
}

#[test]
fn every_node_configuration_carries_the_runs_scheduling_class() {
    use coordinator::distributed::{write_node_configs, TimeMode};
    use transport::sched::Scheduling;
    let written = |set: &[&str]| {
        let s = load(set);
        let dir = std::env::temp_dir().join(format!(
            "lfc-scheduling-{}-{}",
            std::process::id(),
            set.join(",").len()
        ));
        let configs = write_node_configs(
            &s,
            &cfg(&s, ControllerKind::Gitsmc),
            "r1",
            TimeMode::Realtime,
            &dir,
        )
        .expect("node configs");
        let mut classes = Vec::new();
        for (plant, controller) in &configs {
            for path in [plant, controller] {
                let node: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
                classes.push(
                    serde_json::from_value::<Scheduling>(node["scheduling"].clone()).unwrap(),
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(classes.len(), 8);
        classes
    };
    assert!(written(&[]).iter().all(|c| *c == Scheduling::Inherit));
    assert!(written(&["runtime.scheduling=\"normal\""])
        .iter()
        .all(|c| *c == Scheduling::Normal));
    assert!(
        written(&["runtime.scheduling=\"fifo\"", "runtime.fifo_priority=7"])
            .iter()
            .all(|c| *c == Scheduling::Fifo { priority: 7 })
    );
    // The coordinator one below its nodes, so that recording never delays the control loop.
    let s = load(&["runtime.scheduling=\"fifo\"", "runtime.fifo_priority=7"]);
    let r = &s.file.runtime;
    assert_eq!(
        r.scheduling.resolve_for_coordinator(r.fifo_priority),
        Scheduling::Fifo { priority: 6 }
    );
    assert_eq!(
        coordinator::scenario::SchedulingSetting::Inherit.resolve_for_coordinator(r.fifo_priority),
        Scheduling::Inherit
    );
    // The default priority when only the class is set.
    assert!(written(&["runtime.scheduling=\"fifo\""]).iter().all(|c| *c
        == Scheduling::Fifo {
            priority: coordinator::scenario::DEFAULT_FIFO_PRIORITY as u8
        }));
}

/// `scenario.resolved.toml` (`Scenario::complete_toml`) loaded back is the same scenario: the
/// same plant, controllers, disturbances and impairments, bit-identical runs, and the same text.
#[test]
fn the_complete_scenario_file_loads_back_to_the_same_runs() {
    let scenarios = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
    let cases: [(&str, &[&str]); 8] = [
        ("paper.toml", &["time.duration_s=60"]),
        (
            "paper.toml",
            &[
                "time.duration_s=60",
                "system.area.all.inertia_h_s=8",
                "system.area.2.damping_d_pu=1.5",
                "controller.pi.kp=2.71",
                "controller.sample_period_s=0.05",
                "nonlinear.governor_deadband_pu=0.0006",
                "impairments.command.delay_s=0.05",
                "impairments.area.2.measurement.loss_probability=0.1",
                "resilience.stale_policy=\"extrapolate\"",
            ],
        ),
        ("paper-noisy.toml", &["time.duration_s=60"]),
        ("paper-aggressive.toml", &["time.duration_s=60"]),
        (
            "paper.toml",
            &["time.duration_s=30", "system.preset=\"paper-appendix-b\""],
        ),
        // A grid of the scenario's own: six areas, its tie lines, two areas' overrides.
        ("six-area-ring.toml", &["time.duration_s=40"]),
        // A profile read from a CSV file: written back inline, so the copy needs no file.
        ("paper-clouds.toml", &["time.duration_s=60"]),
        // Areas on their own laws and tunings.
        (
            "paper-mixed.toml",
            &[
                "time.duration_s=60",
                "controller.area.2.pi.kp=0.3",
                "controller.area.4.gitsmc.eta1=2",
            ],
        ),
    ];
    let dir = std::env::temp_dir().join(format!("lfc-complete-toml-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (k, (file, set)) in cases.iter().enumerate() {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        let a = Scenario::load(&scenarios.join(file), &set).unwrap();
        let path = dir.join(format!("{k}.toml"));
        std::fs::write(&path, a.complete_toml()).unwrap();
        let b = Scenario::load(&path, &[]).unwrap_or_else(|e| panic!("case {k}: {e}"));
        let body = |s: &Scenario| {
            s.complete_toml()
                .lines()
                .filter(|l| !l.starts_with('#'))
                .collect::<Vec<_>>()
                .join("\n")
        };
        assert_eq!(body(&a), body(&b), "case {k}: written again, the same text");
        assert_eq!(a.system, b.system, "case {k}");
        assert_eq!(a.steps, b.steps, "case {k}");
        let (fa, fb) = (&a.file, &b.file);
        assert_eq!(fa.time, fb.time, "case {k}");
        assert_eq!(fa.controller, fb.controller, "case {k}");
        // The copy holds a profile file's samples inline, without the file's name.
        let mut da = fa.disturbances.clone();
        da.profile.iter_mut().for_each(|p| p.file = None);
        assert_eq!(da, fb.disturbances, "case {k}");
        assert_eq!(fa.impairments, fb.impairments, "case {k}");
        assert_eq!(fa.resilience, fb.resilience, "case {k}");
        assert_eq!(fa.runtime, fb.runtime, "case {k}");
        assert_eq!(fa.report, fb.report, "case {k}");
        let as_written = |s: &Scenario| s.file.controller.clone();
        for (kind, config) in [
            (
                "gitsmc",
                (&|s: &Scenario| cfg(s, ControllerKind::Gitsmc))
                    as &dyn Fn(&Scenario) -> ControllerConfig,
            ),
            ("pi", &|s: &Scenario| cfg(s, ControllerKind::Pi)),
            ("as written", &as_written),
        ] {
            let ta = simulate(&a, &config(&a)).unwrap();
            let tb = simulate(&b, &config(&b)).unwrap();
            // Debug prints each f64 so that it parses back to the same bits (and tells -0.0).
            assert_eq!(format!("{ta:?}"), format!("{tb:?}"), "case {k}, {kind}");
            let (ia, ib) = (indices(&ta), indices(&tb));
            for (x, y) in [(ia.ise, ib.ise), (ia.itae, ib.itae), (ia.iae, ib.iae)] {
                assert_eq!(x.to_bits(), y.to_bits(), "case {k}, {kind}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn six_area_ring() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/six-area-ring.toml")
}

/// `[[system.tie_line]]` as a `--set` value.
fn tie_lines_set(lines: &[(i64, i64, f64)]) -> String {
    let entries: Vec<String> = lines
        .iter()
        .map(|(a, b, t)| format!("{{between=[{a},{b}],sync_coefficient_pu_per_rad={t:?}}}"))
        .collect();
    format!("system.tie_line=[{}]", entries.join(","))
}

/// A scenario's own tie lines and area count make the plant: the preset's lines written out
/// give its bits, other lines another plant, and added areas take the preset's areas'
/// parameters in turn until `[system.area.<i>]` changes them.
#[test]
fn the_scenario_sets_the_grid_its_areas_and_tie_lines() {
    let base = load(&["time.duration_s=60"]);
    let preset_lines: Vec<(i64, i64, f64)> = base
        .system
        .tie_lines
        .iter()
        .map(|t| {
            (
                t.area_a as i64 + 1,
                t.area_b as i64 + 1,
                t.sync_coefficient_pu,
            )
        })
        .collect();
    assert_eq!(preset_lines.len(), 4);
    let written = load(&["time.duration_s=60", &tie_lines_set(&preset_lines)]);
    assert_eq!(written.system, base.system);
    let run = |s: &Scenario| simulate(s, &cfg(s, ControllerKind::Gitsmc)).unwrap();
    assert_eq!(format!("{:?}", run(&base)), format!("{:?}", run(&written)));

    // Lines of the wrong order or direction are the same grid; a changed T_ij is not.
    let mut reversed: Vec<(i64, i64, f64)> =
        preset_lines.iter().map(|&(a, b, t)| (b, a, t)).collect();
    reversed.reverse();
    let reversed = load(&["time.duration_s=60", &tie_lines_set(&reversed)]);
    assert_eq!(reversed.system.model, base.system.model);
    let mut stronger = preset_lines.clone();
    stronger[0].2 *= 2.0;
    let stronger = load(&["time.duration_s=60", &tie_lines_set(&stronger)]);
    assert_ne!(stronger.system.model, base.system.model);
    assert_ne!(
        indices(&run(&stronger)).ise.to_bits(),
        indices(&run(&base)).ise.to_bits()
    );
    // Two parallel lines add up to one of their sum.
    let mut parallel = preset_lines.clone();
    let (a, b, t) = parallel[1];
    parallel[1].2 = t * 0.25;
    parallel.push((a, b, t * 0.75));
    let parallel = load(&["time.duration_s=60", &tie_lines_set(&parallel)]);
    for (x, y) in parallel
        .system
        .model
        .areas
        .iter()
        .zip(&base.system.model.areas)
    {
        assert_eq!(x.neighbours.len(), y.neighbours.len());
        for (nx, ny) in x.neighbours.iter().zip(&y.neighbours) {
            assert_eq!(nx.area, ny.area);
            assert!((nx.coupling_per_s - ny.coupling_per_s).abs() <= 1e-12 * ny.coupling_per_s);
        }
    }

    // An area without a line exchanges no power: its tie-line flow stays exactly zero.
    let islanded = load(&[
        "time.duration_s=80",
        &tie_lines_set(&[(1, 2, 0.3), (2, 3, 0.3)]),
        "disturbances.load=[{area=1,from_s=10.0,value_pu=0.5},{area=4,from_s=20.0,value_pu=0.5}]",
        "disturbances.pv=[]",
        "disturbances.wind=[]",
    ]);
    assert!(islanded.system.model.areas[3].neighbours.is_empty());
    for kind in [ControllerKind::Gitsmc, ControllerKind::Pi] {
        let trace = simulate(&islanded, &cfg(&islanded, kind)).unwrap();
        let summary = summarize(&islanded, &trace, "inprocess", 0.0, None);
        assert!(summary.stable && summary.regulated, "{kind:?}");
        assert_eq!(summary.areas[3].max_abs_tie, 0.0, "{kind:?}");
        assert!(summary.areas[0].max_abs_tie > 0.0, "{kind:?}");
    }

    // Six areas: 5 and 6 start as copies of 1 and 2; the file makes them lighter.
    let six = Scenario::load(&six_area_ring(), &[]).unwrap();
    let params = six.system.params.as_ref().unwrap();
    let preset = base.system.params.as_ref().unwrap();
    assert_eq!(params.len(), 6);
    assert_eq!(six.system.tie_lines.len(), 7);
    for (added, copied) in [(4, 0), (5, 1)] {
        assert_eq!(params[added].inertia_h_s, 4.0);
        let mut p = params[added].clone();
        p.inertia_h_s = preset[copied].inertia_h_s;
        assert_eq!(p, preset[copied], "area {}", added + 1);
    }
    assert_eq!(&params[..4], &preset[..]);
    // Area 1 meets 2, 6 and 4 (the chord).
    let firsts: Vec<usize> = six.system.model.areas[0]
        .neighbours
        .iter()
        .map(|n| n.area)
        .collect();
    assert_eq!(firsts, vec![1, 3, 5]);
    let trace = simulate(&six, &cfg(&six, ControllerKind::Gitsmc)).unwrap();
    let summary = summarize(&six, &trace, "inprocess", 0.0, None);
    assert_eq!(summary.areas.len(), 6);
    assert!(summary.stable && summary.regulated);

    // One area alone, no lines.
    let alone = load(&[
        "time.duration_s=80",
        "system.areas=1",
        "system.tie_line=[]",
        "disturbances.load=[{area=1,from_s=10.0,value_pu=0.5}]",
        "disturbances.pv=[]",
        "disturbances.wind=[]",
    ]);
    assert_eq!(alone.area_count(), 1);
    let summary = summarize(&alone, &run(&alone), "inprocess", 0.0, None);
    assert!(summary.stable && summary.regulated);
}

#[test]
fn a_bad_grid_names_the_line_field_and_range() {
    let text = std::fs::read_to_string(six_area_ring()).unwrap();
    let file_error = |from: &str, to: &str| {
        assert!(text.contains(from), "{from}");
        let bad = text.replacen(from, to, 1);
        let err = Scenario::from_str(&bad, "six.toml", &[]).unwrap_err();
        let line = bad.lines().position(|l| l.contains(to.trim())).unwrap() + 1;
        (err, line)
    };
    let (err, line) = file_error("between = [5, 6]", "between = [5, 7]");
    assert_eq!(err.field, "system.tie_line.4.between");
    assert_eq!(err.line, Some(line));
    assert!(
        err.to_string()
            .contains("area 7 is outside the allowed range [1, 6]"),
        "{err}"
    );
    let (err, line) = file_error("between = [3, 4]", "between = [3, 3]");
    assert_eq!(err.field, "system.tie_line.2.between");
    assert_eq!(err.line, Some(line));
    assert!(err.to_string().contains("to itself"), "{err}");
    let (err, _) = file_error("between = [2, 3]", "between = [2]");
    assert_eq!(err.field, "system.tie_line.1.between");
    assert!(
        err.to_string()
            .contains("must be two area numbers in 1..=6"),
        "{err}"
    );
    let (err, line) = file_error(
        "sync_coefficient_pu_per_rad = 0.60",
        "sync_coefficient_pu_per_rad = 0.0",
    );
    assert_eq!(err.field, "system.tie_line.6.sync_coefficient_pu_per_rad");
    assert_eq!(err.line, Some(line));
    assert!(err.to_string().contains("(0, 100]"), "{err}");
    let (err, line) = file_error("areas = 6", "areas = 5000");
    assert_eq!(err.field, "system.areas");
    assert_eq!(err.line, Some(line));
    assert!(err.to_string().contains("[1, 4096]"), "{err}");
    // Fewer areas than the lines use; per-area overrides and events past the count.
    let (err, _) = file_error("areas = 6", "areas = 5");
    assert_eq!(err.field, "system.tie_line.4.between");
    let (err, _) = file_error("[system.area.6]", "[system.area.7]");
    assert_eq!(err.field, "system.area.7");
    assert!(err.to_string().contains("1..=6"), "{err}");
    let (err, _) = file_error("area = 5, from_s", "area = 8, from_s");
    assert_eq!(err.field, "disturbances.load.1.area");
    assert!(err.to_string().contains("1..=6"), "{err}");

    // Another count than the preset's needs lines: the count is named, by its override.
    let paper_text = std::fs::read_to_string(paper()).unwrap();
    let err = Scenario::from_str(&paper_text, "p.toml", &["system.areas=6".into()]).unwrap_err();
    assert_eq!(err.field, "system.areas");
    assert_eq!(err.set.as_deref(), Some("system.areas=6"));
    assert!(err.to_string().contains("[[system.tie_line]]"), "{err}");
    // A preset of printed matrices has no parameters to build lines into.
    let err = Scenario::from_str(
        &paper_text,
        "p.toml",
        &[
            "system.preset=\"paper-appendix-b\"".into(),
            tie_lines_set(&[(1, 2, 0.3)]),
        ],
    )
    .unwrap_err();
    assert_eq!(err.field, "system.tie_line");
    assert!(err.to_string().contains("printed matrices"), "{err}");
}

/// A profile from a CSV file beside the scenario gives the bits of the same samples inline; the
/// file's errors name it, its line and what is wrong; a profile still changing in the windows
/// the stability verdict compares is warned about.
#[test]
fn disturbance_profiles_come_from_a_file_or_inline_and_bad_files_name_their_line() {
    let dir = std::env::temp_dir().join(format!("lfc-profile-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("data")).unwrap();
    let paper_text = std::fs::read_to_string(paper()).unwrap();
    let with_profile = |file: &str| {
        format!(
            "{paper_text}\n[[disturbances.profile]]\nkind = \"load\"\narea = \"all\"\nfile = \"{file}\"\ninterpolation = \"hold\"\n"
        )
    };
    let csv = "# a comment\ntime_s,value_pu\n5,0.2\n\n7.5,-0.1\n9,0.3\n12,0\n";
    std::fs::write(dir.join("data/load.csv"), csv).unwrap();
    let scenario_path = dir.join("s.toml");
    std::fs::write(&scenario_path, with_profile("data/load.csv")).unwrap();
    let short = ["time.duration_s=60".to_string()];
    let from_file = Scenario::load(&scenario_path, &short).unwrap();
    let inline = Scenario::load(
        &paper(),
        &[
            short[0].clone(),
            "disturbances.profile=[{kind=\"load\",area=\"all\",interpolation=\"hold\",samples=[[5,0.2],[7.5,-0.1],[9,0.3],[12,0]]}]".into(),
        ],
    )
    .unwrap();
    assert_eq!(
        from_file.file.disturbances.profile[0].samples,
        inline.file.disturbances.profile[0].samples
    );
    let run = |s: &Scenario| simulate(s, &cfg(s, ControllerKind::Gitsmc)).unwrap();
    let (a, b, plain) = (
        run(&from_file),
        run(&inline),
        run(&load(&["time.duration_s=60"])),
    );
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    assert_ne!(format!("{a:?}"), format!("{plain:?}"));
    // Held values in every area over [5, 12) s, nothing after: the load the plant saw.
    for area in &a.areas {
        let load_at = |t: f64| area.load_pu[(t / 0.01).round() as usize];
        assert_eq!(load_at(4.99), 0.0);
        assert_eq!(load_at(6.0), 0.2);
        assert_eq!(load_at(8.0), -0.1);
        assert_eq!(load_at(11.99), 0.3);
        assert_eq!(load_at(12.0), 0.0);
    }

    let error = |csv: &str| {
        std::fs::write(dir.join("data/load.csv"), csv).unwrap();
        Scenario::load(&scenario_path, &short).unwrap_err()
    };
    let e = error("time_s,value_pu\n1,0.1\n2,abc\n");
    assert_eq!(e.field, "disturbances.profile.0.file");
    let msg = e.to_string();
    assert!(
        msg.contains("load.csv:3: value_pu `abc` is not a number"),
        "{msg}"
    );
    let e = error("time_s,value_pu\n1,0.1\n# dip\n1,0.2\n");
    assert!(
        e.to_string()
            .contains("load.csv:4: time_s 1 is not after the previous sample's 1"),
        "{e}"
    );
    let e = error("time,value\n1,0.1\n");
    assert!(
        e.to_string()
            .contains("load.csv:1: header `time,value`: expected `time_s,value_pu`"),
        "{e}"
    );
    let e = error("time_s,value_pu\n1,0.1,3\n");
    assert!(
        e.to_string()
            .contains("load.csv:2: `1,0.1,3`: expected two columns"),
        "{e}"
    );
    let e = error("time_s,value_pu\n1,1000\n2,0\n");
    assert!(
        e.to_string()
            .contains("load.csv:2: value_pu 1000 is outside the allowed range [-100, 100]"),
        "{e}"
    );
    std::fs::remove_file(dir.join("data/load.csv")).unwrap();
    let e = Scenario::load(&scenario_path, &short).unwrap_err();
    assert_eq!(e.field, "disturbances.profile.0.file");
    assert!(e.to_string().contains("cannot read"), "{e}");

    // Warned: a held profile with a sample in the last 30 s (two windows of 15 s); not: one
    // that ends before them.
    std::fs::write(
        dir.join("data/load.csv"),
        "time_s,value_pu\n0,0\n45,0.5\n100,0\n",
    )
    .unwrap();
    let late = Scenario::load(&scenario_path, &short).unwrap();
    let warned = |s: &Scenario| {
        coordinator::scenario::warnings(&s.file)
            .iter()
            .any(|w| w.starts_with("disturbances.profile.0 changes within the last"))
    };
    assert!(warned(&late));
    std::fs::write(dir.join("data/load.csv"), "time_s,value_pu\n0,0\n10,0.5\n").unwrap();
    assert!(!warned(&Scenario::load(&scenario_path, &short).unwrap()));
    let _ = std::fs::remove_dir_all(&dir);
}

fn paper_mixed() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-mixed.toml")
}

/// Area i's commands, recomputed by a law built from `config` fed area i's recorded states;
/// the run's own commands must be these, bit for bit.
fn commands_follow(
    trace: &coordinator::trace::RunTrace,
    s: &Scenario,
    i: usize,
    config: &ControllerConfig,
) {
    let mut law =
        controller_node::build_law(config, &s.system.model.areas[i], s.step_s(), i).unwrap();
    let area = &trace.areas[i];
    for k in 0..area.states.len() - 1 {
        let expected = law.command_at(k as u64, &AreaState::from(area.states[k]));
        assert_eq!(
            expected.to_bits(),
            area.command_pu[k].to_bits(),
            "area {}, step {k}: {expected} vs {}",
            i + 1,
            area.command_pu[k]
        );
    }
}

/// `[controller.area.<i>]`: each area runs its own law and tuning, inheriting what its table
/// does not set; `--controller K` (ControllerConfig::uniform) puts every area on K and keeps
/// the areas' tunings.
#[test]
fn each_area_runs_the_law_its_table_gives_and_inherits_the_rest() {
    let set: Vec<String> = [
        "time.duration_s=60",
        "controller.pi.ki=0.08",
        "controller.area.2.pi.kp=0.3",
        "controller.area.4.gitsmc.eta1=2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let s = Scenario::load(&paper_mixed(), &set).unwrap();
    let grid = {
        let mut c = s.file.controller.clone();
        c.area.clear();
        c
    };
    assert_eq!(grid.kind, ControllerKind::Gitsmc);
    let mut pi_area_2 = grid.clone();
    pi_area_2.kind = ControllerKind::Pi;
    pi_area_2.pi.kp = 0.3;
    let mut area_4 = grid.clone();
    area_4.gitsmc.eta1 = 2.0;
    let expected = [
        grid.clone(),
        pi_area_2.clone(),
        grid.clone(),
        area_4.clone(),
    ];

    let trace = simulate(&s, &s.file.controller).unwrap();
    assert_eq!(trace.controller, "mixed");
    assert_eq!(trace.area_controllers, ["gitsmc", "pi", "gitsmc", "gitsmc"]);
    for (i, config) in expected.iter().enumerate() {
        assert!(config.area.is_empty());
        commands_follow(&trace, &s, i, config);
    }
    let summary = summarize(&s, &trace, "inprocess", 0.0, None);
    let laws: Vec<&str> = summary
        .areas
        .iter()
        .map(|a| a.controller.as_str())
        .collect();
    assert_eq!(laws, ["gitsmc", "pi", "gitsmc", "gitsmc"]);
    // A different law in area 2 is a different grid: every area's frequency changes.
    let all_gitsmc = simulate(&s, &cfg(&s, ControllerKind::Gitsmc)).unwrap();
    for i in 0..4 {
        assert_ne!(
            trace.areas[i].states,
            all_gitsmc.areas[i].states,
            "area {}",
            i + 1
        );
    }

    // Every area on PI: area 2 keeps its kp, the others run the grid's gains.
    let uniform = cfg(&s, ControllerKind::Pi);
    let trace = simulate(&s, &uniform).unwrap();
    assert_eq!(trace.controller, "pi");
    let mut pi_grid = grid.clone();
    pi_grid.kind = ControllerKind::Pi;
    let mut area_4_pi = area_4.clone();
    area_4_pi.kind = ControllerKind::Pi;
    for (i, config) in [&pi_grid, &pi_area_2, &pi_grid, &area_4_pi]
        .into_iter()
        .enumerate()
    {
        commands_follow(&trace, &s, i, config);
    }
    // Every area on GITSMC is the paper scenario's run when no area changes its tuning.
    let plain = Scenario::load(&paper_mixed(), &["time.duration_s=60".to_string()]).unwrap();
    let paper_run = simulate(
        &load(&["time.duration_s=60"]),
        &cfg(&plain, ControllerKind::Gitsmc),
    );
    assert_eq!(
        format!(
            "{:?}",
            simulate(&plain, &cfg(&plain, ControllerKind::Gitsmc))
                .unwrap()
                .areas
        ),
        format!("{:?}", paper_run.unwrap().areas)
    );
    // The linearised closed loop is each area's own law: area 2's PI brings the marginal
    // mode every PI grid has (radius 1 to rounding), which the all-GITSMC grid has not.
    let radius = |c: &ControllerConfig| linear_spectral_radius(&s, c).expect("a radius");
    let (mixed, gitsmc) = (
        radius(&s.file.controller),
        radius(&cfg(&s, ControllerKind::Gitsmc)),
    );
    assert!(gitsmc < 1.0 - 1e-4, "{gitsmc}");
    assert!((mixed - 1.0).abs() < 1e-9, "{mixed}");
}
