//! The fixed-rate driver: sleeps to each deadline, then spins the last stretch, calls the tick, and
//! measures the timing.
//!
//! Deadlines are `start + i * period` (no drift). Each wait is `std::thread::sleep` until `spin`
//! before the deadline, then a busy wait (`std::hint::spin_loop`) to the deadline itself: the sleep
//! leaves the CPU to others, the spin absorbs the scheduler's wake-up latency. A tick that starts
//! more than a whole period late skips the deadlines it missed (counted as overruns) instead of
//! running a burst of catch-up ticks.
//!
//! Measured per tick: the lateness (tick start minus its deadline), the period error (|interval
//! between consecutive tick starts minus the period|) and the tick's own duration. The samples are
//! stored in buffers allocated before the loop; nothing in the loop allocates.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// Drives a tick function at a fixed period.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Driver {
    /// The period (1 / rate).
    pub period: Duration,
    /// How long before each deadline sleeping ends and spinning begins (default 300 us).
    pub spin: Duration,
}

/// p50, p99 and max of a timing series.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Percentiles {
    /// Median.
    pub p50: Duration,
    /// 99th percentile (nearest rank).
    pub p99: Duration,
    /// Maximum.
    pub max: Duration,
}

impl Percentiles {
    fn of(samples: &mut [u64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_unstable();
        let rank = |q: f64| {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
            let i = ((q * samples.len() as f64).ceil() as usize).clamp(1, samples.len()) - 1;
            Duration::from_nanos(samples[i])
        };
        Self { p50: rank(0.5), p99: rank(0.99), max: Duration::from_nanos(samples[samples.len() - 1]) }
    }
}

impl core::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        write!(f, "p50 {:.1} us, p99 {:.1} us, max {:.1} us", us(self.p50), us(self.p99), us(self.max))
    }
}

/// What a run measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Timing {
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines skipped because a tick started more than a period late.
    pub overruns: u64,
    /// Tick start minus deadline.
    pub lateness: Percentiles,
    /// |interval between tick starts - period|: the period jitter.
    pub period_error: Percentiles,
    /// The tick function's own run time.
    pub tick_duration: Percentiles,
    /// Wall time of the run.
    pub elapsed: Duration,
}

impl Driver {
    /// A driver at `hz` ticks a second.
    ///
    /// # Panics
    /// Never for a finite `hz > 0`; other values give a 1-second period.
    #[must_use]
    pub fn new(hz: f64) -> Self {
        let period =
            if hz.is_finite() && hz > 0.0 { Duration::from_secs_f64(1.0 / hz) } else { Duration::from_secs(1) };
        Self { period, spin: Duration::from_micros(300) }
    }

    /// Runs `tick(now)` at each deadline until it returns `Break` or `max_ticks` ticks ran; `now` is
    /// the time since `epoch` (pass the same epoch the executor's other calls use). Returns the
    /// timing and the `Break` value.
    pub fn run<T>(
        &self,
        epoch: Instant,
        max_ticks: u64,
        mut tick: impl FnMut(Duration) -> ControlFlow<T>,
    ) -> (Timing, Option<T>) {
        let cap = usize::try_from(max_ticks.min(1 << 22)).unwrap_or(1 << 22);
        let (mut late, mut err, mut dur) = (Vec::with_capacity(cap), Vec::with_capacity(cap), Vec::with_capacity(cap));
        let nanos = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let start = Instant::now();
        let mut deadline = start;
        let mut previous: Option<Instant> = None;
        let mut timing = Timing::default();
        let mut result = None;
        while timing.ticks < max_ticks {
            let wake = deadline.checked_sub(self.spin).unwrap_or(deadline);
            let now = Instant::now();
            if now < wake {
                std::thread::sleep(wake - now);
            }
            while Instant::now() < deadline {
                std::hint::spin_loop();
            }
            let began = Instant::now();
            if late.len() < cap {
                late.push(nanos(began - deadline));
                if let Some(p) = previous {
                    err.push(nanos((began - p).abs_diff(self.period)));
                }
            }
            previous = Some(began);
            let flow = tick(began.saturating_duration_since(epoch));
            if dur.len() < cap {
                dur.push(nanos(began.elapsed()));
            }
            timing.ticks += 1;
            if let ControlFlow::Break(t) = flow {
                result = Some(t);
                break;
            }
            deadline += self.period;
            let behind = Instant::now().saturating_duration_since(deadline);
            if behind > self.period {
                let missed = u64::try_from(behind.as_nanos() / self.period.as_nanos().max(1)).unwrap_or(0);
                timing.overruns += missed;
                deadline += self.period * u32::try_from(missed).unwrap_or(u32::MAX);
            }
        }
        timing.elapsed = start.elapsed();
        timing.lateness = Percentiles::of(&mut late);
        timing.period_error = Percentiles::of(&mut err);
        timing.tick_duration = Percentiles::of(&mut dur);
        (timing, result)
    }
}
