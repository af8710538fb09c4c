//! In-process speed of the paper scenario: time per 400 s run for GITSMC and PI, as a ratio to
//! a baseline run in the same invocation (the plant alone, controller `none`).
//! Run: `cargo bench -p coordinator --bench inprocess`.

use std::time::Instant;

use controller_node::ControllerKind;
use coordinator::scenario::Scenario;
use coordinator::sim::simulate;

fn time_runs(s: &Scenario, kind: ControllerKind, runs: usize) -> f64 {
    let mut cfg = s.file.controller.clone();
    cfg.kind = kind;
    let mut best = f64::INFINITY;
    for _ in 0..runs {
        let t = Instant::now();
        let trace = simulate(s, &cfg).expect("simulate");
        std::hint::black_box(&trace);
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
    let s = Scenario::load(&path, &[]).expect("paper scenario");
    let runs = 15;
    let none = time_runs(&s, ControllerKind::None, runs);
    let gitsmc = time_runs(&s, ControllerKind::Gitsmc, runs);
    let pi = time_runs(&s, ControllerKind::Pi, runs);
    let json = serde_json::json!({
        "bench": "inprocess-paper-400s",
        "steps": s.steps,
        "best_of": runs,
        "none_s": none,
        "gitsmc_s": gitsmc,
        "pi_s": pi,
        "gitsmc_over_none": gitsmc / none,
        "pi_over_none": pi / none,
    });
    println!("{}", serde_json::to_string_pretty(&json).unwrap());
}
