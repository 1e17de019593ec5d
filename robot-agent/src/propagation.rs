//! Propagation of motivation through the transition graph.
//!
//! The fixed point is `a(v) = max(source(v), max over edges v->u of W_vu * a(u))`. The paper
//! floods it iteratively ([`flood`]); because every weight lies in (0, 1), it is also the
//! max-product shortest path from the sources, which [`dijkstra`] computes exactly. Both compute
//! each value as `W_vu * a(u)` along the same best path, so they agree to the bit.

use crate::transitions::TransitionGraph;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Flooding: sweep every edge until nothing changes. `sources[v]` is true for a source.
pub fn flood(graph: &TransitionGraph, sources: &[bool], tick: u64, activity: &mut Vec<f64>) {
    let n = graph.node_count().max(sources.len());
    activity.clear();
    activity.extend((0..n).map(|v| {
        if sources.get(v) == Some(&true) {
            1.0
        } else {
            0.0
        }
    }));
    loop {
        let mut changed = false;
        for v in 0..graph.node_count() {
            let mut best = activity[v];
            for e in graph.out_edges(v as u32) {
                let candidate = graph.edge_weight(e, tick) * activity[e.to as usize];
                if candidate > best {
                    best = candidate;
                }
            }
            if best > activity[v] {
                activity[v] = best;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
}

#[derive(PartialEq)]
struct Entry {
    activity: f64,
    node: u32,
}

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        self.activity
            .total_cmp(&other.activity)
            .then_with(|| other.node.cmp(&self.node))
    }
}

/// Reusable buffers for [`dijkstra`].
#[derive(Clone, Debug, Default)]
pub struct DijkstraScratch {
    /// Reverse adjacency: for each node u, the (v, weight of v->u) pairs.
    reverse: Vec<Vec<(u32, f64)>>,
    done: Vec<bool>,
    heap: BinaryHeap<Entry>,
}

impl Clone for Entry {
    fn clone(&self) -> Self {
        Entry {
            activity: self.activity,
            node: self.node,
        }
    }
}

impl std::fmt::Debug for Entry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.node, self.activity)
    }
}

/// Exact max-product propagation: Dijkstra from every source at once, on reversed edges.
pub fn dijkstra(
    graph: &TransitionGraph,
    sources: &[bool],
    tick: u64,
    activity: &mut Vec<f64>,
    scratch: &mut DijkstraScratch,
) {
    let n = graph.node_count().max(sources.len());
    activity.clear();
    activity.resize(n, 0.0);
    let reverse = &mut scratch.reverse;
    reverse.iter_mut().for_each(Vec::clear);
    if reverse.len() < n {
        reverse.resize_with(n, Vec::new);
    }
    for v in 0..graph.node_count() {
        for e in graph.out_edges(v as u32) {
            reverse[e.to as usize].push((v as u32, graph.edge_weight(e, tick)));
        }
    }
    scratch.done.clear();
    scratch.done.resize(n, false);
    scratch.heap.clear();
    for (v, _) in sources.iter().enumerate().filter(|(_, &s)| s) {
        activity[v] = 1.0;
        scratch.heap.push(Entry {
            activity: 1.0,
            node: v as u32,
        });
    }
    while let Some(Entry { activity: a, node }) = scratch.heap.pop() {
        let u = node as usize;
        if scratch.done[u] || a < activity[u] {
            continue;
        }
        scratch.done[u] = true;
        for &(v, w) in &reverse[u] {
            let candidate = w * a;
            if candidate > activity[v as usize] {
                activity[v as usize] = candidate;
                scratch.heap.push(Entry {
                    activity: candidate,
                    node: v,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transitions::TransitionRates;
    use proptest::prelude::*;

    fn graph(edges: &[(u32, u32, u64)], nodes: usize) -> TransitionGraph {
        let mut g = TransitionGraph::new(TransitionRates {
            gamma: 0.9,
            lambda1: 0.7,
            lambda2: 1e-3,
            w_min: 1e-9,
        });
        g.ensure_nodes(nodes);
        for &(a, b, t) in edges {
            g.learn(a, b, None, t);
        }
        g
    }

    #[test]
    fn a_chain_decays_by_each_weight() {
        let g = graph(&[(0, 1, 0), (1, 2, 0), (2, 3, 0)], 4);
        let sources = [false, false, false, true];
        let (mut a, mut b) = (Vec::new(), Vec::new());
        flood(&g, &sources, 0, &mut a);
        dijkstra(&g, &sources, 0, &mut b, &mut DijkstraScratch::default());
        assert_eq!(a, vec![0.9f64 * 0.9 * 0.9, 0.9 * 0.9, 0.9, 1.0]);
        assert_eq!(a, b);
    }

    #[test]
    fn the_shorter_path_wins_and_unreached_nodes_stay_zero() {
        // 0 -> 1 -> 3 (two edges) and 0 -> 2 -> 4 -> 3 (three edges); node 5 is cut off.
        let g = graph(
            &[
                (0, 1, 0),
                (1, 3, 0),
                (0, 2, 0),
                (2, 4, 0),
                (4, 3, 0),
                (3, 5, 0),
            ],
            6,
        );
        let mut sources = vec![false; 6];
        sources[3] = true;
        let mut a = Vec::new();
        dijkstra(&g, &sources, 0, &mut a, &mut DijkstraScratch::default());
        assert_eq!(a[0], 0.9 * 0.9);
        assert_eq!(a[5], 0.0);
    }

    proptest! {
        /// Flooding and the exact shortest path agree on random graphs with random weights.
        #[test]
        fn flooding_and_dijkstra_agree(
            nodes in 2usize..40,
            edges in proptest::collection::vec((0u32..40, 0u32..40, 0u64..2000), 0..150),
            source_bits in proptest::collection::vec(any::<bool>(), 40),
            tick in 2000u64..4000,
        ) {
            let edges: Vec<_> = edges.into_iter()
                .filter(|&(a, b, _)| (a as usize) < nodes && (b as usize) < nodes && a != b)
                .collect();
            let g = graph(&edges, nodes);
            let sources = &source_bits[..nodes];
            let (mut a, mut b) = (Vec::new(), Vec::new());
            flood(&g, sources, tick, &mut a);
            dijkstra(&g, sources, tick, &mut b, &mut DijkstraScratch::default());
            prop_assert_eq!(&a, &b);
            // The fixed point holds.
            for v in 0..nodes {
                let mut expect = if sources[v] { 1.0 } else { 0.0 };
                for e in g.out_edges(v as u32) {
                    expect = f64::max(expect, g.edge_weight(e, tick) * a[e.to as usize]);
                }
                prop_assert_eq!(a[v], expect);
            }
        }
    }
}
