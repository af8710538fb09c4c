//! Where a result came from: the `provenance` object of every summary (`lfc-summary/1`) and of
//! the sweep, margin, Monte Carlo and compare results, so that a file found later says which
//! build, which command and which `--set` made it.

use std::sync::OnceLock;

use serde::Serialize;

use crate::scenario::Scenario;

/// The same fields in every output (README.md, "Provenance of results").
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Provenance {
    /// The coordinator crate's version.
    pub version: &'static str,
    /// The commit the binary was built from ("unknown" outside a git checkout; build.rs).
    pub git_commit: &'static str,
    /// Whether the built sources differed from that commit (null when unknown).
    pub git_dirty: Option<bool>,
    /// The command line, program name first.
    pub command_line: Vec<String>,
    /// When the command started, UTC, RFC 3339 (`2026-12-22T10:04:05Z`).
    pub started_utc: String,
    /// The `--set` overrides the scenario file was loaded with, in order: with the file they
    /// give the scenario every run of this output started from.
    pub overrides: Vec<String>,
    /// `disturbances.noise.seed`, present where the noise is enabled.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_seed: Option<u64>,
}

pub const GIT_COMMIT: &str = env!("LFC_GIT_COMMIT");

pub fn git_dirty() -> Option<bool> {
    match env!("LFC_GIT_DIRTY") {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

static STARTED: OnceLock<String> = OnceLock::new();

/// Fixes the start time; `main` calls it first so that a long experiment records when it
/// began, not when its result was written. Later calls change nothing.
pub fn mark_start() {
    started_utc();
}

/// The start time (the first call's time where [`mark_start`] was not called).
pub fn started_utc() -> &'static str {
    STARTED.get_or_init(|| rfc3339_utc(time::OffsetDateTime::now_utc()))
}

/// RFC 3339 in UTC to the second. By hand from the `time` crate's fields, which the build has
/// anyway (deploy-config), rather than enabling its formatting feature for one string.
pub fn rfc3339_utc(t: time::OffsetDateTime) -> String {
    let t = t.to_offset(time::UtcOffset::UTC);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second()
    )
}

impl Provenance {
    /// The provenance of results computed from `scenario` in this process.
    pub fn of(scenario: &Scenario) -> Provenance {
        let noise = &scenario.file.disturbances.noise;
        Provenance {
            version: env!("CARGO_PKG_VERSION"),
            git_commit: GIT_COMMIT,
            git_dirty: git_dirty(),
            command_line: std::env::args().collect(),
            started_utc: started_utc().to_string(),
            overrides: scenario.overrides.clone(),
            noise_seed: noise.enabled.then_some(noise.seed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_is_utc_to_the_second() {
        let t = time::OffsetDateTime::from_unix_timestamp(1_798_020_245).unwrap();
        assert_eq!(rfc3339_utc(t), "2026-12-23T10:04:05Z");
        let east = t.to_offset(time::UtcOffset::from_hms(5, 30, 0).unwrap());
        assert_eq!(rfc3339_utc(east), "2026-12-23T10:04:05Z");
    }

    #[test]
    fn the_build_names_a_commit_or_says_unknown() {
        assert!(
            GIT_COMMIT == "unknown"
                || (GIT_COMMIT.len() >= 40 && GIT_COMMIT.chars().all(|c| c.is_ascii_hexdigit())),
            "{GIT_COMMIT}"
        );
        if GIT_COMMIT == "unknown" {
            assert_eq!(git_dirty(), None);
        }
    }
}
