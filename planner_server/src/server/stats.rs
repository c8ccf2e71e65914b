//! Latency statistics for monitoring: the last samples of each stage, and their percentiles.

use std::collections::{BTreeMap, VecDeque};

pub use protocol::monitoring::Percentiles;

/// Samples kept per stage (older ones are dropped).
const KEEP: usize = 10_000;

/// Per-stage latency samples.
#[derive(Clone, Debug, Default)]
pub struct Latencies {
    samples: BTreeMap<&'static str, VecDeque<f64>>,
}

/// Percentile of sorted values (`q` in `[0, 1]`): the project's one definition (linear
/// between the closest ranks, so p50 is the median).
pub use protocol::numeric::percentile_of_sorted as percentile;

impl Latencies {
    /// Records one sample of `stage` (ms).
    pub fn record(&mut self, stage: &'static str, ms: f64) {
        let q = self.samples.entry(stage).or_default();
        if q.len() == KEEP {
            q.pop_front();
        }
        q.push_back(ms);
    }

    /// Records one plan's covering and path stages, and their sum as `covering_path` (the
    /// planning tail a robot waits for once the proxy is there).
    pub fn record_solve(&mut self, timings: &protocol::monitoring::Timings) {
        self.record("covering", timings.covering);
        self.record("path", timings.path);
        self.record("covering_path", timings.covering + timings.path);
    }

    /// Percentiles per stage.
    pub fn summary(&self) -> BTreeMap<String, Percentiles> {
        self.samples
            .iter()
            .map(|(stage, q)| {
                let mut v: Vec<f64> = q.iter().copied().collect();
                v.sort_by(f64::total_cmp);
                let p = Percentiles {
                    count: v.len(),
                    p50_ms: percentile(&v, 0.5),
                    p99_ms: percentile(&v, 0.99),
                    max_ms: v.last().copied().unwrap_or(0.0),
                };
                (stage.to_string(), p)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_ranks() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        // p50 of an even count is the mean of the two middle values, as a median is.
        assert_eq!(percentile(&v, 0.5), 50.5);
        assert!((percentile(&v, 0.99) - 99.01).abs() < 1e-9);
        assert_eq!(percentile(&[7.0], 0.99), 7.0);
        let mut l = Latencies::default();
        for x in [3.0, 1.0, 2.0] {
            l.record("proxy", x);
        }
        let s = l.summary();
        assert_eq!(s["proxy"].p50_ms, 2.0);
        assert_eq!(s["proxy"].max_ms, 3.0);
        assert_eq!(s["proxy"].count, 3);
        let timings = protocol::monitoring::Timings {
            covering: 1200.0,
            path: 30.0,
            ..Default::default()
        };
        l.record_solve(&timings);
        let s = l.summary();
        assert_eq!(s["covering"].max_ms, 1200.0);
        assert_eq!(s["path"].max_ms, 30.0);
        assert_eq!(s["covering_path"].max_ms, 1230.0);
    }
}
