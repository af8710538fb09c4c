//! The plant's side of its input channels: the governor command (emulated impairment, hold,
//! command timeout and the mu = 0 fallback) and the neighbours' frequency shares.
//!
//! Pure and synchronous: `coordinator simulate` and the plant node call these with the same
//! arguments in the same order, so both apply the same commands and couplings.

use proto::{ChannelCounters, ChannelKind, CommandStatus};
use transport::channel::{add_counters, link_id, Channel, ChannelSpec, Resilience};

/// A spell of command timeout: mu = 0 applied from `start_step` until `end_step` (exclusive;
/// None while it lasts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FallbackEpisode {
    pub start_step: u64,
    pub end_step: Option<u64>,
}

/// The command channel with the plant's bound, hold and timeout.
///
/// The timeout counts the plant's own steps, not wall time: a plant paused by the host (this
/// kind of VM stalls every process for up to 150 ms) does not time out its controller for it.
#[derive(Debug, Clone)]
pub struct CommandInput {
    channel: Channel<f64>,
    timeout_steps: u64,
    bound_pu: f64,
    /// Step of the last newly applied command (the run's first step counts as one, of mu = 0).
    last_fresh_step: u64,
    fallback_steps: u64,
    refused_bound: u64,
    episodes: Vec<FallbackEpisode>,
}

impl CommandInput {
    /// `area` 0-based; `ticks_per_s` as for [`Channel::new`]; `first_step` the run's first.
    pub fn new(
        spec: ChannelSpec,
        resilience: &Resilience,
        area: usize,
        step_s: f64,
        ticks_per_s: f64,
        first_step: u64,
    ) -> Self {
        CommandInput {
            channel: Channel::new(spec, ChannelKind::Command, link_id(area, area), ticks_per_s),
            timeout_steps: (resilience.command_timeout_s / step_s - 1e-9)
                .ceil()
                .max(0.0) as u64,
            bound_pu: resilience.command_bound_pu,
            last_fresh_step: first_step,
            fallback_steps: 0,
            refused_bound: 0,
            episodes: Vec::new(),
        }
    }

    /// A command answering the measurement of `measurement_step` arrived. Refused (false, and
    /// counted) when |mu| exceeds the plant's bound.
    pub fn offer(&mut self, measurement_step: u64, now_tick: u64, mu_pu: f64) -> bool {
        if !self.within_bound(mu_pu) {
            self.refused_bound += 1;
            return false;
        }
        self.channel.offer(measurement_step, now_tick, mu_pu);
        true
    }

    /// Whether the command channel is the identity (no impairment).
    pub fn is_transparent(&self) -> bool {
        self.channel.is_transparent()
    }

    /// The state after `count` commands of steps `0..count` went through a transparent channel
    /// unrefused, the last of them `last_mu_pu` (the in-process fast path skips the channel
    /// while it is the identity and no command is refused).
    pub fn assume_commands(&mut self, count: u64, last_mu_pu: f64) {
        let Some(last_step) = count.checked_sub(1) else {
            return;
        };
        self.channel
            .assume_delivered(count, Some((last_step, last_mu_pu)), last_step);
        self.last_fresh_step = last_step;
    }

    /// Whether `mu_pu` would pass [`Self::offer`]'s bound.
    pub fn within_bound(&self, mu_pu: f64) -> bool {
        mu_pu.abs() <= self.bound_pu
    }

    /// Commands refused for exceeding the bound.
    pub fn refused_bound(&self) -> u64 {
        self.refused_bound
    }

    /// The command to apply over step `step` and where it came from.
    pub fn command_for_step(&mut self, step: u64, now_tick: u64) -> (f64, CommandStatus) {
        let fresh = self.channel.poll(now_tick).is_some();
        if fresh {
            self.last_fresh_step = step;
        }
        let timed_out = step.saturating_sub(self.last_fresh_step) > self.timeout_steps;
        let in_episode = self.episodes.last().is_some_and(|e| e.end_step.is_none());
        if timed_out {
            self.fallback_steps += 1;
            if !in_episode {
                self.episodes.push(FallbackEpisode {
                    start_step: step,
                    end_step: None,
                });
            }
            return (0.0, CommandStatus::Fallback);
        }
        if in_episode {
            if let Some(e) = self.episodes.last_mut() {
                e.end_step = Some(step);
            }
        }
        let mu = self.channel.latest().map_or(0.0, |(_, mu)| mu);
        let status = if fresh {
            CommandStatus::Fresh
        } else {
            CommandStatus::Held
        };
        (mu, status)
    }

    pub fn fallback_steps(&self) -> u64 {
        self.fallback_steps
    }

    pub fn episodes(&self) -> &[FallbackEpisode] {
        &self.episodes
    }

    pub fn counters(&self) -> ChannelCounters {
        self.channel.counters()
    }
}

/// The frequency shares of every tie-line neighbour, each behind its own channel.
#[derive(Debug, Clone)]
pub struct NeighbourInputs {
    /// (neighbour area, channel of (df, angle)), in model order.
    links: Vec<(usize, Channel<(f64, f64)>)>,
    /// Per link, the newest step any share of it arrived for and that arrival's tick, before
    /// the channel's emulated impairments: how far the neighbour itself has got. (0, 0) until
    /// its first share.
    newest_arrival: Vec<(u64, u64)>,
}

impl NeighbourInputs {
    pub fn new(spec: &ChannelSpec, area: usize, neighbours: &[usize], ticks_per_s: f64) -> Self {
        NeighbourInputs {
            links: neighbours
                .iter()
                .map(|&j| {
                    (
                        j,
                        Channel::new(
                            spec.clone(),
                            ChannelKind::Frequency,
                            link_id(area, j),
                            ticks_per_s,
                        ),
                    )
                })
                .collect(),
            newest_arrival: vec![(0, 0); neighbours.len()],
        }
    }

    fn slot(&self, neighbour: usize) -> usize {
        self.links
            .iter()
            .position(|(j, _)| *j == neighbour)
            .expect("only tie-line neighbours share frequencies")
    }

    /// Neighbour `neighbour`'s share of `step` arrived.
    pub fn offer(&mut self, neighbour: usize, step: u64, now_tick: u64, df: f64, angle: f64) {
        let s = self.slot(neighbour);
        self.links[s].1.offer(step, now_tick, (df, angle));
        let newest = &mut self.newest_arrival[s];
        if step >= newest.0 {
            *newest = (step, now_tick);
        }
    }

    /// The step of the slowest neighbour that is still heard from: the least newest arrived
    /// step over the neighbours whose newest share arrived within `silent_after_ticks` of
    /// `now_tick` (None: no neighbours, or all silent). A silent neighbour (stopped, gone, cut
    /// off) is left out, so that waiting for it can never stop this area for good.
    pub fn slowest_heard_step(&self, now_tick: u64, silent_after_ticks: u64) -> Option<u64> {
        self.newest_arrival
            .iter()
            .filter(|(_, tick)| now_tick.saturating_sub(*tick) <= silent_after_ticks)
            .map(|(step, _)| *step)
            .min()
    }

    /// Whether every neighbour's channel is the identity (no impairment).
    pub fn is_transparent(&self) -> bool {
        self.links.iter().all(|(_, ch)| ch.is_transparent())
    }

    /// Counts `count` shares of every neighbour as offered and delivered (the in-process fast
    /// path reads transparent neighbours' states directly).
    pub fn assume_shares(&mut self, count: u64) {
        for (_, ch) in &mut self.links {
            ch.assume_delivered(count, None, 0);
        }
    }

    /// Releases what is due; afterwards [`Self::df`] and [`Self::angle`] give the newest values.
    pub fn poll(&mut self, now_tick: u64) {
        for (_, ch) in &mut self.links {
            ch.poll(now_tick);
        }
    }

    /// Step of the newest share applied from every neighbour (None if any has none yet).
    pub fn oldest_applied_step(&self) -> Option<u64> {
        self.links
            .iter()
            .map(|(_, ch)| ch.latest().map(|(s, _)| s))
            .min()
            .flatten()
    }

    pub fn df(&self, neighbour: usize) -> f64 {
        self.links[self.slot(neighbour)]
            .1
            .latest()
            .map_or(0.0, |(_, v)| v.0)
    }

    pub fn angle(&self, neighbour: usize) -> f64 {
        self.links[self.slot(neighbour)]
            .1
            .latest()
            .map_or(0.0, |(_, v)| v.1)
    }

    pub fn counters(&self) -> ChannelCounters {
        let mut total = ChannelCounters::default();
        for (_, ch) in &self.links {
            add_counters(&mut total, &ch.counters());
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timeout(s: f64) -> Resilience {
        Resilience {
            command_timeout_s: s,
            ..Default::default()
        }
    }

    #[test]
    fn commands_beyond_the_bound_are_refused_and_counted() {
        let bounded = Resilience {
            command_bound_pu: 1.0,
            ..timeout(1.0)
        };
        let mut input = CommandInput::new(ChannelSpec::default(), &bounded, 0, 0.01, 100.0, 0);
        assert!(input.offer(0, 0, 0.5));
        assert!(!input.offer(1, 1, 1.5));
        assert!(!input.offer(1, 1, f64::NAN));
        assert_eq!(input.command_for_step(1, 1), (0.5, CommandStatus::Fresh));
        assert_eq!(input.refused_bound(), 2);
    }

    #[test]
    fn command_is_held_then_falls_back_and_recovers() {
        // 10 ms steps, 50 ms timeout; commands stop after step 9 and resume at step 30.
        let mut input =
            CommandInput::new(ChannelSpec::default(), &timeout(0.05), 0, 0.01, 100.0, 0);
        let mut statuses = Vec::new();
        for k in 0..40u64 {
            if !(10..30).contains(&k) {
                input.offer(k, k, 0.25);
            }
            statuses.push(input.command_for_step(k, k));
        }
        assert_eq!(statuses[9], (0.25, CommandStatus::Fresh));
        assert_eq!(statuses[14], (0.25, CommandStatus::Held));
        assert_eq!(statuses[15], (0.0, CommandStatus::Fallback));
        assert_eq!(statuses[29], (0.0, CommandStatus::Fallback));
        assert_eq!(statuses[30], (0.25, CommandStatus::Fresh));
        assert_eq!(input.fallback_steps(), 15);
        assert_eq!(
            input.episodes(),
            &[FallbackEpisode {
                start_step: 15,
                end_step: Some(30)
            }]
        );
    }

    #[test]
    fn a_constant_delay_is_not_a_timeout() {
        let spec = ChannelSpec {
            delay_s: 0.2,
            ..Default::default()
        };
        let mut input = CommandInput::new(spec, &timeout(0.05), 0, 0.01, 100.0, 0);
        let mut fallbacks_after_first = 0;
        for k in 0..100u64 {
            input.offer(k, k, k as f64);
            let (mu, status) = input.command_for_step(k, k);
            if k >= 20 {
                assert_eq!(mu, (k - 20) as f64);
                if status == CommandStatus::Fallback {
                    fallbacks_after_first += 1;
                }
            }
        }
        assert_eq!(fallbacks_after_first, 0);
        // The first 20 steps have no command; after the 50 ms timeout they are a fallback.
        assert_eq!(input.fallback_steps(), 20 - 6);
    }

    #[test]
    fn neighbour_shares_default_to_zero_and_follow_the_newest() {
        let mut n = NeighbourInputs::new(&ChannelSpec::default(), 0, &[1, 2], 100.0);
        n.poll(0);
        assert_eq!((n.df(1), n.angle(2)), (0.0, 0.0));
        assert_eq!(n.oldest_applied_step(), None);
        n.offer(1, 0, 0, 0.5, 0.1);
        n.offer(2, 0, 0, -0.5, 0.2);
        n.poll(0);
        assert_eq!((n.df(1), n.df(2), n.angle(2)), (0.5, -0.5, 0.2));
        assert_eq!(n.oldest_applied_step(), Some(0));
        assert_eq!(n.counters().offered, 2);
    }

    #[test]
    fn the_slowest_neighbour_is_the_one_heard_from_least_far_along() {
        // 50 % loss on the channel: what a neighbour's progress is read from is the arrival,
        // not what the emulated channel lets through.
        let lossy = ChannelSpec {
            loss_probability: 0.5,
            ..Default::default()
        };
        let mut n = NeighbourInputs::new(&lossy, 0, &[1, 2], 1e9);
        // Before any share both neighbours count as at step 0, heard at tick 0.
        assert_eq!(n.slowest_heard_step(0, 1000), Some(0));
        n.offer(1, 10, 100, 0.0, 0.0);
        n.offer(2, 7, 100, 0.0, 0.0);
        assert_eq!(n.slowest_heard_step(100, 1000), Some(7));
        // An older share arriving late does not move a neighbour back.
        n.offer(2, 5, 150, 0.0, 0.0);
        assert_eq!(n.slowest_heard_step(150, 1000), Some(7));
        // Neighbour 2 falls silent: after the silence bound only neighbour 1 counts.
        n.offer(1, 30, 1000, 0.0, 0.0);
        assert_eq!(n.slowest_heard_step(1200, 1000), Some(30));
        // Both silent: nobody to wait for.
        assert_eq!(n.slowest_heard_step(5000, 1000), None);
        assert_eq!(
            NeighbourInputs::new(&lossy, 0, &[], 1e9).slowest_heard_step(0, 1000),
            None
        );
    }
}
