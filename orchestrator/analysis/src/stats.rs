//! The statistics of a sweep, with the trial as the unit: means with t-based confidence
//! intervals, Welch's interval for a difference, the Mann-Whitney U test (exact permutation
//! distribution, ties included, for up to [`MW_EXACT_MAX`] values; normal approximation beyond),
//! Cliff's delta, Fisher's exact test on a 2x2 table, the Kaplan-Meier estimator with its median
//! and restricted mean, and Holm's adjustment for several p-values.
//!
//! Distributions come from `statrs`; what is computed here is the bookkeeping around them.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, Normal, StudentsT};
use statrs::function::factorial::ln_binomial;

/// Largest number of values (both groups together) for which the Mann-Whitney p-value is exact.
pub const MW_EXACT_MAX: usize = 120;

/// The `(1 + level) / 2` quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile(level: f64, df: f64) -> f64 {
    let t = StudentsT::new(0.0, 1.0, df).expect("df > 0");
    t.inverse_cdf(0.5 + level / 2.0)
}

/// Sample mean, standard deviation and a t-based confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanCi {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n - 1 in the denominator); 0 for fewer than 2 values.
    pub sd: f64,
    /// The interval; `None` with fewer than 2 values.
    pub lo: Option<f64>,
    pub hi: Option<f64>,
}

/// Mean and `level` (e.g. 0.95) confidence interval `mean ± t(n-1) * sd / sqrt(n)`.
/// `None` for an empty sample.
pub fn mean_ci(xs: &[f64], level: f64) -> Option<MeanCi> {
    let n = xs.len();
    if n == 0 {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return Some(MeanCi {
            n,
            mean,
            sd: 0.0,
            lo: None,
            hi: None,
        });
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let sd = var.sqrt();
    let half = t_quantile(level, (n - 1) as f64) * sd / (n as f64).sqrt();
    Some(MeanCi {
        n,
        mean,
        sd,
        lo: Some(mean - half),
        hi: Some(mean + half),
    })
}

/// A difference of means `mean(y) - mean(x)` with Welch's confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Difference {
    pub diff: f64,
    pub lo: f64,
    pub hi: f64,
    /// Welch-Satterthwaite degrees of freedom (infinite when both variances are 0).
    pub df: f64,
}

/// `mean(y) - mean(x)` with Welch's `level` interval; `None` unless both have 2 values or more.
pub fn welch_difference(x: &[f64], y: &[f64], level: f64) -> Option<Difference> {
    let (a, b) = (mean_ci(x, level)?, mean_ci(y, level)?);
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let diff = b.mean - a.mean;
    let (va, vb) = (a.sd * a.sd / a.n as f64, b.sd * b.sd / b.n as f64);
    let se2 = va + vb;
    if se2 == 0.0 {
        return Some(Difference {
            diff,
            lo: diff,
            hi: diff,
            df: f64::INFINITY,
        });
    }
    let df = se2 * se2 / (va * va / (a.n - 1) as f64 + vb * vb / (b.n - 1) as f64);
    let half = t_quantile(level, df) * se2.sqrt();
    Some(Difference {
        diff,
        lo: diff - half,
        hi: diff + half,
        df,
    })
}

/// Midranks (1-based; tied values share the mean of their ranks).
pub fn midranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]));
    let mut ranks = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1..=end; their mean:
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        start = end;
    }
    ranks
}

/// How a Mann-Whitney p-value was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PMethod {
    /// The exact permutation distribution of the rank sum (conditional on the ties).
    Exact,
    /// The normal approximation with tie and continuity corrections.
    Normal,
}

/// The Mann-Whitney U test of `x` against `y`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MannWhitney {
    pub n1: usize,
    pub n2: usize,
    /// U of `y`: the number of pairs with y > x, ties counting one half.
    pub u: f64,
    /// Two-sided p-value.
    pub p: f64,
    pub method: PMethod,
    /// Cliff's delta of y against x, `(#(y > x) - #(y < x)) / (n1 n2)`, in [-1, 1]; it equals the
    /// rank-biserial correlation `2U / (n1 n2) - 1`.
    pub cliffs_delta: f64,
}

/// The two-sided Mann-Whitney U test of `y` against `x`; `None` if either is empty.
pub fn mann_whitney(x: &[f64], y: &[f64]) -> Option<MannWhitney> {
    let (n1, n2) = (x.len(), y.len());
    if n1 == 0 || n2 == 0 {
        return None;
    }
    let all: Vec<f64> = x.iter().chain(y).copied().collect();
    let n = all.len();
    let ranks = midranks(&all);
    // Doubled ranks are integers.
    let doubled: Vec<u64> = ranks.iter().map(|r| (2.0 * r).round() as u64).collect();
    let s_y: u64 = doubled[n1..].iter().sum();
    // U_y = R_y - n2 (n2 + 1) / 2, so 2 U_y = S_y - n2 (n2 + 1).
    let u = (s_y as f64 - (n2 * (n2 + 1)) as f64) / 2.0;
    let cliffs_delta = 2.0 * u / (n1 * n2) as f64 - 1.0;
    let (p, method) = if n <= MW_EXACT_MAX {
        (exact_rank_sum_p(&doubled, n2, s_y), PMethod::Exact)
    } else {
        (normal_u_p(&all, n1, n2, u), PMethod::Normal)
    };
    Some(MannWhitney {
        n1,
        n2,
        u,
        p,
        method,
        cliffs_delta,
    })
}

/// Exact two-sided p of a rank sum: the share of the `C(N, k)` subsets of size `k` whose
/// (doubled) rank sum lies at least as far from its mean as `observed`.
fn exact_rank_sum_p(doubled: &[u64], k: usize, observed: u64) -> f64 {
    let total: u64 = doubled.iter().sum();
    let max = total as usize;
    // counts[j][s]: subsets of size j with doubled rank sum s.
    let mut counts = vec![vec![0.0f64; max + 1]; k + 1];
    counts[0][0] = 1.0;
    let mut reach = 0usize;
    for &r in doubled {
        let r = r as usize;
        reach += r;
        for j in (1..=k).rev() {
            let (lower, upper) = counts.split_at_mut(j);
            let (from, to) = (&lower[j - 1], &mut upper[0]);
            for s in (r..=reach.min(max)).rev() {
                let c = from[s - r];
                if c != 0.0 {
                    to[s] += c;
                }
            }
        }
    }
    let n = doubled.len() as u64;
    // Mean of the doubled rank sum of k values: k (N + 1).
    let mean = k as u64 * (n + 1);
    let dist = |s: u64| s.abs_diff(mean);
    let far = dist(observed);
    let mut tail = 0.0;
    let mut all = 0.0;
    for (s, &c) in counts[k].iter().enumerate() {
        all += c;
        if dist(s as u64) >= far {
            tail += c;
        }
    }
    (tail / all).min(1.0)
}

/// Normal approximation of the two-sided p of U, with tie and continuity corrections.
fn normal_u_p(all: &[f64], n1: usize, n2: usize, u: f64) -> f64 {
    let n = (n1 + n2) as f64;
    let mut sorted = all.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mut ties = 0.0;
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i + 1;
        while j < sorted.len() && sorted[j] == sorted[i] {
            j += 1;
        }
        let t = (j - i) as f64;
        ties += t * t * t - t;
        i = j;
    }
    let (a, b) = (n1 as f64, n2 as f64);
    let var = a * b / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)));
    if var <= 0.0 {
        return 1.0;
    }
    let z = ((u - a * b / 2.0).abs() - 0.5).max(0.0) / var.sqrt();
    let normal = Normal::new(0.0, 1.0).expect("the standard normal");
    (2.0 * normal.sf(z)).min(1.0)
}

/// Fisher's exact test on the 2x2 table `[[a, b], [c, d]]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fisher {
    /// Two-sided p: the probability of every table with the same margins that is no more likely
    /// than the observed one (relative tolerance 1e-7, as R's `fisher.test`).
    pub p: f64,
    /// Sample odds ratio `a d / (b c)` (infinite or NaN when a cell is 0).
    pub odds_ratio: f64,
}

/// Fisher's exact test, two-sided, on `[[a, b], [c, d]]`.
pub fn fisher_exact(a: u64, b: u64, c: u64, d: u64) -> Fisher {
    let (row1, row2, col1) = (a + b, c + d, a + c);
    let n = row1 + row2;
    let ln_p = |x: u64| ln_binomial(row1, x) + ln_binomial(row2, col1 - x) - ln_binomial(n, col1);
    let lo = col1.saturating_sub(row2);
    let hi = row1.min(col1);
    let observed = ln_p(a);
    let mut p = 0.0;
    for x in lo..=hi {
        let lp = ln_p(x);
        if lp <= observed + 1e-7_f64.ln_1p() {
            p += lp.exp();
        }
    }
    Fisher {
        p: p.min(1.0),
        odds_ratio: (a as f64 * d as f64) / (b as f64 * c as f64),
    }
}

/// One observed duration: when it ended and whether the event happened then (else censored).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Observation {
    pub time: f64,
    pub event: bool,
}

/// One step of a Kaplan-Meier curve, at a time where something happened.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct KmStep {
    pub time: f64,
    /// At risk just before `time`.
    pub at_risk: usize,
    pub events: usize,
    pub censored: usize,
    /// S just after `time`.
    pub survival: f64,
    /// Greenwood standard error of `survival` (NaN once S is 0).
    pub std_err: f64,
}

/// A Kaplan-Meier estimate of a survival function from censored observations.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KaplanMeier {
    pub n: usize,
    pub events: usize,
    pub steps: Vec<KmStep>,
}

impl KaplanMeier {
    /// Estimates S(t) = P(T > t). At a time with both events and censorings, the censored are
    /// taken to be still at risk for the events (the usual convention).
    pub fn estimate(observations: &[Observation]) -> KaplanMeier {
        let mut obs = observations.to_vec();
        obs.sort_by(|a, b| a.time.total_cmp(&b.time));
        let mut steps = Vec::new();
        let mut at_risk = obs.len();
        let mut survival = 1.0;
        let mut greenwood = 0.0;
        let mut i = 0;
        while i < obs.len() {
            let t = obs[i].time;
            let mut j = i;
            let (mut events, mut censored) = (0, 0);
            while j < obs.len() && obs[j].time == t {
                if obs[j].event {
                    events += 1;
                } else {
                    censored += 1;
                }
                j += 1;
            }
            if events > 0 {
                survival *= 1.0 - events as f64 / at_risk as f64;
                if at_risk > events {
                    greenwood += events as f64 / (at_risk as f64 * (at_risk - events) as f64);
                } else {
                    greenwood = f64::NAN;
                }
            }
            steps.push(KmStep {
                time: t,
                at_risk,
                events,
                censored,
                survival,
                std_err: survival * greenwood.sqrt(),
            });
            at_risk -= events + censored;
            i = j;
        }
        KaplanMeier {
            n: obs.len(),
            events: obs.iter().filter(|o| o.event).count(),
            steps,
        }
    }

    /// S(t): the estimate just after time t.
    pub fn survival_at(&self, t: f64) -> f64 {
        self.steps
            .iter()
            .take_while(|s| s.time <= t)
            .last()
            .map_or(1.0, |s| s.survival)
    }

    /// The median: the smallest time at which S falls to 0.5 or below; `None` if it never does
    /// (not reached within the follow-up).
    pub fn median(&self) -> Option<f64> {
        self.quantile_time(0.5)
    }

    /// The smallest time at which S falls to `1 - q` or below.
    pub fn quantile_time(&self, q: f64) -> Option<f64> {
        self.steps
            .iter()
            .find(|s| s.events > 0 && s.survival <= 1.0 - q + 1e-12)
            .map(|s| s.time)
    }

    /// A confidence interval for the median (Brookmeyer and Crowley, with Greenwood's standard
    /// error): the event times whose S(t) lies within z standard errors of 0.5. The lower end is
    /// the first event time with S <= 0.5 + z se, the upper the first with S <= 0.5 - z se;
    /// `None` for an end that is not reached within the follow-up.
    pub fn median_ci(&self, level: f64) -> (Option<f64>, Option<f64>) {
        let z = Normal::new(0.0, 1.0)
            .expect("the standard normal")
            .inverse_cdf(0.5 + level / 2.0);
        let first = |pass: &dyn Fn(&KmStep) -> bool| {
            self.steps
                .iter()
                .find(|s| s.events > 0 && pass(s))
                .map(|s| s.time)
        };
        let se = |s: &KmStep| {
            if s.std_err.is_finite() {
                s.std_err
            } else {
                0.0
            }
        };
        (
            first(&|s| s.survival <= 0.5 + z * se(s) + 1e-12),
            first(&|s| s.survival <= 0.5 - z * se(s) + 1e-12),
        )
    }

    /// The restricted mean up to `tau`: the area under S from 0 to tau.
    pub fn restricted_mean(&self, tau: f64) -> f64 {
        let mut area = 0.0;
        let mut last_t = 0.0;
        let mut s = 1.0;
        for step in &self.steps {
            if step.time >= tau {
                break;
            }
            area += s * (step.time - last_t);
            last_t = step.time;
            s = step.survival;
        }
        area + s * (tau - last_t).max(0.0)
    }
}

/// Holm's step-down adjustment of several p-values (controls the family-wise error rate);
/// the adjusted values are returned in the order given.
pub fn holm(ps: &[f64]) -> Vec<f64> {
    let m = ps.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| ps[i].total_cmp(&ps[j]));
    let mut out = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        let adj = ((m - rank) as f64 * ps[i]).min(1.0);
        running = running.max(adj);
        out[i] = running;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn t_quantiles_match_the_tables() {
        // Textbook two-sided 95 % critical values.
        assert!(close(t_quantile(0.95, 9.0), 2.262157, 1e-6));
        assert!(close(t_quantile(0.95, 39.0), 2.022691, 1e-6));
        assert!(close(t_quantile(0.95, 1.0), 12.706205, 1e-5));
    }

    #[test]
    fn mean_ci_of_one_to_ten() {
        let xs: Vec<f64> = (1..=10).map(f64::from).collect();
        let m = mean_ci(&xs, 0.95).unwrap();
        assert_eq!(m.n, 10);
        assert!(close(m.mean, 5.5, 1e-12));
        // sd = sqrt(82.5 / 9) = 3.0276504; half-width = 2.2621572 * 3.0276504 / sqrt(10).
        assert!(close(m.sd, 3.027_650_4, 1e-6));
        assert!(close(m.lo.unwrap(), 5.5 - 2.165_851, 1e-5));
        assert!(close(m.hi.unwrap(), 5.5 + 2.165_851, 1e-5));
        assert_eq!(mean_ci(&[], 0.95), None);
        let one = mean_ci(&[0.4], 0.95).unwrap();
        assert_eq!((one.mean, one.lo, one.hi), (0.4, None, None));
    }

    #[test]
    fn welch_interval_by_hand() {
        // x: mean 2, var 1 (n 3); y: mean 5, var 1 (n 3). se = sqrt(2/3), df = 4.
        let d = welch_difference(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0], 0.95).unwrap();
        assert!(close(d.diff, 3.0, 1e-12));
        assert!(close(d.df, 4.0, 1e-9));
        let half = 2.776_445 * (2.0f64 / 3.0).sqrt();
        assert!(close(d.lo, 3.0 - half, 1e-5) && close(d.hi, 3.0 + half, 1e-5));
        let flat = welch_difference(&[1.0, 1.0], &[2.0, 2.0], 0.95).unwrap();
        assert_eq!((flat.lo, flat.hi), (1.0, 1.0));
    }

    #[test]
    fn midranks_share_ties() {
        assert_eq!(
            midranks(&[3.0, 1.0, 3.0, 2.0, 3.0]),
            vec![4.0, 1.0, 4.0, 2.0, 4.0]
        );
    }

    #[test]
    fn mann_whitney_exact_small_cases() {
        // Complete separation of 3 and 3: U = 9 for y, p = 2 / C(6, 3) = 0.1.
        let m = mann_whitney(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]).unwrap();
        assert_eq!(m.u, 9.0);
        assert_eq!(m.method, PMethod::Exact);
        assert!(close(m.p, 0.1, 1e-12));
        assert_eq!(m.cliffs_delta, 1.0);
        // 5 and 5: p = 2 / 252.
        let x: Vec<f64> = (1..=5).map(f64::from).collect();
        let y: Vec<f64> = (6..=10).map(f64::from).collect();
        let m = mann_whitney(&y, &x).unwrap();
        assert_eq!(m.u, 0.0);
        assert!(close(m.p, 2.0 / 252.0, 1e-12));
        assert_eq!(m.cliffs_delta, -1.0);
        // Identical samples: p = 1, delta 0.
        let m = mann_whitney(&[0.5, 0.5], &[0.5, 0.5]).unwrap();
        assert_eq!((m.p, m.cliffs_delta, m.u), (1.0, 0.0, 2.0));
    }

    /// Brute force over all C(N, n2) splits, for comparison with the dynamic programme.
    fn brute_force_p(x: &[f64], y: &[f64]) -> f64 {
        let all: Vec<f64> = x.iter().chain(y).copied().collect();
        let n = all.len();
        let ranks = midranks(&all);
        let k = y.len();
        let mean = k as f64 * (n as f64 + 1.0) / 2.0;
        let observed: f64 = ranks[x.len()..].iter().sum();
        let (mut tail, mut count) = (0u64, 0u64);
        for mask in 0u32..(1 << n) {
            if mask.count_ones() as usize != k {
                continue;
            }
            let s: f64 = (0..n)
                .filter(|i| mask & (1 << i) != 0)
                .map(|i| ranks[i])
                .sum();
            count += 1;
            if (s - mean).abs() >= (observed - mean).abs() - 1e-9 {
                tail += 1;
            }
        }
        tail as f64 / count as f64
    }

    #[test]
    fn mann_whitney_exact_with_ties_matches_brute_force() {
        let cases: [(&[f64], &[f64]); 4] = [
            (
                &[0.4, 0.45, 0.45, 0.5, 0.3],
                &[0.5, 0.55, 0.45, 0.6, 0.6, 0.7],
            ),
            (&[1.0, 1.0, 2.0], &[2.0, 3.0, 3.0, 3.0]),
            (&[0.2, 0.1, 0.3, 0.3], &[0.3, 0.1, 0.2, 0.3]),
            (
                &[5.0, 6.0, 7.0, 8.0, 9.0, 1.0, 2.0],
                &[3.0, 4.0, 4.0, 10.0, 11.0],
            ),
        ];
        for (x, y) in cases {
            let m = mann_whitney(x, y).unwrap();
            assert!(
                close(m.p, brute_force_p(x, y), 1e-12),
                "{x:?} {y:?}: {} vs {}",
                m.p,
                brute_force_p(x, y)
            );
            // U counts the pairs directly.
            let mut u = 0.0;
            for a in x {
                for b in y {
                    u += if b > a {
                        1.0
                    } else if b == a {
                        0.5
                    } else {
                        0.0
                    };
                }
            }
            assert_eq!(m.u, u);
        }
    }

    #[test]
    fn mann_whitney_normal_approximation() {
        // Beyond the exact limit: 61 vs 60 values, complete separation.
        let x: Vec<f64> = (0..61).map(f64::from).collect();
        let y: Vec<f64> = (100..160).map(f64::from).collect();
        let m = mann_whitney(&x, &y).unwrap();
        assert_eq!(m.method, PMethod::Normal);
        assert_eq!(m.u, 3660.0);
        // z = (1830 - 0.5) / sqrt(61 * 60 * 122 / 12) = 9.4477: p ~ 3.5e-21.
        assert!(m.p > 0.0 && m.p < 1e-15, "{}", m.p);
        // The direct formula on 5 vs 5 (as scipy's asymptotic method): p = 0.01219.
        let all: Vec<f64> = (1..=10).map(f64::from).collect();
        assert!(close(normal_u_p(&all, 5, 5, 0.0), 0.012_186, 1e-5));
    }

    #[test]
    fn fisher_exact_textbook_tables() {
        // Fisher's lady tasting tea: [[3, 1], [1, 3]], two-sided p = 34/70.
        let f = fisher_exact(3, 1, 1, 3);
        assert!(close(f.p, 34.0 / 70.0, 1e-12));
        assert!(close(f.odds_ratio, 9.0, 1e-12));
        // A classic example: [[1, 9], [11, 3]] gives p = 0.002759.
        assert!(close(fisher_exact(1, 9, 11, 3).p, 0.002_759, 1e-6));
        // No association at all.
        assert!(close(fisher_exact(5, 5, 5, 5).p, 1.0, 1e-12));
        // Large pooled counts stay finite and ordered.
        let big = fisher_exact(685, 815, 910, 590);
        assert!(big.p > 0.0 && big.p < 1e-10);
    }

    #[test]
    fn kaplan_meier_of_the_6mp_leukaemia_data() {
        // Freireich et al. (1963), 6-MP arm, as in most survival textbooks (* = censored):
        // 6 6 6 6* 7 9* 10 10* 11* 13 16 17* 19* 20* 22 23 25* 32* 32* 34* 35*
        let data: [(f64, bool); 21] = [
            (6.0, true),
            (6.0, true),
            (6.0, true),
            (6.0, false),
            (7.0, true),
            (9.0, false),
            (10.0, true),
            (10.0, false),
            (11.0, false),
            (13.0, true),
            (16.0, true),
            (17.0, false),
            (19.0, false),
            (20.0, false),
            (22.0, true),
            (23.0, true),
            (25.0, false),
            (32.0, false),
            (32.0, false),
            (34.0, false),
            (35.0, false),
        ];
        let obs: Vec<Observation> = data
            .iter()
            .map(|&(time, event)| Observation { time, event })
            .collect();
        let km = KaplanMeier::estimate(&obs);
        assert_eq!((km.n, km.events), (21, 9));
        let expect = [
            (6.0, 0.8571),
            (7.0, 0.8067),
            (10.0, 0.7529),
            (13.0, 0.6902),
            (16.0, 0.6275),
            (22.0, 0.5378),
            (23.0, 0.4482),
        ];
        for (t, s) in expect {
            assert!(close(km.survival_at(t), s, 5e-5), "S({t})");
        }
        assert!(close(km.survival_at(5.9), 1.0, 0.0));
        assert_eq!(km.median(), Some(23.0));
        // Brookmeyer-Crowley with Greenwood's se (R: survfit(conf.type = "plain")): [13, NA].
        assert_eq!(km.median_ci(0.95), (Some(13.0), None));
        // Greenwood at t = 6: S * sqrt(3 / (21 * 18)) = 0.0764.
        assert!(close(km.steps[0].std_err, 0.0764, 5e-5));
        // Restricted mean to 35: sum of S times the widths of its steps.
        let rmst = 6.0
            + 0.857_142_9 * 1.0
            + 0.806_722_7 * 3.0
            + 0.752_941_2 * 3.0
            + 0.690_196_1 * 3.0
            + 0.627_450_9 * 6.0
            + 0.537_815_1 * 1.0
            + 0.448_179_3 * 12.0;
        assert!(close(km.restricted_mean(35.0), rmst, 1e-5));
    }

    #[test]
    fn kaplan_meier_small_cases() {
        let ev = |t: f64| Observation {
            time: t,
            event: true,
        };
        let km = KaplanMeier::estimate(&[ev(1.0), ev(2.0), ev(3.0)]);
        assert!(close(km.restricted_mean(3.0), 2.0, 1e-12));
        assert!(close(km.restricted_mean(10.0), 2.0, 1e-12));
        assert_eq!(km.median(), Some(2.0));
        // Everybody censored: S stays 1, no median, mean = tau.
        let cens = |t: f64| Observation {
            time: t,
            event: false,
        };
        let km = KaplanMeier::estimate(&[cens(5.0), cens(8.0)]);
        assert_eq!(km.median(), None);
        assert_eq!(km.restricted_mean(10.0), 10.0);
        // Censoring at a time shared with an event counts among those at risk.
        let km = KaplanMeier::estimate(&[ev(2.0), cens(2.0), ev(4.0)]);
        assert!(close(km.survival_at(2.0), 2.0 / 3.0, 1e-12));
        assert!(close(km.survival_at(4.0), 0.0, 1e-12));
        assert_eq!(KaplanMeier::estimate(&[]).restricted_mean(7.0), 7.0);
    }

    #[test]
    fn holm_adjustment_by_hand() {
        // Sorted 0.01, 0.02, 0.03, 0.5 times 4, 3, 2, 1 -> 0.04, 0.06, 0.06, 0.5, in place.
        let adj = holm(&[0.03, 0.01, 0.5, 0.02]);
        let expect = [0.06, 0.04, 0.5, 0.06];
        for (a, e) in adj.iter().zip(expect) {
            assert!(close(*a, e, 1e-12));
        }
        assert!(holm(&[]).is_empty());
    }
}
