//! The supervisor's check of the world's fault requests against the run's fault plan: a request
//! that neither the plan nor the world's rules for lost agents could have produced (a forged
//! request, a bug) is refused with the reason, counted in `transport.json`
//! (`dropped.off_plan_requests`), and never carried out.
//!
//! What the world may ask, and when:
//! - stop robot k at tick t: a planned hang of k starting at t;
//! - resume k at t: a planned hang of k that started at t - n and ends at t, shorter than
//!   `hang_ticks_to_crash` (a longer one is declared hung and killed instead);
//! - kill k at t: a planned (or random) kill of k at t, a planned hang of k declared at
//!   t0 + `hang_ticks_to_crash`, or an agent the world found silent (a stall: any running agent,
//!   any tick, which no plan foresees, so only "it runs" is checked);
//! - restart k: only with `restart = "on-failure"`, once k's agent is gone, as k's next restart,
//!   within `max_restarts`;
//! - kill the world at t: the plan's `kill_world` at t, on the first attempt only.

use proto::faults::{Fault, FaultAction, FaultPlan, RestartPolicy};

/// What the plan lets the world ask of the supervisor in one run.
#[derive(Clone, Debug)]
pub struct RequestCheck {
    schedule: Vec<Fault>,
    hang_ticks_to_crash: u64,
    restart: RestartPolicy,
    max_restarts: u32,
    /// Restarts granted so far, by robot.
    restarts: Vec<u32>,
}

impl RequestCheck {
    /// The check for attempt `attempt` of a run of `robots` robots and `steps` ticks.
    pub fn new(
        plan: &FaultPlan,
        seed: u64,
        trial: u64,
        robots: usize,
        steps: u64,
        attempt: u32,
    ) -> RequestCheck {
        RequestCheck {
            schedule: plan.schedule(seed, trial, robots, steps, attempt),
            hang_ticks_to_crash: u64::from(plan.hang_ticks_to_crash),
            restart: plan.restart,
            max_restarts: plan.max_restarts,
            restarts: vec![0; robots],
        }
    }

    /// Whether the world may ask `action` at `tick`; `agent_running` says whether the robot's
    /// agent process (if the request names one) runs now. `Err` says why not.
    pub fn check(
        &mut self,
        tick: u64,
        action: FaultAction,
        agent_running: bool,
    ) -> Result<(), String> {
        let h = self.hang_ticks_to_crash;
        let planned = |f: &dyn Fn(&Fault) -> bool| self.schedule.iter().any(f);
        let off_plan = |what: String| Err(format!("{what}: the fault plan has no such fault"));
        match action {
            FaultAction::StopAgent { robot } => {
                if planned(
                    &|f| matches!(*f, Fault::Hang { robot: r, tick: t, .. } if r == robot && t == tick),
                ) {
                    Ok(())
                } else {
                    off_plan(format!("stop robot {robot} at tick {tick}"))
                }
            }
            FaultAction::ResumeAgent { robot } => {
                if planned(&|f| {
                    matches!(*f, Fault::Hang { robot: r, tick: t, ticks: n }
                        if r == robot && n < h && t.checked_add(n) == Some(tick))
                }) {
                    Ok(())
                } else {
                    off_plan(format!("resume robot {robot} at tick {tick}"))
                }
            }
            FaultAction::KillAgent { robot } => {
                let scheduled = planned(&|f| match *f {
                    Fault::Kill { robot: r, tick: t } => r == robot && t == tick,
                    Fault::Hang {
                        robot: r,
                        tick: t,
                        ticks: n,
                    } => r == robot && n >= h && t.checked_add(h) == Some(tick),
                    Fault::KillWorld { .. } => false,
                });
                // Otherwise a stall: the world found a running agent silent.
                if scheduled || agent_running {
                    Ok(())
                } else {
                    off_plan(format!(
                        "kill robot {robot} at tick {tick} (its agent is not running)"
                    ))
                }
            }
            FaultAction::RestartAgent { robot, restart, .. } => {
                let r = robot as usize;
                let done = self.restarts.get(r).copied().ok_or_else(|| {
                    format!(
                        "no robot {robot}: the robots are 0..{}",
                        self.restarts.len()
                    )
                })?;
                if self.restart != RestartPolicy::OnFailure {
                    return Err(format!(
                        "restart robot {robot}: the plan restarts no agent (`faults.restart` is \"never\")"
                    ));
                }
                if agent_running {
                    return Err(format!(
                        "restart robot {robot} at tick {tick}: its agent is running"
                    ));
                }
                if restart != done + 1 || restart > self.max_restarts {
                    return Err(format!(
                        "restart {restart} of robot {robot}: it had {done} restarts, at most {} \
                         are allowed (`faults.max_restarts`)",
                        self.max_restarts
                    ));
                }
                self.restarts[r] = restart;
                Ok(())
            }
            FaultAction::KillWorld => {
                if planned(&|f| matches!(*f, Fault::KillWorld { tick: t } if t == tick)) {
                    Ok(())
                } else {
                    off_plan(format!("kill the world at tick {tick}"))
                }
            }
            FaultAction::CrashBody { robot } => Err(format!(
                "crash robot {robot}'s body: not the supervisor's to do"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::faults::{HangAt, KillAt};

    fn check(plan: FaultPlan, attempt: u32) -> RequestCheck {
        RequestCheck::new(&plan, 1, 0, 4, 1000, attempt)
    }

    #[test]
    fn requests_the_plan_could_not_produce_are_refused() {
        let plan = FaultPlan {
            kill: vec![KillAt { robot: 1, tick: 50 }],
            hang: vec![
                HangAt {
                    robot: 2,
                    tick: 100,
                    ticks: 2,
                },
                HangAt {
                    robot: 3,
                    tick: 200,
                    ticks: 40,
                },
            ],
            kill_world: Some(900),
            restart: RestartPolicy::OnFailure,
            max_restarts: 1,
            hang_ticks_to_crash: 3,
            ..FaultPlan::default()
        };
        let mut c = check(plan.clone(), 0);
        // What the plan asks for.
        assert_eq!(
            c.check(50, FaultAction::KillAgent { robot: 1 }, true),
            Ok(())
        );
        assert_eq!(
            c.check(100, FaultAction::StopAgent { robot: 2 }, true),
            Ok(())
        );
        assert_eq!(
            c.check(102, FaultAction::ResumeAgent { robot: 2 }, true),
            Ok(())
        );
        assert_eq!(
            c.check(200, FaultAction::StopAgent { robot: 3 }, true),
            Ok(())
        );
        // The long hang is declared at 203 and killed (the agent is stopped, not running).
        assert_eq!(
            c.check(203, FaultAction::KillAgent { robot: 3 }, false),
            Ok(())
        );
        let restart = |restart| FaultAction::RestartAgent {
            robot: 1,
            restart,
            record: 0,
        };
        assert_eq!(c.check(100, restart(1), false), Ok(()));
        assert_eq!(c.check(900, FaultAction::KillWorld, true), Ok(()));
        // A stall: the world found a running agent silent, at any tick.
        assert_eq!(
            c.check(77, FaultAction::KillAgent { robot: 0 }, true),
            Ok(())
        );

        // What it never asks for.
        for (tick, action, running) in [
            (51, FaultAction::StopAgent { robot: 1 }, true),
            (100, FaultAction::StopAgent { robot: 0 }, true),
            (103, FaultAction::ResumeAgent { robot: 2 }, true),
            // The long hang is never resumed: it is declared hung.
            (240, FaultAction::ResumeAgent { robot: 3 }, true),
            (60, FaultAction::KillAgent { robot: 2 }, false),
            (899, FaultAction::KillWorld, true),
            (5, FaultAction::CrashBody { robot: 0 }, true),
        ] {
            let e = c.check(tick, action, running).unwrap_err();
            assert!(!e.is_empty(), "{action:?}");
        }
        // A restart past max_restarts, out of order, of a running agent, of no robot.
        assert!(c
            .check(300, restart(2), false)
            .unwrap_err()
            .contains("max_restarts"));
        let mut fresh = check(plan.clone(), 0);
        assert!(fresh.check(300, restart(2), false).is_err());
        assert!(fresh
            .check(300, restart(1), true)
            .unwrap_err()
            .contains("running"));
        let e = fresh
            .check(
                300,
                FaultAction::RestartAgent {
                    robot: 9,
                    restart: 1,
                    record: 0,
                },
                false,
            )
            .unwrap_err();
        assert!(e.contains("no robot 9"), "{e}");
        // A retry leaves the world's kill out; a plan without restarts restarts nothing.
        assert!(check(plan.clone(), 1)
            .check(900, FaultAction::KillWorld, true)
            .is_err());
        let never = FaultPlan {
            restart: RestartPolicy::Never,
            ..plan
        };
        assert!(check(never, 0)
            .check(100, restart(1), false)
            .unwrap_err()
            .contains("never"));
    }
}
