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

/// The CPUs this process may run on (its affinity mask: taskset, cgroups), in order.
pub fn allowed_cpus() -> Vec<usize> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_getaffinity fills the set it is given; CPU_ISSET only reads it.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) }
            == 0
        {
            return (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
                .collect();
        }
    }
    Vec::new()
}

/// Makes the child of `cmd` (and whatever it starts) run on CPU `cpu` only.
pub fn pin_command(cmd: &mut Command, cpu: usize) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // Built before the fork: the closure below only makes a syscall.
        // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it (callers pass CPUs the
        // kernel reported, below CPU_SETSIZE).
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        unsafe { libc::CPU_SET(cpu, &mut set) };
        // SAFETY: sched_setaffinity is async-signal-safe and touches only the child.
        unsafe {
            cmd.pre_exec(move || {
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (cmd, cpu);
}

/// The CPU of each area's node pair under `cpu_affinity = "areas"`: contiguous blocks of areas
/// over `cpus` (areas 1-2 on the first and 3-4 on the second of two CPUs); all None when there
/// are fewer than two CPUs to spread over.
pub fn area_cpus(areas: usize, cpus: &[usize]) -> Vec<Option<usize>> {
    if cpus.len() < 2 {
        return vec![None; areas];
    }
    (0..areas)
        .map(|i| Some(cpus[i * cpus.len() / areas.max(1)]))
        .collect()
}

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
    /// `cpu`: the one CPU the child may run on (None: wherever the scheduler likes).
    #[allow(clippy::too_many_arguments)]
    pub fn spawn(
        &mut self,
        name: &str,
        role: &'static str,
        area: usize,
        program: &Path,
        args: &[String],
        log: &Path,
        cpu: Option<usize>,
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
        if let Some(c) = cpu {
            pin_command(&mut cmd, c);
        }
        let child = cmd.spawn().map_err(|e| {
            let pinned = cpu.map_or(String::new(), |c| {
                format!(" (pinned to CPU {c} by runtime.cpu_affinity = \"areas\")")
            });
            std::io::Error::new(
                e.kind(),
                format!("starting {}{pinned}: {e}", program.display()),
            )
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn areas_split_into_contiguous_blocks_over_the_cpus() {
        assert_eq!(
            area_cpus(4, &[0, 1]),
            vec![Some(0), Some(0), Some(1), Some(1)]
        );
        assert_eq!(area_cpus(3, &[2, 5]), vec![Some(2), Some(2), Some(5)]);
        assert_eq!(
            area_cpus(4, &(0..16).collect::<Vec<_>>()),
            vec![Some(0), Some(4), Some(8), Some(12)]
        );
        let sixteen = area_cpus(16, &[0, 1]);
        assert_eq!(sixteen.iter().filter(|c| **c == Some(0)).count(), 8);
        assert_eq!(sixteen.iter().filter(|c| **c == Some(1)).count(), 8);
        // One CPU: nothing to spread over, nothing pinned.
        assert_eq!(area_cpus(4, &[3]), vec![None; 4]);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_pinned_child_runs_on_its_cpu_only() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty(), "this process has no CPUs?");
        let cpu = *cpus.last().unwrap();
        let dir = std::env::temp_dir().join(format!("lfc-pin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("child.log");
        let mut children = Children::default();
        children
            .spawn(
                "probe",
                "probe",
                1,
                Path::new("/bin/sh"),
                &[
                    "-c".into(),
                    "grep Cpus_allowed_list /proc/self/status".into(),
                ],
                &log,
                Some(cpu),
            )
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while children.nodes[0].exit.is_none() && Instant::now() < deadline {
            children.poll();
            std::thread::sleep(Duration::from_millis(10));
        }
        children.stop_all(Duration::from_secs(1));
        let out = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(
            out.split_whitespace().last(),
            Some(cpu.to_string().as_str()),
            "{out}"
        );
    }
}
