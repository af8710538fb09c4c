//! A run's results rebuilt from its recording (`coordinator report RUN.mcap`): the scenario
//! from the recording's metadata, the time series from the plants' recorded measurements,
//! then the same trace, indices, summary, CSV and plots as the live run.
//!
//! Why: the recording is the one file that survives anything (it is flushed as the run goes,
//! and a killed coordinator leaves it readable up to its last flush), so a run whose
//! coordinator died, or one recorded on another machine, still gets its results. The trace is
//! built by [`crate::trace::rebuild_areas`], the live run's own code, so a finished lockstep
//! recording gives the live run's CSV byte for byte.

use std::path::{Path, PathBuf};

use controller_node::{ControllerConfig, ControllerKind};
use mcap::read::Options as ReadOptions;
use proto::keys::{parse_key_with_run, KeyKind};
use proto::CommandStatus;
use serde::Deserialize;

use crate::record::{RUN_METADATA_NAME, SCENARIO_METADATA_NAME};
use crate::scenario::{Scenario, ScenarioError};
use crate::trace::RunTrace;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP recording: {source}")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path} has no `{record}` metadata record with `{field}`: not a recording of `coordinator run`")]
    MissingMetadata {
        path: PathBuf,
        record: &'static str,
        field: &'static str,
    },
    #[error("{path}: the recorded scenario does not load: {source}")]
    Scenario {
        path: PathBuf,
        // Boxed: a ScenarioError is large, and every Result of this module carries the enum.
        source: Box<ScenarioError>,
    },
    #[error("{path}: the recorded controller `{name}` is none of gitsmc, pi, none, mixed")]
    Controller { path: PathBuf, name: String },
    #[error("{path} holds no measurement of any area: nothing to rebuild")]
    NoMeasurements { path: PathBuf },
}

/// A run rebuilt from its recording.
#[derive(Debug)]
pub struct Replayed {
    /// The scenario as the run resolved it (`scenario.resolved.toml`'s text, from the
    /// recording's metadata).
    pub scenario: Scenario,
    /// The run's controllers: the scenario's `[controller]` with the recorded kind on every
    /// area, or as written when the run was `mixed` (which only the scenario's own areas make).
    pub controller: ControllerConfig,
    /// `lockstep` or `realtime`.
    pub mode: String,
    pub trace: RunTrace,
    /// The file had its footer: the recorder finished it.
    pub finished: bool,
    /// Measurements used, per area.
    pub measurements_per_area: Vec<u64>,
    /// Measurement messages that were not usable: not JSON of a measurement, an area outside
    /// the scenario, a step past its end.
    pub skipped: u64,
    /// Where the streaming read stopped early (an unfinished file's cut-off).
    pub read_error: Option<String>,
}

/// The fields of a recorded measurement the trace needs (the JSON has more).
#[derive(Deserialize)]
struct RecordedMeasurement {
    header: RecordedHeader,
    /// `null` where the value was not finite (JSON has no NaN).
    state: Vec<Option<f64>>,
    applied_command_pu: Option<f64>,
    command_status: String,
}

/// The counters of a recorded node status the channel figures need (`counters.channels` is an
/// object keyed by channel name, as `crate::record` writes it).
#[derive(Deserialize)]
struct RecordedStatus {
    counters: RecordedCounters,
}

#[derive(Deserialize)]
struct RecordedCounters {
    fallbacks: u64,
    fallback_episodes: u64,
    channels: std::collections::BTreeMap<String, proto::ChannelCounters>,
}

impl RecordedCounters {
    fn node_counters(&self) -> proto::NodeCounters {
        let mut c = proto::NodeCounters {
            fallbacks: self.fallbacks,
            fallback_episodes: self.fallback_episodes,
            ..Default::default()
        };
        for kind in proto::ChannelKind::ALL {
            if let Some(counters) = self.channels.get(kind.name()) {
                c.channels[kind.index()] = *counters;
            }
        }
        c
    }
}

#[derive(Deserialize)]
struct RecordedHeader {
    area: u16,
    step: u64,
}

/// Reads `path` and rebuilds its run.
pub fn replay(path: &Path) -> Result<Replayed, ReplayError> {
    let buf = std::fs::read(path).map_err(|source| ReplayError::Read {
        path: path.to_owned(),
        source,
    })?;
    let not_mcap = |source| ReplayError::NotMcap {
        path: path.to_owned(),
        source,
    };
    if !buf.starts_with(mcap::MAGIC) {
        return Err(not_mcap(mcap::McapError::BadMagic));
    }
    let finished = mcap::read::footer(&buf).is_ok() && mcap::Summary::read(&buf).is_ok();
    let options = if finished {
        Default::default()
    } else {
        ReadOptions::IgnoreEndMagic.into()
    };
    let mut metadata = std::collections::BTreeMap::new();
    for record in mcap::read::LinearReader::new_with_options(&buf, options).map_err(not_mcap)? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => {
                metadata.insert(m.name, m.metadata);
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let field = |record: &'static str, field: &'static str| {
        metadata
            .get(record)
            .and_then(|r| r.get(field))
            .cloned()
            .ok_or(ReplayError::MissingMetadata {
                path: path.to_owned(),
                record,
                field,
            })
    };
    let toml = field(SCENARIO_METADATA_NAME, "toml")?;
    let controller_name = field(RUN_METADATA_NAME, "controller")?;
    let mode = field(RUN_METADATA_NAME, "mode")?;
    let source = format!("{} (recorded scenario)", path.display());
    let scenario =
        Scenario::from_str(&toml, &source, &[]).map_err(|source| ReplayError::Scenario {
            path: path.to_owned(),
            source: Box::new(source),
        })?;
    let controller = if controller_name == controller_node::laws::MIXED_LABEL {
        scenario.file.controller.clone()
    } else {
        let kind =
            ControllerKind::from_name(&controller_name).ok_or_else(|| ReplayError::Controller {
                path: path.to_owned(),
                name: controller_name.clone(),
            })?;
        scenario.file.controller.uniform(kind)
    };

    let n = scenario.area_count();
    let steps = scenario.steps;
    let mut states = vec![vec![None; steps as usize + 1]; n];
    let mut applied = vec![vec![None; steps as usize + 1]; n];
    let mut last_step_seen = vec![None::<u64>; n];
    let mut measurements_per_area = vec![0u64; n];
    let mut skipped = 0u64;
    let mut read_error = None;
    let mut plant_status: Vec<Option<proto::NodeCounters>> = vec![None; n];
    let mut controller_status: Vec<Option<proto::NodeCounters>> = vec![None; n];
    for message in mcap::MessageStream::new_with_options(&buf, options).map_err(not_mcap)? {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                read_error = Some(e.to_string());
                break;
            }
        };
        let area = match parse_key_with_run(&message.channel.topic) {
            Some((_, KeyKind::Measurement { area })) => area,
            Some((_, KeyKind::Status { role, index })) => {
                // The newest wins: a node's last status (its final one, in a finished run)
                // holds its counters over the whole run.
                let slot = match role {
                    proto::Role::Plant => &mut plant_status,
                    proto::Role::Controller => &mut controller_status,
                    _ => continue,
                };
                if let Some(i) = usize::from(index).checked_sub(1).filter(|i| *i < n) {
                    if let Ok(s) = serde_json::from_slice::<RecordedStatus>(&message.data) {
                        slot[i] = Some(s.counters.node_counters());
                    }
                }
                continue;
            }
            _ => continue,
        };
        let Ok(m) = serde_json::from_slice::<RecordedMeasurement>(&message.data) else {
            skipped += 1;
            continue;
        };
        let (i, k) = (area as usize - 1, m.header.step as usize);
        if m.header.area != area || i >= n || k > steps as usize || m.state.len() != 7 {
            skipped += 1;
            continue;
        }
        let mut x = [0.0; 7];
        for (slot, v) in x.iter_mut().zip(&m.state) {
            *slot = v.unwrap_or(f64::NAN);
        }
        let status = match m.command_status.as_str() {
            "Held" => CommandStatus::Held,
            "Fallback" => CommandStatus::Fallback,
            _ => CommandStatus::Fresh,
        };
        crate::trace::note_measurement(
            &mut states,
            &mut applied,
            &mut last_step_seen,
            i,
            k,
            x,
            m.applied_command_pu.unwrap_or(f64::NAN),
            status,
        );
        measurements_per_area[i] += 1;
    }
    if measurements_per_area.iter().all(|c| *c == 0) {
        return Err(ReplayError::NoMeasurements {
            path: path.to_owned(),
        });
    }
    let areas = crate::trace::rebuild_areas(
        &scenario.disturbances,
        &states,
        &applied,
        &last_step_seen,
        steps,
    );
    let len = areas.first().map_or(0, |a| a.states.len());
    let trace = RunTrace {
        scenario: scenario.name().to_string(),
        controller: controller.label(n),
        area_controllers: crate::sim::kind_names(&controller, n),
        step_s: scenario.step_s(),
        time_s: (0..len).map(|k| k as f64 * scenario.step_s()).collect(),
        areas,
        // From the nodes' last recorded status reports, where every node of the run has one.
        network: plant_status
            .iter()
            .zip(&controller_status)
            .zip(&applied)
            .map(|((p, c), applied)| {
                Some(crate::trace::area_network(
                    p.as_ref()?,
                    c.as_ref()?,
                    applied,
                ))
            })
            .collect::<Option<Vec<_>>>()
            .unwrap_or_default(),
    };
    Ok(Replayed {
        scenario,
        controller,
        mode,
        trace,
        finished,
        measurements_per_area,
        skipped,
        read_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{Recorder, RunMetadata};

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lfc-replay-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn paper_toml() -> String {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        std::fs::read_to_string(path).unwrap()
    }

    #[test]
    fn what_is_not_a_recording_of_a_run_is_refused_by_name() {
        let dir = temp("refused");
        let text = dir.join("not.mcap");
        std::fs::write(&text, "time_s,value\n").unwrap();
        let e = replay(&text).unwrap_err();
        assert!(matches!(e, ReplayError::NotMcap { .. }), "{e}");
        assert!(e.to_string().contains("not.mcap"), "{e}");

        let metadata = |extra: Vec<(&str, &str)>, toml: String| RunMetadata {
            run_id: "r".into(),
            scenario_name: "paper".into(),
            scenario_toml: toml,
            software_version: "0".into(),
            mode: "lockstep".into(),
            extra: extra
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        };
        let write = |name: &str, m: RunMetadata| {
            let path = dir.join(name);
            Recorder::create(&path, m).unwrap().finish().unwrap();
            path
        };
        // No controller named: not what `coordinator run` writes.
        let e = replay(&write("bare.mcap", metadata(vec![], paper_toml()))).unwrap_err();
        assert!(
            e.to_string()
                .contains("no `lfc.run` metadata record with `controller`"),
            "{e}"
        );
        let e = replay(&write(
            "odd.mcap",
            metadata(vec![("controller", "lqr")], paper_toml()),
        ))
        .unwrap_err();
        assert!(e.to_string().contains("`lqr`"), "{e}");
        let e = replay(&write(
            "bad-scenario.mcap",
            metadata(vec![("controller", "pi")], "name = 3".into()),
        ))
        .unwrap_err();
        assert!(matches!(e, ReplayError::Scenario { .. }), "{e}");
        // A run that recorded nothing yet.
        let e = replay(&write(
            "empty.mcap",
            metadata(vec![("controller", "pi")], paper_toml()),
        ))
        .unwrap_err();
        assert!(matches!(e, ReplayError::NoMeasurements { .. }), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
