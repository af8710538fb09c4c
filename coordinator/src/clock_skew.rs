//! How far apart the areas' simulated clocks drift in a realtime run.
//!
//! A realtime plant slips its schedule after an overrun instead of catching up, and without
//! a bound each plant would slip on its own: area 1 at t = 247 s while area 3 is already at
//! 250 s. Events scheduled at one simulated time then happen at different wall times in
//! different areas, and a neighbour's frequency share comes from another simulated moment.
//! Plants hold themselves within a few steps of their neighbours (plant-node's
//! `max_neighbour_lead_steps`); lockstep has no drift at all. A realtime report says how large
//! it was.
//!
//! Each measurement carries its step and its sender's wall clock. At the moment area i sent
//! step k, area j had sent its steps up to k_j; k - k_j is how many steps i's clock was ahead
//! of j's then. The skew is the largest such difference over all pairs and steps. It compares
//! the plants' wall clocks: meaningful on one host (or with synchronised clocks).

/// Skew figures over a run, in steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSkew {
    /// The largest difference seen between two areas' steps at one moment.
    pub max_steps: u64,
    /// The 99th percentile over every measurement of its area's largest difference to any
    /// other area.
    pub p99_steps: u64,
}

/// `sent_wall_ns[i][k]`: when area i sent its measurement of step k (0: not received).
/// None with fewer than two areas heard from.
pub fn clock_skew(sent_wall_ns: &[Vec<u64>]) -> Option<ClockSkew> {
    // Per area, the (step, sent) pairs received, in step order; a plant's clock only moves
    // forward, so the send times are in order too (kept so by a running maximum).
    let sent: Vec<Vec<(u64, u64)>> = sent_wall_ns
        .iter()
        .map(|walls| {
            let mut latest = 0u64;
            walls
                .iter()
                .enumerate()
                .filter(|(_, w)| **w != 0)
                .map(|(k, w)| {
                    latest = latest.max(*w);
                    (k as u64, latest)
                })
                .collect()
        })
        .filter(|v: &Vec<(u64, u64)>| !v.is_empty())
        .collect();
    if sent.len() < 2 {
        return None;
    }
    let mut per_measurement = Vec::new();
    for (i, own) in sent.iter().enumerate() {
        // For every other area a cursor that only moves forward: O(areas^2 x steps).
        let mut cursors = vec![0usize; sent.len()];
        for &(k, w) in own {
            let mut worst = 0u64;
            for (j, other) in sent.iter().enumerate() {
                if j == i {
                    continue;
                }
                let c = &mut cursors[j];
                while *c + 1 < other.len() && other[*c + 1].1 <= w {
                    *c += 1;
                }
                // Area j's step at the moment i sent step k (before its first send: 0;
                // across measurements missing from the record: interpolated, so that a gap
                // does not read as a lag).
                let (k_c, w_c) = other[*c];
                let k_j = match other.get(*c + 1) {
                    _ if w_c > w => 0,
                    Some(&(k_n, w_n)) if k_n > k_c + 1 && w_n > w_c => {
                        let fraction = (w - w_c) as f64 / (w_n - w_c) as f64;
                        k_c + (fraction * (k_n - k_c) as f64) as u64
                    }
                    _ => k_c,
                };
                worst = worst.max(k.saturating_sub(k_j));
            }
            per_measurement.push(worst);
        }
    }
    per_measurement.sort_unstable();
    let max_steps = *per_measurement.last()?;
    let p99_steps = per_measurement[(per_measurement.len() - 1) * 99 / 100];
    Some(ClockSkew {
        max_steps,
        p99_steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Send times of `steps` steps at `period_ns`, starting at `t0`, with `slip_ns` added from
    /// step `slip_from` on.
    fn walls(steps: u64, period_ns: u64, t0: u64, slip_from: u64, slip_ns: u64) -> Vec<u64> {
        (0..steps)
            .map(|k| t0 + k * period_ns + if k >= slip_from { slip_ns } else { 0 })
            .collect()
    }

    #[test]
    fn plants_on_one_schedule_have_no_skew_and_a_slip_counts_in_steps() {
        // 1 ms steps; area 2 sends 0.3 ms after area 1 (jitter within a step, not drift).
        let on_time = [
            walls(200, 1_000_000, 1, 0, 0),
            walls(200, 1_000_000, 300_001, 0, 0),
        ];
        let skew = clock_skew(&on_time).unwrap();
        assert_eq!(skew.max_steps, 1, "{skew:?}");
        // Area 1 stalls 5 ms at step 100 and never catches up: 5 steps behind from then on.
        let slipped = [
            walls(200, 1_000_000, 1, 100, 5_000_000),
            walls(200, 1_000_000, 1, 0, 0),
        ];
        let skew = clock_skew(&slipped).unwrap();
        assert_eq!(skew.max_steps, 5, "{skew:?}");
        // A quarter of all measurements (area 2's from step 105 on) are 5 ahead: p99 too.
        assert_eq!(skew.p99_steps, 5, "{skew:?}");
    }

    #[test]
    fn missing_measurements_and_single_areas_are_handled() {
        let mut a = walls(100, 1_000_000, 1, 0, 0);
        a[40..60].iter_mut().for_each(|w| *w = 0);
        let b = walls(100, 1_000_000, 1, 0, 0);
        assert_eq!(clock_skew(&[a.clone(), b]).unwrap().max_steps, 0);
        assert_eq!(clock_skew(&[a]), None);
        assert_eq!(clock_skew(&[vec![0; 10], vec![0; 10]]), None);
    }
}
