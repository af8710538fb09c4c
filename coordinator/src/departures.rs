//! A node's departure (its liveliness token gone, or its process exited) is judged only once the
//! coordinator has read everything the node sent before it left.
//!
//! Why: a node's data and its departure reach the listening loop on different paths. Its
//! messages queue in the data channel, which a busy coordinator may read seconds behind (a
//! realtime run recording every message at speed 20 on a slow host: 5 s behind, CI of
//! 2026-12-24); its liveliness and its exit are seen at once, on their own channel and by
//! `wait4`. A node that reported `Finished`, waited its grace period for `Stop` and left was
//! then taken for a node lost in the middle of the run, because its `Finished` was still queued.
//!
//! So a departure waits here until the data channel has been found empty at least
//! [`SETTLE`] after the departure was seen (the node's last messages, written to its socket
//! before it left, are then read), or [`MAX_WAIT`] at most; only then does the loop ask whether
//! the node had finished.

use std::time::{Duration, Instant};

/// How long after a departure the data channel must be found empty before the departure is
/// judged: a process's last bytes may still be in its socket when `wait4` reports its exit.
pub const SETTLE: Duration = Duration::from_millis(100);

/// The longest a departure waits to be judged when the data channel never runs empty.
pub const MAX_WAIT: Duration = Duration::from_secs(30);

/// How a node left.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum How {
    /// Its liveliness token went away.
    LivelinessLost,
    /// Its process exited, with this status.
    Exited(String),
}

/// One node's departure, as seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Departure {
    pub node: String,
    pub how: How,
    /// When the loop saw it.
    pub seen: Instant,
    /// Seconds into the run when the loop saw it.
    pub at_s: f64,
    /// The node's area's plant step the coordinator had read when the departure was seen.
    pub plant_step: Option<u64>,
}

/// Departures waiting for the data channel to catch up.
#[derive(Debug, Default)]
pub struct Departures {
    waiting: Vec<Departure>,
    /// The last time the data channel was found empty.
    caught_up: Option<Instant>,
}

impl Departures {
    /// A node's token and its exit are two departures: the run's events name both.
    pub fn note(&mut self, departure: Departure) {
        self.waiting.push(departure);
    }

    /// The data channel was found empty at `at`.
    pub fn caught_up(&mut self, at: Instant) {
        self.caught_up = Some(at);
    }

    pub fn is_waiting(&self) -> bool {
        !self.waiting.is_empty()
    }

    /// The departures that can be judged at `now`, oldest first; the rest keep waiting.
    pub fn ready(&mut self, now: Instant) -> Vec<Departure> {
        let caught_up = self.caught_up;
        let (ready, waiting) = std::mem::take(&mut self.waiting)
            .into_iter()
            .partition(|d| {
                caught_up.is_some_and(|c| c >= d.seen + SETTLE)
                    || now.saturating_duration_since(d.seen) >= MAX_WAIT
            });
        self.waiting = waiting;
        ready
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn departure(node: &str, how: How, seen: Instant) -> Departure {
        Departure {
            node: node.to_string(),
            how,
            seen,
            at_s: 1.0,
            plant_step: Some(7),
        }
    }

    #[test]
    fn a_departure_waits_until_the_data_channel_is_found_empty_after_it_settled() {
        let t0 = Instant::now();
        let mut d = Departures::default();
        // Empty once before the departure: that says nothing about what the node sent last.
        d.caught_up(t0);
        d.note(departure("plant-1", How::LivelinessLost, t0));
        assert!(d.ready(t0 + SETTLE).is_empty());
        // Empty again, but too soon after the departure for its last bytes to be read.
        d.caught_up(t0 + SETTLE / 2);
        assert!(d.ready(t0 + SETTLE).is_empty());
        assert!(d.is_waiting());
        d.caught_up(t0 + SETTLE);
        let ready = d.ready(t0 + SETTLE);
        assert_eq!(ready.len(), 1);
        assert_eq!(ready[0].node, "plant-1");
        assert!(!d.is_waiting());
        assert!(d.ready(t0 + MAX_WAIT * 2).is_empty());
    }

    #[test]
    fn a_channel_that_never_runs_empty_holds_a_departure_at_most_max_wait() {
        let t0 = Instant::now();
        let mut d = Departures::default();
        d.note(departure(
            "plant-2",
            How::Exited("exit status: 0".into()),
            t0,
        ));
        assert!(d.ready(t0 + MAX_WAIT - Duration::from_millis(1)).is_empty());
        assert_eq!(d.ready(t0 + MAX_WAIT).len(), 1);
    }

    #[test]
    fn departures_are_judged_oldest_first_each_when_its_own_data_is_read() {
        let t0 = Instant::now();
        let mut d = Departures::default();
        d.note(departure("plant-1", How::LivelinessLost, t0));
        d.note(departure(
            "plant-1",
            How::Exited("exit status: 0".into()),
            t0,
        ));
        let later = t0 + Duration::from_secs(1);
        d.note(departure("controller-3", How::LivelinessLost, later));
        d.caught_up(t0 + SETTLE);
        let ready = d.ready(t0 + SETTLE);
        assert_eq!(ready.len(), 2);
        assert_eq!(ready[0].how, How::LivelinessLost);
        assert!(matches!(ready[1].how, How::Exited(_)));
        d.caught_up(later + SETTLE);
        let ready = d.ready(later + SETTLE);
        assert_eq!(ready.len(), 1);
        assert_eq!(ready[0].node, "controller-3");
    }
}
