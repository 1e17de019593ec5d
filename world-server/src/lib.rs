//! `world-server` owns the physical world of a cogswarm run: the arena (outer box, inner walls,
//! distal landmarks, goal discs), the robots' bodies with their essential variables and fates,
//! unicycle kinematics, collisions with walls and bodies, the synthesis of every robot's
//! [`proto::Perception`], and the clock (the tick).
//!
//! The library is pure and deterministic: no threads, no clock, no IPC, no platform libm (see
//! [`geometry`]). Its only randomness, the placement at birth, comes from the stream
//! `stream_seed(seed, trial, Stream::World)`. Given the same scenario and the same commands it
//! reaches the same state, bit for bit, on every machine.
//!
//! It also owns the [`lockstep`]: the one tick algorithm (fault actions, perceive, gather commands,
//! apply deaths, step, record), generic over where the brains are ([`lockstep::Agents`]) and where
//! the records go ([`lockstep::TickSink`]); the in-process engine and the world process are its
//! two implementations. With the `hub` feature (on by default), [`hub`] serves the world as a
//! process of a run over iceoryx2; without it the crate builds and tests with no transport.
//!
//! [`external`] keeps the bodies whose poses are measured outside the world (a physical robot
//! behind a bridge): it checks each pose and holds a body whose pose went stale.
//!
//! One tick `t`: [`World::perceive`] describes the state at the start of `t`;
//! [`World::step`] applies the commands of `t` in robot-id order (turn, then move unless blocked),
//! then decays, refuels and kills, and moves the clock to `t + 1`.

pub mod arena;
pub mod body;
pub mod external;
pub mod geometry;
mod grid;
#[cfg(feature = "hub")]
pub mod hub;
pub mod lockstep;
mod perception;
pub mod world;

pub use arena::Arena;
pub use body::{Body, Death, Discovery, Fate, TickEvents};
pub use geometry::Segment;
pub use world::{World, WorldError};

#[cfg(test)]
mod tests;
