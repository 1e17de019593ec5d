//! Fault injection from the command line: the flags of `cogswarm run` that add to or replace the
//! scenario's `[faults]` section. The plan's semantics live in `proto::faults`, shared by both
//! engines; the process engine's supervisor (killing, stopping and restarting agents for the
//! world) lives in `process.rs`.

use proto::faults::{FaultPlan, HangAt, KillAt, RestartPolicy};

/// `--restart`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RestartArg {
    /// A lost agent's body crashes.
    Never,
    /// A lost agent is restarted from its last checkpoint after a back-off.
    OnFailure,
}

/// The fault-injection flags of `cogswarm run`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct FaultArgs {
    /// Kill robot ROBOT's agent at the start of tick TICK (repeatable; adds to `faults.kill`).
    #[arg(long = "kill", value_name = "ROBOT@TICK", value_parser = KillAt::parse)]
    pub kill: Vec<KillAt>,
    /// Kill this fraction of the robots, each once at a random tick (`faults.kill_rate`).
    #[arg(long, value_name = "FRACTION")]
    pub kill_rate: Option<f64>,
    /// Stop robot ROBOT's agent (SIGSTOP) at tick TICK for TICKS ticks (repeatable; adds to
    /// `faults.hang`).
    #[arg(long = "hang", value_name = "ROBOT@TICK:TICKS", value_parser = HangAt::parse)]
    pub hang: Vec<HangAt>,
    /// Kill the world-server at the start of tick TICK: the trial fails (`faults.kill_world`).
    #[arg(long, value_name = "TICK")]
    pub kill_world: Option<u64>,
    /// What happens to a robot whose agent died (`faults.restart`).
    #[arg(long, value_enum)]
    pub restart: Option<RestartArg>,
    /// Most restarts of one robot (`faults.max_restarts`).
    #[arg(long, value_name = "N")]
    pub max_restarts: Option<u32>,
    /// Down time of a robot's first restart in ticks, doubling with each further one
    /// (`faults.backoff_ticks`).
    #[arg(long, value_name = "TICKS")]
    pub backoff_ticks: Option<u64>,
    /// With restarts on, agents checkpoint their brain every this many ticks
    /// (`faults.checkpoint_every`).
    #[arg(long, value_name = "TICKS")]
    pub checkpoint_every: Option<u64>,
    /// Missed command deadlines after which an agent is declared hung
    /// (`faults.hang_ticks_to_crash`).
    #[arg(long, value_name = "N")]
    pub hang_ticks_to_crash: Option<u32>,
    /// Process engine: how long the world waits for a command before checking the agent
    /// (`faults.deadline_ms`).
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<u64>,
}

impl FaultArgs {
    /// Applies the flags to a scenario's fault plan (validate the scenario afterwards).
    pub fn apply(&self, plan: &mut FaultPlan) {
        plan.kill.extend(self.kill.iter().copied());
        plan.hang.extend(self.hang.iter().copied());
        if let Some(v) = self.kill_rate {
            plan.kill_rate = v;
        }
        if let Some(v) = self.kill_world {
            plan.kill_world = Some(v);
        }
        if let Some(v) = self.restart {
            plan.restart = match v {
                RestartArg::Never => RestartPolicy::Never,
                RestartArg::OnFailure => RestartPolicy::OnFailure,
            };
        }
        if let Some(v) = self.max_restarts {
            plan.max_restarts = v;
        }
        if let Some(v) = self.backoff_ticks {
            plan.backoff_ticks = v;
        }
        if let Some(v) = self.checkpoint_every {
            plan.checkpoint_every = v;
        }
        if let Some(v) = self.hang_ticks_to_crash {
            plan.hang_ticks_to_crash = v;
        }
        if let Some(v) = self.deadline_ms {
            plan.deadline_ms = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        faults: FaultArgs,
    }

    #[test]
    fn flags_add_to_the_plan_and_bad_ones_name_the_flag() {
        let cli = Cli::try_parse_from([
            "x",
            "--kill",
            "3@50",
            "--kill",
            "1@7",
            "--hang",
            "2@9:4",
            "--restart",
            "on-failure",
            "--kill-rate",
            "0.1",
        ])
        .unwrap();
        let mut plan = FaultPlan::default();
        cli.faults.apply(&mut plan);
        assert_eq!(plan.kill.len(), 2);
        assert_eq!(plan.hang[0].ticks, 4);
        assert_eq!(plan.restart, RestartPolicy::OnFailure);
        assert_eq!(plan.kill_rate, 0.1);
        let e = Cli::try_parse_from(["x", "--kill", "3-50"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--kill") && e.contains("ROBOT@TICK"), "{e}");
        let e = Cli::try_parse_from(["x", "--restart", "always"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--restart"), "{e}");
    }
}
