//! Statistical building blocks: robust scale, distance correlation with a sequential
//! permutation p-value, Kruskal–Wallis, a CUSUM change-point test, Holm's correction and
//! Student t. Distributions come from `statrs`; the tests themselves are a few lines each and
//! have no well-kept crate of their own.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use statrs::distribution::{ChiSquared, ContinuousCDF, StudentsT};

/// Most permutations drawn for one p-value.
pub const MAX_PERMUTATIONS: usize = 999;
/// Besag–Clifford stopping: stop once this many permuted statistics reach the observed one.
const STOP_EXCEEDANCES: usize = 12;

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

/// Sequential permutation p-value: draws permutations of `y` until `STOP_EXCEEDANCES`
/// permuted statistics reach the observed one (Besag & Clifford 1991: p = h / L) or
/// `MAX_PERMUTATIONS` are drawn (p = (h + 1) / (N + 1)).
fn permutation_p(
    n: usize,
    observed: f64,
    seed: u64,
    mut stat_of: impl FnMut(&[usize]) -> f64,
) -> (f64, usize) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut perm: Vec<usize> = (0..n).collect();
    let mut hits = 0usize;
    for l in 1..=MAX_PERMUTATIONS {
        perm.shuffle(&mut rng);
        // Relative tolerance so ties from identical statistics count as exceedances.
        if stat_of(&perm) >= observed * (1.0 - 1e-12) {
            hits += 1;
            if hits >= STOP_EXCEEDANCES {
                return (hits as f64 / l as f64, l);
            }
        }
    }
    (
        (hits + 1) as f64 / (MAX_PERMUTATIONS + 1) as f64,
        MAX_PERMUTATIONS,
    )
}

/// Distance correlation (Székely et al. 2007) between `x` and `y` with a permutation p-value.
pub fn dcor_test(x: &[f64], y: &[f64], seed: u64) -> PermTest {
    let n = x.len();
    let a = centred_distances(x);
    let b = centred_distances(y);
    let dot = |p: &[usize]| {
        let mut s = 0.0;
        for i in 0..n {
            let ai = &a[i * n..(i + 1) * n];
            let bi = &b[p[i] * n..(p[i] + 1) * n];
            for j in 0..n {
                s += ai[j] * bi[p[j]];
            }
        }
        s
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
    let (p, l) = permutation_p(n, vxy, seed, dot);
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

/// Kruskal–Wallis H test of `y` across the groups `g`; `None` with fewer than two groups.
pub fn kruskal_wallis(y: &[f64], g: &[String]) -> Option<(f64, f64, usize)> {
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
    let mut h = 0.0;
    for lv in &levels {
        let (sum, cnt) = r
            .iter()
            .zip(g)
            .filter(|(_, gi)| gi == lv)
            .fold((0.0, 0usize), |(s, c), (ri, _)| (s + ri, c + 1));
        h += sum * sum / cnt as f64;
    }
    h = 12.0 / (nf * (nf + 1.0)) * h - 3.0 * (nf + 1.0);
    let c = 1.0 - ties / (nf * nf * nf - nf);
    if c <= 0.0 {
        return Some((0.0, 1.0, k));
    }
    h /= c;
    let p = ChiSquared::new((k - 1) as f64)
        .expect("k > 1")
        .sf(h.max(0.0));
    Some((h, p, k))
}

/// CUSUM change-point test of `y` taken in the given order: max |partial sum of deviations|,
/// with a permutation p-value. Returns the test and the index after which the sum peaks.
pub fn cusum_test(y: &[f64], seed: u64) -> (PermTest, usize) {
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
    let (p, l) = permutation_p(n, obs, seed, stat);
    (
        PermTest {
            statistic: obs / scale,
            p_value: p,
            permutations: l,
        },
        at,
    )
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

    #[test]
    fn t_test_two_sided() {
        let (t, p) = t_test_zero(&[1.0, 2.0, 3.0]);
        // mean 2, sd 1, se 1/sqrt(3): t = 3.4641; two-sided p for 2 dof = 0.0742.
        assert!((t - 3.4641016).abs() < 1e-6);
        assert!((p - 0.07417990).abs() < 1e-6, "{p}");
    }
}
