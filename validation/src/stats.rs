//! Statistical building blocks: robust scale, distance correlation with a sequential
//! permutation p-value, Kruskal–Wallis, a CUSUM change-point test, Holm's correction and
//! Student t. Distributions come from `statrs`; the tests themselves are a few lines each and
//! have no well-kept crate of their own.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use statrs::distribution::{ChiSquared, ContinuousCDF, FisherSnedecor, StudentsT};

/// Fewest permutations drawn at most for one p-value; [`permutations_for`] raises it with
/// the number of tests a family is corrected over.
pub const MAX_PERMUTATIONS: usize = 999;
/// Besag–Clifford stopping: stop once this many permuted statistics reach the observed one.
const STOP_EXCEEDANCES: usize = 12;
/// How many pairwise products a p-value's permutations may cost at most (n² per
/// permutation of a distance correlation on n rows): about a second in a debug build.
pub const PERMUTATION_BUDGET: f64 = 2e8;

/// How a permutation test draws its permutations: how many at most, and whether rows are
/// exchangeable freely or only within blocks (a restricted permutation: rows of one session
/// share its hopper, pellets and set-up, so under the null only feeds of one session may
/// trade places).
#[derive(Debug, Clone, PartialEq)]
pub struct Permutations {
    pub max: usize,
    /// Row indices of each block; `None`: one block of every row.
    pub blocks: Option<Vec<Vec<usize>>>,
}

impl Default for Permutations {
    fn default() -> Self {
        Permutations {
            max: MAX_PERMUTATIONS,
            blocks: None,
        }
    }
}

impl Permutations {
    /// The same scheme on the rows `idx` (a subsample), renumbered 0..idx.len().
    pub fn on_subsample(&self, idx: &[usize]) -> Permutations {
        let blocks = self.blocks.as_ref().map(|bs| {
            let mut at = std::collections::HashMap::new();
            for (k, &i) in idx.iter().enumerate() {
                at.insert(i, k);
            }
            bs.iter()
                .map(|b| {
                    b.iter()
                        .filter_map(|i| at.get(i).copied())
                        .collect::<Vec<_>>()
                })
                .filter(|b| !b.is_empty())
                .collect()
        });
        Permutations {
            max: self.max,
            blocks,
        }
    }
}

/// The permutations a family of `m` permutation tests at level `alpha` needs so that the
/// smallest p-value one can give, 1 / (N + 1), times `m` (Holm's first factor) is a fifth of
/// `alpha` or less: without it 999 permutations and 50 tests leave nothing below 0.05
/// (session 43's review). At least [`MAX_PERMUTATIONS`]; at most what
/// [`PERMUTATION_BUDGET`] allows on `n` rows. Returns the count and whether it reaches the
/// target.
pub fn permutations_for(m: usize, alpha: f64, n: usize) -> (usize, bool) {
    permutations_at(m, alpha, n, 5.0)
}

/// [`permutations_for`] with the target `alpha / resolution` in place of a fifth of
/// `alpha`: the smallest p-value times `m` is at most `alpha / resolution`. The folds of
/// the nested cross-validation use 2 (`analysis::FOLD_RESOLUTION`).
pub fn permutations_at(m: usize, alpha: f64, n: usize, resolution: f64) -> (usize, bool) {
    let needed = (resolution * m as f64 / alpha).ceil() as usize;
    let n2 = (n.max(1) as f64).powi(2);
    let budget = (PERMUTATION_BUDGET / n2).floor() as usize;
    let max = needed.saturating_sub(1).min(budget).max(MAX_PERMUTATIONS);
    (max, max + 1 >= needed)
}

pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

pub fn sd(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 2 {
        return f64::NAN;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
}

pub fn median(x: &[f64]) -> f64 {
    quantile(x, 0.5)
}

/// Linear-interpolation quantile (type 7).
pub fn quantile(x: &[f64], q: f64) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Median absolute deviation scaled to a normal SD (×1.4826).
pub fn mad_sd(x: &[f64]) -> f64 {
    let m = median(x);
    let d: Vec<f64> = x.iter().map(|v| (v - m).abs()).collect();
    1.4826 * median(&d)
}

/// Two-sided p-value of a one-sample t-test of mean zero, with the t statistic.
///
/// A sample with no spread (fewer than two values, or all equal) is no test: both are NaN,
/// not an infinite t with p = 0 — identical values are one measurement repeated, and their
/// mean's distance from zero cannot be weighed against a noise they do not show. Callers
/// leave such a test out (the level test) or print it as having no spread (the bias table).
pub fn t_test_zero(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n < 2 {
        return (f64::NAN, f64::NAN);
    }
    let s = sd(x);
    if s.is_nan() || s <= 1e-12 * mean(x).abs() {
        return (f64::NAN, f64::NAN);
    }
    let t = mean(x) / (s / (n as f64).sqrt());
    let dist = StudentsT::new(0.0, 1.0, (n - 1) as f64).expect("dof > 0");
    (t, 2.0 * dist.sf(t.abs()))
}

/// Student t quantile for a two-sided interval of level `level` with `dof` degrees of freedom.
pub fn t_quantile(level: f64, dof: f64) -> f64 {
    let dist = StudentsT::new(0.0, 1.0, dof.max(1.0)).expect("dof > 0");
    dist.inverse_cdf(0.5 + level / 2.0)
}

/// Double-centred distance matrix of a 1-D sample (row-major n×n).
fn centred_distances(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    let mut a = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            a[i * n + j] = (x[i] - x[j]).abs();
        }
    }
    let row: Vec<f64> = (0..n)
        .map(|i| a[i * n..(i + 1) * n].iter().sum::<f64>() / n as f64)
        .collect();
    let all = row.iter().sum::<f64>() / n as f64;
    for i in 0..n {
        for j in 0..n {
            a[i * n + j] += all - row[i] - row[j];
        }
    }
    a
}

/// Result of a permutation test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PermTest {
    pub statistic: f64,
    pub p_value: f64,
    pub permutations: usize,
}

/// Sequential permutation p-value: draws permutations (as `scheme` says) until
/// `STOP_EXCEEDANCES` permuted statistics reach the observed one (Besag & Clifford 1991:
/// p = h / L) or `scheme.max` are drawn (p = (h + 1) / (N + 1)).
fn permutation_p(
    n: usize,
    observed: f64,
    seed: u64,
    scheme: &Permutations,
    mut stat_of: impl FnMut(&[usize]) -> f64,
) -> (f64, usize) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut perm: Vec<usize> = (0..n).collect();
    let mut scratch: Vec<usize> = Vec::new();
    let mut hits = 0usize;
    let max = scheme.max.max(1);
    for l in 1..=max {
        match &scheme.blocks {
            None => perm.shuffle(&mut rng),
            Some(blocks) => {
                for b in blocks {
                    scratch.clear();
                    scratch.extend(b.iter().map(|&i| perm[i]));
                    scratch.shuffle(&mut rng);
                    for (&i, &v) in b.iter().zip(&scratch) {
                        perm[i] = v;
                    }
                }
            }
        }
        // Relative tolerance so ties from identical statistics count as exceedances.
        if stat_of(&perm) >= observed * (1.0 - 1e-12) {
            hits += 1;
            if hits >= STOP_EXCEEDANCES {
                return (hits as f64 / l as f64, l);
            }
        }
    }
    ((hits + 1) as f64 / (max + 1) as f64, max)
}

/// Distance correlation (Székely et al. 2007) between `x` and `y` with a permutation p-value
/// over [`MAX_PERMUTATIONS`] free permutations.
pub fn dcor_test(x: &[f64], y: &[f64], seed: u64) -> PermTest {
    dcor_test_with(x, y, seed, &Permutations::default())
}

/// [`dcor_test`] with the permutations of `scheme` (of `y` against `x`).
pub fn dcor_test_with(x: &[f64], y: &[f64], seed: u64, scheme: &Permutations) -> PermTest {
    let n = x.len();
    let a = centred_distances(x);
    let b = centred_distances(y);
    // Both matrices are symmetric, so the sum over every pair (i, j) is the diagonal plus
    // twice the upper triangle: half the products of the plain double loop, which is most
    // of an analysis' time (session 44, where the nested cross-validation reruns the
    // screening in every fold). The order of the sum differs from the plain loop's by
    // rounding only, far inside the relative tolerance `permutation_p` compares with.
    let dot = |p: &[usize]| {
        let mut diag = 0.0;
        let mut upper = 0.0;
        for i in 0..n {
            let ai = &a[i * n..(i + 1) * n];
            let bi = &b[p[i] * n..(p[i] + 1) * n];
            diag += ai[i] * bi[p[i]];
            for j in i + 1..n {
                upper += ai[j] * bi[p[j]];
            }
        }
        diag + 2.0 * upper
    };
    let id: Vec<usize> = (0..n).collect();
    let vxy = dot(&id);
    let vxx: f64 = a.iter().map(|v| v * v).sum();
    let vyy: f64 = b.iter().map(|v| v * v).sum();
    if vxx <= 0.0 || vyy <= 0.0 {
        return PermTest {
            statistic: 0.0,
            p_value: 1.0,
            permutations: 0,
        };
    }
    let dcor = (vxy.max(0.0) / (vxx * vyy).sqrt()).sqrt();
    let (p, l) = permutation_p(n, vxy, seed, scheme, dot);
    PermTest {
        statistic: dcor,
        p_value: p,
        permutations: l,
    }
}

/// Average ranks (1-based) with ties sharing their mean rank; also returns Σ(t³ − t).
fn ranks(y: &[f64]) -> (Vec<f64>, f64) {
    let n = y.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| y[i].total_cmp(&y[j]));
    let mut r = vec![0.0; n];
    let mut ties = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && y[order[j + 1]] == y[order[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = avg;
        }
        let t = (j - i + 1) as f64;
        ties += t * t * t - t;
        i = j + 1;
    }
    (r, ties)
}

/// The groups of a Kruskal–Wallis test of `y` across `g`: the ranks, the tie correction
/// factor, each row's group and the groups' sizes. `None` with fewer than two groups, or as
/// many groups as rows.
struct KwGroups {
    r: Vec<f64>,
    c: f64,
    gi: Vec<usize>,
    count: Vec<usize>,
}

impl KwGroups {
    fn new(y: &[f64], g: &[String]) -> Option<KwGroups> {
        let n = y.len();
        let mut levels: Vec<&String> = g.iter().collect();
        levels.sort();
        levels.dedup();
        let k = levels.len();
        if k < 2 || k >= n {
            return None;
        }
        let (r, ties) = ranks(y);
        let nf = n as f64;
        let c = 1.0 - ties / (nf * nf * nf - nf);
        let gi: Vec<usize> = g
            .iter()
            .map(|x| levels.iter().position(|l| *l == x).unwrap_or(0))
            .collect();
        let mut count = vec![0usize; k];
        for &j in &gi {
            count[j] += 1;
        }
        Some(KwGroups { r, c, gi, count })
    }

    fn k(&self) -> usize {
        self.count.len()
    }

    /// H, tie-corrected, with row `i` taking the rank of row `p[i]` (`sums`: scratch space
    /// of one value per group).
    fn h(&self, p: &[usize], sums: &mut [f64]) -> f64 {
        let nf = self.r.len() as f64;
        sums.iter_mut().for_each(|v| *v = 0.0);
        for (i, &pi) in p.iter().enumerate() {
            sums[self.gi[i]] += self.r[pi];
        }
        let s: f64 = sums
            .iter()
            .zip(&self.count)
            .map(|(s, &c)| s * s / c as f64)
            .sum();
        (12.0 / (nf * (nf + 1.0)) * s - 3.0 * (nf + 1.0)) / self.c
    }
}

/// Kruskal–Wallis H test of `y` across the groups `g`; `None` with fewer than two groups.
pub fn kruskal_wallis(y: &[f64], g: &[String]) -> Option<(f64, f64, usize)> {
    let kw = KwGroups::new(y, g)?;
    let k = kw.k();
    if kw.c <= 0.0 {
        return Some((0.0, 1.0, k));
    }
    let id: Vec<usize> = (0..y.len()).collect();
    let h = kw.h(&id, &mut vec![0.0; k]);
    let p = ChiSquared::new((k - 1) as f64)
        .expect("k > 1")
        .sf(h.max(0.0));
    Some((h, p, k))
}

/// CUSUM change-point test of `y` taken in the given order: max |partial sum of deviations|,
/// with a permutation p-value. Returns the test and the index after which the sum peaks.
pub fn cusum_test(y: &[f64], seed: u64) -> (PermTest, usize) {
    cusum_test_with(y, seed, &Permutations::default())
}

/// [`cusum_test`] with the permutations of `scheme` (its blocks index positions in `y`).
pub fn cusum_test_with(y: &[f64], seed: u64, scheme: &Permutations) -> (PermTest, usize) {
    let n = y.len();
    let m = mean(y);
    let d: Vec<f64> = y.iter().map(|v| v - m).collect();
    let stat = |p: &[usize]| {
        let mut s = 0.0f64;
        let mut best = 0.0f64;
        for &i in p {
            s += d[i];
            best = best.max(s.abs());
        }
        best
    };
    let id: Vec<usize> = (0..n).collect();
    let obs = stat(&id);
    let mut s = 0.0f64;
    let mut at = 0;
    let mut best = -1.0;
    for (i, v) in d.iter().enumerate() {
        s += v;
        if s.abs() > best {
            best = s.abs();
            at = i;
        }
    }
    let scale = sd(y) * (n as f64).sqrt();
    if obs.is_nan() || obs <= 0.0 {
        return (
            PermTest {
                statistic: 0.0,
                p_value: 1.0,
                permutations: 0,
            },
            at,
        );
    }
    let (p, l) = permutation_p(n, obs, seed, scheme, stat);
    (
        PermTest {
            statistic: obs / scale,
            p_value: p,
            permutations: l,
        },
        at,
    )
}

/// Kruskal–Wallis H of `y` across the groups `g` with a permutation p-value under
/// `scheme` (the chi-square approximation assumes every row exchangeable; within blocks it
/// is not). `None` with fewer than two groups or no spread.
pub fn kruskal_wallis_perm(
    y: &[f64],
    g: &[String],
    seed: u64,
    scheme: &Permutations,
) -> Option<PermTest> {
    let kw = KwGroups::new(y, g)?;
    if kw.c <= 0.0 {
        return None;
    }
    let mut sums = vec![0.0; kw.k()];
    let mut h_of = |p: &[usize]| kw.h(p, &mut sums);
    let n = y.len();
    let id: Vec<usize> = (0..n).collect();
    let h = h_of(&id);
    if !h.is_finite() {
        return None;
    }
    let (p, l) = permutation_p(n, h, seed, scheme, h_of);
    Some(PermTest {
        statistic: h,
        p_value: p,
        permutations: l,
    })
}

/// A test with a parametric p-value: statistic, p and degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamTest {
    pub statistic: f64,
    pub p_value: f64,
    pub dof: f64,
}

/// Whether `ss` is no spread at all next to the values' own size `scale` (the convention of
/// [`t_test_zero`]: identical values are one measurement repeated).
fn no_spread(ss: f64, scale: f64) -> bool {
    ss.is_nan() || ss <= 1e-24 * scale.max(1e-300)
}

/// Least-squares slope of `y` on `x` with its two-sided t-test (n − 2 degrees of freedom).
/// `None` with fewer than three points, `x` without spread, or `y` exactly on a line (no
/// spread left to weigh the slope against).
pub fn slope_test(x: &[f64], y: &[f64]) -> Option<ParamTest> {
    let n = x.len();
    if n < 3 {
        return None;
    }
    let (mx, my) = (mean(x), mean(y));
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let scale_x: f64 = x.iter().map(|v| v * v).sum();
    if no_spread(sxx, scale_x) {
        return None;
    }
    let b = sxy / sxx;
    let sse = (syy - b * sxy).max(0.0);
    let scale_y: f64 = y.iter().map(|v| v * v).sum::<f64>().max(syy);
    if no_spread(sse, scale_y) {
        return None;
    }
    let dof = (n - 2) as f64;
    let t = b / (sse / dof / sxx).sqrt();
    let dist = StudentsT::new(0.0, 1.0, dof).expect("dof > 0");
    Some(ParamTest {
        statistic: t,
        p_value: 2.0 * dist.sf(t.abs()),
        dof,
    })
}

/// One-way analysis of variance of `y` across the groups `g`: F with (k − 1, n − k) degrees
/// of freedom. `None` with fewer than two groups, no value left over for the within-group
/// spread (n ≤ k), or no spread within the groups.
pub fn anova_test(y: &[f64], g: &[String]) -> Option<ParamTest> {
    let n = y.len();
    let mut levels: Vec<&String> = g.iter().collect();
    levels.sort();
    levels.dedup();
    let k = levels.len();
    if k < 2 || n <= k {
        return None;
    }
    let m = mean(y);
    let (mut ssb, mut ssw) = (0.0, 0.0);
    for lv in &levels {
        let v: Vec<f64> = y
            .iter()
            .zip(g)
            .filter(|(_, gi)| gi == lv)
            .map(|(v, _)| *v)
            .collect();
        let mg = mean(&v);
        ssb += v.len() as f64 * (mg - m).powi(2);
        ssw += v.iter().map(|x| (x - mg).powi(2)).sum::<f64>();
    }
    let scale: f64 = y.iter().map(|v| v * v).sum();
    if no_spread(ssw, scale) {
        return None;
    }
    let (d1, d2) = ((k - 1) as f64, (n - k) as f64);
    let f = (ssb / d1) / (ssw / d2);
    let p = FisherSnedecor::new(d1, d2).map(|d| d.sf(f)).unwrap_or(1.0);
    Some(ParamTest {
        statistic: f,
        p_value: p,
        dof: d2,
    })
}

/// A change between consecutive units of a sequence `y` (session means in trial order): for
/// each split into a first j and a last n − j, the pooled two-sample t-test of their means
/// (n − 2 degrees of freedom); the smallest p, Bonferroni-corrected over the n − 1 splits.
/// Returns the test (statistic: the largest |t|) and the j of the best split (the change is
/// after unit j − 1). `None` with fewer than four units or no spread within the halves.
pub fn split_test(y: &[f64]) -> Option<(ParamTest, usize)> {
    let n = y.len();
    if n < 4 {
        return None;
    }
    let scale: f64 = y.iter().map(|v| v * v).sum();
    let dof = (n - 2) as f64;
    let dist = StudentsT::new(0.0, 1.0, dof).expect("dof > 0");
    let mut best: Option<(f64, f64, usize)> = None;
    for j in 1..n {
        let (a, b) = y.split_at(j);
        let (ma, mb) = (mean(a), mean(b));
        let ss: f64 = a.iter().map(|v| (v - ma).powi(2)).sum::<f64>()
            + b.iter().map(|v| (v - mb).powi(2)).sum::<f64>();
        if no_spread(ss, scale) {
            continue;
        }
        let s2 = ss / dof;
        let t = (mb - ma) / (s2 * (1.0 / a.len() as f64 + 1.0 / b.len() as f64)).sqrt();
        let p = 2.0 * dist.sf(t.abs());
        if best.is_none_or(|(bp, _, _)| p < bp) {
            best = Some((p, t, j));
        }
    }
    let (p, t, j) = best?;
    Some((
        ParamTest {
            statistic: t.abs(),
            p_value: (p * (n - 1) as f64).min(1.0),
            dof,
        },
        j,
    ))
}

/// Pearson's correlation of `x` and `y` (same length); `None` with fewer than two values or
/// without spread in either.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Holm's step-down adjustment of a family of p-values (same order as given).
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]));
    let mut adj = vec![1.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        let v = ((m - rank) as f64 * p[i]).min(1.0);
        running = running.max(v);
        adj[i] = running;
    }
    adj
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pearson's r: ±1 on a line, 0 for a pattern with no linear part, `None` without
    /// spread or with fewer than two values.
    #[test]
    fn pearson_on_lines_and_on_no_spread() {
        let x = [1.0, 2.0, 3.0, 4.0];
        assert!((pearson(&x, &[3.0, 5.0, 7.0, 9.0]).unwrap() - 1.0).abs() < 1e-12);
        assert!((pearson(&x, &[9.0, 7.0, 5.0, 3.0]).unwrap() + 1.0).abs() < 1e-12);
        assert!(pearson(&x, &[1.0, -1.0, -1.0, 1.0]).unwrap().abs() < 1e-12);
        assert_eq!(pearson(&x, &[2.0; 4]), None);
        assert_eq!(pearson(&[1.0], &[2.0]), None);
        assert_eq!(pearson(&x, &[1.0, 2.0]), None);
    }

    #[test]
    fn holm_matches_hand_computation() {
        // Sorted p: 0.01, 0.02, 0.04 → ×3, ×2, ×1 = 0.03, 0.04, 0.04 (monotone).
        let adj = holm(&[0.04, 0.01, 0.02]);
        assert!((adj[1] - 0.03).abs() < 1e-12);
        assert!((adj[2] - 0.04).abs() < 1e-12);
        assert!((adj[0] - 0.04).abs() < 1e-12);
    }

    #[test]
    fn dcor_sees_a_parabola_that_pearson_misses() {
        // y = x² on a symmetric grid: zero linear correlation, strong dependence.
        let x: Vec<f64> = (0..60).map(|i| i as f64 / 59.0 * 2.0 - 1.0).collect();
        let y: Vec<f64> = x.iter().map(|v| v * v).collect();
        let t = dcor_test(&x, &y, 1);
        assert!(t.statistic > 0.4 && t.p_value < 0.01, "{t:?}");
        // Independent: a fixed scramble of y.
        let z: Vec<f64> = (0..60).map(|i| ((i * 37) % 60) as f64).collect();
        let w: Vec<f64> = (0..60).map(|i| ((i * 11 + 5) % 17) as f64).collect();
        assert!(dcor_test(&z, &w, 2).p_value > 0.01);
    }

    #[test]
    fn kruskal_wallis_textbook_value() {
        // Three groups, no ties: ranks 1..9 in blocks → H = 7.2 exactly.
        let y: Vec<f64> = (1..=9).map(f64::from).collect();
        let g: Vec<String> = ["a", "a", "a", "b", "b", "b", "c", "c", "c"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let (h, p, k) = kruskal_wallis(&y, &g).unwrap();
        assert!((h - 7.2).abs() < 1e-12 && k == 3);
        // Chi-square(2) survival at 7.2 is exp(-3.6).
        assert!((p - (-3.6f64).exp()).abs() < 1e-9);
    }

    #[test]
    fn cusum_finds_a_step() {
        let y: Vec<f64> = (0..80)
            .map(|i| if i < 50 { 0.0 } else { 1.0 } + 0.1 * ((i * 7 % 13) as f64 - 6.0) / 6.0)
            .collect();
        let (t, at) = cusum_test(&y, 3);
        assert!(t.p_value < 0.01);
        assert!((48..=50).contains(&at), "{at}");
    }

    #[test]
    fn a_sample_with_no_spread_is_no_t_test() {
        // Twenty identical residuals (review-research/csv/ident_min.csv): t = inf, p = 0
        // before; now no test at all.
        let (t, p) = t_test_zero(&[0.023; 20]);
        assert!(t.is_nan() && p.is_nan(), "t {t} p {p}");
        let (t, p) = t_test_zero(&[0.0; 5]);
        assert!(t.is_nan() && p.is_nan(), "t {t} p {p}");
    }

    /// Before session 43 every permutation test drew at most 999 permutations whatever the
    /// family: p ≥ 0.001, so Holm over 56 tests left nothing below 0.056 (a step with dcor
    /// 0.72 among 40 noise columns). Now the count follows the family size.
    #[test]
    fn the_permutation_count_follows_the_number_of_tests() {
        for m in [1, 16, 56, 100] {
            let (max, ok) = permutations_for(m, 0.05, 120);
            assert!(max >= MAX_PERMUTATIONS, "{m}: {max}");
            assert!(ok, "{m}: {max}");
            assert!(
                m as f64 / (max + 1) as f64 <= 0.05 / 5.0 + 1e-12,
                "{m}: {max}"
            );
        }
        assert_eq!(permutations_for(56, 0.05, 120).0, 5599);
        // On 800 rows the budget caps it at the old count, and says the target is not met.
        assert_eq!(permutations_for(56, 0.05, 800), (MAX_PERMUTATIONS, false));
    }

    #[test]
    fn a_restricted_permutation_keeps_every_row_in_its_block() {
        let blocks = vec![vec![0, 2, 4], vec![1, 3], vec![5, 6, 7, 8]];
        let block_of = |i: usize| blocks.iter().position(|b| b.contains(&i)).unwrap();
        let scheme = Permutations {
            max: 200,
            blocks: Some(blocks.clone()),
        };
        let mut moved = false;
        let (_, drawn) = permutation_p(9, f64::INFINITY, 7, &scheme, |p| {
            for (i, &pi) in p.iter().enumerate() {
                assert_eq!(block_of(i), block_of(pi), "{p:?}");
                moved |= i != pi;
            }
            0.0
        });
        assert_eq!(drawn, 200);
        assert!(moved);
        // A step between two blocks is no change within them: under permutations within
        // the blocks the CUSUM of the step is what every permutation gives.
        let y: Vec<f64> = (0..40).map(|i| if i < 20 { 0.0 } else { 1.0 }).collect();
        let halves = Permutations {
            max: 999,
            blocks: Some(vec![(0..20).collect(), (20..40).collect()]),
        };
        assert!(cusum_test_with(&y, 3, &halves).0.p_value > 0.5);
        assert!(cusum_test(&y, 3).0.p_value < 0.01);
    }

    #[test]
    fn the_session_mean_tests_match_hand_computations() {
        // y = 2x + (1, -1, -1, 1): slope 2, residual SS 4 on 2 dof, Sxx 5: t = 2 / sqrt(2/5).
        let t = slope_test(&[0.0, 1.0, 2.0, 3.0], &[1.0, 1.0, 3.0, 7.0]).unwrap();
        assert!((t.statistic - 2.0 / (0.4f64).sqrt()).abs() < 1e-12, "{t:?}");
        assert_eq!(t.dof, 2.0);
        // Exactly on a line: no spread to weigh the slope against.
        assert!(slope_test(&[0.0, 1.0, 2.0], &[1.0, 3.0, 5.0]).is_none());
        // Two groups (1, 2, 3) and (4, 5, 6): SSB 13.5 on 1, SSW 4 on 4: F = 13.5.
        let g: Vec<String> = ["a", "a", "a", "b", "b", "b"].map(String::from).to_vec();
        let f = anova_test(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &g).unwrap();
        assert!((f.statistic - 13.5).abs() < 1e-12, "{f:?}");
        assert!(anova_test(&[1.0, 1.0, 1.0, 2.0, 2.0, 2.0], &g).is_none());
        // A step after the second of six units.
        let (t, j) = split_test(&[0.0, 0.01, 1.0, 1.02, 0.99, 1.0]).unwrap();
        assert_eq!(j, 2);
        assert!(t.p_value < 1e-4, "{t:?}");
    }

    #[test]
    fn kruskal_wallis_by_permutation_agrees_with_its_chi_square() {
        let y: Vec<f64> = (0..60).map(|i| ((i * 37) % 61) as f64).collect();
        let g: Vec<String> = (0..60).map(|i| format!("g{}", i % 3)).collect();
        let (h, p, _) = kruskal_wallis(&y, &g).unwrap();
        let t = kruskal_wallis_perm(&y, &g, 5, &Permutations::default()).unwrap();
        assert!((t.statistic - h).abs() < 1e-9, "{t:?} {h}");
        assert!((t.p_value - p).abs() < 0.1, "{t:?} {p}");
    }

    #[test]
    fn t_test_two_sided() {
        let (t, p) = t_test_zero(&[1.0, 2.0, 3.0]);
        // mean 2, sd 1, se 1/sqrt(3): t = 3.4641; two-sided p for 2 dof = 0.0742.
        assert!((t - 3.4641016).abs() < 1e-6);
        assert!((p - 0.07417990).abs() < 1e-6, "{p}");
    }
}
