//! Seeded, deterministic measurement loss at the controller's input, and the counter-based
//! random numbers (also used for the disturbance noise) it is built on.
//!
//! Whether area i's measurement of step k is lost is a pure function of (seed, area, step), so
//! the in-process simulator and a lockstep controller node drop exactly the same samples and a
//! run with a given seed is reproducible bit for bit. A lost sample is replaced by the last one
//! received (hold), and counted.

use plant_node::model::AreaState;
use serde::{Deserialize, Serialize};

use crate::laws::{ControlLaw, LinearLaw};

/// Bernoulli loss of measurements on their way to the controller.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasurementLoss {
    /// Probability that a measurement is lost, in [0, 1).
    pub probability: f64,
    pub seed: u64,
}

impl MeasurementLoss {
    pub fn is_active(&self) -> bool {
        self.probability > 0.0
    }

    /// Whether area `area`'s (0-based) measurement of `step` is lost.
    pub fn is_dropped(&self, area: usize, step: u64) -> bool {
        self.is_active()
            && unit_interval(self.seed, area as u64, 0x6d65_6173, step) < self.probability
    }
}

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

/// Wraps a law: lost measurements are replaced by the last one received.
pub struct LossyMeasurements {
    inner: Box<dyn ControlLaw>,
    loss: MeasurementLoss,
    area: usize,
    held: AreaState,
    dropped: u64,
}

impl LossyMeasurements {
    pub fn new(inner: Box<dyn ControlLaw>, loss: MeasurementLoss, area: usize) -> Self {
        LossyMeasurements {
            inner,
            loss,
            area,
            held: AreaState::zeros(),
            dropped: 0,
        }
    }
}

impl ControlLaw for LossyMeasurements {
    fn command(&mut self, x: &AreaState) -> f64 {
        self.held = *x;
        self.inner.command(x)
    }
    fn command_at(&mut self, step: u64, x: &AreaState) -> f64 {
        if self.loss.is_dropped(self.area, step) {
            self.dropped += 1;
        } else {
            self.held = *x;
        }
        let held = self.held;
        self.inner.command_at(step, &held)
    }
    fn diagnostic(&self) -> f64 {
        self.inner.diagnostic()
    }
    fn dropped_measurements(&self) -> u64 {
        self.dropped
    }
    fn linearization(&self) -> Option<LinearLaw> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loss_rate_matches_the_probability_and_is_reproducible() {
        let loss = MeasurementLoss {
            probability: 0.2,
            seed: 7,
        };
        let n = 100_000;
        let dropped = (0..n).filter(|k| loss.is_dropped(1, *k)).count();
        let rate = dropped as f64 / n as f64;
        assert!((rate - 0.2).abs() < 0.005, "rate {rate}");
        let again = (0..n).filter(|k| loss.is_dropped(1, *k)).count();
        assert_eq!(dropped, again);
        let other_area = (0..n).filter(|k| loss.is_dropped(2, *k)).count();
        assert_ne!(dropped, other_area);
        assert!(!MeasurementLoss::default().is_dropped(0, 3));
    }
}
