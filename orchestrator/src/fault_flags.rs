//! Fault injection from the command line: the flags of `cogswarm run` that add to or replace the
//! scenario's `[faults]` section, each one an override of the one grammar (`proto::overrides`).
//! The plan's semantics live in `proto::faults`, shared by both engines; the process engine's
//! supervisor (killing, stopping and restarting agents for the world) lives in `process.rs`.

use proto::faults::{HangAt, KillAt, RestartPolicy};
use proto::overrides::{Op, Override, OverrideError};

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
    /// The flags as overrides: `--kill R@T` is `faults.kill += { robot = R, tick = T }`,
    /// `--hang R@T:N` is `faults.hang += { robot = R, tick = T, ticks = N }` (both after the
    /// scenario's own entries, in the order given), and every other flag `--x-y V` is
    /// `faults.x_y = V`. Validate the scenario afterwards.
    pub fn overrides(&self) -> Result<Vec<Override>, OverrideError> {
        let mut out = Vec::new();
        for k in &self.kill {
            out.push(entry("faults.kill", k)?);
        }
        for h in &self.hang {
            out.push(entry("faults.hang", h)?);
        }
        if let Some(v) = self.kill_rate {
            out.push(Override::set("faults.kill_rate", v));
        }
        if let Some(v) = self.kill_world {
            out.push(Override::set_whole("faults.kill_world", v)?);
        }
        if let Some(v) = self.restart {
            let policy = match v {
                RestartArg::Never => RestartPolicy::Never,
                RestartArg::OnFailure => RestartPolicy::OnFailure,
            };
            out.push(Override::set("faults.restart", policy.name()));
        }
        if let Some(v) = self.max_restarts {
            out.push(Override::set("faults.max_restarts", v));
        }
        if let Some(v) = self.backoff_ticks {
            out.push(Override::set_whole("faults.backoff_ticks", v)?);
        }
        if let Some(v) = self.checkpoint_every {
            out.push(Override::set_whole("faults.checkpoint_every", v)?);
        }
        if let Some(v) = self.hang_ticks_to_crash {
            out.push(Override::set("faults.hang_ticks_to_crash", v));
        }
        if let Some(v) = self.deadline_ms {
            out.push(Override::set_whole("faults.deadline_ms", v)?);
        }
        Ok(out)
    }
}

/// `key += entry`, the entry as the scenario's TOML writes it.
fn entry(key: &str, value: &impl serde::Serialize) -> Result<Override, OverrideError> {
    toml::Value::try_from(value)
        .map(|v| Override::append(key, v))
        .map_err(|e| OverrideError::Invalid {
            key: key.to_string(),
            op: Op::Append,
            value: String::new(),
            reason: format!("not a TOML value: {e}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use proto::Scenario;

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
        let overrides = cli.faults.overrides().unwrap();
        let plan = proto::overrides::apply(&Scenario::paper(), &overrides)
            .unwrap()
            .faults;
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

    #[test]
    fn every_flag_is_an_override_of_its_faults_key() {
        let cli = Cli::try_parse_from([
            "x",
            "--kill",
            "3@50",
            "--hang",
            "2@9:4",
            "--kill-world",
            "70",
            "--restart",
            "never",
            "--max-restarts",
            "5",
            "--backoff-ticks",
            "8",
            "--checkpoint-every",
            "100",
            "--hang-ticks-to-crash",
            "4",
            "--deadline-ms",
            "300",
        ])
        .unwrap();
        let texts: Vec<String> = cli
            .faults
            .overrides()
            .unwrap()
            .iter()
            .map(|o| o.to_string())
            .collect();
        assert_eq!(
            texts,
            vec![
                "faults.kill+={ robot = 3, tick = 50 }",
                "faults.hang+={ robot = 2, tick = 9, ticks = 4 }",
                "faults.kill_world=70",
                "faults.restart=never",
                "faults.max_restarts=5",
                "faults.backoff_ticks=8",
                "faults.checkpoint_every=100",
                "faults.hang_ticks_to_crash=4",
                "faults.deadline_ms=300",
            ]
        );
        let plan = proto::overrides::apply(&Scenario::paper(), &cli.faults.overrides().unwrap())
            .unwrap()
            .faults;
        assert_eq!(
            (
                plan.kill_world,
                plan.max_restarts,
                plan.backoff_ticks,
                plan.checkpoint_every,
                plan.hang_ticks_to_crash,
                plan.deadline_ms
            ),
            (Some(70), 5, 8, 100, 4, 300)
        );
        let e = Cli::try_parse_from(["x", "--deadline-ms", "18446744073709551615"])
            .unwrap()
            .faults
            .overrides()
            .unwrap_err();
        assert_eq!(e.key(), "faults.deadline_ms");
    }
}
