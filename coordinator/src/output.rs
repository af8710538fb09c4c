//! Where results go: files whose errors name the path, and a stdout that tolerates a closed pipe.
//!
//! A bare `?` on `fs::write` reports `Is a directory (os error 21)` with no hint of which of a
//! dozen result files it was; every result file goes through [`write_file`] instead.
//!
//! `println!` panics when stdout is a pipe whose reader left (`coordinator simulate ... | head
//! -1`). SIGPIPE cannot simply be restored to its default action, since the coordinator also
//! writes to sockets, where a peer that left must be an error and not a kill. [`stdout`] (and
//! [`outln!`](crate::outln) / [`out!`](crate::out)) drop what a closed pipe can no longer take:
//! the result files are written before anything is printed, and the command's exit status
//! stays what its work decided.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// `fs::write`, the error naming the path.
pub fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, contents).with_context(|| format!("writing {}", path.display()))
}

/// `fs::create_dir_all`, the error naming the path.
pub fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).with_context(|| format!("creating {}", path.display()))
}

/// Writes `text` to stdout and flushes; a closed pipe is not an error, anything else is.
pub fn stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}

/// `println!` through [`stdout`]: `?`s the error, so only in functions returning
/// `anyhow::Result`.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::output::stdout("\n")?
    };
    ($($arg:tt)*) => {
        $crate::output::stdout(&format!("{}\n", format_args!($($arg)*)))?
    };
}

/// `print!` through [`stdout`].
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::stdout(&format!($($arg)*))?
    };
}

/// `1 run`, `2 runs`: a count with its noun in the right number.
pub fn count(n: impl Into<u64>, one: &str, many: &str) -> String {
    let n = n.into();
    format!("{n} {}", if n == 1 { one } else { many })
}

/// Decimals that show multiples of `resolution` exactly (0.01 -> 2, 0.005 -> 3, 1 -> 0): a
/// time on a 0.01 s step grid prints as `9.29`, not `9.29000000000002`.
pub fn decimals_for(resolution: f64) -> usize {
    (0..=9)
        .find(|&d| {
            let scaled = resolution * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() <= 1e-9 * scaled.abs().max(1.0)
        })
        .unwrap_or(9)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_decimals() {
        assert_eq!(count(1u64, "run", "runs"), "1 run");
        assert_eq!(count(0u64, "run", "runs"), "0 runs");
        assert_eq!(count(121u64, "run", "runs"), "121 runs");
        assert_eq!(decimals_for(0.01), 2);
        assert_eq!(decimals_for(0.005), 3);
        assert_eq!(decimals_for(1.0), 0);
        assert_eq!(decimals_for(0.1), 1);
        assert_eq!(
            format!("{:.*}", decimals_for(0.01), 9.29000000000002),
            "9.29"
        );
    }

    #[test]
    fn a_result_file_or_directory_that_cannot_be_made_is_named() {
        let dir = std::env::temp_dir().join(format!("lfc-output-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // A directory where the file should go: the audit's `Is a directory (os error 21)`.
        let target = dir.join("sweep.csv");
        std::fs::create_dir_all(&target).unwrap();
        let msg = format!("{:#}", write_file(&target, "x").unwrap_err());
        assert!(
            msg.starts_with(&format!("writing {}: ", target.display())),
            "{msg}"
        );
        // A file where a directory should go (`--out` under a file).
        let file = dir.join("file");
        std::fs::write(&file, "").unwrap();
        let out = file.join("results");
        let msg = format!("{:#}", create_dir(&out).unwrap_err());
        assert!(
            msg.starts_with(&format!("creating {}: ", out.display())),
            "{msg}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
