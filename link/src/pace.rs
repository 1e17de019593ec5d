//! The real-time clock (`clock.mode = "realtime"`): tick `t` starts at its slot, `tick_ms`
//! after the slot of `t - 1`; the agents' commands are gathered within the first
//! [`WINDOW_PERCENT`] % of the slot, the rest is left to the step, the records and the bridges.
//! A tick that starts later than its slot (the previous one overran) is counted and reported,
//! never silently stretched; after a pause longer than a tick (a restart's rejoin holds the
//! clock) the schedule starts again from the late tick, counted once.

use proto::wire::ClockReport;
use proto::ClockParams;
use std::time::{Duration, Instant};

/// Share of a slot in which commands are gathered (%).
pub const WINDOW_PERCENT: u32 = 90;
/// Lateness below this is the scheduler's jitter, not an overrun.
pub const OVERRUN_TOLERANCE: Duration = Duration::from_millis(1);

/// Paces the ticks of a real-time run.
#[derive(Clone, Debug)]
pub struct Pacer {
    period: Duration,
    /// The tick the schedule is anchored on, and when its slot began.
    anchor: Option<(u64, Instant)>,
    report: ClockReport,
}

impl Pacer {
    /// A pacer for `clock`.
    pub fn new(clock: &ClockParams) -> Pacer {
        Pacer {
            period: Duration::from_millis(clock.tick_ms),
            anchor: None,
            report: ClockReport {
                mode: clock.mode.name().to_string(),
                tick_ms: clock.tick_ms,
                ..ClockReport::default()
            },
        }
    }

    /// When the slot of `tick` begins (ticks before the anchor have no slot: now).
    fn slot(&self, tick: u64) -> Instant {
        match self.anchor {
            Some((first, at)) if tick >= first => {
                at + self.period * u32::try_from(tick - first).unwrap_or(u32::MAX)
            }
            _ => Instant::now(),
        }
    }

    /// Waits for the slot of `tick` to begin; counts it as an overrun when it began already.
    pub fn begin(&mut self, tick: u64) {
        let Some(_) = self.anchor else {
            self.anchor = Some((tick, Instant::now()));
            return;
        };
        let slot = self.slot(tick);
        let now = Instant::now();
        if now < slot {
            std::thread::sleep(slot - now);
            return;
        }
        let late = now - slot;
        if late >= OVERRUN_TOLERANCE {
            self.report.overruns += 1;
            let ms = late.as_secs_f64() * 1e3;
            self.report.max_overrun_ms = self.report.max_overrun_ms.max(ms);
            tracing::debug!(tick, late_ms = ms, "tick overran its slot");
        }
        if late > self.period {
            tracing::warn!(
                tick,
                late_ms = late.as_secs_f64() * 1e3,
                "more than a tick late: the real-time schedule starts again from this tick"
            );
            self.anchor = Some((tick, now));
        }
    }

    /// The clock was held (a viewer's pause): the schedule starts again from the next tick,
    /// which is not late.
    pub fn restart(&mut self) {
        self.anchor = None;
    }

    /// When the gathering of `tick`'s commands ends.
    pub fn window_end(&self, tick: u64) -> Instant {
        self.slot(tick) + self.period * WINDOW_PERCENT / 100
    }

    /// Robot `robot`'s command missed its window: it keeps its previous one.
    pub fn late(&mut self, robot: usize) {
        self.report.late_commands += 1;
        *self.report.late_by_robot.entry(robot as u32).or_default() += 1;
    }

    pub fn report(&self) -> &ClockReport {
        &self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::ClockMode;

    fn clock(tick_ms: u64) -> ClockParams {
        ClockParams {
            mode: ClockMode::Realtime,
            tick_ms,
        }
    }

    #[test]
    fn ticks_start_on_their_slots_and_a_late_one_is_counted() {
        let mut pacer = Pacer::new(&clock(20));
        let start = Instant::now();
        pacer.begin(0);
        pacer.begin(1);
        pacer.begin(2);
        let took = start.elapsed();
        assert!(took >= Duration::from_millis(40), "{took:?}");
        assert_eq!(pacer.report().overruns, 0);
        // Tick 2's work takes 30 ms: tick 3 starts 10 ms late.
        std::thread::sleep(Duration::from_millis(30));
        pacer.begin(3);
        assert_eq!(pacer.report().overruns, 1);
        assert!(pacer.report().max_overrun_ms >= 9.0);
        pacer.late(1);
        assert_eq!(pacer.report().late_by_robot.get(&1), Some(&1));
        assert_eq!(pacer.report().mode, "realtime");
    }

    #[test]
    fn after_a_long_pause_the_schedule_starts_again() {
        let mut pacer = Pacer::new(&clock(10));
        pacer.begin(0);
        std::thread::sleep(Duration::from_millis(50));
        pacer.begin(1);
        assert_eq!(pacer.report().overruns, 1);
        // Re-anchored on tick 1: tick 2 waits for its slot again instead of running late.
        let before = Instant::now();
        pacer.begin(2);
        assert!(before.elapsed() >= Duration::from_millis(8));
        assert_eq!(pacer.report().overruns, 1);
        assert!(pacer.window_end(2) > Instant::now());
    }
}
