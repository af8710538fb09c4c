//! The recorded time series of one run, shared by the simulator, the distributed runtime, the
//! CSV writer, the indices and the plots.

use plant_node::model::{state_index, STATE_DIM};

/// One area's samples, one entry per step `k` at time `k * step_s` (k = 0..=steps).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AreaTrace {
    /// The seven states x_i(k), in `state_index` order.
    pub states: Vec<[f64; STATE_DIM]>,
    /// The command mu_i(k) applied over [k, k+1) (the last sample repeats the previous one).
    pub command_pu: Vec<f64>,
    pub load_pu: Vec<f64>,
    pub pv_input_pu: Vec<f64>,
    pub wind_input_pu: Vec<f64>,
}

impl AreaTrace {
    pub fn with_capacity(n: usize) -> Self {
        AreaTrace {
            states: Vec::with_capacity(n),
            command_pu: Vec::with_capacity(n),
            load_pu: Vec::with_capacity(n),
            pv_input_pu: Vec::with_capacity(n),
            wind_input_pu: Vec::with_capacity(n),
        }
    }

    pub fn frequency(&self) -> impl Iterator<Item = f64> + '_ {
        self.states.iter().map(|x| x[state_index::FREQUENCY])
    }

    pub fn tie_line(&self) -> impl Iterator<Item = f64> + '_ {
        self.states.iter().map(|x| x[state_index::TIE_LINE])
    }
}

/// A whole run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunTrace {
    pub scenario: String,
    pub controller: String,
    pub step_s: f64,
    pub time_s: Vec<f64>,
    pub areas: Vec<AreaTrace>,
    /// Per area: what the channels and the nodes' fallbacks did (empty when not known).
    pub network: Vec<AreaNetwork>,
}

/// One area's channel counters and fallbacks over a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AreaNetwork {
    /// Received channels, indexed by `proto::ChannelKind` (frequency summed over neighbours).
    pub channels: [proto::ChannelCounters; proto::CHANNEL_KINDS],
    /// Plant: steps stepped with the mu = 0 fallback after a command timeout.
    pub fallback_steps: u64,
    /// Plant: (first step, end step exclusive or None while it lasted to the end).
    pub fallback_episodes: Vec<(u64, Option<u64>)>,
    /// Controller: steps answered with a stale measurement (held or extrapolated).
    pub stale_steps: u64,
    pub stale_spells: u64,
    /// Controller: steps answered before any measurement had arrived.
    pub steps_without_data: u64,
}

impl RunTrace {
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}
