//! `robot-agent` owns the brain of one robot, after Chatty et al. and `docs/model.md`: place
//! cells recognised by winner-take-all under vigilance, transition cells learned to gamma with
//! their actions, passive and active forgetting and pruning, motivation tags, propagation (the
//! paper's flooding and an exact max-product shortest path), behaviour selection (avoidance,
//! planning, imitation, exploration) and imitation with P = eta*exp(-rho*N_D).
//!
//! The brain is pure and deterministic: no transport, no clock, no threads. Both engines call
//! [`Brain::step`]. With the `agent` feature (on by default), [`agent`] runs one brain as a
//! process of a run over `link::AgentLink`; without it the crate builds and tests with no
//! transport.

#[cfg(feature = "agent")]
pub mod agent;
pub mod angles;
pub mod brain;
pub mod checkpoint;
pub mod imitation;
pub mod maps;
pub mod place_cells;
pub mod propagation;
pub mod synthetic;
pub mod transitions;

pub use brain::{
    Brain, BrainConfig, BrainStats, CognitiveMapDump, LearnedMap, PlaceCellRecord, StepOutput,
};
