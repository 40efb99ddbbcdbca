//! Statistics of the accuracy report: summaries, one-sample t-test, one-way ANOVA and
//! Tukey's HSD (Tukey-Kramer for unequal group sizes).
//!
//! Every test works from group summaries (n, mean, SD), so the same code serves raw ledger
//! data and the seed's Table 10, which only gives summaries. Distributions come from statrs
//! (Student t, Fisher F) and solow-stats (studentized range); nothing is hand-rolled here
//! but the textbook statistics themselves.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, FisherSnedecor, StudentsT};

/// n, mean, sample SD (n − 1) and range of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub min: f64,
    pub max: f64,
}

/// Summary of `xs` (None if empty or not all finite). SD is 0 for a single value.
pub fn summarize(xs: &[f64]) -> Option<Summary> {
    if xs.is_empty() || xs.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(Summary {
        n,
        mean,
        sd,
        min,
        max,
    })
}

/// A two-sided t-test result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TTest {
    pub t: f64,
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// One-sample t-test of the mean against `mu0`: t = (mean − mu0) / (sd / √n), df = n − 1.
/// None when n < 2 or sd = 0 (no test possible).
pub fn one_sample_t(s: &Summary, mu0: f64) -> Option<TTest> {
    if s.n < 2 || s.sd.is_nan() || s.sd <= 0.0 {
        return None;
    }
    let df = (s.n - 1) as f64;
    let t = (s.mean - mu0) / (s.sd / (s.n as f64).sqrt());
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    let p = (2.0 * dist.sf(t.abs())).min(1.0);
    Some(TTest { t, df, p })
}

/// One-way ANOVA result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Anova {
    pub f: f64,
    pub df_between: f64,
    pub df_within: f64,
    pub p: f64,
    pub ss_between: f64,
    pub ss_within: f64,
    /// Mean square within groups (pooled variance), used by Tukey's HSD.
    pub ms_within: f64,
    /// η² = SS_between / SS_total.
    pub eta_sq: f64,
}

/// Why a one-way ANOVA cannot be computed from the groups given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AnovaUnavailable {
    /// Fewer than two groups: nothing to compare.
    #[error("fewer than 2 groups ({groups})")]
    TooFewGroups { groups: usize },
    /// N − k = 0: there is no variance within groups to compare against.
    #[error(
        "no within-group degrees of freedom: every group has one feed \
         ({feeds} feeds in {groups} groups, N - k = 0)"
    )]
    NoWithinDf { groups: usize, feeds: usize },
    /// The feeds of every group are alike (SD 0 in each), so F is not defined.
    #[error("no spread within the groups (every group's feeds are alike)")]
    NoSpread,
    /// A group's mean or SD is not a finite number.
    #[error("a group's mean or SD is not a finite number")]
    NotFinite,
}

/// One-way ANOVA from group summaries, or the reason it cannot be computed: fewer than 2
/// groups, no within-group degrees of freedom (every group of one feed), or zero
/// within-group variance.
pub fn anova(groups: &[Summary]) -> Result<Anova, AnovaUnavailable> {
    let k = groups.len();
    let n: usize = groups.iter().map(|g| g.n).sum();
    if k < 2 {
        return Err(AnovaUnavailable::TooFewGroups { groups: k });
    }
    if n <= k {
        return Err(AnovaUnavailable::NoWithinDf {
            groups: k,
            feeds: n,
        });
    }
    let grand = groups.iter().map(|g| g.n as f64 * g.mean).sum::<f64>() / n as f64;
    let ss_between: f64 = groups
        .iter()
        .map(|g| g.n as f64 * (g.mean - grand).powi(2))
        .sum();
    // A group of one feed adds no within-group square (its SD is not defined).
    let ss_within: f64 = groups
        .iter()
        .filter(|g| g.n > 1)
        .map(|g| (g.n as f64 - 1.0) * g.sd * g.sd)
        .sum();
    let df_between = (k - 1) as f64;
    let df_within = (n - k) as f64;
    if !ss_between.is_finite() || !ss_within.is_finite() {
        return Err(AnovaUnavailable::NotFinite);
    }
    if ss_within <= 0.0 {
        return Err(AnovaUnavailable::NoSpread);
    }
    let ms_within = ss_within / df_within;
    let f = (ss_between / df_between) / ms_within;
    // Both degrees of freedom are at least 1 here, so the distribution exists.
    let p = FisherSnedecor::new(df_between, df_within)
        .map_err(|_| AnovaUnavailable::NotFinite)?
        .sf(f);
    Ok(Anova {
        f,
        df_between,
        df_within,
        p,
        ss_between,
        ss_within,
        ms_within,
        eta_sq: ss_between / (ss_between + ss_within),
    })
}

/// One pairwise comparison of Tukey's HSD.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TukeyPair {
    pub i: usize,
    pub j: usize,
    /// mean_i − mean_j.
    pub diff: f64,
    /// Studentized range statistic |diff| / √(MSW/2 · (1/n_i + 1/n_j)).
    pub q: f64,
    /// Adjusted p-value P(Q_{k, df} > q).
    pub p: f64,
}

/// Tukey's HSD (Tukey-Kramer) for all pairs, with the ANOVA's pooled variance.
pub fn tukey_hsd(groups: &[Summary]) -> Option<Vec<TukeyPair>> {
    let a = anova(groups).ok()?;
    let k = groups.len() as f64;
    let mut out = Vec::new();
    for i in 0..groups.len() {
        for j in (i + 1)..groups.len() {
            let (gi, gj) = (&groups[i], &groups[j]);
            let se = (a.ms_within / 2.0 * (1.0 / gi.n as f64 + 1.0 / gj.n as f64)).sqrt();
            let diff = gi.mean - gj.mean;
            let q = diff.abs() / se;
            let p = studentized_range_sf(q, k, a.df_within);
            out.push(TukeyPair { i, j, diff, q, p });
        }
    }
    Some(out)
}

/// P(Q > q) for the studentized range with `k` means and `df` degrees of freedom.
pub fn studentized_range_sf(q: f64, k: f64, df: f64) -> f64 {
    solow_stats::srange_sf(q, k, df).clamp(0.0, 1.0)
}

/// P(Q ≤ q) for the studentized range.
pub fn studentized_range_cdf(q: f64, k: f64, df: f64) -> f64 {
    solow_stats::srange_cdf(q, k, df).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_a_known_sample() {
        let s = summarize(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(s.n, 8);
        assert_eq!(s.mean, 5.0);
        // Population SD is 2; sample SD is 2·√(8/7).
        assert!((s.sd - 2.0 * (8.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert_eq!((s.min, s.max), (2.0, 9.0));
        assert!(summarize(&[]).is_none());
        assert!(summarize(&[1.0, f64::NAN]).is_none());
    }

    #[test]
    fn t_test_reproduces_the_reading_notes() {
        // READING.md: tag 300, (300.81 − 300) / (0.87 / √10) = 2.94.
        let s = Summary {
            n: 10,
            mean: 300.81,
            sd: 0.87,
            min: 0.0,
            max: 0.0,
        };
        let t = one_sample_t(&s, 300.0).unwrap();
        assert!((t.t - 2.944).abs() < 1e-3, "{}", t.t);
        assert_eq!(t.df, 9.0);
        // Degenerate samples give no test instead of an infinite t.
        let flat = Summary {
            n: 5,
            mean: 1.0,
            sd: 0.0,
            min: 1.0,
            max: 1.0,
        };
        assert!(one_sample_t(&flat, 0.0).is_none());
    }

    #[test]
    fn anova_of_identical_groups_has_f_zero_and_p_one() {
        let g = Summary {
            n: 5,
            mean: 3.0,
            sd: 1.0,
            min: 0.0,
            max: 0.0,
        };
        let a = anova(&[g, g, g]).unwrap();
        assert_eq!(a.f, 0.0);
        assert!((a.p - 1.0).abs() < 1e-12);
        assert_eq!(
            anova(&[g]).unwrap_err(),
            AnovaUnavailable::TooFewGroups { groups: 1 }
        );
    }

    #[test]
    fn anova_names_why_it_cannot_be_computed() {
        let one = |mean: f64| Summary {
            n: 1,
            mean,
            sd: 0.0,
            min: mean,
            max: mean,
        };
        // The reviewer's ledger: three groups of one feed each, spread between them.
        let e = anova(&[one(0.5), one(-1.2), one(2.0)]).unwrap_err();
        assert_eq!(
            e,
            AnovaUnavailable::NoWithinDf {
                groups: 3,
                feeds: 3
            }
        );
        assert!(e.to_string().contains("every group has one feed"), "{e}");
        assert_eq!(
            anova(&[]).unwrap_err(),
            AnovaUnavailable::TooFewGroups { groups: 0 }
        );
        // Two feeds alike in each group: degrees of freedom, but no spread within.
        let flat = |mean: f64| Summary {
            n: 2,
            sd: 0.0,
            ..one(mean)
        };
        assert_eq!(
            anova(&[flat(1.0), flat(2.0)]).unwrap_err(),
            AnovaUnavailable::NoSpread
        );
        // A group of one next to a group with spread: computable, the one adds no SS within.
        let spread = Summary {
            n: 3,
            mean: 1.0,
            sd: 0.5,
            min: 0.5,
            max: 1.5,
        };
        let a = anova(&[one(2.0), spread]).unwrap();
        assert_eq!((a.df_between, a.df_within), (1.0, 2.0));
        assert!((a.ss_within - 0.5).abs() < 1e-12, "{}", a.ss_within);
        let nan = Summary {
            mean: f64::NAN,
            ..spread
        };
        assert_eq!(
            anova(&[nan, spread]).unwrap_err(),
            AnovaUnavailable::NotFinite
        );
    }
}
