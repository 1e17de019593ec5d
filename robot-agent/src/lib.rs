//! `robot-agent` owns the brain of one robot, after Chatty et al. and `docs/model.md`: place
//! cells recognised by winner-take-all under vigilance, transition cells learned to gamma with
//! their actions, passive and active forgetting and pruning, motivation tags, propagation (the
//! paper's flooding and an exact max-product shortest path), behaviour selection (avoidance,
//! planning, imitation, exploration) and imitation with P = eta*exp(-rho*N_D).
//!
//! The library is pure and deterministic: no transport, no clock, no threads. Both engines call
//! [`Brain::step`]; the `robot-agent` binary wraps one brain in an iceoryx2 loop.

pub mod angles;
pub mod brain;
pub mod checkpoint;
pub mod imitation;
pub mod place_cells;
pub mod propagation;
pub mod synthetic;
pub mod transitions;

pub use brain::{Brain, BrainConfig, BrainStats, CognitiveMapDump, PlaceCellRecord, StepOutput};
