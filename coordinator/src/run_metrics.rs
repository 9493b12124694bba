//! The runtime's own figures, written into `metrics.json` as `runtime`.

use crate::runtime::Wake;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Runtime figures added to `metrics.json` as `runtime`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct RuntimeMetrics {
    /// The run id.
    pub run_id: String,
    /// The transport (`iceoryx2` or `zenoh`).
    pub transport: &'static str,
    /// How robots were woken for each tick (`futex` or `events`; iceoryx2 only).
    pub wake: Option<Wake>,
    /// Robot processes the coordinator started (`--spawn`), else 0.
    pub spawned: usize,
    /// Robot processes (starts and restarts) forked from the robot
    /// zygote; the others started with an exec of their own
    /// (`--spawn-exec`, or the zygote failed).
    pub forked: usize,
    /// Seconds from the services' creation until every robot had joined.
    pub join_s: f64,
    /// Per-tick latency from publishing the snapshot to the last report (us).
    pub tick_latency_us: Latency,
    /// The tick rate over windows of [`RATE_WINDOW`] ticks.
    pub windowed_ticks_per_second: WindowedRate,
    /// Step reports accepted per robot id.
    pub reports: BTreeMap<String, u64>,
    /// Robots that missed a tick deadline and left the membership.
    pub failures: Vec<Failed>,
    /// Robots admitted again after a failure.
    pub rejoins: Vec<Rejoin>,
    /// Ticks on which `notify()` reached fewer listeners than there were
    /// members (iceoryx2 events only: a futex broadcast cannot miss a robot,
    /// which compares the sequence word before it sleeps).
    pub notify_shortfalls: u64,
    /// Exit codes of the spawned robot processes, by id (`null`: killed by a signal).
    pub robot_exit_codes: BTreeMap<String, Option<i32>>,
}

/// One failed robot.
#[derive(Debug, Clone, Serialize)]
pub struct Failed {
    /// Robot id.
    pub robot: u32,
    /// The tick at whose beginning it was killed by `--kill` (`null` otherwise).
    pub tick: Option<u64>,
    /// The tick whose report it missed or spoiled; it is absent from the
    /// snapshot of the next tick.
    pub detected_tick: u64,
    /// Milliseconds from the kill (or, without `--kill`, from the tick's
    /// notification) to the detection.
    pub detect_ms: f64,
    /// What happened: exited, killed by a signal, missed the deadline,
    /// process died, or rejected (and why).
    pub cause: String,
    /// Ticks from its removal until the survivors' polygon was regular
    /// again (side-length CV below 0.02); `null` if it never was.
    pub reformation_ticks: Option<u64>,
}

/// A robot that rejoined.
#[derive(Debug, Clone, Serialize)]
pub struct Rejoin {
    /// Robot id.
    pub robot: u32,
    /// The first snapshot it is a member of again.
    pub tick: u64,
    /// Its new incarnation.
    pub incarnation: u64,
    /// Seconds from its start (with --restart) or its hello to admission.
    pub join_s: f64,
}

/// Ticks per window of [`WindowedRate`].
pub const RATE_WINDOW: usize = 50;

/// The tick rate over consecutive windows of ticks (start of tick `k` to
/// start of tick `k + window`), so that start-up and the last ticks do not
/// blur the steady rate.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct WindowedRate {
    /// Ticks per window.
    pub window: usize,
    /// Number of whole windows.
    pub windows: usize,
    /// Median rate over the windows (ticks/s); `None` with no whole window.
    pub median: Option<f64>,
    /// Slowest window (ticks/s).
    pub min: Option<f64>,
    /// Fastest window (ticks/s).
    pub max: Option<f64>,
}

impl WindowedRate {
    /// The rates over the non-overlapping windows of `starts`.
    pub fn of(starts: &[Instant], window: usize) -> WindowedRate {
        let mut rates = Vec::new();
        let w = window.max(1);
        let mut k = 0;
        while k + w < starts.len() {
            let dt = (starts[k + w] - starts[k]).as_secs_f64();
            if dt > 0.0 {
                rates.push(w as f64 / dt);
            }
            k += w;
        }
        rates.sort_by(f64::total_cmp);
        WindowedRate {
            window: w,
            windows: rates.len(),
            median: (!rates.is_empty()).then(|| rates[rates.len() / 2]),
            min: rates.first().copied(),
            max: rates.last().copied(),
        }
    }
}

/// Latency percentiles.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Latency {
    /// Median (us).
    pub p50: f64,
    /// 99th percentile (us).
    pub p99: f64,
    /// Maximum (us).
    pub max: f64,
}

impl Latency {
    /// Percentiles of a set of samples (nearest rank).
    pub fn of(samples: &mut [f64]) -> Latency {
        if samples.is_empty() {
            return Latency::default();
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        Latency {
            p50: at(0.5),
            p99: at(0.99),
            max: samples[samples.len() - 1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn latency_percentiles_are_nearest_rank_over_every_sample() {
        // 1..=1000 us, shuffled: p50 is the rank-500 sample, p99 the
        // rank-990 one, max the largest.
        let mut samples: Vec<f64> = (1..=1000).map(|k| ((k * 7919) % 1000 + 1) as f64).collect();
        let l = Latency::of(&mut samples);
        assert_eq!((l.p50, l.p99, l.max), (501.0, 990.0, 1000.0));
        let one = Latency::of(&mut [42.0]);
        assert_eq!((one.p50, one.p99, one.max), (42.0, 42.0, 42.0));
        let none = Latency::of(&mut []);
        assert_eq!((none.p50, none.p99, none.max), (0.0, 0.0, 0.0));
    }

    #[test]
    fn windowed_rate_is_the_median_over_whole_windows() {
        let t0 = Instant::now();
        // 10 ticks of 10 ms, then 10 of 20 ms, then 10 of 5 ms, then 3 more.
        let mut starts = vec![t0];
        for step_ms in [10u64; 10]
            .iter()
            .chain(&[20; 10])
            .chain(&[5; 10])
            .chain(&[1; 3])
        {
            let last = *starts.last().expect("non-empty");
            starts.push(last + Duration::from_millis(*step_ms));
        }
        let r = WindowedRate::of(&starts, 10);
        assert_eq!((r.window, r.windows), (10, 3));
        let near = |a: Option<f64>, b: f64| (a.expect("a rate") - b).abs() < 1e-6;
        assert!(near(r.median, 100.0), "{r:?}");
        assert!(near(r.min, 50.0) && near(r.max, 200.0), "{r:?}");
        assert_eq!(WindowedRate::of(&starts[..5], 10).median, None);
    }
}
