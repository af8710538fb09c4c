//! Child processes for tests, bounded in time and never outliving the test: [`Guard`] kills a
//! child's whole process group and reaps it when dropped (also when the test panics), and
//! [`output_within`] is `Command::output` with a deadline. Shared by the end-to-end tests
//! (`lfc-tests`) and the crates' own integration tests, which cannot depend on `lfc-tests`
//! (it depends on them).

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Output, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A child that is killed (its whole process group) and reaped when dropped.
pub struct Guard(pub Option<Child>);

impl Guard {
    pub fn spawn(cmd: &mut Command) -> Guard {
        cmd.process_group(0);
        Guard(Some(cmd.spawn().expect("spawn")))
    }

    pub fn pid(&self) -> u32 {
        self.0.as_ref().unwrap().id()
    }

    /// Waits up to `limit`; on timeout kills the group and panics. The child's pipes are read
    /// while it runs: a child writing more than a pipe holds (64 KiB: a 16-area summary is
    /// about 74 KB) would otherwise block on it and never exit.
    pub fn wait_bounded(&mut self, limit: Duration) -> Output {
        fn drain(pipe: Option<impl Read + Send + 'static>) -> Option<JoinHandle<Vec<u8>>> {
            pipe.map(|mut p| {
                std::thread::spawn(move || {
                    let mut bytes = Vec::new();
                    let _ = p.read_to_end(&mut bytes);
                    bytes
                })
            })
        }
        let deadline = Instant::now() + limit;
        let child = self.0.as_mut().unwrap();
        let stdout = drain(child.stdout.take());
        let stderr = drain(child.stderr.take());
        let status = loop {
            let child = self.0.as_mut().unwrap();
            if let Some(status) = child.try_wait().expect("try_wait") {
                break status;
            }
            if Instant::now() > deadline {
                self.kill();
                panic!("command did not finish within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        // A process the child left behind may still hold its pipes open: bounded too, and
        // its group is killed then.
        let mut collect = |reader: Option<JoinHandle<Vec<u8>>>, which: &str| {
            let Some(reader) = reader else {
                return Vec::new();
            };
            while !reader.is_finished() {
                if Instant::now() > deadline + Duration::from_secs(10) {
                    self.kill();
                    panic!(
                        "the child exited but its {which} stayed open (a process it left behind?)"
                    );
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            reader.join().expect("pipe reader")
        };
        let stdout = collect(stdout, "stdout");
        let stderr = collect(stderr, "stderr");
        self.0 = None;
        Output {
            status,
            stdout,
            stderr,
        }
    }

    pub fn kill(&mut self) {
        if let Some(mut c) = self.0.take() {
            // SAFETY: signalling the process group we created for this child.
            unsafe {
                libc::kill(-(c.id() as i32), libc::SIGKILL);
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `cmd.output()` within `limit`: the child's stdout and stderr are captured (stdin is null),
/// and on timeout its process group is killed and the call panics. `Err` only when it cannot be
/// started (a missing program, say), for tests that skip then.
pub fn output_within(cmd: &mut Command, limit: Duration) -> std::io::Result<Output> {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    let child = cmd.spawn()?;
    Ok(Guard(Some(child)).wait_bounded(limit))
}
