//! Starting node processes and making sure none outlives the run.
//!
//! Every child gets `PR_SET_PDEATHSIG = SIGKILL`, so even a coordinator killed with SIGKILL
//! takes its children with it; [`Children`] stops the rest on every exit path (success, error,
//! Ctrl-C, panic) through `Drop`: SIGTERM, a grace period, then SIGKILL, and always `wait`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Zenoh runtime layout that hands work to the tx thread instead of waking other pools.
pub const ZENOH_RUNTIME_HANDOVER: &str =
    "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))";

/// One spawned node.
pub struct NodeProcess {
    pub name: String,
    pub role: &'static str,
    /// 1-based area.
    pub area: usize,
    pub child: Child,
    pub exit: Option<ExitStatus>,
    pub log: PathBuf,
}

#[derive(Default)]
pub struct Children {
    pub nodes: Vec<NodeProcess>,
}

impl Children {
    /// Spawns `program args`, logging stdout and stderr to `log`.
    pub fn spawn(
        &mut self,
        name: &str,
        role: &'static str,
        area: usize,
        program: &Path,
        args: &[String],
        log: &Path,
    ) -> std::io::Result<u32> {
        let out = std::fs::File::create(log)?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(program);
        if std::env::var_os("ZENOH_RUNTIME").is_none() {
            // Fewer thread hand-offs per message (shared/notes/zenoh-facts.md): on this kind of
            // VM it cut the realtime measurement-to-command p50 from about 18 ms to 2 ms at
            // speed factor 20. An explicit ZENOH_RUNTIME in the environment wins.
            cmd.env("ZENOH_RUNTIME", ZENOH_RUNTIME_HANDOVER);
        }
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err));
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // SAFETY: prctl is async-signal-safe and touches only the child being created.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let child = cmd.spawn().map_err(|e| {
            std::io::Error::new(e.kind(), format!("starting {}: {e}", program.display()))
        })?;
        let pid = child.id();
        self.nodes.push(NodeProcess {
            name: name.to_string(),
            role,
            area,
            child,
            exit: None,
            log: log.to_path_buf(),
        });
        Ok(pid)
    }

    /// Collects exit statuses of children that have ended; returns the names of those that
    /// ended since the last call.
    pub fn poll(&mut self) -> Vec<(String, ExitStatus)> {
        let mut ended = Vec::new();
        for n in &mut self.nodes {
            if n.exit.is_none() {
                if let Ok(Some(status)) = n.child.try_wait() {
                    n.exit = Some(status);
                    ended.push((n.name.clone(), status));
                }
            }
        }
        ended
    }

    /// Polls until every child has exited or `limit` has passed; true when all have exited.
    fn wait_all_exited(&mut self, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        loop {
            self.poll();
            if self.nodes.iter().all(|n| n.exit.is_some()) {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits up to `grace` for every child to exit on its own, then SIGTERM, then SIGKILL.
    pub fn stop_all(&mut self, grace: Duration) {
        if self.wait_all_exited(grace) {
            return;
        }
        for n in self.nodes.iter().filter(|n| n.exit.is_none()) {
            // SAFETY: plain kill(2) on a child we own and have not reaped.
            unsafe {
                libc::kill(n.child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        if self.wait_all_exited(Duration::from_secs(2)) {
            return;
        }
        for n in &mut self.nodes {
            if n.exit.is_none() {
                let _ = n.child.kill();
                n.exit = n.child.wait().ok();
            }
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop_all(Duration::from_millis(500));
    }
}

/// Where the node binaries are: `--bin-dir`, else next to this executable.
pub fn node_binary(bin_dir: Option<&Path>, name: &str) -> PathBuf {
    let dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from(".")),
    };
    dir.join(name)
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_local_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}
