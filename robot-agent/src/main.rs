//! `robot-agent`: one cogswarm robot's brain in its own process (the same as `cogswarm agent`).
//! Everything is in `robot_agent::agent`; this is its command line.

use clap::Parser;
use robot_agent::agent::{main_with, AgentArgs};

#[derive(Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "Run one cogswarm robot's brain over iceoryx2 (the same as `cogswarm agent`)"
)]
struct Cli {
    #[command(flatten)]
    agent: AgentArgs,
}

fn main() -> std::process::ExitCode {
    main_with(&Cli::parse().agent)
}
