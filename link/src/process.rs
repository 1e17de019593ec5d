//! The start of every run process (the world, an agent, `cogswarm` itself): die with the
//! orchestrator that started it, and log through `tracing` with the `COGSWARM_LOG` filter.

/// Environment variable naming the pid of the orchestrator that started a process.
pub const PARENT_ENV: &str = "COGSWARM_PARENT_PID";
/// The run id, as the orchestrator hands it to the processes it starts: in the environment,
/// which only the user can read (`/proc/PID/environ`), not in argv, which every local user can
/// (`/proc/PID/cmdline`). `--run-id` stays for processes started by hand.
pub const RUN_ID_ENV: &str = "COGSWARM_RUN_ID";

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

/// Names this process `name` in `ps`, `top` and /proc/PID/comm (at most 15 bytes are kept):
/// every role runs from the one `cogswarm` executable, and is told apart by this name.
pub fn set_process_name(name: &str) {
    let mut bytes: Vec<u8> = name.bytes().filter(|&b| b != 0).take(15).collect();
    bytes.push(0);
    // SAFETY: PR_SET_NAME reads a NUL-terminated string of at most 16 bytes from the pointer.
    unsafe {
        libc::prctl(libc::PR_SET_NAME, bytes.as_ptr() as libc::c_ulong, 0, 0, 0);
    }
}

/// The start of a run process: named `role` ([`set_process_name`]), [`exit_with_parent`], then
/// [`init_logging`].
pub fn start_process(role: &str, default_filter: &str) {
    set_process_name(role);
    exit_with_parent();
    init_logging(default_filter);
}
