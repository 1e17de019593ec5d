//! The start of every run process (the world, an agent, `cogswarm` itself): die with the
//! orchestrator that started it, and log through `tracing` with the `COGSWARM_LOG` filter.

/// Environment variable naming the pid of the orchestrator that started a process.
pub const PARENT_ENV: &str = "COGSWARM_PARENT_PID";

/// Environment variable holding the `tracing` filter of every cogswarm process.
pub const LOG_ENV: &str = "COGSWARM_LOG";

/// Keeps iceoryx2's own logging (to stderr, on its own) to errors, or to info when `verbose`.
pub fn set_iceoryx_log_level(verbose: bool) {
    use iceoryx2::prelude::LogLevel;
    iceoryx2::prelude::set_log_level(if verbose {
        LogLevel::Info
    } else {
        LogLevel::Error
    });
}

/// When started by an orchestrator (its pid in [`PARENT_ENV`]), asks the kernel to kill this
/// process when that parent dies, and exits at once if it is already gone.
pub fn exit_with_parent() {
    let Some(parent) = std::env::var(PARENT_ENV)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    else {
        return;
    };
    // SAFETY: prctl(PR_SET_PDEATHSIG) and getppid have no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
        if libc::getppid() != parent {
            std::process::exit(3);
        }
    }
}

/// Logs through `tracing` to stderr with the [`LOG_ENV`] filter (default `default_filter`),
/// colours only on a terminal, and keeps iceoryx2's own logging to errors.
pub fn init_logging(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env(LOG_ENV)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    // A second call (a role started inside a process that logs already) keeps the first.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    set_iceoryx_log_level(false);
}

/// The start of a run process (world, agent): [`exit_with_parent`], then [`init_logging`].
pub fn start_process(default_filter: &str) {
    exit_with_parent();
    init_logging(default_filter);
}
