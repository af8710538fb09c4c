//! Zenoh glue shared by the LFC nodes and the coordinator.
//!
//! - [`ZenohArgs`]: the `--zenoh-config / --connect / --listen` command-line arguments every
//!   binary flattens, and [`build_config`] / [`open_session`] that turn them into a session
//!   (sync API only: zenoh panics inside a current-thread tokio runtime).
//! - [`TypedPublisher`]: a reliable, blocking (`CongestionControl::Block`), express publisher of
//!   one [`proto`] message type with its own `seq` counter and a reused encode buffer.
//! - [`subscribe`]: a callback subscriber that decodes with [`proto::decode`], checks the header
//!   against the key ([`proto::KeyKind::accepts`]) and the `seq` for monotonicity, counts every
//!   refusal in [`RxCounters`] and pushes accepted messages into a `std::sync::mpsc` channel.
//!   [`subscribe_routed`] and [`Shared`] let a callback handle the message itself (the lockstep
//!   fast path: no hand-off to the node thread).
//! - [`watch_liveliness`]: liveliness token appear/disappear events into the same kind of channel.
//! - Small helpers the node runtimes share: [`wall_ns`], [`free_loopback_port`], [`install_signal_handlers`]
//!   (SIGINT, SIGTERM, SIGHUP), [`init_tracing`], [`Samples`] (percentiles without allocation per sample).
//! - [`channel`]: the emulated channel impairments (delay, jitter, loss, duplication,
//!   reordering) and the never-twice, never-backwards rule; pure, also used in-process.
//! - [`sched`]: the node process's scheduling class (`SCHED_FIFO` for real-time runs).

use std::marker::PhantomData;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use proto::{DecodeError, KeyKind, WireMessage};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Config, Session, Wait};

pub use zenoh;

pub mod channel;
pub mod sched;

/// Which of two peers that learn about each other by gossip opens the link between them
/// (`scouting/gossip/autoconnect_strategy`): only the one with the greater Zenoh id, so that
/// every pair has exactly one link; routers are always dialled. [`build_config`] sets it when no
/// `--zenoh-config` is given, and `coordinator deploy-config` writes it into every peer's file.
pub fn gossip_autoconnect_strategy() -> serde_json::Value {
    serde_json::json!({ "peer": { "to_router": "always", "to_peer": "greater-zid" } })
}

/// Largest |command| (pu) a receiver accepts; anything larger is counted as `rejected`.
pub const MAX_ABS_COMMAND_PU: f64 = 1e3;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("reading zenoh config {path}: {message}")]
    ConfigFile { path: PathBuf, message: String },
    #[error("zenoh config key {key} = {value}: {message}")]
    ConfigKey {
        key: String,
        value: String,
        message: String,
    },
    #[error("opening the zenoh session: {0}")]
    Open(String),
    #[error("declaring {what} on {key}: {message}")]
    Declare {
        what: &'static str,
        key: String,
        message: String,
    },
    #[error("publishing on {key}: {message}")]
    Put { key: String, message: String },
    #[error("{0} is not a key of the lfc key scheme")]
    BadKey(String),
    #[error("timed out after {0:?}")]
    Timeout(Duration),
}

/// Zenoh command-line arguments shared by every binary of the testbed.
///
/// Without `--zenoh-config` the session is a peer with multicast scouting off, gossip scouting
/// on (zenoh's default, so peers that connect to a common node learn each other's locators and
/// connect directly, only the peer with the greater id dialling: [`gossip_autoconnect_strategy`]),
/// listening on `tcp/127.0.0.1:0` unless `--listen` is given.
#[derive(clap::Args, Debug, Clone, Default, PartialEq, Eq)]
pub struct ZenohArgs {
    /// JSON5 zenoh configuration file used as the base configuration.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable; default tcp/127.0.0.1:0
    /// without --zenoh-config).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
}

impl ZenohArgs {
    /// Arguments that only connect to `endpoint`, e.g. for a node spawned by the coordinator.
    pub fn connecting_to(endpoint: impl Into<String>) -> Self {
        ZenohArgs {
            connect: vec![endpoint.into()],
            ..Default::default()
        }
    }

    /// The same arguments as a command line (`--zenoh-config F --connect E ...`), for spawning
    /// a child process.
    pub fn to_cli_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(path) = &self.zenoh_config {
            out.push("--zenoh-config".to_string());
            out.push(path.display().to_string());
        }
        for e in &self.connect {
            out.push("--connect".to_string());
            out.push(e.clone());
        }
        for e in &self.listen {
            out.push("--listen".to_string());
            out.push(e.clone());
        }
        out
    }
}

fn insert(config: &mut Config, key: &str, value: String) -> Result<(), TransportError> {
    config
        .insert_json5(key, &value)
        .map_err(|e| TransportError::ConfigKey {
            key: key.to_string(),
            value,
            message: e.to_string(),
        })
}

fn json_strings(items: &[String]) -> String {
    serde_json::to_string(items).expect("a list of strings always serializes")
}

/// The zenoh configuration described by `args` (see [`ZenohArgs`]).
pub fn build_config(args: &ZenohArgs) -> Result<Config, TransportError> {
    let mut config = match &args.zenoh_config {
        Some(path) => Config::from_file(path).map_err(|e| TransportError::ConfigFile {
            path: path.clone(),
            message: e.to_string(),
        })?,
        None => {
            let mut c = Config::default();
            insert(&mut c, "mode", "\"peer\"".to_string())?;
            insert(&mut c, "scouting/multicast/enabled", "false".to_string())?;
            insert(&mut c, "scouting/gossip/enabled", "true".to_string())?;
            // Zenoh's default ("always") has both peers of a pair open a link to each other
            // when gossip tells them about one another. The two attempts race, and many pairs
            // end up with a second TCP connection that stays open for the whole run: 56-62
            // connections instead of 36 among the 9 processes of a 4-area run, 839 instead of
            // 528 among 33. Letting only the peer with the greater id connect gives exactly one
            // per pair, and no racing opens: a 1 s lockstep run, start-up included, took 15-25 %
            // less wall time with 4 areas and 20-35 % less with 16; steps/s did not measurably
            // change (docs/benchmarks.md).
            insert(
                &mut c,
                "scouting/gossip/autoconnect_strategy",
                gossip_autoconnect_strategy().to_string(),
            )?;
            let listen = if args.listen.is_empty() {
                vec!["tcp/127.0.0.1:0".to_string()]
            } else {
                args.listen.clone()
            };
            insert(&mut c, "listen/endpoints", json_strings(&listen))?;
            c
        }
    };
    if args.zenoh_config.is_some() && !args.listen.is_empty() {
        insert(&mut config, "listen/endpoints", json_strings(&args.listen))?;
    }
    if !args.connect.is_empty() {
        insert(
            &mut config,
            "connect/endpoints",
            json_strings(&args.connect),
        )?;
    }
    Ok(config)
}

/// Opens a session with the configuration of `args` (sync API; safe to call from any thread
/// that is not inside a current-thread tokio runtime).
///
/// In peer mode this succeeds even when a `--connect` peer is unreachable (zenoh keeps
/// retrying); wait for an application-level sign of life, e.g. [`wait_for_matching`].
pub fn open_session(args: &ZenohArgs) -> Result<Session, TransportError> {
    open_session_with(build_config(args)?)
}

/// Opens a session with `config` as it is (a router's, or one a caller has edited).
///
/// Binaries open their sessions through here rather than `zenoh::open(..).wait()`: each crate
/// that calls that compiles Zenoh's whole generic open path again, 35-40 s of a 2-core build
/// per binary (cargo --timings, 2026-12-24).
pub fn open_session_with(config: zenoh::Config) -> Result<Session, TransportError> {
    zenoh::open(config)
        .wait()
        .map_err(|e| TransportError::Open(e.to_string()))
}

/// Closes a session, logging (not returning) a failure.
pub fn close_session(session: Session) {
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {e}");
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago, for a node's or a test's listen
/// endpoint, chosen **below the kernel's ephemeral range** (`net.ipv4.ip_local_port_range`).
///
/// The kernel's own choice for port 0 comes from the ephemeral range, the same range it takes
/// the local ports of outgoing connections from: a port picked that way and bound again a moment
/// later can meanwhile be the local end of another session's dial (CI, 2026-12-20: "Address
/// already in use"). A port below the range is never handed out for a dial, so only another
/// explicit bind can take it; the candidates are spread by process id, time and a counter, so
/// that tests picking ports at the same moment do not try the same ones. Falls back to the
/// kernel's choice when no candidate is free (or the range cannot be read).
pub fn free_loopback_port() -> std::io::Result<u16> {
    static CALLS: AtomicU64 = AtomicU64::new(0);
    let range = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|text| parse_port_range(&text));
    if let Some(ports) = range.and_then(|(ephemeral_low, _)| ports_below(ephemeral_low)) {
        let span = u64::from(ports.end - ports.start);
        for _ in 0..64 {
            let call = CALLS.fetch_add(1, Ordering::Relaxed);
            let mix = splitmix64(wall_ns() ^ (u64::from(std::process::id()) << 32) ^ call);
            let port = ports.start + (mix % span) as u16;
            if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
                return Ok(port);
            }
        }
    }
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}

/// `net.ipv4.ip_local_port_range`'s two numbers.
fn parse_port_range(text: &str) -> Option<(u16, u16)> {
    let mut numbers = text.split_whitespace().map(str::parse::<u16>);
    match (numbers.next(), numbers.next()) {
        (Some(Ok(low)), Some(Ok(high))) if low <= high => Some((low, high)),
        _ => None,
    }
}

/// The ports [`free_loopback_port`] picks from: from 10000 (clear of the well-known and most
/// registered services' ports) up to the ephemeral range; `None` when fewer than 1000 are left.
fn ports_below(ephemeral_low: u16) -> Option<std::ops::Range<u16>> {
    const LOWEST: u16 = 10_000;
    (ephemeral_low >= LOWEST + 1000).then_some(LOWEST..ephemeral_low)
}

/// A 64-bit mixing function (SplitMix64's finaliser): neighbouring inputs, such as two
/// processes' ids or two calls' counters, give unrelated outputs.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A directory of Unix sockets (Zenoh's `unixsock-stream` endpoints) that only its owner may
/// enter, removed with whatever is left in it when dropped: a run's or a ping-pong's sockets go
/// on every exit path but SIGKILL.
#[derive(Debug)]
pub struct SocketDir(std::path::PathBuf);

impl SocketDir {
    /// Creates `dir` (mode 0700); an existing `dir` is an error, so two owners never share one.
    pub fn create(dir: &std::path::Path) -> std::io::Result<SocketDir> {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new().mode(0o700).create(dir)?;
        Ok(SocketDir(dir.to_path_buf()))
    }

    /// The path of the socket named `name.sock` in this directory.
    pub fn socket(&self, name: &str) -> std::path::PathBuf {
        self.0.join(format!("{name}.sock"))
    }

    /// The Zenoh endpoint of the socket named `name.sock` in this directory.
    pub fn endpoint(&self, name: &str) -> String {
        format!("unixsock-stream/{}", self.socket(name).display())
    }

    /// Removes the socket directories in `parent` that a process killed by SIGKILL left: those
    /// named `<prefix><pid>` or `<prefix><pid>-...` whose pid runs no process, owned by this
    /// user, and holding nothing but sockets that nobody listens on and lock files that nobody
    /// holds. Anything else is left alone, so a directory of a live run, or one somebody put
    /// files in, is never touched; without `/proc` nothing is removed. Returns how many were
    /// removed.
    pub fn remove_stale(parent: &std::path::Path, prefix: &str) -> usize {
        use std::os::unix::fs::MetadataExt;
        if !std::path::Path::new("/proc/self").exists() {
            return 0;
        }
        // SAFETY: geteuid has no preconditions and cannot fail.
        let uid = unsafe { libc::geteuid() };
        let Ok(entries) = std::fs::read_dir(parent) else {
            return 0;
        };
        let mut removed = 0;
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(prefix)) else {
                continue;
            };
            let pid = rest.split('-').next().unwrap_or("");
            if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
                continue;
            }
            if std::path::Path::new("/proc").join(pid).exists() {
                continue;
            }
            let path = entry.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            if !meta.is_dir() || meta.uid() != uid {
                continue;
            }
            let only_dead_sockets = std::fs::read_dir(&path).is_ok_and(|inside| {
                inside
                    .into_iter()
                    .all(|e| e.is_ok_and(|e| Self::is_dead_socket_or_lock(&e)))
            });
            if only_dead_sockets && std::fs::remove_dir_all(&path).is_ok() {
                tracing::info!("removed {}, left by a process that is gone", path.display());
                removed += 1;
            }
        }
        removed
    }

    /// A Unix socket nobody listens on (it refuses a connection), or the empty `.lock` file
    /// Zenoh's listener keeps beside its socket, which nobody holds. The pid test alone would
    /// not see a live run in another pid namespace sharing the directory; these would.
    fn is_dead_socket_or_lock(entry: &std::fs::DirEntry) -> bool {
        use std::os::unix::fs::FileTypeExt;
        use std::os::unix::io::AsRawFd;
        let Ok(kind) = entry.file_type() else {
            return false;
        };
        if kind.is_socket() {
            return std::os::unix::net::UnixStream::connect(entry.path()).is_err();
        }
        let empty = entry.metadata().is_ok_and(|m| m.len() == 0);
        if !kind.is_file() || !empty || entry.path().extension() != Some("lock".as_ref()) {
            return false;
        }
        let Ok(file) = std::fs::File::open(entry.path()) else {
            return false;
        };
        // SAFETY: flock on a descriptor we own; the lock goes when `file` is closed.
        unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) == 0 }
    }
}

impl Drop for SocketDir {
    fn drop(&mut self) {
        if let Err(e) = std::fs::remove_dir_all(&self.0) {
            tracing::warn!("removing the socket directory {}: {e}", self.0.display());
        }
    }
}

/// Wall clock, Unix epoch nanoseconds.
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Receive-side counters shared by every subscriber of a node.
#[derive(Debug, Default)]
pub struct RxCounters {
    /// Samples that arrived (accepted or not).
    pub received: AtomicU64,
    /// Payloads [`proto::decode`] refused for any reason but a version mismatch.
    pub decode_errors: AtomicU64,
    /// Other versions, header/key mismatches, implausible values.
    pub rejected: AtomicU64,
    /// Duplicates / replays (seq not increasing).
    pub stale: AtomicU64,
}

impl RxCounters {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors.load(Ordering::Relaxed)
    }
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }
    pub fn stale(&self) -> u64 {
        self.stale.load(Ordering::Relaxed)
    }
}

/// A publisher of one message type on one key: reliable, `CongestionControl::Block`, express.
/// Owns the per-key `seq` counter (starting at 0) and a reused encode buffer.
pub struct TypedPublisher<T: WireMessage> {
    publisher: Publisher<'static>,
    key: String,
    buf: Vec<u8>,
    next_seq: u64,
    sent: Arc<AtomicU64>,
    _kind: PhantomData<fn(&T)>,
}

impl<T: WireMessage> TypedPublisher<T> {
    /// Declares the publisher; `sent` is incremented for every message published.
    pub fn declare(
        session: &Session,
        key: &str,
        sent: Arc<AtomicU64>,
    ) -> Result<Self, TransportError> {
        Self::declare_with_express(session, key, sent, true)
    }

    /// [`TypedPublisher::declare`], with Zenoh's express flag chosen. Express (the default)
    /// sends each message in a batch of its own, the lowest latency; but each then takes one
    /// of the link queue's two slots, so a third put to a link whose transmit task has not run
    /// yet waits. Without express, messages wait in the link's current batch (up to 64 KB)
    /// until the transmit task runs, so a burst of small messages never waits. Lockstep nodes
    /// that put from inside their callbacks use that (see [`Shared`]).
    pub fn declare_with_express(
        session: &Session,
        key: &str,
        sent: Arc<AtomicU64>,
        express: bool,
    ) -> Result<Self, TransportError> {
        let publisher = session
            .declare_publisher(key.to_string())
            .congestion_control(CongestionControl::Block)
            .express(express)
            .wait()
            .map_err(|e| TransportError::Declare {
                what: "publisher",
                key: key.to_string(),
                message: e.to_string(),
            })?;
        Ok(TypedPublisher {
            publisher,
            key: key.to_string(),
            buf: vec![0u8; T::MAX_ENCODED_LEN],
            next_seq: 0,
            sent,
            _kind: PhantomData,
        })
    }

    /// Starts the seq counter at `seq`: a process that may be restarted mid-run (a controller)
    /// starts from its wall clock so that its seq keeps increasing across restarts and the
    /// receivers' never-backwards rule accepts the new process.
    pub fn start_seq_at(&mut self, seq: u64) {
        self.next_seq = seq;
    }

    /// The seq the next message should carry; [`TypedPublisher::put`] advances it.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    /// Encodes `message` (header as given: build it with [`TypedPublisher::next_seq`]) and
    /// publishes it; advances the seq counter.
    pub fn put(&mut self, message: &T) -> Result<(), TransportError> {
        let len = self.encode(message);
        let result = self.publisher.put(&self.buf[..len]).wait();
        self.count_put(result)
    }

    /// Like [`TypedPublisher::put`], but with `CongestionControl::Drop` for this message: a link
    /// whose queue is full drops it instead of making the caller wait. For messages a later one
    /// supersedes (the recorder's `Recorded`), sent to peers that may themselves be waiting.
    pub fn put_or_drop(&mut self, session: &Session, message: &T) -> Result<(), TransportError> {
        let len = self.encode(message);
        // Per message, so through the session: a publisher's congestion control is fixed.
        let result = session
            .put(self.key.clone(), &self.buf[..len])
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait();
        self.count_put(result)
    }

    /// After a put of a typed message: the error named by key, or the seq and `sent` advanced.
    fn count_put(&mut self, result: zenoh::Result<()>) -> Result<(), TransportError> {
        result.map_err(|e| TransportError::Put {
            key: self.key.clone(),
            message: e.to_string(),
        })?;
        self.next_seq += 1;
        self.sent.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Encodes `message` into the reused buffer; its length.
    fn encode(&mut self, message: &T) -> usize {
        match proto::encode_to_slice(message, &mut self.buf) {
            Ok(bytes) => bytes.len(),
            Err(_) => {
                // Cannot happen with MAX_ENCODED_LEN; fall back to an allocating encode.
                self.buf = proto::encode(message);
                self.buf.len()
            }
        }
    }

    /// Publishes raw bytes (for tests injecting garbage); does not touch seq.
    pub fn put_raw(&self, bytes: &[u8]) -> Result<(), TransportError> {
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| TransportError::Put {
                key: self.key.clone(),
                message: e.to_string(),
            })
    }

    /// Whether at least one subscriber currently matches this publisher.
    pub fn has_subscribers(&self) -> bool {
        publisher_has_subscribers(&self.publisher)
    }

    pub fn inner(&self) -> &Publisher<'static> {
        &self.publisher
    }
}

/// Whether at least one subscriber currently matches a plain Zenoh publisher.
fn publisher_has_subscribers(publisher: &Publisher<'_>) -> bool {
    publisher
        .matching_status()
        .wait()
        .map(|s| s.matching())
        .unwrap_or(false)
}

/// Waits until `publisher` has a matching subscriber, polling every 10 ms.
pub fn wait_for_matching<T: WireMessage>(
    publisher: &TypedPublisher<T>,
    timeout: Duration,
) -> Result<(), TransportError> {
    wait_for_subscribers(&publisher.publisher, timeout)
}

/// [`wait_for_matching`] for a plain Zenoh publisher (payloads that are not proto messages).
pub fn wait_for_subscribers(
    publisher: &Publisher<'_>,
    timeout: Duration,
) -> Result<(), TransportError> {
    let deadline = Instant::now() + timeout;
    while !publisher_has_subscribers(publisher) {
        if Instant::now() >= deadline {
            return Err(TransportError::Timeout(timeout));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// Checks beyond [`proto::decode`] that a receiver applies before accepting a message.
pub fn plausible<T: WireMessage + 'static>(message: &T) -> bool {
    use std::any::Any;
    let any = message as &dyn Any;
    if let Some(cmd) = any.downcast_ref::<proto::GovernorCommand>() {
        return cmd.mu_pu.abs() <= MAX_ABS_COMMAND_PU;
    }
    if let Some(m) = any.downcast_ref::<proto::Measurement>() {
        return m.applied_command_pu.abs() <= MAX_ABS_COMMAND_PU;
    }
    if let Some(rc) = any.downcast_ref::<proto::RunControl>() {
        return rc.start_problem().is_none();
    }
    true
}

/// Declares a callback subscriber on the concrete key `key` for messages of type `T`.
///
/// Every sample is counted in `counters.received`, decoded, checked against the key
/// ([`KeyKind::accepts`]), [`plausible`] and seq monotonicity (first message accepted with any
/// seq); refusals are counted (`decode_errors`, `rejected`, `stale`) and dropped. Accepted
/// messages are mapped by `map` (which may return `None` to drop, counted as `rejected`) and sent
/// into `tx`. A closed channel drops silently. Keep the returned handle alive: dropping it
/// undeclares the subscriber.
pub fn subscribe<T, E, F>(
    session: &Session,
    key: &str,
    counters: Arc<RxCounters>,
    tx: Sender<E>,
    map: F,
) -> Result<Subscriber<()>, TransportError>
where
    T: WireMessage + Send + 'static,
    E: Send + 'static,
    F: Fn(T) -> Option<E> + Send + Sync + 'static,
{
    subscribe_routed(session, key, counters, tx, move |m| match map(m) {
        Some(event) => Delivery::Queue(event),
        None => Delivery::Reject,
    })
}

/// What a [`subscribe_routed`] callback did with an accepted message.
pub enum Delivery<E> {
    /// Hand it to the node thread.
    Queue(E),
    /// Handled inside the callback (the lockstep fast path, [`Shared`]).
    Handled,
    /// Refused (counted as `rejected`).
    Reject,
}

/// [`subscribe`] whose `route` may also handle the message itself, on the session's I/O thread.
pub fn subscribe_routed<T, E, F>(
    session: &Session,
    key: &str,
    counters: Arc<RxCounters>,
    tx: Sender<E>,
    route: F,
) -> Result<Subscriber<()>, TransportError>
where
    T: WireMessage + Send + 'static,
    E: Send + 'static,
    F: Fn(T) -> Delivery<E> + Send + Sync + 'static,
{
    let kind = proto::parse_key(key).ok_or_else(|| TransportError::BadKey(key.to_string()))?;
    let tx = Mutex::new(tx);
    let last_seq: Mutex<Option<u64>> = Mutex::new(None);
    let key_for_log = key.to_string();
    let logged_version = AtomicBool::new(false);
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            counters.received.fetch_add(1, Ordering::Relaxed);
            let payload = sample.payload().to_bytes();
            let message: T = match proto::decode::<T>(&payload) {
                Ok(m) => m,
                Err(DecodeError::UnsupportedVersion { got }) => {
                    counters.rejected.fetch_add(1, Ordering::Relaxed);
                    if !logged_version.swap(true, Ordering::Relaxed) {
                        tracing::warn!("{key_for_log}: dropping wire format version {got}");
                    }
                    return;
                }
                Err(e) => {
                    counters.decode_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!("{key_for_log}: {e}");
                    return;
                }
            };
            if !accepts(&kind, message.header()) || !plausible(&message) {
                counters.rejected.fetch_add(1, Ordering::Relaxed);
                tracing::debug!("{key_for_log}: rejected {:?}", message.header());
                return;
            }
            {
                let mut last = last_seq.lock().unwrap_or_else(|p| p.into_inner());
                let seq = message.header().seq;
                if matches!(*last, Some(prev) if seq <= prev) {
                    counters.stale.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                *last = Some(seq);
            }
            match route(message) {
                Delivery::Queue(event) => {
                    let tx = tx.lock().unwrap_or_else(|p| p.into_inner());
                    let _ = tx.send(event);
                }
                Delivery::Handled => {}
                Delivery::Reject => {
                    counters.rejected.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .map_err(|e| TransportError::Declare {
            what: "subscriber",
            key: key.to_string(),
            message: e.to_string(),
        })
}

/// A node's state, owned by its thread and, while *inline* is on, also handled by its
/// subscriber callbacks on the session's I/O thread.
///
/// Why: in lockstep a node's work per message is a few microseconds, and handing each message
/// from the Zenoh callback to the node thread costs two context switches (the wake of the node
/// thread, and the wake of the transmit task for the answer it puts). Handled inside the
/// callback, the answer is queued on the thread that writes it. Measured on the 4-area paper
/// run: 49 context switches per step fall to 12 (docs/benchmarks.md).
///
/// The rule that makes it safe: a callback blocks the I/O thread for as long as a `put` inside
/// it blocks (`CongestionControl::Block` waits for queue space, and the queue drains on that
/// same thread), so what a callback puts must always find room. Two things bound it:
/// - every subscriber of what a node puts per step paces it: a lockstep partner never runs
///   more than a step ahead, and the recorder, which is no partner and lags at full speed,
///   paces the plants with `RunCommand::Recorded` (a plant stays within a window of 32 steps
///   of what it has recorded). Without that, with `record = "all"`, its queue filled and
///   stalled the run in 5 s when tried;
/// - the puts are batched, not express ([`TypedPublisher::declare_with_express`]): an express
///   message takes one of the link queue's two slots, so the third put to one link before its
///   transmit task runs (which it cannot while the callback holds the thread) waits forever; a
///   batched one waits in a 64 KB batch. Under `"all"` a plant puts two messages per step to
///   the recorder, and express puts deadlocked within the first steps.
///
/// A partner stops being one when it no longer paces us: a plant stepping on the
/// fallback without its controller floods a controller that rejoins, so plants turn inline off
/// while their controller is gone (a kill-and-restart test stalled 5 s before that rule). The
/// node thread must not wait (for events, or sleep) while it holds the lock, and it turns inline
/// off while it works under the lock: a `put` of its own could otherwise wait for the I/O thread
/// while a callback on that thread waits for the lock.
pub struct Shared<S> {
    state: std::sync::OnceLock<Mutex<S>>,
    inline: AtomicBool,
}

impl<S> Default for Shared<S> {
    fn default() -> Self {
        Shared {
            state: std::sync::OnceLock::new(),
            inline: AtomicBool::new(false),
        }
    }
}

impl<S> Shared<S> {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Installs the state (once; the subscribers are declared before the state exists).
    pub fn install(&self, state: S) {
        if self.state.set(Mutex::new(state)).is_err() {
            panic!("Shared::install called twice");
        }
    }

    /// Locks the installed state (a panic in a holder does not make it unusable: the next
    /// holder sees the state as it was left).
    pub fn lock(&self) -> std::sync::MutexGuard<'_, S> {
        self.state
            .get()
            .expect("Shared state installed before use")
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// The node thread's lock: the state, with inline turned off while it is held, so that a
    /// `put` the node thread makes under it never waits for an I/O thread whose callback waits
    /// for this lock. Callbacks that come meanwhile queue their messages.
    pub fn work(&self) -> std::sync::MutexGuard<'_, S> {
        let guard = self.lock();
        self.inline.store(false, Ordering::Release);
        guard
    }

    /// Ends [`Shared::work`]: inline on or off for the callbacks from here, then unlocks.
    pub fn release(&self, guard: std::sync::MutexGuard<'_, S>, inline: bool) {
        self.inline.store(inline, Ordering::Release);
        drop(guard);
    }

    pub fn is_inline(&self) -> bool {
        self.inline.load(Ordering::Acquire)
    }

    /// In a callback: with inline on, `handle(state, event)` under the lock; otherwise `event`
    /// back, for the node thread. A callback that read "off" just before the node thread turned
    /// it on queues its event behind newer ones handled inline: nodes use inline only where the
    /// order of inputs does not matter (lockstep keys them by step).
    pub fn route<E, R>(&self, event: E, handle: impl FnOnce(&mut S, E) -> R) -> Result<R, E> {
        if !self.is_inline() {
            return Err(event);
        }
        let Some(cell) = self.state.get() else {
            return Err(event);
        };
        let mut guard = cell.lock().unwrap_or_else(|p| p.into_inner());
        if !self.is_inline() {
            return Err(event);
        }
        Ok(handle(&mut guard, event))
    }
}

fn accepts(kind: &KeyKind, header: &proto::Header) -> bool {
    kind.accepts(header)
}

/// Declares a liveliness token (keep it alive; dropping it undeclares it).
/// Answers queries on `key` with the bytes in `latest` (nothing while it is `None`): lets a
/// node that joins a run late (a restarted controller) fetch the `Start` it missed.
pub fn serve_latest(
    session: &Session,
    key: &str,
    latest: Arc<Mutex<Option<Vec<u8>>>>,
) -> Result<zenoh::query::Queryable<()>, TransportError> {
    let reply_key = key.to_string();
    // Replies leave from a thread of ours, not from the callback: a blocking reply on the
    // session's one I/O thread (the ZENOH_RUNTIME handover layout) stalled the coordinator's
    // whole session once until its peers closed their links (the fault test's restarted
    // controller asking for the Start, in CI).
    let (queries, incoming) = std::sync::mpsc::channel::<zenoh::query::Query>();
    std::thread::Builder::new()
        .name("serve-latest".into())
        .spawn(move || {
            // Ends when the queryable (and with it the sender) is dropped.
            while let Ok(query) = incoming.recv() {
                let bytes = latest.lock().unwrap_or_else(|p| p.into_inner()).clone();
                if let Some(bytes) = bytes {
                    if let Err(e) = query.reply(reply_key.clone(), bytes).wait() {
                        tracing::debug!("{reply_key}: reply failed: {e}");
                    }
                }
            }
        })
        .map_err(|e| TransportError::Declare {
            what: "queryable thread",
            key: key.to_string(),
            message: e.to_string(),
        })?;
    session
        .declare_queryable(key.to_string())
        .callback(move |query| {
            let _ = queries.send(query);
        })
        .wait()
        .map_err(|e| TransportError::Declare {
            what: "queryable",
            key: key.to_string(),
            message: e.to_string(),
        })
}

/// Queries `key` once and returns the first reply that decodes, is accepted for the key and is
/// plausible (None when nobody answers within `timeout`).
pub fn fetch_latest<T: WireMessage + 'static>(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> Option<T> {
    let kind = proto::parse_key(key)?;
    let replies = session.get(key.to_string()).timeout(timeout).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            if let Ok(m) = proto::decode::<T>(&sample.payload().to_bytes()) {
                if accepts(&kind, m.header()) && plausible(&m) {
                    return Some(m);
                }
            }
        }
    }
    None
}

pub fn declare_token(session: &Session, key: &str) -> Result<LivelinessToken, TransportError> {
    session
        .liveliness()
        .declare_token(key.to_string())
        .wait()
        .map_err(|e| TransportError::Declare {
            what: "liveliness token",
            key: key.to_string(),
            message: e.to_string(),
        })
}

/// Watches liveliness tokens matching `key` (history on): `map(true)` is sent when a token
/// appears (or is already there), `map(false)` when it disappears.
pub fn watch_liveliness<E, F>(
    session: &Session,
    key: &str,
    tx: Sender<E>,
    map: F,
) -> Result<Subscriber<()>, TransportError>
where
    E: Send + 'static,
    F: Fn(bool) -> E + Send + Sync + 'static,
{
    let tx = Mutex::new(tx);
    session
        .liveliness()
        .declare_subscriber(key.to_string())
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == SampleKind::Put;
            let tx = tx.lock().unwrap_or_else(|p| p.into_inner());
            let _ = tx.send(map(alive));
        })
        .wait()
        .map_err(|e| TransportError::Declare {
            what: "liveliness subscriber",
            key: key.to_string(),
            message: e.to_string(),
        })
}

/// How many SIGINT, SIGTERM or SIGHUP have arrived once [`install_signal_handlers`] ran: the
/// first asks for shutdown ([`shutdown_requested`]), a second cuts the coordinator's wait for
/// its nodes short ([`shutdown_insisted`]).
static SHUTDOWN_SIGNALS: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_signal(_signal: libc::c_int) {
    SHUTDOWN_SIGNALS.fetch_add(1, Ordering::SeqCst);
}

/// Installs SIGINT, SIGTERM and SIGHUP handlers that count the signals; loops poll
/// [`shutdown_requested`]. SIGHUP is treated like SIGTERM: a closed terminal (or an ssh session
/// that dropped) must end a run the same orderly way, summary written and recording finished,
/// instead of killing it with nothing flushed. A SIGHUP that is already ignored (`nohup`) stays
/// ignored, since whoever started the process asked for it to outlive the terminal.
pub fn install_signal_handlers() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe; sigaction
    // with a null new action only reads the current disposition.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
        let mut old: libc::sigaction = std::mem::zeroed();
        let hup_ignored = libc::sigaction(libc::SIGHUP, std::ptr::null(), &mut old) == 0
            && old.sa_sigaction == libc::SIG_IGN;
        if !hup_ignored {
            libc::signal(libc::SIGHUP, handler);
        }
    }
}

pub fn shutdown_requested() -> bool {
    SHUTDOWN_SIGNALS.load(Ordering::Relaxed) > 0
}

/// A second signal has arrived (Ctrl-C pressed again): whoever asked is impatient, so waits
/// that are a courtesy (nodes leaving on their own) end now. The run's own data is still
/// written: only the waiting is skipped.
pub fn shutdown_insisted() -> bool {
    SHUTDOWN_SIGNALS.load(Ordering::Relaxed) >= 2
}

/// Logs to stderr; `RUST_LOG` overrides the default `<crate>=info,zenoh=warn,warn`.
pub fn init_tracing(crate_target: &str) {
    use tracing_subscriber::EnvFilter;
    let default = format!("{crate_target}=info,transport=info,zenoh=warn,warn");
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(stderr_colours())
        .try_init();
}

/// Whether log lines on stderr may carry ANSI colours: only when stderr is a terminal (not a
/// node's log file, a pipe or CI) and `NO_COLOR` is unset or empty (<https://no-color.org>).
pub fn stderr_colours() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Checks the timing fields every node config has (`step_s`, `startup_timeout_s`) and returns
/// the first field outside its range, as "field `F`: V is outside the allowed range R". The
/// coordinator writes valid ones; a file written or edited by hand (`--attach`, hardware in the
/// loop) is checked here before a node sizes or times anything by it.
pub fn node_timing_problem(step_s: f64, startup_timeout_s: f64) -> Option<String> {
    for (field, value, hi) in [
        ("step_s", step_s, 1.0),
        ("startup_timeout_s", startup_timeout_s, 1e6),
    ] {
        if !(value.is_finite() && value > 0.0 && value <= hi) {
            return Some(format!(
                "field `{field}`: {value:?} is outside the allowed range (0, {hi}]"
            ));
        }
    }
    None
}

/// The most samples a node keeps for one percentile (8.4 M, 67 MB: every step of 23 hours at
/// 100 Hz). The capacity comes from a run's length, which arrives over the network: a longer
/// run's percentiles are of its first this-many steps (the rest are counted as dropped).
pub const SAMPLES_PREALLOCATED_MAX: usize = 1 << 23;

/// A bounded sample store for percentiles: capacity fixed up front, so recording never
/// allocates; samples beyond the capacity are counted but not stored.
#[derive(Debug, Clone)]
pub struct Samples {
    values: Vec<f64>,
    dropped: u64,
}

impl Samples {
    pub fn with_capacity(capacity: usize) -> Self {
        Samples {
            values: Vec::with_capacity(capacity),
            dropped: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, value: f64) {
        if self.values.len() < self.values.capacity() && value.is_finite() {
            self.values.push(value);
        } else {
            self.dropped += 1;
        }
    }

    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn max(&self) -> f64 {
        self.values.iter().copied().fold(0.0, f64::max)
    }

    /// The `q` quantile (0..=1, nearest rank), 0 when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        self.quantiles([q])[0]
    }

    /// (p50, p99, p99.9).
    pub fn percentiles(&self) -> (f64, f64, f64) {
        let [p50, p99, p999] = self.quantiles([0.5, 0.99, 0.999]);
        (p50, p99, p999)
    }

    /// Several quantiles (each 0..=1, nearest rank, in any order), 0 when empty, by selection
    /// on one copy: O(n), where a sort per quantile was O(n log n) three times. Nodes compute
    /// these for every status report with their state locked, and in lockstep the three sorts
    /// of a 400 s run's 40,000 latencies held a plant's steps for milliseconds each second.
    pub fn quantiles<const N: usize>(&self, qs: [f64; N]) -> [f64; N] {
        let mut out = [0.0; N];
        if self.values.is_empty() {
            return out;
        }
        let n = self.values.len();
        let rank_index = |q: f64| ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
        let mut order: [usize; N] = std::array::from_fn(|i| i);
        order.sort_by_key(|&i| rank_index(qs[i]));
        let mut buf = self.values.clone();
        // After selecting rank r, buf[r..] holds exactly the values of ranks r.., so each
        // higher rank is selected in what is left.
        let mut lo = 0;
        for i in order {
            let r = rank_index(qs[i]);
            let (_, value, _) = buf[lo..].select_nth_unstable_by(r - lo, |a, b| a.total_cmp(b));
            out[i] = *value;
            lo = r;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_ports_are_below_the_ephemeral_range_and_bindable() {
        assert_eq!(parse_port_range("32768\t60999\n"), Some((32768, 60999)));
        assert_eq!(parse_port_range("61000 32768"), None);
        assert_eq!(parse_port_range("1024"), None);
        assert_eq!(ports_below(32768), Some(10_000..32768));
        assert_eq!(
            ports_below(10_500),
            None,
            "too few ports below the range: use port 0"
        );
        let range = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
            .ok()
            .and_then(|t| parse_port_range(&t));
        let mut seen = std::collections::HashSet::new();
        for _ in 0..20 {
            let port = free_loopback_port().unwrap();
            if let Some(below) = range.and_then(|(low, _)| ports_below(low)) {
                assert!(below.contains(&port), "{port} is outside {below:?}");
            }
            std::net::TcpListener::bind(("127.0.0.1", port)).expect("the port is free");
            seen.insert(port);
        }
        assert!(seen.len() >= 15, "successive calls spread: {seen:?}");
    }

    #[test]
    fn default_config_builds() {
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        build_config(&args).unwrap();
        assert_eq!(
            args.to_cli_args(),
            vec!["--connect".to_string(), "tcp/127.0.0.1:7447".to_string()]
        );
    }

    #[test]
    fn quantiles() {
        let mut s = Samples::with_capacity(1000);
        for i in 1..=1000 {
            s.record(i as f64);
        }
        s.record(5.0); // beyond capacity
        assert_eq!(s.quantile(0.5), 500.0);
        assert_eq!(s.quantile(0.99), 990.0);
        assert_eq!(s.quantile(0.999), 999.0);
        assert_eq!(s.percentiles(), (500.0, 990.0, 999.0));
    }

    #[test]
    fn quantiles_by_selection_match_a_sort_in_any_order() {
        // Shuffled, with repeats, so selection and the sorted reference could disagree.
        let mut s = Samples::with_capacity(10_007);
        let mut x: u64 = 12345;
        let mut reference = Vec::new();
        for _ in 0..10_007 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let v = ((x >> 33) % 997) as f64 * 0.5;
            s.record(v);
            reference.push(v);
        }
        reference.sort_by(|a, b| a.total_cmp(b));
        let nearest_rank = |q: f64| {
            let r = ((q * reference.len() as f64).ceil() as usize).clamp(1, reference.len());
            reference[r - 1]
        };
        let qs = [0.999, 0.0, 0.5, 1.0, 0.99, 0.5, 0.25];
        let got = s.quantiles(qs);
        for (q, g) in qs.iter().zip(got) {
            assert_eq!(g, nearest_rank(*q), "q = {q}");
        }
        assert_eq!(Samples::with_capacity(4).quantiles([0.5, 0.99]), [0.0, 0.0]);
    }

    #[test]
    fn only_the_socket_directories_of_gone_processes_are_removed() {
        let parent = std::env::temp_dir().join(format!("lfc-stale-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&parent);
        std::fs::create_dir_all(&parent).unwrap();
        // Above the kernel's largest pid_max (2^22), so never a running process.
        let gone = 4_194_305u32;
        let me = std::process::id();
        // What a Zenoh listener leaves when its process is killed: the socket and its lock.
        let dead_socket = |dir: &std::path::Path| {
            std::fs::create_dir_all(dir).unwrap();
            drop(std::os::unix::net::UnixListener::bind(dir.join("plant-1.sock")).unwrap());
            std::fs::write(dir.join("plant-1.sock.lock"), "").unwrap();
        };
        let stale = parent.join(format!("lfc-{gone}-0-run"));
        dead_socket(&stale);
        let stale_empty = parent.join(format!("lfc-{gone}"));
        std::fs::create_dir_all(&stale_empty).unwrap();
        let with_a_file = parent.join(format!("lfc-{gone}-1-run"));
        dead_socket(&with_a_file);
        std::fs::write(with_a_file.join("notes.txt"), "mine").unwrap();
        let listening = parent.join(format!("lfc-{gone}-2-run"));
        std::fs::create_dir_all(&listening).unwrap();
        let _listener = std::os::unix::net::UnixListener::bind(listening.join("c.sock")).unwrap();
        let locked = parent.join(format!("lfc-{gone}-3-run"));
        dead_socket(&locked);
        let held = std::fs::File::open(locked.join("plant-1.sock.lock")).unwrap();
        // SAFETY: flock on a descriptor this test owns.
        assert_eq!(
            unsafe {
                libc::flock(
                    std::os::unix::io::AsRawFd::as_raw_fd(&held),
                    libc::LOCK_EX | libc::LOCK_NB,
                )
            },
            0
        );
        let alive = parent.join(format!("lfc-{me}-0-run"));
        dead_socket(&alive);
        let other_name = parent.join(format!("lfc-test-{gone}"));
        dead_socket(&other_name);

        assert_eq!(SocketDir::remove_stale(&parent, "lfc-"), 2);
        assert!(!stale.exists() && !stale_empty.exists());
        for kept in [&with_a_file, &listening, &locked, &alive, &other_name] {
            assert!(kept.exists(), "{} was removed", kept.display());
        }
        assert_eq!(SocketDir::remove_stale(&parent, "lfc-"), 0);
        std::fs::remove_dir_all(&parent).unwrap();
    }
}

/// The arguments every node binary takes: `--area I --config FILE` and the Zenoh options.
#[derive(clap::Args, Debug, Clone)]
pub struct NodeArgs {
    /// Area number, 1-based (as on the wire).
    #[arg(long)]
    pub area: usize,
    /// JSON node configuration written by the coordinator.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The body of a node binary: logging, signals, loading and checking the configuration, running
/// the node, and turning its outcome into the process exit code.
// Each closure is one step of a node's life that differs between the two binaries; a struct of
// them would only rename the arguments.
#[allow(clippy::too_many_arguments)]
pub fn node_main<C, O: std::fmt::Debug>(
    binary: &str,
    log_target: &str,
    args: &NodeArgs,
    load: impl FnOnce(&std::path::Path) -> anyhow::Result<C>,
    config_area: impl FnOnce(&C) -> usize,
    scheduling: impl FnOnce(&C) -> sched::Scheduling,
    run: impl FnOnce(&C, &ZenohArgs) -> anyhow::Result<O>,
    exit_code: impl FnOnce(&O) -> i32,
) -> std::process::ExitCode {
    use std::process::ExitCode;
    init_tracing(log_target);
    install_signal_handlers();
    let config = match load(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{binary}: {e:#}");
            return ExitCode::from(1);
        }
    };
    let index = config_area(&config);
    if args.area != index + 1 {
        eprintln!(
            "{binary}: --area {} does not match the config file {} (`area_index` {index} = area {})",
            args.area,
            args.config.display(),
            index + 1
        );
        return ExitCode::from(1);
    }
    // Before the session exists, so that its threads inherit the class.
    match sched::apply(scheduling(&config)) {
        Ok(policy) => tracing::info!(
            "scheduling class: {} (priority {})",
            policy.name(),
            policy.priority
        ),
        Err(e) => {
            eprintln!("{binary} area {}: {e}", args.area);
            return ExitCode::from(1);
        }
    }
    match run(&config, &args.zenoh) {
        Ok(outcome) => {
            let code = exit_code(&outcome);
            if code != 0 {
                eprintln!("{binary} area {}: {outcome:?}", args.area);
            }
            ExitCode::from(code as u8)
        }
        Err(e) => {
            eprintln!("{binary} area {}: {e:#}", args.area);
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod node_timing_tests {
    use super::node_timing_problem;

    #[test]
    fn node_timing_fields_outside_their_ranges_are_named() {
        assert_eq!(node_timing_problem(0.01, 60.0), None);
        assert_eq!(node_timing_problem(1.0, 1e6), None);
        for (step_s, startup_timeout_s, field) in [
            (-1.0, 60.0, "step_s"),
            (0.0, 60.0, "step_s"),
            (f64::NAN, 60.0, "step_s"),
            (2.0, 60.0, "step_s"),
            (0.01, 1e300, "startup_timeout_s"),
            (0.01, 0.0, "startup_timeout_s"),
            (0.01, f64::INFINITY, "startup_timeout_s"),
        ] {
            let problem = node_timing_problem(step_s, startup_timeout_s).unwrap_or_default();
            assert!(
                problem.contains(&format!("`{field}`")) && problem.contains("allowed range"),
                "{step_s} {startup_timeout_s}: {problem:?}"
            );
        }
    }
}
