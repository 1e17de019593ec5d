//! Place cells: landmark/azimuth patterns recognised by winner-take-all under a vigilance threshold.

use crate::angles::{difference, similarity};
use proto::{LandmarkSighting, MAX_LANDMARKS};
use serde::{Deserialize, Serialize};

/// The current visual pattern, dense by landmark id: what place cells are matched against.
#[derive(Clone, Debug)]
pub struct LandmarkPattern {
    visible: u64,
    azimuth: [f64; MAX_LANDMARKS],
}

impl LandmarkPattern {
    /// The pattern of a list of sightings (ids past [`MAX_LANDMARKS`] are ignored).
    pub fn from_sightings(sightings: &[LandmarkSighting]) -> LandmarkPattern {
        let mut pattern = LandmarkPattern {
            visible: 0,
            azimuth: [0.0; MAX_LANDMARKS],
        };
        for s in sightings {
            let id = s.id as usize;
            if id < MAX_LANDMARKS {
                pattern.visible |= 1 << id;
                pattern.azimuth[id] = s.azimuth;
            }
        }
        pattern
    }

    /// Whether no landmark is in view.
    pub fn is_empty(&self) -> bool {
        self.visible == 0
    }

    /// The (landmark id, azimuth) pairs in id order.
    pub fn pairs(&self) -> impl Iterator<Item = (u8, f64)> + '_ {
        (0..MAX_LANDMARKS)
            .filter(|&id| self.visible & (1 << id) != 0)
            .map(|id| (id as u8, self.azimuth[id]))
    }
}

/// One place cell as stored and dumped: its pattern, where it was recruited (for drawing only,
/// never used by the brain) and its motivation tags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceCell {
    pub id: u32,
    /// (landmark id, absolute azimuth) pairs.
    pub pattern: Vec<(u8, f64)>,
    /// Odometry position at recruitment, kept for figures only.
    pub recruited_at: [f64; 2],
    /// Bit `k-1` set when the cell is tagged with motivation `k` (W^MC = 1).
    pub tags: u32,
}

/// The outcome of one recognition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recognition {
    /// The winning place cell.
    pub winner: u32,
    /// Its activity before any recruitment (0 when the map was empty).
    pub best_activity: f64,
    /// Whether a new cell was recruited for this pattern (and won).
    pub recruited: bool,
    /// Whether recruitment was due but refused by `max_place_cells`.
    pub capped: bool,
}

/// All place cells of one robot, stored flat for a fast matching loop.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PlaceCellMap {
    cells: Vec<PlaceCell>,
    /// Flat copy of every pattern: landmark ids and azimuths, with per-cell ranges.
    flat_ids: Vec<u8>,
    flat_azimuths: Vec<f64>,
    starts: Vec<u32>,
    /// How many recruitments the cap refused.
    pub capped_recruitments: u64,
    /// What the last recognition proved about every cell, to skip cells the next one cannot
    /// pick. Derived, never stored: a decoded map starts without it.
    #[serde(skip)]
    bounds: MissingBounds,
}

/// Lower bounds on every cell's missing similarity (`|L_k| * (1 - activity)`) for the last
/// pattern recognised, carried to the next pattern by the triangle inequality.
///
/// Per landmark, the missing similarity `m_j` is `|wrap(phi_j - phi_kj)| / pi` when landmark `j`
/// is in view and 1 when it is not; the distance between two patterns on landmark `j` is
/// `|wrap(phi_j - phi'_j)| / pi` when both see it, 1 when one does, 0 when neither, and `m_j`
/// changes by at most that much from one pattern to the other (the circle's distance is a metric;
/// `m_j` lies in [0, 1]). So a cell's missing similarity changes by at most the sum of those
/// distances over every landmark, the pattern's [`shift`]. A robot moves little in a tick, the
/// shift is small, and a cell that was far from the last pattern is skipped without looking at
/// one of its landmarks.
///
/// The shifts are summed in `drift` rather than taken off every bound each time: a cell's bound
/// is `raised[k] - drift`, so a recognition touches only the cells it looks at.
#[derive(Clone, Debug, Default)]
struct MissingBounds {
    /// The pattern the bounds are for; `None` before the first recognition.
    last: Option<LandmarkPattern>,
    /// The sum of the shifts since the bounds were last rebased.
    drift: f64,
    /// One per cell: its bound plus `drift` (cells recruited since hold a bound of 0, which is
    /// always true).
    raised: Vec<f64>,
    /// Every cell's number of landmarks, `|L_k|`, for the skip test without its pattern's range.
    lens: Vec<f64>,
}

/// What rounding can take off a missing similarity as the pruning pass sums it (its products by
/// `1/pi`, the final division): far below this, so a stored bound stays below the exact value.
const BOUND_SLACK: f64 = 1e-10;

/// The drift past which the bounds are rebased: below it a sum or difference with it rounds by
/// under 2e-13, far inside [`BOUND_SLACK`].
const DRIFT_REBASE: f64 = 1e3;

/// How far apart two patterns are (the sum over landmarks of their distance, see
/// [`MissingBounds`]), rounded up: no cell's missing similarity moves by more between them.
fn shift(from: &LandmarkPattern, to: &LandmarkPattern) -> f64 {
    const INV_PI: f64 = 1.0 / std::f64::consts::PI;
    let both = from.visible & to.visible;
    let one = (from.visible ^ to.visible).count_ones();
    let mut sum = f64::from(one);
    let mut bits = both;
    while bits != 0 {
        let j = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        sum += difference(to.azimuth[j], from.azimuth[j]).abs() * INV_PI;
    }
    // Each product and sum rounds by under 1e-15 of at most 64; this is far above all of them.
    sum + 1e-11
}

/// The flat-pattern range of cell `k`: from its start to the next cell's (or the end).
#[inline]
fn span(starts: &[u32], total: usize, k: usize) -> std::ops::Range<usize> {
    let end = starts.get(k + 1).map_or(total, |&e| e as usize);
    starts[k] as usize..end
}

/// The similarity a cell misses on landmark `lm` stored at azimuth `az`, as the pruning passes
/// sum it: `|wrap(phi - az)| / pi` (by a product with `1/pi`) when the landmark is in view, 1 when
/// it is not.
#[inline]
fn landmark_missing(pattern: &LandmarkPattern, lm: u8, az: f64) -> f64 {
    const INV_PI: f64 = 1.0 / std::f64::consts::PI;
    if pattern.visible & (1u64 << lm) != 0 {
        difference(pattern.azimuth[lm as usize], az).abs() * INV_PI
    } else {
        1.0
    }
}

/// The outcome of the pruning pass over one cell.
enum CellActivity {
    /// Its exact activity (the same bits as [`PlaceCellMap::activity`]).
    Exact(f64),
    /// It cannot reach the floor: at least this much similarity is missing.
    Below { missing: f64 },
}

impl PlaceCellMap {
    pub fn new() -> PlaceCellMap {
        PlaceCellMap::default()
    }

    /// The raw parts, for tests that forge unsound maps.
    #[cfg(test)]
    pub(crate) fn parts_mut(&mut self) -> (&mut Vec<PlaceCell>, &mut Vec<u8>, &mut Vec<u32>) {
        (&mut self.cells, &mut self.flat_ids, &mut self.starts)
    }

    /// Checks a decoded map (a checkpoint's): every cell's id is its index, its landmarks exist
    /// and its numbers are finite, and the flat copy is the cells' patterns. The reason names the
    /// first cell that is wrong.
    pub fn check(&self) -> Result<(), String> {
        let mut offset = 0usize;
        if self.starts.len() != self.cells.len() {
            return Err(format!(
                "{} place cells but {} pattern offsets",
                self.cells.len(),
                self.starts.len()
            ));
        }
        for (i, c) in self.cells.iter().enumerate() {
            if c.id as usize != i {
                return Err(format!("place cell {i} has id {}", c.id));
            }
            if !c.recruited_at.iter().all(|v| v.is_finite()) {
                return Err(format!("place cell {i}: recruited_at is not finite"));
            }
            for &(lm, az) in &c.pattern {
                if lm as usize >= MAX_LANDMARKS || !az.is_finite() {
                    return Err(format!(
                        "place cell {i}: landmark {lm} at azimuth {az} (landmarks are \
                         0..{MAX_LANDMARKS}, azimuths finite)"
                    ));
                }
            }
            let end = offset + c.pattern.len();
            let ids = self.flat_ids.get(offset..end);
            let azimuths = self.flat_azimuths.get(offset..end);
            let same = self.starts[i] as usize == offset
                && ids.is_some_and(|ids| ids.iter().eq(c.pattern.iter().map(|p| &p.0)))
                && azimuths.is_some_and(|a| {
                    a.iter()
                        .zip(&c.pattern)
                        .all(|(x, p)| x.to_bits() == p.1.to_bits())
                });
            if !same {
                return Err(format!(
                    "place cell {i}: the flat pattern copy does not match its pattern"
                ));
            }
            offset = end;
        }
        if self.flat_ids.len() != offset || self.flat_azimuths.len() != offset {
            return Err("the flat pattern copy is longer than the cells' patterns".into());
        }
        Ok(())
    }

    /// Number of place cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    pub fn cells(&self) -> &[PlaceCell] {
        &self.cells
    }

    pub fn cell(&self, id: u32) -> &PlaceCell {
        &self.cells[id as usize]
    }

    /// Adds a cell storing `pattern`; returns its id.
    pub fn recruit(&mut self, pattern: &LandmarkPattern, recruited_at: [f64; 2]) -> u32 {
        let id = self.cells.len() as u32;
        let pairs: Vec<(u8, f64)> = pattern.pairs().collect();
        self.starts.push(self.flat_ids.len() as u32);
        for &(lm, az) in &pairs {
            self.flat_ids.push(lm);
            self.flat_azimuths.push(az);
        }
        self.cells.push(PlaceCell {
            id,
            pattern: pairs,
            recruited_at,
            tags: 0,
        });
        id
    }

    /// Activity of cell `id` for `pattern`: `(1/|L_k|) * sum_j [j visible] * s(phi_j - phi_kj)`.
    pub fn activity(&self, id: u32, pattern: &LandmarkPattern) -> f64 {
        let r = span(&self.starts, self.flat_ids.len(), id as usize);
        Self::activity_of(&self.flat_ids[r.clone()], &self.flat_azimuths[r], pattern)
    }

    #[inline]
    fn activity_of(ids: &[u8], azimuths: &[f64], pattern: &LandmarkPattern) -> f64 {
        if ids.is_empty() {
            return 0.0;
        }
        let mut sum = 0.0;
        for (&lm, &az) in ids.iter().zip(azimuths) {
            if pattern.visible & (1u64 << lm) != 0 {
                sum += similarity(pattern.azimuth[lm as usize], az);
            }
        }
        sum / ids.len() as f64
    }

    /// The most active cell and its activity (the lowest id wins a tie); `None` on an empty map.
    pub fn best_match(&self, pattern: &LandmarkPattern) -> Option<(u32, f64)> {
        let mut best: Option<(u32, f64)> = None;
        let n = self.starts.len();
        for k in 0..n {
            let r = span(&self.starts, self.flat_ids.len(), k);
            let a = Self::activity_of(&self.flat_ids[r.clone()], &self.flat_azimuths[r], pattern);
            if best.is_none_or(|(_, b)| a > b) {
                best = Some((k as u32, a));
            }
        }
        best
    }

    /// The same result as [`PlaceCellMap::best_match`], found faster: it starts from `hint` (the
    /// previous winner, near which the robot usually still is) and abandons a cell as soon as its
    /// missing similarity proves it cannot reach the best activity found so far.
    pub fn best_match_near(
        &self,
        pattern: &LandmarkPattern,
        hint: Option<u32>,
    ) -> Option<(u32, f64)> {
        let n = self.starts.len();
        if n == 0 {
            return None;
        }
        let range = |k: usize| span(&self.starts, self.flat_ids.len(), k);
        let first = hint.map_or(0, |h| h as usize).min(n - 1);
        let r = range(first);
        let mut best = (
            first as u32,
            Self::activity_of(&self.flat_ids[r.clone()], &self.flat_azimuths[r], pattern),
        );
        for k in (0..n).filter(|&k| k != first) {
            let r = range(k);
            let ids = &self.flat_ids[r.clone()];
            if let Some(a) = Self::activity_at_least(ids, &self.flat_azimuths[r], pattern, best.1) {
                if a > best.1 || (a == best.1 && (k as u32) < best.0) {
                    best = (k as u32, a);
                }
            }
        }
        Some(best)
    }

    /// The same result as [`PlaceCellMap::best_match_near`], found faster over a sequence of
    /// patterns: cells that the last pattern proved far enough (see [`MissingBounds`]) are
    /// skipped without a look, and what this pass proves is kept for the next one.
    pub fn best_match_tracked(
        &mut self,
        pattern: &LandmarkPattern,
        hint: Option<u32>,
    ) -> Option<(u32, f64)> {
        let n = self.starts.len();
        let bounds = &mut self.bounds;
        match &bounds.last {
            Some(last) => bounds.drift += shift(last, pattern),
            None => {
                bounds.raised.clear();
                bounds.drift = 0.0;
            }
        }
        // Rebased now and then, so that `raised - drift` stays exact to far below BOUND_SLACK.
        if bounds.drift > DRIFT_REBASE {
            for r in &mut bounds.raised {
                *r -= bounds.drift;
            }
            bounds.drift = 0.0;
        }
        let drift = bounds.drift;
        bounds.raised.resize(n, drift);
        bounds.last = Some(pattern.clone());
        if n == 0 {
            return None;
        }
        let range = |k: usize| span(&self.starts, self.flat_ids.len(), k);
        for k in bounds.lens.len()..n {
            bounds.lens.push(range(k).len() as f64);
        }
        bounds.lens.truncate(n);
        // A bound as stored: the missing similarity found, less the slack, plus the drift.
        let missing_of =
            |activity: f64, len: usize| (1.0 - activity) * len as f64 - BOUND_SLACK + drift;
        let first = hint.map_or(0, |h| h as usize).min(n - 1);
        let r = range(first);
        let activity = Self::activity_of(
            &self.flat_ids[r.clone()],
            &self.flat_azimuths[r.clone()],
            pattern,
        );
        bounds.raised[first] = missing_of(activity, r.len());
        let mut best = (first as u32, activity);
        // The margin of `activity_at_least`: a cell that might tie is looked at.
        let mut most_missing = (1.0 - best.1, drift + 1e-9);
        for (k, (raised, &len)) in bounds.raised.iter_mut().zip(&bounds.lens).enumerate() {
            // Skipped when its bound, `raised - drift`, exceeds `(1 - best) * len + 1e-9`.
            if *raised - most_missing.0 * len > most_missing.1 || k == first {
                continue;
            }
            let r = range(k);
            let ids = &self.flat_ids[r.clone()];
            match Self::cell_activity(ids, &self.flat_azimuths[r], pattern, best.1) {
                CellActivity::Exact(a) => {
                    *raised = missing_of(a, ids.len());
                    if a > best.1 || (a == best.1 && (k as u32) < best.0) {
                        best = (k as u32, a);
                        most_missing.0 = 1.0 - a;
                    }
                }
                CellActivity::Below { missing } => *raised = missing - BOUND_SLACK + drift,
            }
        }
        Some(best)
    }

    /// [`Self::activity_at_least`], saying how much is missing when the cell cannot reach `floor`.
    #[inline]
    fn cell_activity(
        ids: &[u8],
        azimuths: &[f64],
        pattern: &LandmarkPattern,
        floor: f64,
    ) -> CellActivity {
        if ids.is_empty() {
            return CellActivity::Exact(0.0);
        }
        let most_missing = (1.0 - floor) * ids.len() as f64 + 1e-9;
        // Summed to the end, not abandoned at the floor: the whole sum is the bound that lets
        // the next recognitions skip the cell for as long as the robot stays away from it.
        let mut missing = 0.0;
        for (&lm, &az) in ids.iter().zip(azimuths) {
            missing += landmark_missing(pattern, lm, az);
        }
        if missing > most_missing {
            return CellActivity::Below { missing };
        }
        CellActivity::Exact(Self::activity_of(ids, azimuths, pattern))
    }

    /// The activity of a cell, computed exactly as [`Self::activity_of`] does, or `None` as soon
    /// as it is certain to fall below `floor`: with `d` the similarity missing so far, the activity
    /// is at most `1 - d/|L|`.
    ///
    /// The pruning pass adds up the missing similarity `|wrap(phi - phi_k)| / pi` as a product by
    /// `1/pi` (a multiplication instead of a division per landmark). That sum differs from the
    /// exact one by a few units in the last place of 1 per landmark (below 1e-13 for the 64
    /// landmarks at most), far inside the 1e-9 margin, so a cell is abandoned only when its exact
    /// activity is below `floor` too; a cell that survives gets its activity from
    /// [`Self::activity_of`], the same bits as the plain scan.
    #[inline]
    fn activity_at_least(
        ids: &[u8],
        azimuths: &[f64],
        pattern: &LandmarkPattern,
        floor: f64,
    ) -> Option<f64> {
        if ids.is_empty() {
            return (floor <= 0.0).then_some(0.0);
        }
        let len = ids.len() as f64;
        // A margin far above rounding keeps a cell that might tie.
        let most_missing = (1.0 - floor) * len + 1e-9;
        let mut missing = 0.0;
        for (&lm, &az) in ids.iter().zip(azimuths) {
            missing += landmark_missing(pattern, lm, az);
            if missing > most_missing {
                return None;
            }
        }
        Some(Self::activity_of(ids, azimuths, pattern))
    }

    /// Winner-take-all with vigilance: the best cell wins unless its activity is below
    /// `vigilance`, in which case a new cell is recruited for the pattern and wins (unless the map
    /// already holds `max_cells`, when the best cell wins anyway). `hint`, the previous winner,
    /// only speeds the search up.
    pub fn recognise(
        &mut self,
        pattern: &LandmarkPattern,
        vigilance: f64,
        max_cells: usize,
        position: [f64; 2],
        hint: Option<u32>,
    ) -> Recognition {
        match self.best_match_tracked(pattern, hint) {
            Some((winner, best_activity)) if best_activity >= vigilance => Recognition {
                winner,
                best_activity,
                recruited: false,
                capped: false,
            },
            Some((winner, best_activity)) if self.cells.len() >= max_cells => {
                self.capped_recruitments += 1;
                Recognition {
                    winner,
                    best_activity,
                    recruited: false,
                    capped: true,
                }
            }
            best => Recognition {
                winner: self.recruit(pattern, position),
                best_activity: best.map_or(0.0, |(_, a)| a),
                recruited: true,
                capped: false,
            },
        }
    }

    /// Tags cell `id` with the goal types in `mask`; returns whether a tag was new.
    pub fn tag(&mut self, id: u32, mask: u32) -> bool {
        let cell = &mut self.cells[id as usize];
        let before = cell.tags;
        cell.tags |= mask;
        cell.tags != before
    }

    /// Rebuilds the map from dumped cells (ids must be 0..n in order).
    pub fn from_cells(cells: Vec<PlaceCell>) -> Result<PlaceCellMap, String> {
        let mut map = PlaceCellMap::new();
        for (i, cell) in cells.into_iter().enumerate() {
            if cell.id as usize != i {
                return Err(format!("place cell {i} carries id {}", cell.id));
            }
            if let Some(&(lm, _)) = cell
                .pattern
                .iter()
                .find(|(lm, _)| *lm as usize >= MAX_LANDMARKS)
            {
                return Err(format!("place cell {i} names landmark {lm}"));
            }
            let mut pattern = LandmarkPattern {
                visible: 0,
                azimuth: [0.0; MAX_LANDMARKS],
            };
            for &(lm, az) in &cell.pattern {
                pattern.visible |= 1 << lm;
                pattern.azimuth[lm as usize] = az;
            }
            let id = map.recruit(&pattern, cell.recruited_at);
            map.cells[id as usize].tags = cell.tags;
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn pattern(pairs: &[(u32, f64)]) -> LandmarkPattern {
        let s: Vec<LandmarkSighting> = pairs
            .iter()
            .map(|&(id, azimuth)| LandmarkSighting {
                id,
                _pad: 0,
                azimuth,
            })
            .collect();
        LandmarkPattern::from_sightings(&s)
    }

    #[test]
    fn a_cell_matches_its_own_pattern_fully_and_a_missing_landmark_adds_zero() {
        let mut map = PlaceCellMap::new();
        let p = pattern(&[(0, 0.1), (1, 1.5), (2, -2.0), (3, 3.0)]);
        let id = map.recruit(&p, [0.0, 0.0]);
        assert_eq!(map.activity(id, &p), 1.0);
        let missing = pattern(&[(0, 0.1), (1, 1.5), (2, -2.0)]);
        assert!((map.activity(id, &missing) - 0.75).abs() < 1e-12);
        let opposite = pattern(&[(0, 0.1 - PI), (1, 1.5 - PI), (2, -2.0 + PI), (3, 3.0 - PI)]);
        assert!(map.activity(id, &opposite) < 1e-12);
    }

    proptest! {
        /// Recruitment happens exactly when the best activity is below vigilance.
        #[test]
        fn recruits_exactly_below_vigilance(
            stored in proptest::collection::vec(proptest::collection::vec(-PI..PI, 8), 1..12),
            probe in proptest::collection::vec(-PI..PI, 8),
            vigilance in 0.5f64..1.0,
        ) {
            let mut map = PlaceCellMap::new();
            for azimuths in &stored {
                let pairs: Vec<(u32, f64)> = azimuths.iter().enumerate().map(|(i, &a)| (i as u32, a)).collect();
                map.recruit(&pattern(&pairs), [0.0, 0.0]);
            }
            let pairs: Vec<(u32, f64)> = probe.iter().enumerate().map(|(i, &a)| (i as u32, a)).collect();
            let p = pattern(&pairs);
            let best = (0..map.len() as u32).map(|k| map.activity(k, &p)).fold(f64::MIN, f64::max);
            let before = map.len();
            let r = map.recognise(&p, vigilance, 10_000, [0.0, 0.0], None);
            prop_assert_eq!(r.recruited, best < vigilance);
            prop_assert_eq!(map.len(), before + usize::from(best < vigilance));
            if !r.recruited {
                prop_assert_eq!(map.activity(r.winner, &p), best);
            } else {
                prop_assert_eq!(map.activity(r.winner, &p), 1.0);
            }
        }
    }

    proptest! {
        /// The pruned search finds exactly what the exhaustive one finds, whatever the hint,
        /// including ties and missing landmarks.
        #[test]
        fn the_pruned_search_equals_the_exhaustive_one(
            stored in proptest::collection::vec(proptest::collection::vec(proptest::option::of(-3i32..3), 6), 1..30),
            probe in proptest::collection::vec(proptest::option::of(-3i32..3), 6),
            hint in 0u32..40,
        ) {
            // Coarse azimuths make exact ties common.
            let to_pattern = |v: &Vec<Option<i32>>| {
                let pairs: Vec<(u32, f64)> = v.iter().enumerate()
                    .filter_map(|(i, a)| a.map(|a| (i as u32, f64::from(a))))
                    .collect();
                pattern(&pairs)
            };
            let mut map = PlaceCellMap::new();
            for cell in &stored {
                map.recruit(&to_pattern(cell), [0.0, 0.0]);
            }
            let p = to_pattern(&probe);
            prop_assert_eq!(map.best_match_near(&p, Some(hint)), map.best_match(&p));
            prop_assert_eq!(map.best_match_near(&p, None), map.best_match(&p));
        }
    }

    proptest! {
        /// The same with azimuths anywhere and cells close to the probe, where the pruning
        /// decides by small margins.
        #[test]
        fn the_pruned_search_equals_the_exhaustive_one_near_the_probe(
            probe in proptest::collection::vec(-PI..PI, 16),
            noise in proptest::collection::vec(proptest::collection::vec(-0.05f64..0.05, 16), 1..40),
            hint in 0u32..40,
        ) {
            let to_pattern = |v: &[f64]| {
                let pairs: Vec<(u32, f64)> = v.iter().enumerate().map(|(i, &a)| (i as u32, a)).collect();
                pattern(&pairs)
            };
            let mut map = PlaceCellMap::new();
            for n in &noise {
                let cell: Vec<f64> = probe.iter().zip(n).map(|(a, d)| a + d).collect();
                map.recruit(&to_pattern(&cell), [0.0, 0.0]);
            }
            let p = to_pattern(&probe);
            prop_assert_eq!(map.best_match_near(&p, Some(hint)), map.best_match(&p));
            prop_assert_eq!(map.best_match_near(&p, None), map.best_match(&p));
        }
    }

    proptest! {
        /// Over a walk of patterns (small steps, jumps, landmarks coming into and out of view,
        /// cells recruited on the way), the tracked search finds exactly what the exhaustive one
        /// finds at every step.
        #[test]
        fn the_tracked_search_equals_the_exhaustive_one_along_a_walk(
            start in proptest::collection::vec(-PI..PI, 12),
            cells in proptest::collection::vec(proptest::collection::vec(-0.3f64..0.3, 12), 1..30),
            steps in proptest::collection::vec(
                (proptest::collection::vec(-0.02f64..0.02, 12), 0u64..(1 << 12), 0u8..10),
                1..60,
            ),
        ) {
            let to_pattern = |v: &[f64], hidden: u64| {
                let pairs: Vec<(u32, f64)> = v.iter().enumerate()
                    .filter(|&(i, _)| hidden & (1 << i) == 0)
                    .map(|(i, &a)| (i as u32, proto::math::wrap_angle(a)))
                    .collect();
                pattern(&pairs)
            };
            let mut map = PlaceCellMap::new();
            for offsets in &cells {
                let cell: Vec<f64> = start.iter().zip(offsets).map(|(a, d)| a + d).collect();
                map.recruit(&to_pattern(&cell, 0), [0.0, 0.0]);
            }
            let mut at = start.clone();
            let mut hint = None;
            for (step, hidden, kind) in &steps {
                let jump = if *kind == 0 { 1.0 } else { 0.0 };
                for (a, d) in at.iter_mut().zip(step) {
                    *a += d + jump * d * 40.0;
                }
                // Mostly all in view, now and then a few hidden.
                let hidden = if *kind < 3 { *hidden & 0b1001_0010_0100 } else { 0 };
                let p = to_pattern(&at, hidden);
                let found = map.best_match_tracked(&p, hint);
                prop_assert_eq!(found, map.best_match(&p));
                hint = found.map(|(w, _)| w);
                if *kind == 1 {
                    map.recruit(&p, [0.0, 0.0]);
                }
            }
        }
    }

    #[test]
    fn the_tracked_search_skips_far_cells_and_stays_exact_after_a_decode() {
        let mut map = PlaceCellMap::new();
        let near = pattern(&[(0, 0.0), (1, 1.0), (2, 2.0), (3, -1.0)]);
        map.recruit(&near, [0.0, 0.0]);
        for k in 1..20 {
            let far = f64::from(k) * 0.15 + 1.0;
            map.recruit(
                &pattern(&[(0, far), (1, 1.0 - far), (2, 2.0 + far), (3, -1.0 - far)]),
                [0.0, 0.0],
            );
        }
        assert_eq!(map.best_match_tracked(&near, Some(0)), Some((0, 1.0)));
        // The far cells' bounds now exceed what a nearby pattern can leave missing.
        let moved = pattern(&[(0, 0.001), (1, 1.0), (2, 2.0), (3, -1.0)]);
        let skipped = (1..20)
            .filter(|&k| {
                let bound = map.bounds.raised[k] - map.bounds.drift;
                bound > (1.0 - map.activity(0, &moved)) * 4.0 + 1e-9
            })
            .count();
        assert!(skipped >= 15, "only {skipped} of 19 far cells skipped");
        assert_eq!(
            map.best_match_tracked(&moved, Some(0)),
            map.best_match(&moved)
        );
        // A map rebuilt from its cells has no bounds, and finds the same.
        let mut copy = PlaceCellMap::from_cells(map.cells().to_vec()).unwrap();
        assert!(copy.bounds.last.is_none());
        assert_eq!(
            copy.best_match_tracked(&moved, None),
            map.best_match(&moved)
        );
    }

    #[test]
    fn the_tracked_search_stays_exact_across_rebases_of_its_drift() {
        let mut map = PlaceCellMap::new();
        let at = |k: f64| {
            let pairs: Vec<(u32, f64)> = (0..16)
                .map(|j| (j, proto::math::wrap_angle(f64::from(j) * 0.39 + k)))
                .collect();
            pattern(&pairs)
        };
        for k in 0..40 {
            map.recruit(&at(f64::from(k) * 0.07), [0.0, 0.0]);
        }
        let mut hint = None;
        // Far jumps (a shift of several a step) and small steps, past several rebases.
        for step in 0..2000u32 {
            let k = if step % 3 == 0 {
                f64::from(step % 40) * 0.07 + 1.3
            } else {
                f64::from(step % 40) * 0.07 + 0.01
            };
            let p = at(k);
            let found = map.best_match_tracked(&p, hint);
            assert_eq!(found, map.best_match(&p), "step {step}");
            hint = found.map(|(w, _)| w);
        }
        assert!(map.bounds.drift < DRIFT_REBASE);
    }

    #[test]
    fn the_cap_stops_recruitment_and_is_counted() {
        let mut map = PlaceCellMap::new();
        map.recognise(&pattern(&[(0, 0.0)]), 0.99, 1, [0.0, 0.0], None);
        let r = map.recognise(&pattern(&[(0, 2.0)]), 0.99, 1, [0.0, 0.0], Some(0));
        assert!(!r.recruited && r.capped);
        assert_eq!(map.len(), 1);
        assert_eq!(map.capped_recruitments, 1);
    }

    #[test]
    fn ties_go_to_the_lowest_id_and_cells_round_trip() {
        let mut map = PlaceCellMap::new();
        let p = pattern(&[(0, 0.5), (5, -1.0)]);
        map.recruit(&p, [1.0, 2.0]);
        map.recruit(&p, [3.0, 4.0]);
        assert_eq!(map.best_match(&p), Some((0, 1.0)));
        map.tag(1, 0b10);
        let copy = PlaceCellMap::from_cells(map.cells().to_vec()).unwrap();
        assert_eq!(copy.cells(), map.cells());
        assert_eq!(copy.activity(1, &p), 1.0);
    }
}
