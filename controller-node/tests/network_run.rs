//! A fake coordinator (a zenoh session in the test) drives the built `plant-node` and
//! `controller-node` binaries for one isolated area and compares the networked trajectory with
//! the in-process loop, bit for bit; then the same in real time; then garbage on the command key.
//! The plant also sends its measurements in recording blocks (`record_blocks`), which must carry
//! every step once, in order, with the states it published.
//!
//! The `plant-node` binary is looked up next to this crate's `controller-node` binary (same
//! target dir and profile) and built with cargo if missing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use controller_node::runtime::ControllerNodeConfig;
use controller_node::{build_law, ControllerConfig};
use plant_node::model::{state_index, AreaModel};
use plant_node::runtime::PlantNodeConfig;
use plant_node::stepper::PlantState;
use plant_node::{AreaStepper, Nonlinearities, Preset, StepInput};
use proto::{
    keys, DisturbanceBlock, DisturbanceSample, GovernorCommand, Header, Measurement,
    MeasurementBlock, MessageKind, NodeState, NodeStatus, Role, RunCommand, RunControl, RunId,
    StopReason,
};
use transport::{RxCounters, TypedPublisher, ZenohArgs};
use zenoh::{Session, Wait};

const STEP_S: f64 = 0.01;
const END_STEP: u64 = 500;
const LOAD_PU: f64 = 0.01;

fn free_port() -> u16 {
    transport::free_loopback_port().expect("a free loopback port")
}

/// Kills the child on drop.
struct ChildGuard(Option<Child>, &'static str);

impl ChildGuard {
    fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        let child = self.0.as_mut()?;
        while Instant::now() < deadline {
            if let Some(status) = child.try_wait().unwrap() {
                self.0 = None;
                return Some(status.code().unwrap_or(-1));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
            eprintln!("killed {}", self.1);
        }
    }
}

fn controller_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_controller-node"))
}

fn plant_bin() -> PathBuf {
    let dir = controller_bin().parent().unwrap().to_path_buf();
    let bin = dir.join(format!("plant-node{}", std::env::consts::EXE_SUFFIX));
    // Cargo builds a test's own crate's binaries only; scripts/test.sh builds every one first.
    assert!(
        bin.exists(),
        "{} is missing: build the workspace's binaries first (scripts/test.sh does)",
        bin.display()
    );
    bin
}

fn isolated_area() -> AreaModel {
    let params = Preset::TwoAreaTextbook.params().unwrap();
    AreaModel::from_params(0, &params[0], &[])
}

/// The in-process reference: the simulator's loop for one area.
fn reference(model: &AreaModel, cc: &ControllerConfig) -> Vec<[f64; 7]> {
    let stepper = AreaStepper::new(model.clone(), STEP_S, Nonlinearities::default()).unwrap();
    let mut law = build_law(cc, model, STEP_S, 0).unwrap();
    let mut x = PlantState::default();
    let mut out = vec![std::array::from_fn(|i| x.x[i])];
    for _ in 0..END_STEP {
        let mu = stepper.applied_command(law.command(&x.x));
        let coupling = stepper.model().neighbour_coupling(|_| unreachable!());
        x = stepper.step(
            &x,
            &StepInput {
                command_pu: mu,
                load_pu: LOAD_PU,
                pv_input_pu: 0.0,
                wind_input_pu: 0.0,
                neighbour_coupling: coupling,
                neighbour_angle_coupling: coupling,
            },
        );
        out.push(std::array::from_fn(|i| x.x[i]));
    }
    out
}

enum Ev {
    Meas(Measurement),
    Block(MeasurementBlock),
    // Boxed: a status is ten times a measurement, and the channel carries mostly measurements.
    Status(Box<NodeStatus>),
}

struct Harness {
    session: Session,
    run: RunId,
    port: u16,
    events: Receiver<Ev>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
    clock: TypedPublisher<RunControl>,
    dist: TypedPublisher<DisturbanceBlock>,
    dir: PathBuf,
    resilience: transport::channel::Resilience,
    /// The recording blocks received so far (the plants here run with `record_blocks`).
    blocks: Vec<MeasurementBlock>,
    /// `lockstep_in_callbacks` of both nodes (the product's default with `record = "blocks"`).
    in_callbacks: bool,
}

impl Harness {
    fn new(run: &str) -> Harness {
        let port = free_port();
        let session = transport::open_session(&ZenohArgs {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        })
        .unwrap();
        let run = RunId::new(run).unwrap();
        let (tx, events) = mpsc::channel();
        let rx = RxCounters::new();
        let subs = vec![
            transport::subscribe::<Measurement, _, _>(
                &session,
                &keys::measurement(&run, 1),
                rx.clone(),
                tx.clone(),
                |m| Some(Ev::Meas(m)),
            )
            .unwrap(),
            transport::subscribe::<MeasurementBlock, _, _>(
                &session,
                &keys::record(&run, 1),
                rx.clone(),
                tx.clone(),
                |b| Some(Ev::Block(b)),
            )
            .unwrap(),
            transport::subscribe::<NodeStatus, _, _>(
                &session,
                &keys::status(&run, Role::Plant, 1),
                rx.clone(),
                tx.clone(),
                |s| Some(Ev::Status(Box::new(s))),
            )
            .unwrap(),
            transport::subscribe::<NodeStatus, _, _>(
                &session,
                &keys::status(&run, Role::Controller, 1),
                rx.clone(),
                tx.clone(),
                |s| Some(Ev::Status(Box::new(s))),
            )
            .unwrap(),
        ];
        let token =
            transport::declare_token(&session, &keys::alive(&run, Role::Coordinator, 0)).unwrap();
        let sent = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let clock = TypedPublisher::declare(&session, &keys::clock(&run), sent.clone()).unwrap();
        let dist =
            TypedPublisher::declare(&session, &keys::disturbance(&run, 1), sent.clone()).unwrap();
        let dir = std::env::temp_dir().join(format!("lfc-test-{}-{}", run, std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Harness {
            session,
            run,
            port,
            events,
            _subs: subs,
            _token: token,
            clock,
            dist,
            dir,
            resilience: Default::default(),
            blocks: Vec::new(),
            in_callbacks: true,
        }
    }

    /// Writes `config` as `name` in the test dir and starts `bin` on it, connected to us.
    fn start_node(&self, bin: PathBuf, name: &str, config: &impl serde::Serialize) -> Child {
        let path = self.dir.join(name);
        std::fs::write(&path, serde_json::to_string_pretty(config).unwrap()).unwrap();
        Command::new(bin)
            .args(["--area", "1", "--config"])
            .arg(&path)
            .args(["--connect", &format!("tcp/127.0.0.1:{}", self.port)])
            .stdin(Stdio::null())
            .spawn()
            .unwrap()
    }

    /// The plant alone (the test may answer its measurements itself, declaring the
    /// controller's liveliness token so that the plant reports Ready).
    fn spawn_plant_alone(&self, model: &AreaModel) -> ChildGuard {
        let plant_cfg = PlantNodeConfig {
            run_id: self.run.to_string(),
            area: 0,
            model: model.clone(),
            step_s: STEP_S,
            nonlinear: Nonlinearities::default(),
            startup_timeout_s: 30.0,
            channels: Default::default(),
            resilience: self.resilience.clone(),
            record_blocks: true,
            lockstep_in_callbacks: self.in_callbacks,
            realtime_in_callbacks: self.in_callbacks,
            recorder_window_steps: 0,
            batched_puts: self.in_callbacks,
            scheduling: Default::default(),
        };
        let child = self.start_node(plant_bin(), "plant-1.json", &plant_cfg);
        ChildGuard(Some(child), "plant-node")
    }

    fn spawn(&self, model: &AreaModel, cc: &ControllerConfig) -> (ChildGuard, ChildGuard) {
        let plant = self.spawn_plant_alone(model);
        let ctl_cfg = ControllerNodeConfig {
            run_id: self.run.to_string(),
            area: 0,
            nominal: model.clone(),
            controller: cc.clone(),
            step_s: STEP_S,
            startup_timeout_s: 30.0,
            channels: Default::default(),
            resilience: self.resilience.clone(),
            lockstep_in_callbacks: self.in_callbacks,
            realtime_in_callbacks: self.in_callbacks,
            batched_puts: self.in_callbacks,
            scheduling: Default::default(),
        };
        let child = self.start_node(controller_bin(), "controller-1.json", &ctl_cfg);
        (plant, ChildGuard(Some(child), "controller-node"))
    }

    fn wait_ready(&self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        let (mut plant, mut ctl) = (false, false);
        while !(plant && ctl) {
            assert!(
                Instant::now() < deadline,
                "nodes not Ready (plant {plant}, controller {ctl})"
            );
            if let Ok(Ev::Status(s)) = self.events.recv_timeout(Duration::from_millis(100)) {
                if s.state == NodeState::Ready {
                    match s.header.role {
                        Role::Plant => plant = true,
                        Role::Controller => ctl = true,
                        _ => {}
                    }
                }
            }
        }
    }

    fn publish_disturbance(&mut self) {
        let block = DisturbanceBlock {
            header: Header::new(
                MessageKind::DisturbanceBlock,
                Role::Coordinator,
                1,
                self.dist.next_seq(),
                0,
                0.0,
            ),
            first_step: 0,
            samples: vec![
                DisturbanceSample {
                    load_pu: LOAD_PU,
                    pv_input_pu: 0.0,
                    wind_input_pu: 0.0,
                };
                END_STEP as usize + 1
            ],
        };
        self.dist.put(&block).unwrap();
    }

    fn publish_clock(&mut self, command: RunCommand) {
        let rc = RunControl {
            header: Header::new(
                MessageKind::RunControl,
                Role::Coordinator,
                0,
                self.clock.next_seq(),
                0,
                0.0,
            ),
            command,
        };
        self.clock.put(&rc).unwrap();
    }

    /// Collects measurements 0..=END_STEP, both Finished statuses and the recording block with
    /// the last step.
    fn collect(&mut self, timeout: Duration) -> (Vec<Option<Measurement>>, NodeStatus, NodeStatus) {
        let deadline = Instant::now() + timeout;
        let mut meas = vec![None; END_STEP as usize + 1];
        let (mut plant, mut ctl) = (None, None);
        let last_recorded = |blocks: &[MeasurementBlock]| {
            blocks
                .last()
                .and_then(|b| b.measurements.last())
                .map(|m| m.header.step)
        };
        while plant.is_none() || ctl.is_none() || last_recorded(&self.blocks) != Some(END_STEP) {
            assert!(
                Instant::now() < deadline,
                "run did not finish: {} measurements, plant finished {}, controller finished {}, \
                 last recorded step {:?}",
                meas.iter().filter(|m| m.is_some()).count(),
                plant.is_some(),
                ctl.is_some(),
                last_recorded(&self.blocks)
            );
            match self.events.recv_timeout(Duration::from_millis(100)) {
                Ok(Ev::Meas(m)) => {
                    if let Some(slot) = meas.get_mut(m.header.step as usize) {
                        *slot = Some(m);
                    }
                }
                Ok(Ev::Block(b)) => self.blocks.push(b),
                Ok(Ev::Status(s)) => {
                    assert_ne!(s.state, NodeState::Failed, "a node failed: {s:?}");
                    if s.state == NodeState::Finished {
                        match s.header.role {
                            Role::Plant => plant = Some(s),
                            Role::Controller => ctl = Some(s),
                            _ => {}
                        }
                    }
                }
                Err(_) => {}
            }
        }
        (meas, *plant.unwrap(), *ctl.unwrap())
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn controller_config() -> ControllerConfig {
    ControllerConfig::default()
}

fn finish(h: &mut Harness, plant: &mut ChildGuard, ctl: &mut ChildGuard) {
    h.publish_clock(RunCommand::Stop {
        reason: StopReason::Completed,
    });
    assert_eq!(
        plant.wait_exit(Duration::from_secs(10)),
        Some(0),
        "plant exit code"
    );
    assert_eq!(
        ctl.wait_exit(Duration::from_secs(10)),
        Some(0),
        "controller exit code"
    );
}

fn assert_bit_identical(meas: &[Option<Measurement>], reference: &[[f64; 7]]) {
    for (k, (m, r)) in meas.iter().zip(reference).enumerate() {
        let m = m
            .as_ref()
            .unwrap_or_else(|| panic!("measurement {k} missing"));
        for (i, r_i) in r.iter().enumerate() {
            assert_eq!(
                m.state[i].to_bits(),
                r_i.to_bits(),
                "step {k} state {i}: network {} vs in-process {}",
                m.state[i],
                r_i
            );
        }
    }
}

/// The blocks' measurements, after checking that they are steps 0..=END_STEP once each, in
/// order, in blocks of at most `RECORD_BLOCK_MEASUREMENTS` whose header names the first step.
fn assert_blocks_cover_every_step(blocks: &[MeasurementBlock]) -> Vec<Measurement> {
    for b in blocks {
        assert!(
            !b.measurements.is_empty()
                && b.measurements.len() <= plant_node::runtime::RECORD_BLOCK_MEASUREMENTS,
            "block of {} measurements",
            b.measurements.len()
        );
        assert_eq!(b.header.step, b.measurements[0].header.step);
    }
    let recorded: Vec<Measurement> = blocks
        .iter()
        .flat_map(|b| b.measurements.iter().copied())
        .collect();
    let steps: Vec<u64> = recorded.iter().map(|m| m.header.step).collect();
    assert_eq!(
        steps,
        (0..=END_STEP).collect::<Vec<u64>>(),
        "recorded steps"
    );
    recorded
}

#[test]
fn lockstep_is_bit_identical_then_realtime_completes() {
    let model = isolated_area();
    let cc = controller_config();
    let reference = reference(&model, &cc);
    assert!(reference[END_STEP as usize][state_index::FREQUENCY] != 0.0);

    // Lockstep, stepped inside the callbacks (the default with record blocks), then on the
    // node threads: the same bits either way.
    for in_callbacks in [true, false] {
        let mut h = Harness::new(&format!("nettest-lockstep-{in_callbacks}"));
        h.in_callbacks = in_callbacks;
        let (mut plant, mut ctl) = h.spawn(&model, &cc);
        h.wait_ready(Duration::from_secs(20));
        h.publish_disturbance();
        let t = Instant::now();
        h.publish_clock(RunCommand::Start {
            end_step: END_STEP,
            step_s: STEP_S,
            speed_factor: 0.0,
        });
        let (meas, ps, cs) = h.collect(Duration::from_secs(60));
        let wall = t.elapsed().as_secs_f64();
        eprintln!(
            "lockstep (in callbacks: {in_callbacks}): {END_STEP} steps in {wall:.3} s = {:.0} steps/s; plant {:?}; controller {:?}",
            END_STEP as f64 / wall,
            ps.counters,
            cs.counters
        );
        assert_bit_identical(&meas, &reference);
        assert_eq!(ps.counters.last_step, END_STEP);
        assert_eq!(ps.counters.decode_errors + ps.counters.rejected, 0);
        assert_eq!(cs.counters.decode_errors + cs.counters.rejected, 0);
        // Every measurement answered once, every command taken once.
        assert_eq!(cs.counters.stale + ps.counters.stale, 0);
        let recorded = assert_blocks_cover_every_step(&h.blocks);
        let recorded: Vec<Option<Measurement>> = recorded.into_iter().map(Some).collect();
        assert_bit_identical(&recorded, &reference);
        finish(&mut h, &mut plant, &mut ctl);
    }

    // Real time at 10x (1 ms period): inputs taken in the callbacks (the default), then on
    // the node threads.
    for in_callbacks in [true, false] {
        let mut h = Harness::new(&format!("nettest-realtime-{in_callbacks}"));
        h.in_callbacks = in_callbacks;
        let (mut plant, mut ctl) = h.spawn(&model, &cc);
        h.wait_ready(Duration::from_secs(20));
        h.publish_disturbance();
        h.publish_clock(RunCommand::Start {
            end_step: END_STEP,
            step_s: STEP_S,
            speed_factor: 10.0,
        });
        let (meas, ps, cs) = h.collect(Duration::from_secs(60));
        eprintln!(
            "realtime x10 (in callbacks: {in_callbacks}): plant {:?}; controller {:?}",
            ps.counters, cs.counters
        );
        assert!(meas.iter().filter(|m| m.is_some()).count() as u64 > END_STEP / 2);
        let c = ps.counters;
        assert_eq!(c.last_step, END_STEP);
        assert!(c.latency_p50_s > 0.0 && c.latency_p50_s <= c.latency_p99_s);
        assert!(c.latency_p99_s <= c.latency_p999_s);
        assert!(c.jitter_p99_s > 0.0);
        // Every tick's measurement reached the recorder, whether or not the meas subscriber
        // above saw it, each block within its size (the 50 ms age bound makes them smaller).
        let recorded = assert_blocks_cover_every_step(&h.blocks);
        for (m, r) in meas.iter().zip(&recorded) {
            if let Some(m) = m {
                assert_eq!(m.state, r.state, "step {}", m.header.step);
            }
        }
        // The trajectory stays close to the lockstep one: a step or two of command delay
        // against time constants of 80 ms and more moves the frequency's peak by a few per cent.
        let frequency = state_index::FREQUENCY;
        let peak = |xs: &mut dyn Iterator<Item = f64>| xs.fold(0.0_f64, |m, x| m.max(x.abs()));
        let reference_peak = peak(&mut reference.iter().map(|x| x[frequency]));
        let realtime_peak = peak(&mut recorded.iter().map(|m| m.state[frequency]));
        eprintln!("peak |df|: real time {realtime_peak:e}, lockstep {reference_peak:e}");
        assert!(
            reference_peak > 0.0 && (realtime_peak / reference_peak - 1.0).abs() < 0.25,
            "peak frequency deviation {realtime_peak:e} in real time against {reference_peak:e} \
             in lockstep"
        );
        let end_gap = (recorded[END_STEP as usize].state[frequency]
            - reference[END_STEP as usize][frequency])
            .abs();
        assert!(
            end_gap < 0.2 * reference_peak,
            "the frequency at the end is {end_gap:e} from lockstep's (peak {reference_peak:e})"
        );
        finish(&mut h, &mut plant, &mut ctl);
    }
}

#[test]
fn garbage_and_nan_commands_are_counted_not_applied() {
    let model = isolated_area();
    let cc = controller_config();
    let reference = reference(&model, &cc);

    let mut h = Harness::new("nettest-garbage");
    let (mut plant, mut ctl) = h.spawn(&model, &cc);
    h.wait_ready(Duration::from_secs(20));
    let cmd_key = keys::command(&h.run, 1);
    let injector = h
        .session
        .declare_publisher(cmd_key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    // A put before the route to the plant exists is dropped: wait (bounded) until it matches.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !injector.matching_status().wait().unwrap().matching() {
        assert!(
            Instant::now() < deadline,
            "the plant never matched the injector"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let meas0 = Measurement {
        header: Header::new(MessageKind::Measurement, Role::Plant, 1, 0, 0, 0.0),
        state: [0.0; 7],
        sent_wall_ns: 1,
        applied_command_pu: 0.0,
        command_status: Default::default(),
    };
    let inject = || {
        let mut n_decode = 0;
        let mut n_rejected = 0;
        // Undecodable: garbage, truncated, NaN command.
        for bytes in [
            vec![0xffu8; 13],
            vec![proto::FORMAT_VERSION as u8, 3, 1],
            proto::encode(&GovernorCommand::reply_to(
                &meas0,
                Role::Controller,
                1_000_000,
                f64::NAN,
            )),
        ] {
            injector.put(bytes).wait().unwrap();
            n_decode += 1;
        }
        // Well-formed but refused: other version, wrong area, absurd command.
        let mut v1 = proto::encode(&GovernorCommand::reply_to(
            &meas0,
            Role::Controller,
            1_000_001,
            0.5,
        ));
        v1[0] = 1; // the previous wire version
        let mut wrong_area = GovernorCommand::reply_to(&meas0, Role::Controller, 1_000_002, 0.5);
        wrong_area.header.area = 2;
        for bytes in [
            v1,
            // 'h' = 104 reads as wire version 104: a version mismatch, counted as rejected.
            b"hello world".to_vec(),
            proto::encode(&wrong_area),
            proto::encode(&GovernorCommand::reply_to(
                &meas0,
                Role::Controller,
                1_000_003,
                1e6,
            )),
        ] {
            injector.put(bytes).wait().unwrap();
            n_rejected += 1;
        }
        (n_decode, n_rejected)
    };
    let (d1, r1) = inject();
    h.publish_disturbance();
    h.publish_clock(RunCommand::Start {
        end_step: END_STEP,
        step_s: STEP_S,
        speed_factor: 0.0,
    });
    let (d2, r2) = inject();
    let (meas, ps, _cs) = h.collect(Duration::from_secs(60));
    eprintln!("garbage: plant {:?}", ps.counters);
    assert_bit_identical(&meas, &reference);
    assert_eq!(ps.counters.decode_errors, d1 + d2);
    assert_eq!(ps.counters.rejected, r1 + r2);
    finish(&mut h, &mut plant, &mut ctl);
}

#[test]
fn exit_paths_area_mismatch_startup_timeout_and_sigterm() {
    let model = isolated_area();
    let cc = controller_config();
    let h = Harness::new("nettest-exits");
    let mut plant_cfg = PlantNodeConfig {
        run_id: h.run.to_string(),
        area: 0,
        model: model.clone(),
        step_s: STEP_S,
        nonlinear: Nonlinearities::default(),
        startup_timeout_s: 1.0,
        channels: Default::default(),
        resilience: Default::default(),
        record_blocks: false,
        lockstep_in_callbacks: false,
        realtime_in_callbacks: false,
        recorder_window_steps: 0,
        batched_puts: false,
        scheduling: Default::default(),
    };
    let pf = h.dir.join("plant.json");
    std::fs::write(&pf, serde_json::to_string(&plant_cfg).unwrap()).unwrap();
    let connect = format!("tcp/127.0.0.1:{}", h.port);
    let run = |bin: PathBuf, area: &str, cfg: &Path| {
        ChildGuard(
            Some(
                Command::new(bin)
                    .args(["--area", area, "--config"])
                    .arg(cfg)
                    .args(["--connect", &connect])
                    .stdin(Stdio::null())
                    .spawn()
                    .unwrap(),
            ),
            "node",
        )
    };
    // --area must match the file.
    let mut c = run(plant_bin(), "2", &pf);
    assert_eq!(c.wait_exit(Duration::from_secs(10)), Some(1));
    // A config out of range or with a field the node does not know: exit 1 before anything.
    let mut wrong = serde_json::to_value(&plant_cfg).unwrap();
    wrong["startup_timeout_s"] = serde_json::json!(1e300);
    let wrong_timeout = h.dir.join("plant-wrong-timeout.json");
    std::fs::write(&wrong_timeout, wrong.to_string()).unwrap();
    let mut wrong = serde_json::to_value(&plant_cfg).unwrap();
    wrong["step_seconds"] = serde_json::json!(0.01);
    let misspelt = h.dir.join("plant-misspelt.json");
    std::fs::write(&misspelt, wrong.to_string()).unwrap();
    for cfg in [&wrong_timeout, &misspelt] {
        let mut c = run(plant_bin(), "1", cfg);
        assert_eq!(
            c.wait_exit(Duration::from_secs(10)),
            Some(1),
            "{}",
            cfg.display()
        );
    }
    // No Start within startup_timeout_s: exit 2.
    let mut c = run(plant_bin(), "1", &pf);
    assert_eq!(c.wait_exit(Duration::from_secs(15)), Some(2));
    // SIGTERM to a controller waiting for Start: exit 130, with a last (Failed) status.
    plant_cfg.startup_timeout_s = 30.0;
    let ctl_cfg = ControllerNodeConfig {
        run_id: h.run.to_string(),
        area: 0,
        nominal: model,
        controller: cc,
        step_s: STEP_S,
        startup_timeout_s: 30.0,
        channels: Default::default(),
        resilience: Default::default(),
        lockstep_in_callbacks: false,
        realtime_in_callbacks: false,
        batched_puts: false,
        scheduling: Default::default(),
    };
    let cf = h.dir.join("ctl.json");
    std::fs::write(&cf, serde_json::to_string(&ctl_cfg).unwrap()).unwrap();
    let mut c = run(controller_bin(), "1", &cf);
    // Its first status comes from its waiting loop, after its signal handlers are installed.
    let controller_status = |state: NodeState| {
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Ev::Status(s)) = h.events.recv_timeout(Duration::from_millis(100)) {
                if s.header.role == Role::Controller && s.state == state {
                    return true;
                }
            }
        }
        false
    };
    assert!(
        controller_status(NodeState::Starting),
        "no Starting status from the controller in 20 s"
    );
    let pid = c.0.as_ref().unwrap().id() as i32;
    // SAFETY: signalling a child this test started.
    unsafe {
        libc::kill(pid, libc::SIGTERM);
    }
    assert_eq!(c.wait_exit(Duration::from_secs(10)), Some(130));
    assert!(
        controller_status(NodeState::Failed),
        "no last Failed status from the controller"
    );
}

#[test]
fn nodes_exit_when_the_coordinator_goes_away() {
    let model = isolated_area();
    let cc = controller_config();
    let mut h = Harness::new("nettest-orphan");
    let (mut plant, mut ctl) = h.spawn(&model, &cc);
    h.wait_ready(Duration::from_secs(20));
    h.publish_disturbance();
    // Real time at 1x: 5 s of run, cut short by the coordinator leaving.
    h.publish_clock(RunCommand::Start {
        end_step: END_STEP,
        step_s: STEP_S,
        speed_factor: 1.0,
    });
    // The coordinator leaves in the middle of the run: once the plant has stepped.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < deadline, "the plant did not step in 20 s");
        if let Ok(Ev::Meas(m)) = h.events.recv_timeout(Duration::from_millis(100)) {
            if m.header.step > 0 {
                break;
            }
        }
    }
    h.session.close().wait().unwrap();
    assert_eq!(
        plant.wait_exit(Duration::from_secs(10)),
        Some(3),
        "plant exit code"
    );
    assert_eq!(
        ctl.wait_exit(Duration::from_secs(10)),
        Some(3),
        "controller exit code"
    );
}

#[test]
fn plant_refuses_wrong_sender_replays_out_of_bound_and_floods() {
    let model = isolated_area();
    let mut h = Harness::new("nettest-guard");
    h.resilience.command_bound_pu = 0.5;
    let mut plant = h.spawn_plant_alone(&model);
    let _controller_token =
        transport::declare_token(&h.session, &keys::alive(&h.run, Role::Controller, 1)).unwrap();
    let cmd = h
        .session
        .declare_publisher(keys::command(&h.run, 1))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    // Wait for the plant's Ready (its status subscriber is the harness's).
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < deadline, "plant not Ready");
        if let Ok(Ev::Status(s)) = h.events.recv_timeout(Duration::from_millis(100)) {
            if s.header.role == Role::Plant && s.state == NodeState::Ready {
                break;
            }
        }
    }
    h.publish_disturbance();
    h.publish_clock(RunCommand::Start {
        end_step: END_STEP,
        step_s: STEP_S,
        speed_factor: 0.0,
    });
    const LEGIT_PU: f64 = 0.1;
    let mut seq = 1_000u64;
    let mut next_seq = || {
        seq += 1;
        seq
    };
    let (mut wrong_sender, mut replays, mut out_of_bound, mut floods) = (0u64, 0u64, 0u64, 0u64);
    let mut meas: Vec<Option<Measurement>> = vec![None; END_STEP as usize + 1];
    let mut finished = None;
    let deadline = Instant::now() + Duration::from_secs(60);
    while finished.is_none() {
        assert!(Instant::now() < deadline, "run did not finish");
        let Ok(ev) = h.events.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let m = match ev {
            Ev::Status(s) if s.header.role == Role::Plant && s.state == NodeState::Finished => {
                finished = Some(s);
                continue;
            }
            Ev::Status(_) | Ev::Block(_) => continue,
            Ev::Meas(m) => m,
        };
        let k = m.header.step;
        if meas[k as usize].is_some() {
            continue; // a re-publish after a stall: already answered
        }
        meas[k as usize] = Some(m);
        if k >= END_STEP {
            continue;
        }
        let legit = |seq: u64| GovernorCommand::reply_to(&m, Role::Controller, seq, LEGIT_PU);
        // The plant reports its counters as soon as it has stepped the last step: no tricks on
        // the last one, whose extra messages could arrive after the report.
        let case = if k + 1 < END_STEP { k % 5 } else { 0 };
        match case {
            // A plant (not a controller) commanding the area: refused before anything else.
            1 => {
                let mut forged = GovernorCommand::reply_to(&m, Role::Plant, next_seq(), 0.3);
                forged.header.role = Role::Plant;
                cmd.put(proto::encode(&forged)).wait().unwrap();
                wrong_sender += 1;
                cmd.put(proto::encode(&legit(next_seq()))).wait().unwrap();
            }
            // The legitimate command, then the same bytes again (a replay: seq not increasing).
            2 => {
                let bytes = proto::encode(&legit(next_seq()));
                cmd.put(bytes.clone()).wait().unwrap();
                cmd.put(bytes).wait().unwrap();
                replays += 1;
            }
            // Only an out-of-bound answer: refused, the plant holds the last valid command.
            3 => {
                let big = GovernorCommand::reply_to(&m, Role::Controller, next_seq(), 0.9);
                cmd.put(proto::encode(&big)).wait().unwrap();
                out_of_bound += 1;
            }
            // A flood of six answers to one step: the first applies, three more are
            // duplicates (stale), the last two exceed max_commands_per_step (4).
            4 => {
                for i in 0..6 {
                    let mut c = legit(next_seq());
                    c.mu_pu = if i == 0 { LEGIT_PU } else { 0.2 };
                    cmd.put(proto::encode(&c)).wait().unwrap();
                }
                floods += 1;
            }
            _ => {
                cmd.put(proto::encode(&legit(next_seq()))).wait().unwrap();
            }
        }
    }
    let counters = finished.unwrap().counters;
    eprintln!("guard: plant {counters:?}");
    // Nothing but the legitimate value was ever applied.
    for (k, m) in meas.iter().enumerate().skip(1) {
        let m = m
            .as_ref()
            .unwrap_or_else(|| panic!("measurement {k} missing"));
        assert_eq!(m.applied_command_pu, LEGIT_PU, "step {} applied", k - 1);
        let expected = if (k - 1) % 5 == 3 && k < END_STEP as usize {
            proto::CommandStatus::Held
        } else {
            proto::CommandStatus::Fresh
        };
        assert_eq!(m.command_status, expected, "step {}", k - 1);
    }
    assert_eq!(counters.rejected, wrong_sender + out_of_bound + 2 * floods);
    assert_eq!(counters.stale, replays + 3 * floods);
    assert_eq!(counters.decode_errors, 0);
    assert_eq!(counters.fallbacks, 0);
    h.publish_clock(RunCommand::Stop {
        reason: StopReason::Completed,
    });
    assert_eq!(plant.wait_exit(Duration::from_secs(10)), Some(0));
}

/// A Start that decodes but cannot start a run (a negative speed factor, an end before the
/// first step) is counted as rejected and dropped by both nodes, which then run the next,
/// valid Start exactly as if the bad ones had never come.
#[test]
fn an_unusable_start_is_counted_and_dropped_and_the_next_one_runs() {
    let model = isolated_area();
    let cc = controller_config();
    let reference = reference(&model, &cc);
    let mut h = Harness::new("nettest-bad-start");
    let (mut plant, mut ctl) = h.spawn(&model, &cc);
    h.wait_ready(Duration::from_secs(20));
    h.publish_disturbance();
    for speed_factor in [-1.0, 1e-300] {
        h.publish_clock(RunCommand::Start {
            end_step: END_STEP,
            step_s: STEP_S,
            speed_factor,
        });
    }
    // An end before the first step: this Start's first step is 1, its end 0.
    let rc = RunControl {
        header: Header::new(
            MessageKind::RunControl,
            Role::Coordinator,
            0,
            h.clock.next_seq(),
            1,
            0.0,
        ),
        command: RunCommand::Start {
            end_step: 0,
            step_s: STEP_S,
            speed_factor: 0.0,
        },
    };
    h.clock.put(&rc).unwrap();
    h.publish_clock(RunCommand::Start {
        end_step: END_STEP,
        step_s: STEP_S,
        speed_factor: 0.0,
    });
    let (meas, ps, cs) = h.collect(Duration::from_secs(60));
    assert_bit_identical(&meas, &reference);
    assert_eq!(ps.counters.rejected, 3, "plant: {:?}", ps.counters);
    assert_eq!(cs.counters.rejected, 3, "controller: {:?}", cs.counters);
    finish(&mut h, &mut plant, &mut ctl);
}
