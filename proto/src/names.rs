//! The names a run is reached by: its iceoryx2 services (`cogswarm/<run>/<service>`) and the
//! Zenoh keys of its agent hosts (`cogswarm/<run>/host/<host>/{up,down,alive/<node>}`, and
//! `cogswarm/<run>/world` for the world's liveliness). The transport (`link`) opens them; what
//! they are called is part of the contract, so that a process written elsewhere finds them.

/// The services of a run, by name (the suffix after `cogswarm/<run>/`).
pub mod services {
    /// Perception batch of each tick (world -> agents); the agents are woken by the run's
    /// doorbell.
    pub const PERCEPTION: &str = "perception";
    /// The event that wakes the world for joins (agents -> world); the joins and commands
    /// themselves travel on the shards named by [`super::command_shard`].
    pub const COMMAND: &str = "command";
    /// Poses (agents -> observers: a recorder, a bridge, a viewer; peers read them relayed in the
    /// perception batch).
    pub const POSE: &str = "pose";
    /// Control (world -> agents): join answers.
    pub const CONTROL: &str = "control";
    /// Events (world -> recorder).
    pub const EVENTS: &str = "events";
    /// The supervisor's answers to the world's fault requests (orchestrator -> world).
    pub const SUPERVISOR: &str = "supervisor";
    /// Bridges' joins and measured poses (bridges -> world).
    pub const BODY: &str = "body";
    /// The external bodies' commands (world -> bridges).
    pub const BODY_COMMAND: &str = "body-command";
}

/// The full name of `service` of run `run_id`.
pub fn service(run_id: &str, service: &str) -> String {
    format!("cogswarm/{run_id}/{service}")
}

/// The service of command shard `shard` (the shards of [`services::COMMAND`]).
pub fn command_shard(shard: usize) -> String {
    format!("{}.{shard}", services::COMMAND)
}

/// The Zenoh key `what` (`up`, `down`, `alive/<node>`) of agent host `host` of run `run_id`.
pub fn host_key(run_id: &str, host: &str, what: &str) -> String {
    format!("cogswarm/{run_id}/host/{host}/{what}")
}

/// The prefix of every agent host's keys of run `run_id`.
pub fn hosts_prefix(run_id: &str) -> String {
    format!("cogswarm/{run_id}/host/")
}

/// The Zenoh key of the world's liveliness token of run `run_id`.
pub fn world_key(run_id: &str) -> String {
    format!("cogswarm/{run_id}/world")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_runs_own() {
        assert_eq!(service("r1", services::POSE), "cogswarm/r1/pose");
        assert_eq!(command_shard(3), "command.3");
        assert_eq!(host_key("r1", "hostb", "up"), "cogswarm/r1/host/hostb/up");
        assert!(host_key("r1", "hostb", "down").starts_with(&hosts_prefix("r1")));
        assert_eq!(world_key("r1"), "cogswarm/r1/world");
    }
}
