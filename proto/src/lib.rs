//! `proto` owns the contract every other crate speaks, and nothing else: the scenario (world,
//! population, model parameters, seed) read from TOML, the fixed-size messages exchanged each
//! tick between the world and the robots ([`Perception`], [`Command`], [`PeerPose`]), the wire
//! around them (`wire`: headers, batches, envelopes, the one bincode codec; `frames`: the same
//! messages framed as bytes where no memory is shared; `names`: the names of a run's services
//! and Zenoh keys), the fault plan and the
//! state machine both engines drive (`faults`), the events of a tick (`events`), the derivation of
//! every random stream's seed from (scenario seed, trial, robot id) (`seeds`), and the
//! deterministic maths (`math`).
//!
//! It is pure: no transport, no processes, no logging set-up. The messages are `#[repr(C)]`; their
//! iceoryx2 `ZeroCopySend` derives come only with the `zero-copy` feature, which the transport
//! edge (`link`, in the top-level `link/`) turns on. The brain lives in `robot-agent`, the world and the
//! lockstep in `world-server`.

pub mod events;
pub mod faults;
pub mod files;
pub mod frames;
pub mod math;
pub mod messages;
pub mod names;
pub mod overrides;
pub mod scenario;
pub mod seeds;

pub use messages::*;
pub use scenario::*;
pub mod wire;
