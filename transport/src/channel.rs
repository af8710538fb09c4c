//! Emulated channel impairments: delay, jitter, loss (Bernoulli or Gilbert-Elliott), duplication
//! and reordering, applied by the *receiving* node to each data channel, plus the rule that a
//! message is never applied twice or backwards.
//!
//! Pure and synchronous (no Zenoh, no I/O): the in-process simulator and the networked nodes
//! run the same [`Channel`] code on the same inputs. The fate of a message is a pure function of
//! (seed, link, channel kind, message index), except the Gilbert-Elliott state, which advances
//! once per index in index order. The index is the step the message belongs to, so a lockstep
//! run and `coordinator simulate` drop, delay and duplicate exactly the same messages.
//!
//! Time is counted in *ticks* chosen by the caller: steps in lockstep and in-process runs (a
//! delay of d seconds becomes ceil(d / step_s) steps), wall-clock nanoseconds in real time (a
//! delay of d simulated seconds becomes d / speed_factor wall seconds).

use proto::{ChannelCounters, ChannelKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// SplitMix64 finaliser: a good 64-bit mix, used as a counter-based generator.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// 53 random bits into the open interval (0, 1).
pub fn unit_open(bits: u64) -> f64 {
    ((bits >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// A uniform number in (0, 1) determined by its four coordinates.
pub fn unit_interval(seed: u64, a: u64, b: u64, index: u64) -> f64 {
    unit_open(splitmix64(
        seed ^ splitmix64(a ^ splitmix64(b ^ splitmix64(index))),
    ))
}

/// Shape of the random part of the delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JitterKind {
    /// delay_s + U[0, jitter_s)
    #[default]
    Uniform,
    /// delay_s + N(0, jitter_s^2), clipped at zero
    Normal,
}

/// Which loss model `loss_probability` (or the `ge_*` fields) parameterise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LossKind {
    /// Independent loss with `loss_probability`.
    #[default]
    Bernoulli,
    /// Two-state Markov chain (good/bad), one transition per message.
    GilbertElliott,
}

/// One channel's impairment. All fields default to "no impairment"; times are simulated seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChannelSpec {
    /// Fixed one-way delay added to every message (s).
    pub delay_s: f64,
    pub jitter: JitterKind,
    /// Uniform: width of the extra delay; normal: its standard deviation (s).
    pub jitter_s: f64,
    pub loss: LossKind,
    /// Bernoulli loss probability, in [0, 1].
    pub loss_probability: f64,
    /// Gilbert-Elliott: probability of going from the good to the bad state per message.
    pub ge_good_to_bad: f64,
    /// Gilbert-Elliott: probability of going from the bad to the good state per message.
    pub ge_bad_to_good: f64,
    /// Gilbert-Elliott: loss probability in the good state.
    pub ge_loss_good: f64,
    /// Gilbert-Elliott: loss probability in the bad state.
    pub ge_loss_bad: f64,
    /// Probability that a message arrives twice.
    pub duplicate_probability: f64,
    /// How much later the copy arrives (s).
    pub duplicate_delay_s: f64,
    /// Probability that a message is held back by `reorder_delay_s` extra, so that later ones
    /// overtake it.
    pub reorder_probability: f64,
    pub reorder_delay_s: f64,
    pub seed: u64,
}

impl Default for ChannelSpec {
    fn default() -> Self {
        ChannelSpec {
            delay_s: 0.0,
            jitter: JitterKind::Uniform,
            jitter_s: 0.0,
            loss: LossKind::Bernoulli,
            loss_probability: 0.0,
            ge_good_to_bad: 0.0,
            ge_bad_to_good: 1.0,
            ge_loss_good: 0.0,
            ge_loss_bad: 1.0,
            duplicate_probability: 0.0,
            duplicate_delay_s: 0.01,
            reorder_probability: 0.0,
            reorder_delay_s: 0.03,
            seed: 1,
        }
    }
}

/// A field of a [`ChannelSpec`] outside its allowed range: (field name, what is allowed).
#[derive(Debug, Clone, PartialEq)]
pub struct SpecError {
    pub field: &'static str,
    pub message: String,
}

impl ChannelSpec {
    /// True when the channel passes every message through unchanged.
    pub fn is_transparent(&self) -> bool {
        self.delay_s == 0.0
            && self.jitter_s == 0.0
            && self.loss_rate_bound() == 0.0
            && self.duplicate_probability == 0.0
            && self.reorder_probability == 0.0
    }

    fn loss_rate_bound(&self) -> f64 {
        match self.loss {
            LossKind::Bernoulli => self.loss_probability,
            LossKind::GilbertElliott => {
                if self.ge_good_to_bad == 0.0 {
                    self.ge_loss_good
                } else {
                    self.ge_loss_good.max(self.ge_loss_bad)
                }
            }
        }
    }

    /// The long-run loss rate the model is expected to produce.
    pub fn mean_loss_rate(&self) -> f64 {
        match self.loss {
            LossKind::Bernoulli => self.loss_probability,
            LossKind::GilbertElliott => {
                let total = self.ge_good_to_bad + self.ge_bad_to_good;
                if total == 0.0 {
                    return self.ge_loss_good;
                }
                let bad = self.ge_good_to_bad / total;
                (1.0 - bad) * self.ge_loss_good + bad * self.ge_loss_bad
            }
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), SpecError> {
        let seconds = [
            ("delay_s", self.delay_s),
            ("jitter_s", self.jitter_s),
            ("duplicate_delay_s", self.duplicate_delay_s),
            ("reorder_delay_s", self.reorder_delay_s),
        ];
        for (field, v) in seconds {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return Err(SpecError {
                    field,
                    message: format!("{v} is outside the allowed range 0 <= s <= 3600"),
                });
            }
        }
        let probabilities = [
            ("loss_probability", self.loss_probability),
            ("ge_good_to_bad", self.ge_good_to_bad),
            ("ge_bad_to_good", self.ge_bad_to_good),
            ("ge_loss_good", self.ge_loss_good),
            ("ge_loss_bad", self.ge_loss_bad),
            ("duplicate_probability", self.duplicate_probability),
            ("reorder_probability", self.reorder_probability),
        ];
        for (field, v) in probabilities {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(SpecError {
                    field,
                    message: format!("{v} is outside the allowed range 0 <= p <= 1"),
                });
            }
        }
        Ok(())
    }
}

/// Impairments of every channel of a scenario (`[impairments]`): one spec per channel for all
/// areas, and per receiving area (`[impairments.area.<i>]`, 1-based) specs that replace them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Impairments {
    pub measurement: ChannelSpec,
    pub command: ChannelSpec,
    pub frequency: ChannelSpec,
    pub area: BTreeMap<String, AreaImpairments>,
}

/// The channels received in one area, each replacing the all-areas spec when present.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AreaImpairments {
    pub measurement: Option<ChannelSpec>,
    pub command: Option<ChannelSpec>,
    pub frequency: Option<ChannelSpec>,
}

/// The specs in force for one receiving area, as handed to its nodes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AreaChannels {
    /// Received by the controller.
    pub measurement: ChannelSpec,
    /// Received by the plant.
    pub command: ChannelSpec,
    /// Received by the plant from each tie-line neighbour.
    pub frequency: ChannelSpec,
}

impl Impairments {
    /// The specs for 0-based `area`.
    pub fn for_area(&self, area: usize) -> AreaChannels {
        let own = self.area.get(&(area + 1).to_string());
        let pick = |all: &ChannelSpec, one: Option<&ChannelSpec>| one.unwrap_or(all).clone();
        AreaChannels {
            measurement: pick(&self.measurement, own.and_then(|o| o.measurement.as_ref())),
            command: pick(&self.command, own.and_then(|o| o.command.as_ref())),
            frequency: pick(&self.frequency, own.and_then(|o| o.frequency.as_ref())),
        }
    }

    pub fn is_transparent(&self, areas: usize) -> bool {
        (0..areas).all(|i| {
            let c = self.for_area(i);
            c.measurement.is_transparent()
                && c.command.is_transparent()
                && c.frequency.is_transparent()
        })
    }
}

/// What a controller does with a measurement that is not fresh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StalePolicy {
    /// Use the last measurement received.
    #[default]
    Hold,
    /// Extrapolate linearly from the last two measurements received.
    Extrapolate,
}

/// What nodes do when data does not arrive (`[resilience]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Resilience {
    /// Plant: how long (simulated s) it holds the last command when no new one arrives before
    /// it falls back to mu = 0 (primary response and the area's own dE loop only).
    pub command_timeout_s: f64,
    /// Controller: a measurement older than this (simulated s) when the controller answers a
    /// step is stale. 0 = anything but the current step's measurement.
    pub stale_after_s: f64,
    pub stale_policy: StalePolicy,
    /// Controller: do not advance the law's integrators on stale data (no windup on missing
    /// measurements).
    pub freeze_integrators_when_stale: bool,
    /// Plant (defence in depth): commands with |mu| above this are refused and counted, in
    /// every mode (also in-process, so results do not depend on where they ran). The default is
    /// the wire's plausibility limit, i.e. off: a bound changes the dynamics near instability
    /// (margins would be measured with a fallback in the loop); set it for deployments.
    pub command_bound_pu: f64,
    /// Plant (defence in depth): commands beyond this many answering one measurement step are
    /// refused and counted (a flood on the command key cannot crowd the loop).
    pub max_commands_per_step: u32,
}

impl Default for Resilience {
    fn default() -> Self {
        Resilience {
            command_timeout_s: 0.5,
            stale_after_s: 0.0,
            stale_policy: StalePolicy::Hold,
            freeze_integrators_when_stale: false,
            command_bound_pu: 1e3,
            max_commands_per_step: 4,
        }
    }
}

impl Resilience {
    pub fn validate(&self) -> Result<(), SpecError> {
        if !(self.command_bound_pu.is_finite()
            && self.command_bound_pu > 0.0
            && self.command_bound_pu <= 1e3)
        {
            return Err(SpecError {
                field: "command_bound_pu",
                message: format!(
                    "{} is outside the allowed range 0 < pu <= 1000",
                    self.command_bound_pu
                ),
            });
        }
        if !(1..=1000).contains(&self.max_commands_per_step) {
            return Err(SpecError {
                field: "max_commands_per_step",
                message: format!(
                    "{} is outside the allowed range 1..=1000",
                    self.max_commands_per_step
                ),
            });
        }
        for (field, v) in [
            ("command_timeout_s", self.command_timeout_s),
            ("stale_after_s", self.stale_after_s),
        ] {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return Err(SpecError {
                    field,
                    message: format!("{v} is outside the allowed range 0 <= s <= 3600"),
                });
            }
        }
        Ok(())
    }
}

/// Identifies one directed link for the random draws: the receiving and the sending area
/// (0-based; equal for the measurement and command channels).
pub fn link_id(receiver: usize, sender: usize) -> u64 {
    ((receiver as u64) << 32) | sender as u64
}

const DRAW_LOSS: u64 = 0;
const DRAW_JITTER_A: u64 = 1;
const DRAW_JITTER_B: u64 = 2;
const DRAW_DUPLICATE: u64 = 3;
const DRAW_REORDER: u64 = 4;
const DRAW_GE: u64 = 5;

/// What happens to one message: the delays (s) of the copies that arrive; none = lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fate {
    pub copies: [Option<f64>; 2],
}

impl Fate {
    pub fn is_lost(&self) -> bool {
        self.copies[0].is_none()
    }
}

/// The random model of one directed link.
#[derive(Debug, Clone)]
pub struct LinkModel {
    spec: ChannelSpec,
    kind: ChannelKind,
    link: u64,
    /// Gilbert-Elliott: (last index the chain was advanced to, bad state?)
    ge: Option<(u64, bool)>,
}

impl LinkModel {
    pub fn new(spec: ChannelSpec, kind: ChannelKind, link: u64) -> Self {
        LinkModel {
            spec,
            kind,
            link,
            ge: None,
        }
    }

    pub fn spec(&self) -> &ChannelSpec {
        &self.spec
    }

    fn draw(&self, what: u64, index: u64) -> f64 {
        unit_interval(
            self.spec.seed,
            self.link,
            ((self.kind.index() as u64) << 8) | what,
            index,
        )
    }

    /// Advances the Gilbert-Elliott chain to `index` (once per index, in index order; an index
    /// already passed, which only a real network's reordering produces, reuses the current
    /// state) and says whether the chain is in the bad state there.
    fn ge_bad_at(&mut self, index: u64) -> bool {
        let (mut at, mut bad) = self.ge.unwrap_or((index, false));
        while at < index {
            at += 1;
            let u = self.draw(DRAW_GE, at);
            bad = if bad {
                u >= self.spec.ge_bad_to_good
            } else {
                u < self.spec.ge_good_to_bad
            };
        }
        self.ge = Some((at, bad));
        bad
    }

    /// The fate of the message with `index`.
    pub fn fate(&mut self, index: u64) -> Fate {
        let s = &self.spec;
        let loss_p = match s.loss {
            LossKind::Bernoulli => s.loss_probability,
            LossKind::GilbertElliott => {
                if self.ge_bad_at(index) {
                    self.spec.ge_loss_bad
                } else {
                    self.spec.ge_loss_good
                }
            }
        };
        let s = &self.spec;
        if loss_p > 0.0 && self.draw(DRAW_LOSS, index) < loss_p {
            return Fate {
                copies: [None, None],
            };
        }
        let mut delay = s.delay_s;
        if s.jitter_s > 0.0 {
            let a = self.draw(DRAW_JITTER_A, index);
            delay += match s.jitter {
                JitterKind::Uniform => a * s.jitter_s,
                JitterKind::Normal => {
                    // Box-Muller on two counter-based uniforms.
                    let b = self.draw(DRAW_JITTER_B, index);
                    s.jitter_s * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
                }
            };
            delay = delay.max(0.0);
        }
        if s.reorder_probability > 0.0 && self.draw(DRAW_REORDER, index) < s.reorder_probability {
            delay += s.reorder_delay_s;
        }
        let copy = if s.duplicate_probability > 0.0
            && self.draw(DRAW_DUPLICATE, index) < s.duplicate_probability
        {
            Some(delay + s.duplicate_delay_s)
        } else {
            None
        };
        Fate {
            copies: [Some(delay), copy],
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct InFlight<T> {
    due_tick: u64,
    index: u64,
    value: T,
}

/// A receiving channel: the link model, the copies in flight and the newest message applied.
///
/// Split hot and cold: what a transparent channel touches every step (the pending message, the
/// newest applied one, two counters) sits inline; the link model, the queue of copies in flight
/// and the rarer counters sit behind a pointer. Why: a 1024-area simulation keeps five channels
/// per area, and with everything inline they alone filled half of this machine's 2 MiB L2,
/// which made the in-process run superlinear in the number of areas.
#[derive(Debug, Clone)]
pub struct Channel<T> {
    /// The spec passes everything through unchanged: no draws.
    transparent: bool,
    /// `cold.in_flight` is not empty.
    queued: bool,
    /// Transparent channels keep the one message of a step here, inline: no heap traffic per
    /// step.
    pending: Option<InFlight<T>>,
    newest_applied: Option<(u64, T)>,
    newest_offered: Option<u64>,
    applied_tick: Option<u64>,
    offered: u64,
    delivered: u64,
    cold: Box<Cold<T>>,
}

#[derive(Debug, Clone)]
struct Cold<T> {
    model: LinkModel,
    /// Ticks per simulated second.
    ticks_per_s: f64,
    in_flight: Vec<InFlight<T>>,
    /// Reused by `poll` (no allocation per step).
    released: Vec<InFlight<T>>,
    /// Every counter but `offered` and `delivered` (those are inline).
    counters: ChannelCounters,
}

impl<T: Copy> Channel<T> {
    /// `ticks_per_s`: ticks per simulated second: 1 / step_s for step ticks, 1e9 / speed_factor
    /// for wall nanoseconds (a simulated second lasts 1 / speed_factor wall seconds).
    pub fn new(spec: ChannelSpec, kind: ChannelKind, link: u64, ticks_per_s: f64) -> Self {
        Channel {
            transparent: spec.is_transparent(),
            queued: false,
            pending: None,
            newest_applied: None,
            newest_offered: None,
            applied_tick: None,
            offered: 0,
            delivered: 0,
            cold: Box::new(Cold {
                model: LinkModel::new(spec, kind, link),
                ticks_per_s,
                in_flight: Vec::new(),
                released: Vec::new(),
                counters: ChannelCounters::default(),
            }),
        }
    }

    pub fn spec(&self) -> &ChannelSpec {
        self.cold.model.spec()
    }

    /// A message with `index` (its step) arrives from the network at `now_tick`.
    pub fn offer(&mut self, index: u64, now_tick: u64, value: T) {
        self.offered += 1;
        self.newest_offered = Some(self.newest_offered.map_or(index, |n| n.max(index)));
        if self.transparent {
            let m = InFlight {
                due_tick: now_tick,
                index,
                value,
            };
            match self.pending {
                None if !self.queued => self.pending = Some(m),
                _ => {
                    self.cold.in_flight.push(m);
                    self.queued = true;
                }
            }
            return;
        }
        let ticks_per_s = self.cold.ticks_per_s;
        let cold = &mut *self.cold;
        let fate = cold.model.fate(index);
        if fate.is_lost() {
            cold.counters.dropped += 1;
            return;
        }
        for (i, delay) in fate.copies.iter().enumerate() {
            let Some(delay) = delay else { continue };
            if i > 0 {
                cold.counters.duplicated += 1;
            }
            let ticks = delay_ticks(*delay, ticks_per_s);
            if ticks > 0 {
                cold.counters.delayed += 1;
            }
            cold.in_flight.push(InFlight {
                due_tick: now_tick.saturating_add(ticks),
                index,
                value,
            });
            self.queued = true;
        }
    }

    /// Releases every copy due by `now_tick`, in arrival order, applying each one that is newer
    /// than the newest applied. Returns the newest applied message if this call changed it.
    pub fn poll(&mut self, now_tick: u64) -> Option<(u64, T)> {
        if !self.queued {
            return match self.pending.take() {
                Some(m) if m.due_tick <= now_tick => self.apply(m, now_tick),
                Some(m) => {
                    self.pending = Some(m);
                    None
                }
                None => None,
            };
        }
        if let Some(m) = self.pending.take() {
            self.cold.in_flight.insert(0, m);
        }
        let mut due = std::mem::take(&mut self.cold.released);
        due.clear();
        self.cold.in_flight.retain(|m| {
            if m.due_tick <= now_tick {
                due.push(*m);
                false
            } else {
                true
            }
        });
        if due.len() > 1 {
            due.sort_by_key(|m| (m.due_tick, m.index));
        }
        let mut changed = None;
        for m in due.iter().copied() {
            if let Some(c) = self.apply(m, now_tick) {
                changed = Some(c);
            }
        }
        self.queued = !self.cold.in_flight.is_empty();
        self.cold.released = due;
        changed
    }

    /// One released copy: applied if newer than the newest applied, else counted.
    fn apply(&mut self, m: InFlight<T>, now_tick: u64) -> Option<(u64, T)> {
        self.delivered += 1;
        match self.newest_applied {
            Some((newest, _)) if m.index == newest => {
                self.cold.counters.discarded_duplicate += 1;
                None
            }
            Some((newest, _)) if m.index < newest => {
                self.cold.counters.discarded_out_of_order += 1;
                None
            }
            _ => {
                if self.newest_offered.is_some_and(|n| m.index < n) {
                    self.cold.counters.applied_late += 1;
                }
                self.newest_applied = Some((m.index, m.value));
                self.applied_tick = Some(now_tick);
                Some((m.index, m.value))
            }
        }
    }

    /// Tick at which the next copy in flight is due.
    pub fn next_due(&self) -> Option<u64> {
        self.cold
            .in_flight
            .iter()
            .chain(self.pending.iter())
            .map(|m| m.due_tick)
            .min()
    }

    /// Takes `count` messages as offered and delivered at once without having seen them: what a
    /// transparent channel would have done with them, for a caller that skipped the channel
    /// while it was the identity (the in-process simulator's fast path). `newest` becomes the
    /// newest applied message, applied at `tick` (None leaves it: on a transparent channel the
    /// next offer is applied at once whatever came before).
    ///
    /// Panics if the channel is not transparent or holds a message.
    pub fn assume_delivered(&mut self, count: u64, newest: Option<(u64, T)>, tick: u64) {
        assert!(
            self.transparent && !self.queued && self.pending.is_none(),
            "only an idle transparent channel can skip messages"
        );
        self.offered += count;
        self.delivered += count;
        if let Some((index, value)) = newest {
            self.newest_offered = Some(self.newest_offered.map_or(index, |n| n.max(index)));
            self.newest_applied = Some((index, value));
            self.applied_tick = Some(tick);
        }
    }

    /// Whether the channel passes every message through unchanged at once.
    pub fn is_transparent(&self) -> bool {
        self.transparent
    }

    /// The newest message applied so far (index, value).
    pub fn latest(&self) -> Option<(u64, T)> {
        self.newest_applied
    }

    /// Tick of the last poll that applied a message.
    pub fn applied_tick(&self) -> Option<u64> {
        self.applied_tick
    }

    pub fn counters(&self) -> ChannelCounters {
        ChannelCounters {
            offered: self.offered,
            delivered: self.delivered,
            ..self.cold.counters
        }
    }
}

fn delay_ticks(delay_s: f64, ticks_per_s: f64) -> u64 {
    // The epsilon keeps 0.05 s at 10 ms steps at 5 steps, not 6.
    (delay_s * ticks_per_s - 1e-9).ceil().max(0.0) as u64
}

/// Adds `b` into `a`, field by field.
pub fn add_counters(a: &mut ChannelCounters, b: &ChannelCounters) {
    a.offered += b.offered;
    a.dropped += b.dropped;
    a.duplicated += b.duplicated;
    a.delayed += b.delayed;
    a.delivered += b.delivered;
    a.discarded_duplicate += b.discarded_duplicate;
    a.discarded_out_of_order += b.discarded_out_of_order;
    a.applied_late += b.applied_late;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(spec: ChannelSpec, steps: u64) -> (Channel<u64>, Vec<Option<u64>>) {
        let mut ch = Channel::new(spec, ChannelKind::Command, link_id(0, 0), 100.0);
        let mut seen = Vec::new();
        for k in 0..steps {
            ch.offer(k, k, k);
            ch.poll(k);
            seen.push(ch.latest().map(|(i, _)| i));
        }
        (ch, seen)
    }

    #[test]
    fn transparent_channel_delivers_each_message_at_once() {
        let (ch, seen) = run(ChannelSpec::default(), 100);
        assert!(seen.iter().enumerate().all(|(k, s)| *s == Some(k as u64)));
        let c = ch.counters();
        assert_eq!(
            (c.offered, c.delivered, c.dropped, c.delayed),
            (100, 100, 0, 0)
        );
    }

    #[test]
    fn assumed_deliveries_leave_a_transparent_channel_as_if_it_had_carried_them() {
        let (carried, _) = run(ChannelSpec::default(), 100);
        let mut skipped = Channel::new(
            ChannelSpec::default(),
            ChannelKind::Command,
            link_id(0, 0),
            100.0,
        );
        skipped.assume_delivered(100, Some((99, 99)), 99);
        assert_eq!(skipped.counters(), carried.counters());
        assert_eq!(skipped.latest(), carried.latest());
        assert_eq!(skipped.applied_tick(), carried.applied_tick());
        // And it goes on the same way.
        let mut carried = carried;
        for ch in [&mut carried, &mut skipped] {
            ch.offer(100, 100, 100);
            ch.poll(100);
        }
        assert_eq!(skipped.counters(), carried.counters());
        assert_eq!(skipped.latest(), Some((100, 100)));
    }

    #[test]
    #[should_panic(expected = "only an idle transparent channel")]
    fn an_impaired_channel_cannot_skip_messages() {
        let spec = ChannelSpec {
            delay_s: 0.05,
            ..Default::default()
        };
        Channel::<u64>::new(spec, ChannelKind::Command, link_id(0, 0), 100.0)
            .assume_delivered(1, None, 0);
    }

    #[test]
    fn fixed_delay_in_steps_rounds_up_not_past() {
        let spec = ChannelSpec {
            delay_s: 0.05,
            ..Default::default()
        };
        let (_, seen) = run(spec, 20);
        assert_eq!(seen[4], None);
        assert_eq!(seen[5], Some(0));
        assert_eq!(seen[19], Some(14));
    }

    #[test]
    fn bernoulli_loss_rate_and_determinism() {
        let spec = ChannelSpec {
            loss_probability: 0.2,
            seed: 7,
            ..Default::default()
        };
        let (a, sa) = run(spec.clone(), 20_000);
        let (_, sb) = run(spec, 20_000);
        assert_eq!(sa, sb);
        let rate = a.counters().dropped as f64 / 20_000.0;
        assert!((rate - 0.2).abs() < 0.01, "loss rate {rate}");
    }

    #[test]
    fn gilbert_elliott_matches_its_stationary_rate_and_is_bursty() {
        let spec = ChannelSpec {
            loss: LossKind::GilbertElliott,
            ge_good_to_bad: 0.02,
            ge_bad_to_good: 0.2,
            ge_loss_good: 0.0,
            ge_loss_bad: 0.8,
            ..Default::default()
        };
        let expected = spec.mean_loss_rate();
        let mut model = LinkModel::new(spec, ChannelKind::Measurement, 3);
        let lost: Vec<bool> = (0..200_000).map(|i| model.fate(i).is_lost()).collect();
        let rate = lost.iter().filter(|l| **l).count() as f64 / lost.len() as f64;
        assert!((rate - expected).abs() < 0.01, "{rate} vs {expected}");
        // Bursty: a loss is followed by a loss far more often than the mean rate.
        let pairs = lost.windows(2).filter(|w| w[0]).count() as f64;
        let both = lost.windows(2).filter(|w| w[0] && w[1]).count() as f64;
        assert!(both / pairs > 3.0 * rate, "P(loss|loss) {}", both / pairs);
    }

    #[test]
    fn duplicates_and_reordering_are_never_applied_twice_or_backwards() {
        let spec = ChannelSpec {
            duplicate_probability: 0.3,
            duplicate_delay_s: 0.02,
            reorder_probability: 0.3,
            reorder_delay_s: 0.03,
            jitter_s: 0.02,
            ..Default::default()
        };
        let (ch, seen) = run(spec, 5_000);
        let applied: Vec<u64> = seen.iter().flatten().copied().collect();
        assert!(applied.windows(2).all(|w| w[0] <= w[1]), "went backwards");
        let c = ch.counters();
        assert!(c.duplicated > 1_000 && c.discarded_duplicate > 0);
        assert!(c.discarded_out_of_order > 100, "{c:?}");
        assert!(c.applied_late > 0 && c.delayed > 0);
    }

    #[test]
    fn normal_jitter_has_the_configured_spread() {
        let spec = ChannelSpec {
            delay_s: 1.0,
            jitter: JitterKind::Normal,
            jitter_s: 0.1,
            ..Default::default()
        };
        let mut model = LinkModel::new(spec, ChannelKind::Frequency, 1);
        let d: Vec<f64> = (0..50_000)
            .map(|i| model.fate(i).copies[0].unwrap())
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
        assert!(
            (mean - 1.0).abs() < 0.005 && (sd - 0.1).abs() < 0.005,
            "{mean} {sd}"
        );
    }

    #[test]
    fn validation_names_the_field() {
        let spec = ChannelSpec {
            loss_probability: 1.5,
            ..Default::default()
        };
        assert_eq!(spec.validate().unwrap_err().field, "loss_probability");
        let spec = ChannelSpec {
            delay_s: -1.0,
            ..Default::default()
        };
        assert_eq!(spec.validate().unwrap_err().field, "delay_s");
    }

    #[test]
    fn per_area_spec_replaces_the_all_areas_one() {
        let mut imp = Impairments::default();
        imp.command.delay_s = 0.1;
        imp.area.insert(
            "2".into(),
            AreaImpairments {
                command: Some(ChannelSpec {
                    loss_probability: 0.5,
                    ..Default::default()
                }),
                ..Default::default()
            },
        );
        assert_eq!(imp.for_area(0).command.delay_s, 0.1);
        assert_eq!(imp.for_area(1).command.delay_s, 0.0);
        assert_eq!(imp.for_area(1).command.loss_probability, 0.5);
    }
}
