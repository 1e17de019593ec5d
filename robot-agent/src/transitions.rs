//! Transition cells: the learned graph of place-to-place transitions, each with its weight and its
//! action, under learning to gamma, passive and active forgetting, and pruning.
//!
//! Passive forgetting multiplies every weight by `(1 - lambda2)` each tick. Rather than touching
//! every edge every tick, an edge stores its weight at the tick it was last set, and its weight at
//! tick `t` is `w * (1 - lambda2)^(t - t_set)`: the same value, computed when read.

use crate::angles::{heading_of, unit};
use proto::math::{exp, ln};
use serde::{Deserialize, Serialize};

/// One transition cell i -> j.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransitionCell {
    pub to: u32,
    /// Weight at tick `set_at`.
    weight_at_set: f64,
    set_at: u64,
    /// Sum of the unit vectors of the headings moved with on each traversal (circular mean).
    action_sum: [f64; 2],
    pub traversals: u32,
}

impl TransitionCell {
    /// An edge to `to`, for tests that forge unsound graphs.
    #[cfg(test)]
    pub(crate) fn forged(to: u32) -> TransitionCell {
        TransitionCell {
            to,
            weight_at_set: 0.5,
            set_at: 0,
            action_sum: [1.0, 0.0],
            traversals: 1,
        }
    }

    /// The action: the circular mean of the headings moved with from i on the way to j.
    pub fn action_heading(&self) -> f64 {
        heading_of(self.action_sum).unwrap_or(0.0)
    }
}

/// A transition as dumped: endpoints, weight at the dump tick, action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransitionRecord {
    pub from: u32,
    pub to: u32,
    pub weight: f64,
    pub action_heading: f64,
    pub traversals: u32,
}

/// Forgetting and learning rates of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransitionRates {
    pub gamma: f64,
    pub lambda1: f64,
    pub lambda2: f64,
    pub w_min: f64,
}

/// The transition graph of one robot: out-edges per place cell.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TransitionGraph {
    rates: TransitionRates,
    /// ln(1 - lambda2), the passive decay per tick in log form.
    log_decay: f64,
    out: Vec<Vec<TransitionCell>>,
    edges: usize,
    /// Bumped whenever an edge appears, disappears or is reset; caches of propagation key on it.
    version: u64,
}

impl TransitionGraph {
    /// The raw out-edges and edge count, for tests that forge unsound graphs.
    #[cfg(test)]
    pub(crate) fn parts_mut(&mut self) -> (&mut Vec<Vec<TransitionCell>>, &mut usize) {
        (&mut self.out, &mut self.edges)
    }

    /// Checks a decoded graph (a checkpoint's) against its `places` place cells: every edge
    /// joins two of them, its numbers are finite, the count is the edges', the rates are rates.
    pub fn check(&self, places: usize) -> Result<(), String> {
        let r = self.rates;
        if ![r.gamma, r.lambda1, r.lambda2, r.w_min, self.log_decay]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err("the transition rates are not finite".into());
        }
        if self.out.len() > places {
            return Err(format!(
                "the transition graph has {} nodes for {places} place cells",
                self.out.len()
            ));
        }
        let mut edges = 0usize;
        for (from, out) in self.out.iter().enumerate() {
            for e in out {
                if e.to as usize >= places {
                    return Err(format!(
                        "transition {from} -> {}: no place cell {} (there are {places})",
                        e.to, e.to
                    ));
                }
                if !(e.weight_at_set.is_finite() && e.action_sum.iter().all(|v| v.is_finite())) {
                    return Err(format!("transition {from} -> {}: not finite", e.to));
                }
            }
            edges += out.len();
        }
        if edges != self.edges {
            return Err(format!(
                "the graph counts {} transitions but holds {edges}",
                self.edges
            ));
        }
        Ok(())
    }

    /// The largest `to` of any edge, plus one (0 without edges).
    pub fn max_target_bound(&self) -> usize {
        self.out
            .iter()
            .flatten()
            .map(|e| e.to as usize + 1)
            .max()
            .unwrap_or(0)
    }

    pub fn new(rates: TransitionRates) -> TransitionGraph {
        TransitionGraph {
            rates,
            log_decay: ln(1.0 - rates.lambda2),
            out: Vec::new(),
            edges: 0,
            version: 0,
        }
    }

    pub fn rates(&self) -> TransitionRates {
        self.rates
    }

    /// Number of transition cells.
    pub fn len(&self) -> usize {
        self.edges
    }

    pub fn is_empty(&self) -> bool {
        self.edges == 0
    }

    /// Number of place cells the graph knows of (nodes with room for out-edges).
    pub fn node_count(&self) -> usize {
        self.out.len()
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    fn ensure_node(&mut self, id: u32) {
        if self.out.len() <= id as usize {
            self.out.resize_with(id as usize + 1, Vec::new);
        }
    }

    /// Makes room for place cells `0..n`.
    pub fn ensure_nodes(&mut self, n: usize) {
        if n > 0 {
            self.ensure_node(n as u32 - 1);
        }
    }

    fn weight_of(&self, edge: &TransitionCell, tick: u64) -> f64 {
        let dt = tick.saturating_sub(edge.set_at) as f64;
        edge.weight_at_set * exp(dt * self.log_decay)
    }

    /// The out-edges of `from`.
    pub fn out_edges(&self, from: u32) -> &[TransitionCell] {
        self.out.get(from as usize).map_or(&[], |v| v.as_slice())
    }

    /// Weight of edge `from -> to` at `tick`, if the edge exists.
    pub fn weight(&self, from: u32, to: u32, tick: u64) -> Option<f64> {
        self.out_edges(from)
            .iter()
            .find(|e| e.to == to)
            .map(|e| self.weight_of(e, tick))
    }

    /// Weight of an out-edge at `tick`.
    pub fn edge_weight(&self, edge: &TransitionCell, tick: u64) -> f64 {
        self.weight_of(edge, tick)
    }

    /// The transition `from -> to` fired at `tick` after moving with `heading`: create it if new,
    /// move its weight to gamma (eq. 2 with X_i = X_j = 1 and a unit step), add the heading to
    /// its action. Returns whether the edge is new.
    pub fn learn(&mut self, from: u32, to: u32, heading: Option<f64>, tick: u64) -> bool {
        self.ensure_node(from.max(to));
        self.version += 1;
        let gamma = self.rates.gamma;
        let step = heading.map_or([0.0, 0.0], unit);
        let edges = &mut self.out[from as usize];
        if let Some(edge) = edges.iter_mut().find(|e| e.to == to) {
            edge.weight_at_set = gamma;
            edge.set_at = tick;
            edge.action_sum[0] += step[0];
            edge.action_sum[1] += step[1];
            edge.traversals += 1;
            false
        } else {
            edges.push(TransitionCell {
                to,
                weight_at_set: gamma,
                set_at: tick,
                action_sum: step,
                traversals: 1,
            });
            self.edges += 1;
            true
        }
    }

    /// Active forgetting: the robot followed `from -> to` and arrived elsewhere, so
    /// `W <- W * (1 - lambda1)`; the edge is removed if it falls below `w_min`.
    pub fn punish(&mut self, from: u32, to: u32, tick: u64) {
        let Some(i) = self.out_edges(from).iter().position(|e| e.to == to) else {
            return;
        };
        let w = self.weight_of(&self.out[from as usize][i], tick) * (1.0 - self.rates.lambda1);
        self.version += 1;
        if w < self.rates.w_min {
            self.out[from as usize].remove(i);
            self.edges -= 1;
        } else {
            let edge = &mut self.out[from as usize][i];
            edge.weight_at_set = w;
            edge.set_at = tick;
        }
    }

    /// Removes every edge whose weight at `tick` is below `w_min`; returns how many.
    pub fn prune(&mut self, tick: u64) -> usize {
        let w_min = self.rates.w_min;
        let log_decay = self.log_decay;
        let mut removed = 0;
        for edges in &mut self.out {
            let before = edges.len();
            edges.retain(|e| {
                let dt = tick.saturating_sub(e.set_at) as f64;
                e.weight_at_set * exp(dt * log_decay) >= w_min
            });
            removed += before - edges.len();
        }
        if removed > 0 {
            self.edges -= removed;
            self.version += 1;
        }
        removed
    }

    /// Every edge with its weight at `tick`, ordered by (from, insertion).
    pub fn records(&self, tick: u64) -> Vec<TransitionRecord> {
        self.out
            .iter()
            .enumerate()
            .flat_map(|(from, edges)| {
                edges.iter().map(move |e| TransitionRecord {
                    from: from as u32,
                    to: e.to,
                    weight: self.weight_of(e, tick),
                    action_heading: e.action_heading(),
                    traversals: e.traversals,
                })
            })
            .collect()
    }

    /// The graph as it stood at `tick`, moved to start at tick 0 under `rates`: every edge keeps
    /// its weight at `tick`, now set at tick 0, and its action. What a leader starts a new run
    /// with from a map saved at `tick`.
    pub fn rebased(&self, tick: u64, rates: TransitionRates) -> TransitionGraph {
        let mut graph = TransitionGraph::new(rates);
        graph.out = self
            .out
            .iter()
            .map(|edges| {
                edges
                    .iter()
                    .map(|e| TransitionCell {
                        weight_at_set: self.weight_of(e, tick),
                        set_at: 0,
                        ..e.clone()
                    })
                    .collect()
            })
            .collect();
        graph.edges = self.edges;
        graph
    }

    /// Rebuilds a graph from dumped records, each weight taken as set at `tick`.
    pub fn from_records(
        rates: TransitionRates,
        records: &[TransitionRecord],
        tick: u64,
    ) -> TransitionGraph {
        let mut graph = TransitionGraph::new(rates);
        for r in records {
            graph.ensure_node(r.from.max(r.to));
            let n = f64::from(r.traversals.max(1));
            graph.out[r.from as usize].push(TransitionCell {
                to: r.to,
                weight_at_set: r.weight,
                set_at: tick,
                action_sum: {
                    let [c, s] = unit(r.action_heading);
                    [c * n, s * n]
                },
                traversals: r.traversals.max(1),
            });
            graph.edges += 1;
        }
        graph
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rates() -> TransitionRates {
        TransitionRates {
            gamma: 0.9,
            lambda1: 0.7,
            lambda2: 1e-4,
            w_min: 1e-3,
        }
    }

    #[test]
    fn learning_moves_the_weight_to_gamma_and_keeps_the_mean_action() {
        let mut g = TransitionGraph::new(rates());
        assert!(g.learn(0, 1, Some(0.0), 10));
        assert_eq!(g.weight(0, 1, 10), Some(0.9));
        assert!(!g.learn(0, 1, Some(std::f64::consts::FRAC_PI_2), 500));
        assert_eq!(g.weight(0, 1, 500), Some(0.9));
        let action = g.out_edges(0)[0].action_heading();
        assert!((action - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert_eq!(g.len(), 1);
    }

    #[test]
    fn passive_forgetting_is_exact_exponential_decay() {
        let mut g = TransitionGraph::new(rates());
        g.learn(2, 3, None, 0);
        for t in [1u64, 10, 1000, 19_999] {
            let expected = 0.9 * (1.0f64 - 1e-4).powi(t as i32);
            let w = g.weight(2, 3, t).unwrap();
            assert!((w - expected).abs() < 1e-12 * expected.max(1.0), "t={t}");
        }
    }

    #[test]
    fn active_forgetting_scales_and_prunes() {
        let mut g = TransitionGraph::new(rates());
        g.learn(0, 1, None, 0);
        g.punish(0, 1, 0);
        assert!((g.weight(0, 1, 0).unwrap() - 0.27).abs() < 1e-12);
        for _ in 0..5 {
            g.punish(0, 1, 0);
        }
        assert_eq!(g.weight(0, 1, 0), None, "0.9 * 0.3^6 < w_min");
        assert!(g.is_empty());
    }

    #[test]
    fn pruning_removes_what_passive_forgetting_took_below_w_min() {
        let mut g = TransitionGraph::new(rates());
        g.learn(0, 1, None, 0);
        g.learn(1, 2, None, 60_000);
        // 0.9 * (1 - 1e-4)^t < 1e-3 once t > ln(900) / -ln(1 - 1e-4) ~ 68 020.
        assert_eq!(g.prune(68_000), 0);
        assert_eq!(g.prune(68_100), 1);
        assert_eq!(g.len(), 1);
        assert!(g.weight(1, 2, 68_100).is_some());
    }

    proptest! {
        /// A weight never exceeds gamma, whatever the sequence of events.
        #[test]
        fn weights_never_exceed_gamma(events in proptest::collection::vec((0u32..6, 0u32..6, any::<bool>(), 0u64..50), 1..200)) {
            let mut g = TransitionGraph::new(rates());
            let mut t = 0;
            for (from, to, learn, dt) in events {
                t += dt;
                if learn { g.learn(from, to, Some(0.3), t); } else { g.punish(from, to, t); }
                for r in g.records(t) {
                    prop_assert!(r.weight <= 0.9 && r.weight >= 1e-3 * (1.0 - 1e-4f64).powi(50));
                }
            }
            prop_assert_eq!(g.records(t).len(), g.len());
        }
    }
}
