//! Bare Zenoh ping-pong: the transport's own round-trip time on this machine, with the project's
//! configuration, message types and code path, and nothing of the LFC runtime.
//!
//! `lfc-pingpong [--count N] [--json]` listens on a free loopback port, spawns itself as the
//! ponger (`--pong --connect ...`, with the same `ZENOH_RUNTIME` handover layout the coordinator
//! gives every node), then publishes `Measurement`s on `lfc/pingpong/area/1/meas` with a
//! [`transport::TypedPublisher`] and waits for each `GovernorCommand` answer on `.../cmd`
//! received through [`transport::subscribe`] (callback -> mpsc channel), exactly the
//! plant -> controller -> plant path of one lockstep step. Reports RTT p50/p99/p99.9 and 1/RTT.
//! `--period-us P` paces the pings like a realtime plant (idle between round trips, so every
//! message has to wake its receiver): the like-for-like baseline of a realtime run.
//! The pinger listens and the ponger connects on a Unix socket in a fresh directory under the
//! system's temporary directory, the link the coordinator gives the nodes it starts
//! (`runtime.link = "auto"`); `--link tcp` makes it a free TCP loopback port instead, and
//! `--listen ENDPOINT` (with a concrete port, e.g. `udp/127.0.0.1:7447`) any other endpoint.
//! `--in-callbacks` answers (ponger) and sends the next ping (pinger) inside the subscriber
//! callbacks, as lockstep nodes do with `runtime.dispatch = "auto"`: the transport with no
//! thread hand-off at all, the leanest baseline.
//! `--raw-tcp` makes the same round trip (same codec, same 2-byte length framing as Zenoh's
//! stream links) over a plain blocking TCP loopback socket with no Zenoh at all: the operating
//! system's own floor, which tells how much of a delivery is Zenoh and how much the kernel and
//! the VM. `--raw-unix` does the same over a Unix stream socket.
//!
//! Besides the latencies, every mode reports the CPU both processes spent in the timed round
//! trips alone (`cpu_us_per_round_trip_timed`, from the kernel's per-thread nanosecond
//! accounting), so start-up does not blur the comparison between modes.

use std::process::{Command, Stdio};
use std::sync::atomic::AtomicU64;
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use proto::{GovernorCommand, Header, Measurement, MessageKind, Role, RunId};
use transport::{
    open_session, subscribe, subscribe_routed, Delivery, RxCounters, Samples, SocketDir,
    TypedPublisher, ZenohArgs,
};

/// Same layout as `coordinator::launch::ZENOH_RUNTIME_HANDOVER` (kept in sync by hand: the
/// transport crate cannot depend on the coordinator).
const ZENOH_RUNTIME_HANDOVER: &str =
    "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))";

#[derive(Parser)]
#[command(
    name = "lfc-pingpong",
    about = "Bare Zenoh ping-pong with the project's configuration"
)]
struct Args {
    /// Measured round trips (after 1,000 warm-up round trips).
    #[arg(long, default_value_t = 20_000)]
    count: usize,
    /// Pace the pings: one every PERIOD microseconds (sleep to an absolute deadline, as a
    /// realtime plant does) instead of back to back. 0 = back to back.
    #[arg(long, default_value_t = 0)]
    period_us: u64,
    /// Print one JSON object instead of a line of text.
    #[arg(long)]
    json: bool,
    /// Answer and ping inside the subscriber callbacks (no hand-off to a thread); back to back
    /// only.
    #[arg(long)]
    in_callbacks: bool,
    /// No Zenoh: the same messages over a plain TCP loopback socket (the OS's floor).
    #[arg(long, conflicts_with_all = ["in_callbacks", "zenoh_config", "connect", "listen", "raw_unix"])]
    raw_tcp: bool,
    /// No Zenoh: the same messages over a plain Unix stream socket (the OS's floor for the
    /// link the nodes use by default).
    #[arg(long, conflicts_with_all = ["in_callbacks", "zenoh_config", "connect", "listen"])]
    raw_unix: bool,
    /// The Zenoh link between the two processes when neither --listen nor --zenoh-config
    /// says: `unix` (as between the nodes a run starts) or `tcp` (127.0.0.1).
    #[arg(long, value_parser = ["unix", "tcp"], default_value = "unix")]
    link: String,
    /// Run as the ponger (spawned by the pinger).
    #[arg(long, hide = true)]
    pong: bool,
    /// The raw ponger's peer address (spawned by the pinger).
    #[arg(long, hide = true)]
    raw_peer: Option<String>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_HANDOVER);
    }
    let args = Args::parse();
    let result = match (args.raw_tcp || args.raw_unix, args.pong) {
        (true, true) => raw_pong(&args),
        (true, false) => raw_ping(&args),
        (false, true) => pong(&args),
        (false, false) => ping(&args),
    };
    if let Err(e) = result {
        eprintln!("lfc-pingpong: error: {e:#}");
        std::process::exit(1);
    }
}

fn run_id() -> RunId {
    RunId::new("pingpong").expect("valid run id")
}

fn measurement(seq: u64, step: u64) -> Measurement {
    Measurement {
        header: Header::new(
            MessageKind::Measurement,
            Role::Plant,
            1,
            seq,
            step,
            step as f64 * 0.01,
        ),
        // Typical magnitudes, so the varints and floats have the sizes of a real run.
        state: [1.2e-3, -3.4e-4, 0.25, -1.1e-2, 0.31, 0.2, 0.7],
        sent_wall_ns: transport::wall_ns(),
        applied_command_pu: 0.123,
        command_status: Default::default(),
    }
}

fn pong(args: &Args) -> Result<()> {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let session = open_session(&args.zenoh)?;
    let run = run_id();
    if args.in_callbacks {
        let publisher = std::sync::Mutex::new(TypedPublisher::<GovernorCommand>::declare(
            &session,
            &proto::keys::command(&run, 1),
            Arc::new(AtomicU64::new(0)),
        )?);
        let (tx, rx) = channel::<()>();
        let _sub = subscribe_routed::<Measurement, (), _>(
            &session,
            &proto::keys::measurement(&run, 1),
            RxCounters::new(),
            tx,
            move |m| {
                let mut publisher = publisher.lock().unwrap_or_else(|p| p.into_inner());
                let reply =
                    GovernorCommand::reply_to(&m, Role::Controller, publisher.next_seq(), 0.0);
                match publisher.put(&reply) {
                    Ok(()) => Delivery::Handled,
                    Err(_) => Delivery::Queue(()),
                }
            },
        )?;
        // Until the pinger goes away (it kills us) or a put fails.
        return match rx.recv() {
            Ok(()) => bail!("put failed"),
            Err(_) => Ok(()),
        };
    }
    let (tx, rx) = channel::<Measurement>();
    let _sub = subscribe::<Measurement, _, _>(
        &session,
        &proto::keys::measurement(&run, 1),
        RxCounters::new(),
        tx,
        Some,
    )?;
    let mut publisher = TypedPublisher::<GovernorCommand>::declare(
        &session,
        &proto::keys::command(&run, 1),
        Arc::new(AtomicU64::new(0)),
    )?;
    loop {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(m) => {
                let reply =
                    GovernorCommand::reply_to(&m, Role::Controller, publisher.next_seq(), 0.0);
                publisher.put(&reply)?;
            }
            Err(RecvTimeoutError::Timeout) => return Ok(()),
            Err(RecvTimeoutError::Disconnected) => bail!("subscriber channel closed"),
        }
    }
}

fn ping(args: &Args) -> Result<()> {
    if args.in_callbacks && args.period_us > 0 {
        bail!("--in-callbacks pings back to back: it cannot be combined with --period-us");
    }
    let mut zargs = args.zenoh.clone();
    // The ponger connects to the first --listen endpoint (e.g. udp/127.0.0.1:7447), or to a
    // Unix socket of our own directory (removed when this returns), or to a free TCP loopback
    // port.
    let socket_dir = (zargs.listen.is_empty() && args.link == "unix")
        .then(socket_dir)
        .transpose()?;
    let endpoint = match (zargs.listen.first(), &socket_dir) {
        (Some(listen), _) => listen.clone(),
        (None, Some(dir)) => dir.endpoint("pinger"),
        (None, None) => format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?),
    };
    if zargs.listen.is_empty() && zargs.zenoh_config.is_none() {
        zargs.listen = vec![endpoint.clone()];
    }
    let session = open_session(&zargs)?;
    let run = run_id();
    let publisher = TypedPublisher::<Measurement>::declare(
        &session,
        &proto::keys::measurement(&run, 1),
        Arc::new(AtomicU64::new(0)),
    )?;
    let (tx, rx) = channel::<GovernorCommand>();
    // With --in-callbacks the timed round trips run inside the reply callback: each reply is
    // timed and answered with the next ping right there.
    let inline: Arc<std::sync::Mutex<Option<InlinePings>>> = Arc::new(std::sync::Mutex::new(None));
    let _sub = {
        let inline = inline.clone();
        subscribe_routed::<GovernorCommand, _, _>(
            &session,
            &proto::keys::command(&run, 1),
            RxCounters::new(),
            tx,
            move |c| {
                let mut guard = inline.lock().unwrap_or_else(|p| p.into_inner());
                match guard.as_mut() {
                    Some(pings) if c.measurement_step == pings.step => {
                        if pings.on_reply() {
                            Delivery::Handled
                        } else {
                            Delivery::Queue(c)
                        }
                    }
                    Some(_) => Delivery::Handled,
                    None => Delivery::Queue(c),
                }
            },
        )?
    };
    let mut pong_args: Vec<String> = vec!["--pong".into(), "--connect".into(), endpoint.clone()];
    // Both ends run with the configuration asked for, so that it is what is measured.
    if let Some(file) = &args.zenoh.zenoh_config {
        pong_args.push("--zenoh-config".into());
        pong_args.push(file.display().to_string());
    }
    if args.in_callbacks {
        pong_args.push("--in-callbacks".into());
    }
    let link = endpoint.split('/').next().unwrap_or("?").to_string();
    with_ponger(
        args,
        &pong_args,
        |ponger| measure(args, publisher, &rx, &inline, ponger.id()),
        &format!("transport::open_session defaults (peer, scouting off) over {link}, ZENOH_RUNTIME handover, TypedPublisher (reliable, Block, express) and transport::subscribe, two processes"),
    )
}

/// A socket directory of this pinger's own under the temporary directory.
fn socket_dir() -> Result<SocketDir> {
    let dir = std::env::temp_dir().join(format!("lfc-pingpong-{}", std::process::id()));
    // A directory of a dead pinger of the same pid would stop us: it is ours to replace. Those
    // of other pingers killed by SIGKILL go too.
    let _ = std::fs::remove_dir_all(&dir);
    SocketDir::remove_stale(&std::env::temp_dir(), "lfc-pingpong-");
    SocketDir::create(&dir).with_context(|| format!("creating {}", dir.display()))
}

/// The timed round trips, the connect-and-warm-up time, and both processes' CPU while timed.
type Measured = (Samples, f64, Option<f64>);

/// Spawns this binary as the ponger with `pong_args`, runs `measure` against it, kills and
/// reaps the ponger whatever `measure` returned, then reports.
fn with_ponger(
    args: &Args,
    pong_args: &[String],
    measure: impl FnOnce(&mut std::process::Child) -> Result<Measured>,
    transport_used: &str,
) -> Result<()> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(pong_args)
        .env("ZENOH_RUNTIME", ZENOH_RUNTIME_HANDOVER)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .context("spawning the ponger")?;
    let result = measure(&mut child);
    let _ = child.kill();
    let _ = child.wait();
    let (samples, warmup_s, timed_cpu_s) = result?;
    report(args, &samples, warmup_s, timed_cpu_s, transport_used)
}

/// Prints the figures of one ping-pong (JSON with `--json`).
fn report(
    args: &Args,
    samples: &Samples,
    warmup_s: f64,
    timed_cpu_s: Option<f64>,
    transport_used: &str,
) -> Result<()> {
    let (p50, p99, p999) = samples.percentiles();
    let payload = proto::encode(&measurement(0, 0)).len();
    let reply = proto::encode(&GovernorCommand::reply_to(
        &measurement(0, 0),
        Role::Controller,
        0,
        0.0,
    ))
    .len();
    let out = serde_json::json!({
        "schema": "lfc-pingpong/1",
        "round_trips": samples.len(),
        "payload_bytes": payload,
        "reply_bytes": reply,
        "rtt_p50_s": p50,
        "rtt_p99_s": p99,
        "rtt_p999_s": p999,
        "rtt_max_s": samples.max(),
        "inv_rtt_p50_per_s": 1.0 / p50,
        "period_us": args.period_us,
        "connect_and_warmup_s": warmup_s,
        "cpu_s_timed_both_processes": timed_cpu_s,
        "cpu_us_per_round_trip_timed": timed_cpu_s.map(|c| c / samples.len().max(1) as f64 * 1e6),
        "raw_tcp": args.raw_tcp,
        "raw_unix": args.raw_unix,
        // The kind of link measured: the raw socket's, or the Zenoh endpoint's.
        "link": if args.raw_tcp {
            "tcp".to_string()
        } else if args.raw_unix {
            "unix".to_string()
        } else if let Some(listen) = args.zenoh.listen.first() {
            listen.split('/').next().unwrap_or("?").to_string()
        } else if args.zenoh.zenoh_config.is_some() {
            "configured".to_string()
        } else if args.link == "unix" {
            "unixsock-stream".to_string()
        } else {
            "tcp".to_string()
        },
        "transport": transport_used,
    });
    if args.json {
        println!("{out}");
    } else {
        println!(
            "{} round trips{}, {payload} B measurement / {reply} B command: RTT p50 {:.1} us p99 {:.1} us p99.9 {:.1} us max {:.1} us; 1/RTT(p50) = {:.0} /s; CPU {} per round trip (both processes)",
            samples.len(),
            if args.raw_tcp {
                " over a raw TCP socket"
            } else if args.raw_unix {
                " over a raw Unix socket"
            } else {
                ""
            },
            p50 * 1e6,
            p99 * 1e6,
            p999 * 1e6,
            samples.max() * 1e6,
            1.0 / p50,
            timed_cpu_s.map_or("unknown".to_string(), |c| format!(
                "{:.1} us",
                c / samples.len().max(1) as f64 * 1e6
            ))
        );
    }
    Ok(())
}

/// One round trip: publish measurement `step`, wait for the command echoing it.
fn round_trip(
    publisher: &mut TypedPublisher<Measurement>,
    rx: &std::sync::mpsc::Receiver<GovernorCommand>,
    step: u64,
    timeout: Duration,
) -> Result<Option<Duration>> {
    let seq = publisher.next_seq();
    let t0 = Instant::now();
    publisher.put(&measurement(seq, step))?;
    let deadline = t0 + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(c) if c.measurement_step == step => return Ok(Some(t0.elapsed())),
            Ok(_) => continue,
            Err(RecvTimeoutError::Timeout) => return Ok(None),
            Err(RecvTimeoutError::Disconnected) => bail!("reply channel closed"),
        }
    }
}

/// The timed round trips of `--in-callbacks`, driven by the reply callback.
struct InlinePings {
    publisher: TypedPublisher<Measurement>,
    samples: Samples,
    remaining: usize,
    step: u64,
    sent_at: Instant,
    failed: bool,
}

impl InlinePings {
    fn send(&mut self) -> bool {
        self.sent_at = Instant::now();
        let m = measurement(self.publisher.next_seq(), self.step);
        self.publisher.put(&m).is_ok()
    }

    /// Records the reply to `step`; pings again unless done. False = wake the main thread.
    fn on_reply(&mut self) -> bool {
        self.samples.record(self.sent_at.elapsed().as_secs_f64());
        self.remaining -= 1;
        self.step += 1;
        if self.remaining == 0 {
            return false;
        }
        if !self.send() {
            self.failed = true;
            return false;
        }
        true
    }
}

fn measure(
    args: &Args,
    mut publisher: TypedPublisher<Measurement>,
    rx: &std::sync::mpsc::Receiver<GovernorCommand>,
    inline: &std::sync::Mutex<Option<InlinePings>>,
    ponger: u32,
) -> Result<Measured> {
    let started = Instant::now();
    transport::wait_for_matching(&publisher, Duration::from_secs(30))?;
    // The ponger's command publisher may be matched a little later: ping until one answer.
    let mut step = 0u64;
    loop {
        if started.elapsed() > Duration::from_secs(30) {
            bail!("no answer from the ponger within 30 s");
        }
        let got = round_trip(&mut publisher, rx, step, Duration::from_millis(100))?;
        step += 1;
        if got.is_some() {
            break;
        }
    }
    for _ in 0..1000 {
        round_trip(&mut publisher, rx, step, Duration::from_secs(5))?
            .context("warm-up round trip lost")?;
        step += 1;
    }
    let warmup_s = started.elapsed().as_secs_f64();
    let cpu = TimedCpu::start(ponger);
    if args.in_callbacks {
        {
            let mut guard = inline.lock().unwrap_or_else(|p| p.into_inner());
            let pings = guard.insert(InlinePings {
                publisher,
                samples: Samples::with_capacity(args.count),
                remaining: args.count,
                step,
                sent_at: Instant::now(),
                failed: false,
            });
            if !pings.send() {
                bail!("first timed ping failed");
            }
        }
        // The callback wakes us when done (or when a put failed); a lost reply stalls it.
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(_) => {
                    let mut guard = inline.lock().unwrap_or_else(|p| p.into_inner());
                    let pings = guard.as_mut().expect("installed above");
                    if pings.failed {
                        bail!("a ping failed");
                    }
                    if pings.remaining == 0 {
                        let samples =
                            std::mem::replace(&mut pings.samples, Samples::with_capacity(0));
                        return Ok((samples, warmup_s, cpu.stop()));
                    }
                }
                Err(RecvTimeoutError::Timeout) => bail!("round trips in callbacks stalled"),
                Err(RecvTimeoutError::Disconnected) => bail!("reply channel closed"),
            }
        }
    }
    let publisher = &mut publisher;
    let mut samples = Samples::with_capacity(args.count);
    let mut pacer = Pacer::new(args.period_us);
    for _ in 0..args.count {
        pacer.wait();
        let rtt =
            round_trip(publisher, rx, step, Duration::from_secs(5))?.context("round trip lost")?;
        samples.record(rtt.as_secs_f64());
        step += 1;
    }
    Ok((samples, warmup_s, cpu.stop()))
}

/// `--period-us`: sleeps to the next absolute deadline, as a realtime plant does (no pacing
/// at 0).
struct Pacer {
    period: Duration,
    deadline: Instant,
}

impl Pacer {
    fn new(period_us: u64) -> Self {
        let period = Duration::from_micros(period_us);
        Pacer {
            period,
            deadline: Instant::now() + period,
        }
    }

    fn wait(&mut self) {
        if self.period.is_zero() {
            return;
        }
        let now = Instant::now();
        if self.deadline > now {
            std::thread::sleep(self.deadline - now);
        }
        self.deadline += self.period;
        if Instant::now() > self.deadline {
            // Late by more than a period (a VM stall): slip, as the realtime plant does.
            self.deadline = Instant::now() + self.period;
        }
    }
}

/// CPU seconds of every live thread of process `pid`, from the scheduler's nanosecond
/// accounting (`/proc/PID/task/*/schedstat`). A window's difference needs only the threads
/// that live through it, which a ping-pong's do.
fn threads_cpu_s(pid: u32) -> Option<f64> {
    let mut ns: u64 = 0;
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let stat = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        ns += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}

/// The CPU both processes spend between `start` and `stop`.
struct TimedCpu {
    ponger: u32,
    before: Option<f64>,
}

impl TimedCpu {
    fn start(ponger: u32) -> Self {
        let before = threads_cpu_s(std::process::id())
            .zip(threads_cpu_s(ponger))
            .map(|(a, b)| a + b);
        TimedCpu { ponger, before }
    }

    fn stop(&self) -> Option<f64> {
        let after = threads_cpu_s(std::process::id())? + threads_cpu_s(self.ponger)?;
        Some(after - self.before?)
    }
}

/// Writes one frame: a 2-byte little-endian length, then the encoded message (the framing of
/// Zenoh's stream links).
fn write_frame(stream: &mut impl std::io::Write, frame: &mut Vec<u8>, body: &[u8]) -> Result<()> {
    let len = u16::try_from(body.len()).context("message longer than a frame")?;
    frame.clear();
    frame.extend_from_slice(&len.to_le_bytes());
    frame.extend_from_slice(body);
    stream.write_all(frame)?;
    Ok(())
}

/// Reads one frame into `body`; `Ok(false)` at a clean end of stream.
fn read_frame(stream: &mut impl std::io::Read, body: &mut Vec<u8>) -> Result<bool> {
    use std::io::ErrorKind;
    let mut len = [0u8; 2];
    match stream.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(false),
        Err(e) => return Err(e.into()),
    }
    body.resize(u16::from_le_bytes(len) as usize, 0);
    stream.read_exact(body)?;
    Ok(true)
}

fn raw_pong(args: &Args) -> Result<()> {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let peer = args.raw_peer.as_deref().context("--raw-peer is required")?;
    if args.raw_unix {
        let mut stream = std::os::unix::net::UnixStream::connect(peer)
            .with_context(|| format!("connecting to {peer}"))?;
        return raw_answer(&mut stream);
    }
    let mut stream =
        std::net::TcpStream::connect(peer).with_context(|| format!("connecting to {peer}"))?;
    stream.set_nodelay(true)?;
    raw_answer(&mut stream)
}

/// The raw ponger's loop: answer every measurement until the pinger closes the stream.
fn raw_answer(stream: &mut (impl std::io::Read + std::io::Write)) -> Result<()> {
    let (mut body, mut frame) = (Vec::new(), Vec::new());
    let mut seq = 0u64;
    while read_frame(stream, &mut body)? {
        let m: Measurement = proto::decode(&body).context("decoding a measurement")?;
        let reply = GovernorCommand::reply_to(&m, Role::Controller, seq, 0.0);
        seq += 1;
        write_frame(stream, &mut frame, &proto::encode(&reply))?;
    }
    Ok(())
}

fn raw_ping(args: &Args) -> Result<()> {
    let timeout = Some(Duration::from_secs(5));
    if args.raw_unix {
        let dir = socket_dir()?;
        let path = dir.socket("raw");
        let listener = std::os::unix::net::UnixListener::bind(&path)
            .with_context(|| format!("binding {}", path.display()))?;
        listener.set_nonblocking(true)?;
        let peer = path.display().to_string();
        return raw_session(
            args,
            &["--pong", "--raw-unix", "--raw-peer", &peer].map(String::from),
            || listener.accept().map(|(stream, _)| stream),
            |stream| {
                stream.set_nonblocking(false)?;
                stream.set_read_timeout(timeout)
            },
            "raw Unix stream socket (std::os::unix::net, blocking), 2-byte length framing, proto codec, two processes, no Zenoh",
        );
    }
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?.to_string();
    raw_session(
        args,
        &["--pong", "--raw-tcp", "--raw-peer", &addr].map(String::from),
        || listener.accept().map(|(stream, _)| stream),
        |stream| {
            stream.set_nonblocking(false)?;
            stream.set_nodelay(true)?;
            stream.set_read_timeout(timeout)
        },
        "raw TCP loopback socket (std::net, TCP_NODELAY, blocking), 2-byte length framing, proto codec, two processes, no Zenoh",
    )
}

/// Spawns the raw ponger with `pong_args`, takes its connection from `accept` (a non-blocking
/// listener's), readies the stream with `ready` and times the round trips over it.
fn raw_session<S: std::io::Read + std::io::Write>(
    args: &Args,
    pong_args: &[String],
    accept: impl FnMut() -> std::io::Result<S>,
    ready: impl FnOnce(&mut S) -> std::io::Result<()>,
    transport_used: &str,
) -> Result<()> {
    with_ponger(
        args,
        pong_args,
        |ponger| {
            let started = Instant::now();
            let mut stream = accept_polling(accept, ponger)?;
            ready(&mut stream)?;
            raw_measure(args, &mut stream, ponger, started)
        },
        transport_used,
    )
}

/// The ponger's connection, polled for so that a ponger that died is noticed, not waited for.
fn accept_polling<S>(
    mut accept: impl FnMut() -> std::io::Result<S>,
    child: &mut std::process::Child,
) -> Result<S> {
    let started = Instant::now();
    loop {
        match accept() {
            Ok(stream) => return Ok(stream),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if let Some(status) = child.try_wait()? {
                    bail!("the raw ponger exited before connecting: {status}");
                }
                if started.elapsed() > Duration::from_secs(30) {
                    bail!("the raw ponger did not connect within 30 s");
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(e.into()),
        }
    }
}

fn raw_measure(
    args: &Args,
    stream: &mut (impl std::io::Read + std::io::Write),
    child: &mut std::process::Child,
    started: Instant,
) -> Result<Measured> {
    let (mut body, mut frame) = (Vec::new(), Vec::new());
    let mut round_trip = |step: u64| -> Result<Duration> {
        let t0 = Instant::now();
        write_frame(stream, &mut frame, &proto::encode(&measurement(step, step)))?;
        if !read_frame(stream, &mut body)? {
            bail!("the raw ponger closed the connection");
        }
        let reply: GovernorCommand = proto::decode(&body).context("decoding a command")?;
        if reply.measurement_step != step {
            bail!("reply to step {} for step {step}", reply.measurement_step);
        }
        Ok(t0.elapsed())
    };
    let mut step = 0u64;
    for _ in 0..1000 {
        round_trip(step)?;
        step += 1;
    }
    let warmup_s = started.elapsed().as_secs_f64();
    let cpu = TimedCpu::start(child.id());
    let mut samples = Samples::with_capacity(args.count);
    let mut pacer = Pacer::new(args.period_us);
    for _ in 0..args.count {
        pacer.wait();
        samples.record(round_trip(step)?.as_secs_f64());
        step += 1;
    }
    Ok((samples, warmup_s, cpu.stop()))
}
