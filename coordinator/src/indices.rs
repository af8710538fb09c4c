//! Performance indices (the paper's Appendix C) and per-area figures of a run.
//!
//! All four integral indices are summed over areas (Appendix C writes the sum for ITAE and IAE
//! but a single area for ITSE and ISE; we sum all four so they are comparable):
//! ITAE = int t sum_i(|df_i| + |dP_tie,i|) dt, IAE = int sum_i(|df_i| + |dP_tie,i|) dt,
//! ITSE = int t sum_i(df_i^2 + dP_tie,i^2) dt, ISE = int sum_i(df_i^2 + dP_tie,i^2) dt.
//! Quadrature: the trapezoidal rule on the step grid.

use serde::Serialize;

use crate::trace::RunTrace;

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Indices {
    #[serde(rename = "ITAE")]
    pub itae: f64,
    #[serde(rename = "IAE")]
    pub iae: f64,
    #[serde(rename = "ITSE")]
    pub itse: f64,
    #[serde(rename = "ISE")]
    pub ise: f64,
}

/// Trapezoidal integral of samples `y` on the uniform grid `t`.
pub fn trapezoid(t: &[f64], y: &[f64]) -> f64 {
    t.windows(2)
        .zip(y.windows(2))
        .map(|(t, y)| 0.5 * (t[1] - t[0]) * (y[0] + y[1]))
        .sum()
}

pub fn indices(trace: &RunTrace) -> Indices {
    let n = trace.len();
    let mut abs_sum = vec![0.0; n];
    let mut sq_sum = vec![0.0; n];
    for area in &trace.areas {
        for (k, (f, p)) in area.frequency().zip(area.tie_line()).enumerate() {
            abs_sum[k] += f.abs() + p.abs();
            sq_sum[k] += f * f + p * p;
        }
    }
    let t = &trace.time_s;
    let weighted = |y: &[f64]| -> Vec<f64> { y.iter().zip(t).map(|(y, t)| y * t).collect() };
    Indices {
        itae: trapezoid(t, &weighted(&abs_sum)),
        iae: trapezoid(t, &abs_sum),
        itse: trapezoid(t, &weighted(&sq_sum)),
        ise: trapezoid(t, &sq_sum),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AreaFigures {
    /// 1-based area number.
    pub area: usize,
    /// The kind of law the area ran.
    pub controller: String,
    pub max_abs_df: f64,
    pub max_abs_tie: f64,
    pub final_df: f64,
    pub final_tie: f64,
    /// Time after the last scheduled disturbance change until |df| and |dP_tie| stay inside
    /// their bands; null when they have not settled by the end.
    pub settling_s: Option<f64>,
    /// Total variation of mu, sum |mu(k+1) - mu(k)|: the chattering measure.
    pub control_tv: f64,
    /// int |mu| dt.
    pub control_effort: f64,
    pub max_abs_command: f64,
}

pub fn area_figures(
    trace: &RunTrace,
    settle_from_s: f64,
    band_fraction: f64,
    band_floor_pu: f64,
) -> Vec<AreaFigures> {
    let t = &trace.time_s;
    trace
        .areas
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let df: Vec<f64> = a.frequency().collect();
            let tie: Vec<f64> = a.tie_line().collect();
            let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let (max_df, max_tie) = (max_abs(&df), max_abs(&tie));
            let band_df = (band_fraction * max_df).max(band_floor_pu);
            let band_tie = (band_fraction * max_tie).max(band_floor_pu);
            let outside = |k: usize| df[k].abs() > band_df || tie[k].abs() > band_tie;
            let last = df.len().saturating_sub(1);
            let settling_s = if df.is_empty() || outside(last) {
                None
            } else {
                let last_out = (0..df.len())
                    .rev()
                    .find(|&k| t[k] >= settle_from_s && outside(k));
                Some(match last_out {
                    Some(k) => t[(k + 1).min(last)] - settle_from_s,
                    None => 0.0,
                })
            };
            let mu = &a.command_pu;
            let control_tv = mu.windows(2).map(|w| (w[1] - w[0]).abs()).sum();
            let abs_mu: Vec<f64> = mu.iter().map(|m| m.abs()).collect();
            AreaFigures {
                area: i + 1,
                controller: trace
                    .area_controllers
                    .get(i)
                    .unwrap_or(&trace.controller)
                    .clone(),
                max_abs_df: max_df,
                max_abs_tie: max_tie,
                final_df: df.last().copied().unwrap_or(0.0),
                final_tie: tie.last().copied().unwrap_or(0.0),
                settling_s,
                control_tv,
                control_effort: trapezoid(t, &abs_mu),
                max_abs_command: max_abs(mu),
            }
        })
        .collect()
}

/// Bounded and not growing: every sample finite, |x| below 10 pu, and the peak of
/// sum_i(|df_i| + |dP_tie,i|) over the last window at most 1.5 times the window before it
/// (windows of min(20 s, T/4)), or below 1e-6.
pub fn is_stable(trace: &RunTrace) -> bool {
    let n = trace.len();
    if n < 8 {
        return true;
    }
    let mut err = vec![0.0; n];
    for a in &trace.areas {
        for (k, x) in a.states.iter().enumerate() {
            if x.iter().any(|v| !v.is_finite() || v.abs() > 10.0) {
                return false;
            }
            err[k] += x[0].abs() + x[1].abs();
        }
        if a.command_pu.iter().any(|v| !v.is_finite()) {
            return false;
        }
    }
    let duration = trace.time_s[n - 1] - trace.time_s[0];
    let w = (20.0f64).min(duration / 4.0);
    let t_end = trace.time_s[n - 1];
    let peak = |from: f64, to: f64| {
        trace
            .time_s
            .iter()
            .zip(&err)
            .filter(|(t, _)| **t > from && **t <= to)
            .fold(0.0f64, |m, (_, e)| m.max(*e))
    };
    let last = peak(t_end - w, t_end);
    let before = peak(t_end - 2.0 * w, t_end - w);
    last <= 1e-6 || last <= 1.5 * before
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::AreaTrace;

    fn trace_of(f: impl Fn(f64) -> (f64, f64), t_end: f64, n: usize) -> RunTrace {
        let time_s: Vec<f64> = (0..=n).map(|k| t_end * k as f64 / n as f64).collect();
        let mut area = AreaTrace::default();
        for &t in &time_s {
            let (df, tie) = f(t);
            let mut x = [0.0; 7];
            x[1] = df;
            x[0] = tie;
            area.states.push(x);
            area.command_pu.push(0.0);
        }
        RunTrace {
            step_s: t_end / n as f64,
            time_s,
            areas: vec![area.clone(), area],
            ..Default::default()
        }
    }

    #[test]
    fn indices_of_signals_with_known_integrals() {
        // df = 1, tie = 0 on [0, 2] in two areas: IAE = 4, ISE = 4, ITAE = ITSE = 2 * 2 = 4.
        let tr = trace_of(|_| (1.0, 0.0), 2.0, 200);
        let ix = indices(&tr);
        assert!((ix.iae - 4.0).abs() < 1e-12);
        assert!((ix.ise - 4.0).abs() < 1e-12);
        assert!((ix.itae - 4.0).abs() < 1e-12);
        assert!((ix.itse - 4.0).abs() < 1e-12);
        // df = e^{-t}, tie = -t on [0, 3] in two areas.
        let tr = trace_of(|t| ((-t).exp(), -t), 3.0, 30_000);
        let ix = indices(&tr);
        let e3 = (-3.0f64).exp();
        let iae = 2.0 * ((1.0 - e3) + 4.5);
        let ise = 2.0 * ((1.0 - (-6.0f64).exp()) / 2.0 + 9.0);
        let itae = 2.0 * ((1.0 - 4.0 * e3) + 9.0); // int t e^-t = 1 - (1+t)e^-t; int t^2 = 9
        let itse = 2.0 * ((1.0 - 7.0 * (-6.0f64).exp()) / 4.0 + 81.0 / 4.0);
        for (got, want) in [
            (ix.iae, iae),
            (ix.ise, ise),
            (ix.itae, itae),
            (ix.itse, itse),
        ] {
            assert!((got - want).abs() / want < 1e-7, "{got} vs {want}");
        }
    }

    #[test]
    fn stability_flag_sees_growth() {
        assert!(is_stable(&trace_of(
            |t| ((-t / 5.0).exp(), 0.0),
            100.0,
            1000
        )));
        assert!(!is_stable(&trace_of(
            |t| (1e-3 * (t / 10.0).exp() * t.sin(), 0.0),
            100.0,
            1000
        )));
        assert!(!is_stable(&trace_of(
            |t| (if t > 50.0 { f64::NAN } else { 0.0 }, 0.0),
            100.0,
            1000
        )));
    }

    #[test]
    fn settling_time_after_last_event() {
        // |df| = e^{-(t-10)} after t = 10, band = 2 % of the peak 1: settles at ln(50) s.
        let tr = trace_of(
            |t| (if t < 10.0 { 1.0 } else { (-(t - 10.0)).exp() }, 0.0),
            30.0,
            30_000,
        );
        let figs = area_figures(&tr, 10.0, 0.02, 1e-6);
        let s = figs[0].settling_s.unwrap();
        assert!((s - 50f64.ln()).abs() < 2e-3, "{s}");
        let tr = trace_of(|_| (1.0, 0.0), 30.0, 300);
        assert_eq!(area_figures(&tr, 10.0, 0.02, 1e-6)[0].settling_s, None);
    }
}
