//! `proto` owns the contract every other crate speaks: the scenario (world, population, model
//! parameters, seed) read from TOML, the fixed-size messages exchanged each tick between the world
//! and the robots ([`Perception`], [`Command`], [`PeerPose`]), the wire around them (`wire`: headers,
//! batches, the bincode codec; `transport`: the run's iceoryx2 configuration and services;
//! `doorbell`: the lockstep's futex wake-ups), the fault plan (`faults`), and the derivation of
//! every random stream's seed from (scenario seed, trial, robot id).
//!
//! It holds no behaviour: the brain lives in `robot-agent`, the world in `world-server`.

pub mod doorbell;
pub mod events;
pub mod faults;
pub mod files;
pub mod math;
pub mod messages;
pub mod overrides;
pub mod scenario;
pub mod seeds;

pub use messages::*;
pub use scenario::*;
pub mod transport;
pub mod wire;
