//! `world-server`: serves one cogswarm world for one run over iceoryx2 (the same as
//! `cogswarm world`). Everything is in `world_server::hub`; this is its command line.

use clap::Parser;
use world_server::hub::{main_with, WorldArgs};

#[derive(Parser)]
#[command(
    name = "world-server",
    version,
    about = "Serve one cogswarm world over iceoryx2 (the same as `cogswarm world`)"
)]
struct Cli {
    #[command(flatten)]
    world: WorldArgs,
}

fn main() -> std::process::ExitCode {
    main_with(&Cli::parse().world)
}
