//! The one registry of engines, and the dispatch of a trial to its engine.
//!
//! An engine ([`Engine`], defined with the trial's vocabulary in [`crate::trial`]) runs one attempt of a trial and says, before anything starts, why it
//! cannot run a scenario ([`Engine::refusal`]). The registry ([`engine`]) maps each
//! [`EngineKind`] to its engine: `process` ([`crate::process::ProcessEngine`]), `inproc`
//! ([`crate::inproc::InprocEngine`]) and `sockets` ([`crate::sockets::SocketPeer`]). The engines
//! know the trial's types and this interface ([`crate::trial`]), never this module: the trial's
//! vocabulary is below them, the dispatch above.

pub use crate::trial::Engine;
use crate::trial::{EngineKind, TrialError, TrialOptions, TrialOutput};
use proto::Scenario;

/// Every engine, once.
static ENGINES: [&dyn Engine; 3] = [
    &crate::process::ProcessEngine,
    &crate::inproc::InprocEngine,
    &crate::sockets::SocketPeer,
];

/// The engine of `kind`.
pub fn engine(kind: EngineKind) -> &'static dyn Engine {
    ENGINES
        .iter()
        .copied()
        .find(|e| e.kind() == kind)
        .expect("every engine kind is registered")
}

/// Runs attempt `attempt` of one trial on the engine of `kind`, refused first if it cannot run
/// it.
pub fn run_attempt(
    scenario: &Scenario,
    kind: EngineKind,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let engine = engine(kind);
    if let Some(why) = engine.refusal(scenario, options) {
        return Err(TrialError::Unsupported(why));
    }
    engine.run_attempt(scenario, options, attempt)
}

/// Runs one trial on the engine of `kind`.
pub fn run_trial(
    scenario: &Scenario,
    kind: EngineKind,
    options: &TrialOptions,
) -> Result<TrialOutput, TrialError> {
    run_attempt(scenario, kind, options, 0)
}

/// Runs one trial and, if its world dies under it (see [`TrialError::is_world_failure`]), runs it
/// once more from scratch, as attempt 1 (which leaves out `faults.kill_world`). For sweeps.
pub fn run_trial_retrying(
    scenario: &Scenario,
    kind: EngineKind,
    options: &TrialOptions,
) -> Result<TrialOutput, TrialError> {
    match run_attempt(scenario, kind, options, 0) {
        Err(e)
            if e.is_world_failure() && !options.stop.load(std::sync::atomic::Ordering::Relaxed) =>
        {
            tracing::warn!(
                scenario = %scenario.name,
                trial = scenario.trial,
                "the trial failed ({e}); retrying it from scratch once"
            );
            run_attempt(scenario, kind, options, 1)
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_its_engine_and_the_in_process_engine_refuses_the_real_time_clock() {
        for kind in EngineKind::ALL {
            assert_eq!(engine(kind).kind(), kind);
        }
        let mut scenario = proto::Scenario::paper();
        scenario.clock.mode = proto::ClockMode::Realtime;
        let options = TrialOptions::default();
        let why = engine(EngineKind::Inproc).refusal(&scenario, &options);
        assert!(why.is_some_and(|w| w.contains("real-time")));
        assert!(engine(EngineKind::Process)
            .refusal(&scenario, &options)
            .is_none());
        let err = run_trial(&scenario, EngineKind::Inproc, &options).unwrap_err();
        assert!(matches!(err, TrialError::Unsupported(_)), "{err}");
    }
}
