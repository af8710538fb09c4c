//! The controller's side of its measurement channel: the emulated impairment, stale-measurement
//! detection, hold or extrapolation, and the optional freeze of the law's integrators.
//!
//! Pure and synchronous: `coordinator simulate` and the controller node call
//! [`ControllerCore::command_for_step`] with the same arguments, so both compute the same
//! commands. One call per step the plant publishes (the control period is the plant step).

use plant_node::model::AreaState;
use proto::{ChannelCounters, ChannelKind};
use transport::channel::{link_id, Channel, ChannelSpec, Resilience, StalePolicy};

use crate::laws::ControlLaw;

/// Counters of the controller's handling of missing data.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StaleCounters {
    /// Steps answered with a stale measurement (held or extrapolated).
    pub stale_steps: u64,
    /// Separate spells of stale steps.
    pub stale_spells: u64,
    /// Steps answered before any measurement arrived (command 0, law not run).
    pub steps_without_data: u64,
}

/// A law behind its measurement channel.
pub struct ControllerCore {
    law: Box<dyn ControlLaw>,
    channel: Channel<AreaState>,
    resilience: Resilience,
    step_s: f64,
    /// The measurement applied before the newest one (for extrapolation).
    previous: Option<(u64, AreaState)>,
    in_stale_spell: bool,
    counters: StaleCounters,
}

impl ControllerCore {
    /// `area` is 0-based; `ticks_per_s` as for [`Channel::new`].
    pub fn new(
        law: Box<dyn ControlLaw>,
        spec: ChannelSpec,
        resilience: Resilience,
        area: usize,
        step_s: f64,
        ticks_per_s: f64,
    ) -> Self {
        ControllerCore {
            law,
            channel: Channel::new(
                spec,
                ChannelKind::Measurement,
                link_id(area, area),
                ticks_per_s,
            ),
            resilience,
            step_s,
            previous: None,
            in_stale_spell: false,
            counters: StaleCounters::default(),
        }
    }

    pub fn law(&self) -> &dyn ControlLaw {
        self.law.as_ref()
    }

    pub fn into_law(self) -> Box<dyn ControlLaw> {
        self.law
    }

    /// Joining a run in progress (see [`ControlLaw::align_to`]).
    pub fn align_to(&mut self, x: &AreaState, applied_command_pu: f64) {
        self.law.align_to(x, applied_command_pu);
    }

    /// The measurement of `step` arrived (from the plant, before the emulated impairment).
    pub fn offer(&mut self, step: u64, now_tick: u64, x: AreaState) {
        self.channel.offer(step, now_tick, x);
    }

    /// The command answering step `step`, with whatever the channel has delivered by `now_tick`.
    pub fn command_for_step(&mut self, step: u64, now_tick: u64) -> f64 {
        let before = self.channel.latest();
        if let Some(applied) = self.channel.poll(now_tick) {
            if before.is_some_and(|b| b.0 < applied.0) {
                self.previous = before;
            }
        }
        let Some((index, x)) = self.channel.latest() else {
            self.counters.steps_without_data += 1;
            return 0.0;
        };
        let age_s = step.saturating_sub(index) as f64 * self.step_s;
        let stale = index < step && age_s > self.resilience.stale_after_s + 1e-12;
        let estimate = if stale {
            self.counters.stale_steps += 1;
            if !self.in_stale_spell {
                self.counters.stale_spells += 1;
            }
            match (self.resilience.stale_policy, self.previous) {
                (StalePolicy::Extrapolate, Some((p, xp))) if p < index => {
                    let slope = (x - xp) / (index - p) as f64;
                    x + slope * (step - index) as f64
                }
                _ => x,
            }
        } else {
            x
        };
        self.in_stale_spell = stale;
        self.law
            .set_frozen(stale && self.resilience.freeze_integrators_when_stale);
        self.law.command_at(step, &estimate)
    }

    /// Whether the measurement channel is the identity (no impairment): then every measurement
    /// is fresh and [`Self::command_for_fresh_measurement`] is what `offer` +
    /// `command_for_step` would do.
    pub fn is_transparent(&self) -> bool {
        self.channel.is_transparent()
    }

    /// The in-process fast path on a transparent channel: the law's answer to `x`, the
    /// measurement of `step`, without passing it through the channel (a fresh measurement is
    /// never stale, so nothing of the resilience settings applies). Call
    /// [`Self::assume_measurements`] with the number of steps answered this way before using
    /// the channel or its counters again.
    pub fn command_for_fresh_measurement(&mut self, step: u64, x: &AreaState) -> f64 {
        self.law.command_at(step, x)
    }

    /// Counts `count` measurements answered by [`Self::command_for_fresh_measurement`] as
    /// offered and delivered.
    pub fn assume_measurements(&mut self, count: u64) {
        self.channel.assume_delivered(count, None, 0);
    }

    pub fn channel_counters(&self) -> ChannelCounters {
        self.channel.counters()
    }

    pub fn stale_counters(&self) -> StaleCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::laws::ControlLaw;

    /// Records what it was asked with; its "integrator" counts unfrozen calls.
    struct Probe {
        seen: std::sync::Arc<std::sync::Mutex<Vec<f64>>>,
        integrated: u64,
        frozen: bool,
    }
    impl ControlLaw for Probe {
        fn command(&mut self, x: &AreaState) -> f64 {
            self.seen.lock().unwrap().push(x[0]);
            if !self.frozen {
                self.integrated += 1;
            }
            self.integrated as f64
        }
        fn set_frozen(&mut self, frozen: bool) {
            self.frozen = frozen;
        }
    }

    fn core(
        spec: ChannelSpec,
        resilience: Resilience,
    ) -> (ControllerCore, std::sync::Arc<std::sync::Mutex<Vec<f64>>>) {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let law = Box::new(Probe {
            seen: seen.clone(),
            integrated: 0,
            frozen: false,
        });
        (
            ControllerCore::new(law, spec, resilience, 0, 0.01, 100.0),
            seen,
        )
    }

    fn ramp(k: u64) -> AreaState {
        let mut x = AreaState::zeros();
        x[0] = k as f64;
        x
    }

    #[test]
    fn hold_uses_the_last_sample_and_extrapolate_follows_the_ramp() {
        let spec = ChannelSpec {
            loss_probability: 0.3,
            seed: 3,
            ..Default::default()
        };
        for policy in [StalePolicy::Hold, StalePolicy::Extrapolate] {
            let (mut c, seen) = core(
                spec.clone(),
                Resilience {
                    stale_policy: policy,
                    ..Default::default()
                },
            );
            for k in 0..200 {
                c.offer(k, k, ramp(k));
                c.command_for_step(k, k);
            }
            let seen = seen.lock().unwrap().clone();
            let exact = seen
                .iter()
                .enumerate()
                .filter(|(i, v)| **v == (200 - seen.len() + i) as f64)
                .count();
            let s = c.stale_counters();
            assert!(s.stale_steps > 40, "{s:?}");
            match policy {
                // A ramp is extrapolated exactly once two samples are in.
                StalePolicy::Extrapolate => {
                    assert!(exact >= seen.len() - 2, "{exact}/{}", seen.len())
                }
                StalePolicy::Hold => assert!(exact as u64 <= seen.len() as u64 - s.stale_steps + 1),
            }
        }
    }

    #[test]
    fn integrators_freeze_only_when_asked() {
        let spec = ChannelSpec {
            loss_probability: 0.5,
            seed: 9,
            ..Default::default()
        };
        let mut last = Vec::new();
        for freeze in [false, true] {
            let (mut c, _) = core(
                spec.clone(),
                Resilience {
                    freeze_integrators_when_stale: freeze,
                    ..Default::default()
                },
            );
            let mut mu = 0.0;
            for k in 0..100 {
                c.offer(k, k, ramp(k));
                let m = c.command_for_step(k, k);
                if m != 0.0 {
                    mu = m;
                }
            }
            last.push((mu as u64, c.stale_counters()));
        }
        // Not frozen: every law call advanced the integrator.
        assert_eq!(last[0].0, 100 - last[0].1.steps_without_data);
        // Frozen: only the fresh ones did.
        let s = last[1].1;
        assert_eq!(last[1].0, 100 - s.steps_without_data - s.stale_steps);
        assert!(s.stale_steps > 20 && last[1].0 < last[0].0);
    }

    #[test]
    fn no_command_before_the_first_measurement_arrives() {
        let spec = ChannelSpec {
            delay_s: 0.03,
            ..Default::default()
        };
        let (mut c, seen) = core(spec, Resilience::default());
        for k in 0..10 {
            c.offer(k, k, ramp(k));
            let mu = c.command_for_step(k, k);
            if k < 3 {
                assert_eq!(mu, 0.0);
            }
        }
        assert_eq!(c.stale_counters().steps_without_data, 3);
        // Delayed by three steps: at step k the law sees x(k - 3), which is not fresh.
        assert_eq!(seen.lock().unwrap()[0], 0.0);
        assert_eq!(*seen.lock().unwrap().last().unwrap(), 6.0);
    }
}
