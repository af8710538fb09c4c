//! `margin`: the largest loss rate, and the widest jitter, on a channel at which a controller
//! keeps the scenario stable (the delay margin is [`crate::compare::delay_margin_on`]).
//!
//! Jitter, like loss, is made deterministic by a fixed seed: message i's delay is
//! `delay_s + u_i * J` with u_i a pure function of (seed, link, i), so for one seed every
//! message is later (or as late) at a wider J, and the search over J in whole steps is the
//! delay margin's ([`crate::compare::first_unstable_step`]). Jitter also reorders: a message
//! overtaken by a newer one is dropped as late (never applied backwards), so a wide jitter is
//! a varying delay and a loss at once.
//!
//! Loss makes stability a random event. Here it is made deterministic by fixing the channel's
//! seed: which messages are lost is a pure function of (seed, link, step), and a message lost at
//! rate p is lost at every rate above p (the draw u is compared with p), so for one seed the lost
//! sets grow with the rate. The search scans the rate in steps of `coarse` from 0 and stops at the
//! first unstable rate, then bisects that interval to `tolerance` on the grid of multiples of
//! `tolerance`. The margin is the largest rate such that every rate tested at or below it was
//! stable (the first crossing: a stable island above an unstable rate is not the margin).

use anyhow::{bail, Result};
use controller_node::ControllerConfig;
use serde::Serialize;

use super::{
    command_fallback_fraction, derive, jitter_steps_overrides, loss_override, seed_override,
    Channel,
};
use crate::indices::is_stable;
use crate::scenario::Scenario;
use crate::sim::simulate;

#[derive(Debug, Clone, Serialize)]
pub struct LossMargin {
    pub controller: String,
    pub channel: String,
    /// Seed of the channel's loss draws (`impairments.<channel>.seed`).
    pub seed: u64,
    /// Largest stable loss rate (None when the loop is unstable without loss).
    pub stable_probability: Option<f64>,
    /// Smallest unstable rate above it (None when every rate up to 1 is stable).
    pub unstable_probability: Option<f64>,
    pub tolerance: f64,
    pub evaluations: usize,
    /// Every rate run, with its verdict, in the order run.
    pub tested: Vec<(f64, bool)>,
    /// [`super::RunMetrics::command_fallback_fraction`] of the run at `stable_probability`:
    /// the share of its area-steps the plants ran on their mu = 0 command fallback. Near 1 the
    /// margin is the grid's own droop holding it, not the controller (lost commands time out).
    pub command_fallback_fraction_at_margin: Option<f64>,
}

/// The verdict of one run of a margin search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRun {
    pub stable: bool,
    /// [`super::RunMetrics::command_fallback_fraction`].
    pub command_fallback_fraction: f64,
}

/// Whether the scenario stays stable with Bernoulli loss `p` on `channel`, seed `seed`, and how
/// much of that run the plants spent on their command fallback.
pub fn run_with_loss(
    scenario: &Scenario,
    config: &ControllerConfig,
    channel: Channel,
    p: f64,
    seed: u64,
) -> Result<LossRun> {
    let mut overrides = vec![seed_override(channel, seed)];
    if p > 0.0 {
        overrides.push(loss_override(channel, p));
    }
    let s = derive(scenario, &overrides)?;
    let trace = simulate(&s, config)?;
    Ok(LossRun {
        stable: is_stable(&trace),
        command_fallback_fraction: command_fallback_fraction(&trace),
    })
}

/// The finest loss-margin resolution: rates are rounded to 1e-9 and counted in u32 steps of
/// the tolerance, so a finer one would search a different grid than it reports (1e-300 once
/// reported "stable up to 1" after two runs at 0).
pub const LOSS_TOLERANCE_MIN: f64 = 1e-6;

/// The loss margin to `tolerance` (e.g. 0.01), scanning in steps of `coarse` (a multiple of
/// `tolerance`, e.g. 0.1) first.
pub fn loss_margin(
    scenario: &Scenario,
    config: &ControllerConfig,
    channel: Channel,
    seed: u64,
    tolerance: f64,
    coarse: f64,
) -> Result<LossMargin> {
    if !(LOSS_TOLERANCE_MIN..=0.5).contains(&tolerance) {
        bail!("--loss-tolerance {tolerance:?}: must be in [{LOSS_TOLERANCE_MIN}, 0.5]");
    }
    // Rates are k * tolerance, k = 0..=n.
    let n = (1.0 / tolerance).round() as u32;
    let step = ((coarse / tolerance).round() as u32).clamp(1, n);
    let rate = |k: u32| ((k as f64 * tolerance) * 1e9).round() / 1e9;
    // Every run in the order run, by its grid index.
    let mut runs: Vec<(u32, LossRun)> = Vec::new();
    let mut run = |k: u32| -> Result<bool> {
        let r = run_with_loss(scenario, config, channel, rate(k).min(1.0), seed)?;
        runs.push((k, r));
        Ok(r.stable)
    };
    let (stable, unstable) = 'search: {
        if !run(0)? {
            break 'search (None, Some(0));
        }
        let mut lo = 0u32;
        let hi = loop {
            let next = (lo + step).min(n);
            if !run(next)? {
                break next;
            }
            lo = next;
            if lo == n {
                break 'search (Some(n), None);
            }
        };
        let mut hi = hi;
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if run(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (Some(lo), Some(hi))
    };
    Ok(LossMargin {
        controller: config.label(scenario.area_count()),
        channel: channel.name().to_string(),
        seed,
        stable_probability: stable.map(|k| rate(k).min(1.0)),
        unstable_probability: unstable.map(|k| rate(k).min(1.0)),
        tolerance,
        evaluations: runs.len(),
        tested: runs
            .iter()
            .map(|&(k, r)| (rate(k).min(1.0), r.stable))
            .collect(),
        command_fallback_fraction_at_margin: stable.and_then(|k| {
            runs.iter()
                .find(|&&(run_k, _)| run_k == k)
                .map(|(_, r)| r.command_fallback_fraction)
        }),
    })
}

/// The widest uniform jitter (whole steps, seed fixed) on one channel at which a controller
/// keeps the scenario stable.
#[derive(Debug, Clone, Serialize)]
pub struct JitterMargin {
    pub controller: String,
    pub channel: String,
    /// Seed of the channel's jitter draws (`impairments.<channel>.seed`).
    pub seed: u64,
    /// Widest stable jitter width J found (delay U[0, J) on top of the channel's `delay_s`), in
    /// steps and seconds (None when the scenario is unstable without jitter).
    pub stable_steps: Option<u32>,
    pub stable_s: Option<f64>,
    /// Narrowest unstable width above it (None when every width up to the limit is stable).
    pub unstable_steps: Option<u32>,
    /// The search resolution: one step.
    pub tolerance_s: f64,
    pub evaluations: usize,
    /// Every width run, in steps, with its verdict, in the order run.
    pub tested: Vec<(u32, bool)>,
    /// [`super::RunMetrics::command_fallback_fraction`] of the run at `stable_steps`.
    pub command_fallback_fraction_at_margin: Option<f64>,
}

/// The jitter margin on `channel` for the jitter draws of `seed`, up to `limit_steps` of width.
pub fn jitter_margin_on(
    scenario: &Scenario,
    config: &ControllerConfig,
    channel: Channel,
    seed: u64,
    limit_steps: u32,
) -> Result<JitterMargin> {
    let h = scenario.step_s();
    let mut runs: Vec<(u32, LossRun)> = Vec::new();
    let (stable, unstable) = crate::compare::first_unstable_step(limit_steps, |steps| {
        // Width 0 too: a jitter the scenario gives the channel is replaced, not added to.
        let mut overrides = vec![seed_override(channel, seed)];
        overrides.extend(jitter_steps_overrides(channel, u64::from(steps), h));
        let trace = simulate(&derive(scenario, &overrides)?, config)?;
        let run = LossRun {
            stable: is_stable(&trace),
            command_fallback_fraction: command_fallback_fraction(&trace),
        };
        runs.push((steps, run));
        Ok(run.stable)
    })?;
    let at_margin = stable.and_then(|s| runs.iter().find(|(k, _)| *k == s));
    Ok(JitterMargin {
        controller: config.label(scenario.area_count()),
        channel: channel.name().to_string(),
        seed,
        stable_steps: stable,
        stable_s: stable.map(|k| k as f64 * h),
        unstable_steps: unstable,
        tolerance_s: h,
        evaluations: runs.len(),
        tested: runs.iter().map(|(k, r)| (*k, r.stable)).collect(),
        command_fallback_fraction_at_margin: at_margin.map(|(_, r)| r.command_fallback_fraction),
    })
}
