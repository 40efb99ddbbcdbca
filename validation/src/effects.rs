//! The library of model extensions. Each is a physically named effect with one to three
//! bounded parameters, added to the baseline prediction as a mass correction Δ (g):
//!
//! | effect        | Δ for one feed                                   | parameters              |
//! |---------------|--------------------------------------------------|-------------------------|
//! | `dead_time`   | R(h) · τ  (the gate is open τ longer than timed) | τ (s)                   |
//! | `in_flight`   | m₀ (a fixed mass in the air or on the chute)     | m₀ (g)                  |
//! | `fill_head`   | −a · base · exp(−fill / f₀) (rate falls near empty) | a, f₀ (g)            |
//! | `backlash`    | [R(h + b) − R(h)] · hold when approached from above | b (mm)               |
//! | `moisture`    | base · k · (RH − mean RH)                        | k (1/%RH)               |
//! | `drift`       | base · d · (trial − mid) / span                  | d (total change)        |
//! | `step`        | base · s · [trial ≥ t₀]                          | s, t₀ (grid)            |
//! | `class_scale` | base · s_class                                   | one s per class         |
//! | `rate_level`  | base · s (the whole table off by one factor)     | s                       |
//! | `unexplained` | base · f(column), f piecewise linear (hinges at the quartiles) or one level per text value | 5 or one per level |
//!
//! R(h) is the table's rate at the commanded opening. Fits minimise the relative residuals
//! (measured − base − Δ) / base, i.e. noise proportional to the mass, with the
//! `levenberg-marquardt` crate on a logistic reparametrisation that keeps every parameter
//! inside its physical bounds.

use crate::baseline::Baseline;
use crate::data::Dataset;
use crate::screen::{Values, Variable};
use crate::stats;
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use statrs::distribution::{ContinuousCDF, FisherSnedecor};

/// The named effects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Effect {
    DeadTime,
    InFlight,
    FillHead,
    Backlash,
    Moisture,
    Drift,
    Step,
    ClassScale,
    /// The whole rate table off by one factor, every class and opening alike.
    RateLevel,
    /// A smooth dependence on a column the library has no physical name for.
    Unexplained,
}

impl Effect {
    /// The named (physical) effects, in library order.
    pub const NAMED: [Effect; 9] = [
        Effect::DeadTime,
        Effect::InFlight,
        Effect::FillHead,
        Effect::Backlash,
        Effect::Moisture,
        Effect::Drift,
        Effect::Step,
        Effect::ClassScale,
        Effect::RateLevel,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Effect::DeadTime => "dead_time",
            Effect::InFlight => "in_flight",
            Effect::FillHead => "fill_head",
            Effect::Backlash => "backlash",
            Effect::Moisture => "moisture",
            Effect::Drift => "drift",
            Effect::Step => "step",
            Effect::ClassScale => "class_scale",
            Effect::RateLevel => "rate_level",
            Effect::Unexplained => "unexplained",
        }
    }

    /// The column the effect is tied to: the one its screening test gates on, except for
    /// `rate_level`, which acts through no column and gates on the level test (its column
    /// is the one its residuals grow with, for the report and the plot).
    pub fn column(self) -> &'static str {
        match self {
            Effect::DeadTime => "open_ms",
            Effect::InFlight => "predicted_g",
            Effect::FillHead => "fill_g",
            Effect::Backlash => "prev_baffle_mm",
            Effect::Moisture => "humidity_pct",
            Effect::Drift | Effect::Step => "trial",
            Effect::ClassScale => "class",
            // The residual in grams grows with the predicted mass: that is its plot.
            Effect::RateLevel => "predicted_g",
            Effect::Unexplained => "",
        }
    }

    /// Screened variables whose significance lets this effect be named.
    pub fn gate_columns(self) -> &'static [&'static str] {
        match self {
            Effect::DeadTime => &["open_ms", "predicted_g", "class", "baffle_mm"],
            Effect::InFlight => &["predicted_g", "open_ms", "class"],
            Effect::FillHead => &["fill_g"],
            Effect::Backlash => &[crate::screen::APPROACH, "prev_baffle_mm"],
            Effect::Moisture => &["humidity_pct"],
            Effect::Drift | Effect::Step => &["trial"],
            Effect::ClassScale => &["class"],
            Effect::RateLevel => &[crate::screen::LEVEL],
            Effect::Unexplained => &[],
        }
    }

    /// Whether the effect's parameters include an overall level (a scale common to every
    /// row): then its F-test is against the one-factor fit ([`Effect::RateLevel`]).
    pub fn carries_level(self) -> bool {
        matches!(
            self,
            Effect::ClassScale | Effect::Unexplained | Effect::Moisture | Effect::Drift
        )
    }

    /// One-line physical meaning, for reports.
    pub fn meaning(self) -> &'static str {
        match self {
            Effect::DeadTime => {
                "the gate stays open longer (or shorter) than the timed hold: servo dead time or a stroke slower than modelled"
            }
            Effect::InFlight => {
                "a fixed mass per feed that the model does not count (pellets in free fall or on the chute when the gate closes)"
            }
            Effect::FillHead => {
                "the discharge rate falls when the hopper runs nearly empty (loss of head)"
            }
            Effect::Backlash => {
                "the baffle stops at a different opening when it comes from a larger previous opening (backlash, hysteresis)"
            }
            Effect::Moisture => {
                "the flow rate changes with air humidity (moisture uptake, cohesion)"
            }
            Effect::Drift => {
                "the rate drifts steadily along the trial order (wear, settling, calibration drift)"
            }
            Effect::Step => {
                "the rate changes abruptly at one trial (a part moved, a new batch, a recalibration)"
            }
            Effect::ClassScale => {
                "the rate table is off by a constant factor for some pellet classes"
            }
            Effect::RateLevel => {
                "the whole rate table is off by one factor, for every class and opening (a gate of another length, pellets of another bulk density, a simulation's level)"
            }
            Effect::Unexplained => {
                "the residuals depend on this column, and no physical effect in the library explains it"
            }
        }
    }
}

/// Per-row inputs of the extension formulas, built once per analysis.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub measured: Vec<f64>,
    pub base: Vec<f64>,
    pub rate: Vec<f64>,
    pub hold: Vec<f64>,
    pub baffle: Vec<f64>,
    /// Curve index per row, for the backlash effect.
    pub curve: Vec<Option<usize>>,
    pub curves: Vec<rates::RateCurve>,
    pub fill: Option<Vec<f64>>,
    pub humidity: Option<(Vec<f64>, f64)>,
    /// Trial values with their mid-point and span.
    pub trial: Option<(Vec<f64>, f64, f64)>,
    pub prev: Option<Vec<f64>>,
    pub class_idx: Vec<usize>,
    pub classes: Vec<String>,
    /// Session index of each row (the `session` column's values in sorted order), for the
    /// cluster-robust intervals of [`fit`]; `None` without the column.
    pub session: Option<Vec<usize>>,
}

impl Inputs {
    pub fn new(ds: &Dataset, base: &Baseline) -> Self {
        let numcol = |name: &str| {
            ds.col(name).map(|c| {
                ds.rows
                    .iter()
                    .map(|r| ds.num(r, c).unwrap_or(f64::NAN))
                    .collect::<Vec<f64>>()
            })
        };
        let mut classes: Vec<String> = ds.rows.iter().map(|r| r.class.clone()).collect();
        classes.sort();
        classes.dedup();
        let humidity = numcol("humidity_pct").map(|h| {
            let m = stats::mean(&h);
            (h, m)
        });
        let trial = numcol("trial").map(|t| {
            let lo = t.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = t.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            (t, 0.5 * (lo + hi), (hi - lo).max(1e-9))
        });
        Inputs {
            measured: ds.rows.iter().map(|r| r.measured_g).collect(),
            base: base.ctx.iter().map(|c| c.base_g).collect(),
            rate: base.ctx.iter().map(|c| c.rate_g_s).collect(),
            hold: base.ctx.iter().map(|c| c.hold_s).collect(),
            baffle: ds.rows.iter().map(|r| r.baffle_mm).collect(),
            curve: base.ctx.iter().map(|c| c.curve).collect(),
            curves: base.curves.clone(),
            fill: numcol("fill_g"),
            humidity,
            trial,
            prev: numcol("prev_baffle_mm"),
            class_idx: ds
                .rows
                .iter()
                .map(|r| classes.iter().position(|c| *c == r.class).unwrap_or(0))
                .collect(),
            classes,
            session: ds.col("session").map(|c| ds.level_index(c).0),
        }
    }

    pub fn n(&self) -> usize {
        self.base.len()
    }
}

/// A bounded parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: String,
    pub lo: f64,
    pub hi: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Basis {
    None,
    /// Standardised column values and the three hinge knots.
    Hinge {
        z: Vec<f64>,
        knots: [f64; 3],
    },
    /// Level index per row.
    Levels {
        idx: Vec<usize>,
    },
}

/// One extension ready to fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub effect: Effect,
    pub column: String,
    pub params: Vec<Param>,
    /// Starting points (full parameter vectors).
    starts: Vec<Vec<f64>>,
    /// A parameter searched on a grid (name, values).
    pub grid: Option<(String, Vec<f64>)>,
    basis: Basis,
    /// With one more parameter, last: an overall level `base · s` on every row
    /// ([`Candidate::with_level`]).
    overall_level: bool,
}

impl Candidate {
    /// Number of fitted parameters, the grid parameter included.
    pub fn k(&self) -> usize {
        self.params.len() + usize::from(self.grid.is_some())
    }

    /// The candidate with an overall level beside its effect, `base · s` on every row with
    /// s in `rate_level`'s bounds: the model its F-test compares with the one-factor fit,
    /// so that an extension is credited only with what it explains beyond one factor for
    /// the whole table. `None` for an effect that carries a level of its own
    /// ([`Effect::carries_level`]) or is the level.
    pub fn with_level(&self) -> Option<Candidate> {
        if self.effect.carries_level() || self.effect == Effect::RateLevel || self.overall_level {
            return None;
        }
        let mut c = self.clone();
        c.params.push(p("overall_level", -0.9, 4.0));
        for s in &mut c.starts {
            s.push(0.0);
        }
        c.overall_level = true;
        Some(c)
    }

    /// Mass correction for row `i`, g.
    pub fn delta(&self, inp: &Inputs, i: usize, th: &[f64], grid: f64) -> f64 {
        let level = if self.overall_level {
            inp.base[i] * th[th.len() - 1]
        } else {
            0.0
        };
        self.effect_delta(inp, i, th, grid) + level
    }

    fn effect_delta(&self, inp: &Inputs, i: usize, th: &[f64], grid: f64) -> f64 {
        let base = inp.base[i];
        match self.effect {
            Effect::DeadTime => inp.rate[i] * th[0],
            Effect::InFlight => th[0],
            Effect::FillHead => {
                let f = inp.fill.as_ref().map(|v| v[i]).unwrap_or(f64::INFINITY);
                -th[0] * base * (-f.max(0.0) / th[1]).exp()
            }
            Effect::Backlash => {
                let (Some(prev), Some(ci)) = (inp.prev.as_ref(), inp.curve[i]) else {
                    return 0.0;
                };
                if prev[i] > inp.baffle[i] + 1e-9 {
                    let c = &inp.curves[ci];
                    (c.rate_g_per_s(inp.baffle[i] + th[0]) - c.rate_g_per_s(inp.baffle[i]))
                        * inp.hold[i]
                } else {
                    0.0
                }
            }
            Effect::Moisture => {
                let (h, m) = inp.humidity.as_ref().expect("moisture needs humidity");
                base * (th[1] + th[0] * (h[i] - m))
            }
            Effect::Drift => {
                let (t, mid, span) = inp.trial.as_ref().expect("drift needs trial");
                base * (th[1] + th[0] * (t[i] - mid) / span)
            }
            Effect::Step => {
                let (t, _, _) = inp.trial.as_ref().expect("step needs trial");
                if t[i] >= grid { base * th[0] } else { 0.0 }
            }
            Effect::ClassScale => base * th[inp.class_idx[i]],
            Effect::RateLevel => base * th[0],
            Effect::Unexplained => match &self.basis {
                Basis::Hinge { z, knots } => {
                    let x = z[i];
                    base * (th[0]
                        + th[1] * x
                        + th[2] * (x - knots[0]).max(0.0)
                        + th[3] * (x - knots[1]).max(0.0)
                        + th[4] * (x - knots[2]).max(0.0))
                }
                Basis::Levels { idx } => base * th[idx[i]],
                Basis::None => 0.0,
            },
        }
    }
}

fn p(name: &str, lo: f64, hi: f64) -> Param {
    Param {
        name: name.into(),
        lo,
        hi,
    }
}

/// Fewest feeds a step leaves on each side of it.
const MIN_STEP_SIDE: usize = 3;

/// The named extensions applicable to these inputs (their columns exist).
pub fn named_candidates(inp: &Inputs) -> Vec<Candidate> {
    let mk = |effect: Effect, params: Vec<Param>, starts: Vec<Vec<f64>>| Candidate {
        effect,
        column: effect.column().into(),
        params,
        starts,
        grid: None,
        basis: Basis::None,
        overall_level: false,
    };
    let typical = stats::median(&inp.base).max(1.0);
    let mut v = vec![
        mk(
            Effect::DeadTime,
            vec![p("tau_s", -0.5, 0.5)],
            vec![vec![0.0]],
        ),
        mk(
            Effect::InFlight,
            vec![p("mass_g", -0.5 * typical, 0.5 * typical)],
            vec![vec![0.0]],
        ),
    ];
    if inp.fill.is_some() {
        v.push(mk(
            Effect::FillHead,
            vec![
                p("loss_at_empty", 0.0, 0.9),
                p("head_scale_g", 20.0, 20000.0),
            ],
            vec![vec![0.1, 300.0], vec![0.1, 1000.0], vec![0.1, 3000.0]],
        ));
    }
    if inp.prev.is_some() && inp.curve.iter().any(|c| c.is_some()) {
        v.push(mk(
            Effect::Backlash,
            vec![p("backlash_mm", -3.0, 3.0)],
            vec![vec![-0.5], vec![0.5]],
        ));
    }
    if inp.humidity.is_some() {
        v.push(mk(
            Effect::Moisture,
            vec![
                p("rate_change_per_pct_rh", -0.05, 0.05),
                p("level_at_mean_rh", -0.5, 0.5),
            ],
            vec![vec![0.0, 0.0]],
        ));
    }
    if let Some((t, _, _)) = &inp.trial {
        v.push(mk(
            Effect::Drift,
            vec![
                p("total_change", -0.5, 0.5),
                p("level_at_mid_trial", -0.5, 0.5),
            ],
            vec![vec![0.0, 0.0]],
        ));
        let mut tv = t.clone();
        tv.sort_by(f64::total_cmp);
        // Change points leaving at least three feeds on each side.
        let mut grid: Vec<f64> = tv
            .iter()
            .enumerate()
            .filter(|(i, _)| *i >= MIN_STEP_SIDE && *i + MIN_STEP_SIDE <= tv.len())
            .map(|(_, x)| *x)
            .collect();
        grid.dedup();
        if !grid.is_empty() {
            let mut c = mk(Effect::Step, vec![p("step", -0.5, 0.5)], vec![vec![0.0]]);
            c.grid = Some(("at_trial".into(), grid));
            v.push(c);
        }
    }
    let k = inp.classes.len();
    v.push(mk(
        Effect::ClassScale,
        inp.classes
            .iter()
            .map(|c| p(&format!("scale_{c}"), -0.5, 0.5))
            .collect(),
        vec![vec![0.0; k]],
    ));
    // Down to a tenth of the table's rate and up to five times it: beyond that the table is
    // not a model of this hopper at all.
    v.push(mk(
        Effect::RateLevel,
        vec![p("scale", -0.9, 4.0)],
        vec![vec![0.0]],
    ));
    v
}

/// A generic smooth dependence on one screened variable; `None` for unusable variables.
pub fn unexplained_candidate(var: &Variable) -> Option<Candidate> {
    unexplained_candidate_on(var, None)
}

/// [`unexplained_candidate`] for fitting on `rows` only: the limit of [`MAX_LEVELS`] is on
/// the levels those rows have (a level only outside them keeps no correction: its
/// parameter is not identified and stays at its start, 0).
pub fn unexplained_candidate_on(var: &Variable, rows: Option<&[usize]>) -> Option<Candidate> {
    match &var.values {
        Values::Num(x) => {
            let q1 = stats::quantile(x, 0.25);
            let q2 = stats::quantile(x, 0.5);
            let q3 = stats::quantile(x, 0.75);
            let mut scale = q3 - q1;
            if scale.is_nan() || scale <= 0.0 {
                scale = stats::sd(x);
            }
            if scale.is_nan() || scale <= 0.0 {
                return None;
            }
            let z: Vec<f64> = x.iter().map(|v| (v - q2) / scale).collect();
            let knots = [(q1 - q2) / scale, 0.0, (q3 - q2) / scale];
            let params = ["level", "slope", "hinge_q1", "hinge_q2", "hinge_q3"]
                .iter()
                .map(|n| p(n, -1.0, 1.0))
                .collect();
            Some(Candidate {
                effect: Effect::Unexplained,
                column: var.name.clone(),
                params,
                starts: vec![vec![0.0; 5]],
                grid: None,
                basis: Basis::Hinge { z, knots },
                overall_level: false,
            })
        }
        Values::Text(g) => {
            let mut levels = g.clone();
            levels.sort();
            levels.dedup();
            // The levels the fit sees: the rows', or the whole column's.
            let fitted = match rows {
                Some(r) => r
                    .iter()
                    .map(|&i| &g[i])
                    .collect::<std::collections::BTreeSet<_>>()
                    .len(),
                None => levels.len(),
            };
            if !(2..=MAX_LEVELS).contains(&fitted) {
                return None;
            }
            let idx = g
                .iter()
                .map(|s| levels.iter().position(|l| l == s).unwrap_or(0))
                .collect();
            Some(Candidate {
                effect: Effect::Unexplained,
                column: var.name.clone(),
                params: levels
                    .iter()
                    .map(|l| p(&format!("level_{l}"), -0.5, 0.5))
                    .collect(),
                starts: vec![vec![0.0; levels.len()]],
                grid: None,
                basis: Basis::Levels { idx },
                overall_level: false,
            })
        }
    }
}

/// Why [`unexplained_candidate`] gives no candidate for a variable, for the report.
pub fn no_candidate_reason(var: &Variable) -> String {
    match &var.values {
        Values::Num(_) => {
            "flagged by the screening, but its values have no spread to fit a dependence on".into()
        }
        Values::Text(g) => {
            let mut levels = g.clone();
            levels.sort();
            levels.dedup();
            format!(
                "flagged by the screening, but a dependence on it is not fitted: text with {} \
                 values (one level each is fitted for 2 to {MAX_LEVELS})",
                levels.len()
            )
        }
    }
}

/// Most levels of a text column the generic dependence fits one level each for.
pub const MAX_LEVELS: usize = 12;

/// A fitted extension.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub theta: Vec<f64>,
    /// 95 % confidence intervals of `theta` (Wald, Student t), clipped to the bounds.
    pub ci: Vec<(f64, f64)>,
    /// Whether each interval was clipped (its Wald interval reached past a bound).
    pub ci_clipped: Vec<bool>,
    pub grid: Option<f64>,
    /// 95 % profile interval of the grid parameter.
    pub grid_ci: Option<(f64, f64)>,
    /// Sum of squared relative residuals.
    pub rss: f64,
    pub n: usize,
}

struct Problem<'a> {
    c: &'a Candidate,
    inp: &'a Inputs,
    rows: &'a [usize],
    grid: f64,
    u: DVector<f64>,
}

fn sigmoid(u: f64) -> f64 {
    1.0 / (1.0 + (-u).exp())
}

impl Problem<'_> {
    fn theta(&self, u: &DVector<f64>) -> Vec<f64> {
        self.c
            .params
            .iter()
            .zip(u.iter())
            .map(|(p, &u)| p.lo + (p.hi - p.lo) * sigmoid(u))
            .collect()
    }

    fn resid_at(&self, th: &[f64]) -> DVector<f64> {
        DVector::from_iterator(
            self.rows.len(),
            self.rows.iter().map(|&i| {
                let b = self.inp.base[i];
                (self.inp.measured[i] - b - self.c.delta(self.inp, i, th, self.grid)) / b
            }),
        )
    }

    /// Jacobian of the residuals with respect to θ (central differences).
    fn jac_theta(&self, th: &[f64]) -> DMatrix<f64> {
        let k = th.len();
        let mut j = DMatrix::zeros(self.rows.len(), k);
        for c in 0..k {
            let p = &self.c.params[c];
            let h = 1e-6 * (p.hi - p.lo);
            let mut a = th.to_vec();
            let mut b = th.to_vec();
            a[c] += h;
            b[c] -= h;
            let d = (self.resid_at(&a) - self.resid_at(&b)) / (2.0 * h);
            j.set_column(c, &d);
        }
        j
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.u.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.u.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.resid_at(&self.theta(&self.u));
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let th = self.theta(&self.u);
        let mut j = self.jac_theta(&th);
        for (c, (p, &u)) in self.c.params.iter().zip(self.u.iter()).enumerate() {
            let s = sigmoid(u);
            let dth = (p.hi - p.lo) * s * (1.0 - s);
            j.column_mut(c).scale_mut(dth);
        }
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

fn to_u(p: &Param, th: f64) -> f64 {
    let x = ((th - p.lo) / (p.hi - p.lo)).clamp(1e-6, 1.0 - 1e-6);
    (x / (1.0 - x)).ln()
}

fn fit_at(c: &Candidate, inp: &Inputs, rows: &[usize], grid: f64) -> Option<(Vec<f64>, f64)> {
    let mut best: Option<(Vec<f64>, f64)> = None;
    for start in &c.starts {
        let u0 = DVector::from_iterator(
            c.params.len(),
            c.params.iter().zip(start).map(|(p, &s)| to_u(p, s)),
        );
        let prob = Problem {
            c,
            inp,
            rows,
            grid,
            u: u0,
        };
        let (prob, _report) = LevenbergMarquardt::new().with_patience(60).minimize(prob);
        let th = prob.theta(&prob.u);
        let rss = prob.resid_at(&th).norm_squared();
        if rss.is_finite() && best.as_ref().is_none_or(|b| rss < b.1) {
            best = Some((th, rss));
        }
    }
    best
}

/// The grid values in runs that put the same fitted `rows` on each side (for the step: the
/// same rows at or after the trial), in grid order, each with the position a fit of the run
/// takes. On the whole log each value is a run of its own and its own position. On a part
/// of it with a gap in the trials (the held-out session of a grouped cross-validation)
/// every value from just after the last trial before the gap to the first trial after it
/// fits the rows alike: the rows cannot tell where in the gap the step is, and the fit puts
/// it in the middle of the gap, halfway between those two trials (the position that
/// minimises the expected squared error of the gap's rows when the step is equally likely
/// anywhere in it). Until session 53 each value was fitted and the first of the equal
/// minima taken, the gap's start, so the whole held-out session got the step: holding out
/// the session that ended at the step cost the nested gain up to 27 %, and through the
/// inner cross-validation a fold without the step's session kept the baseline (`sweep 0
/// 450 step`: 10 of 50 seeds without a nested gain). A run is left out when it leaves
/// fewer than three fitted rows on a side.
fn grid_runs<'v>(
    effect: Effect,
    inp: &Inputs,
    rows: &[usize],
    values: &'v [f64],
) -> Vec<(f64, &'v [f64])> {
    let (Effect::Step, Some((t, _, _))) = (effect, &inp.trial) else {
        // No other effect searches a grid: each value is its own run.
        return values.chunks(1).map(|r| (r[0], r)).collect();
    };
    // The grid is sorted, so the rows at or after a value only shrink along it: an equal
    // count is the same rows.
    let after: Vec<usize> = values
        .iter()
        .map(|&g| rows.iter().filter(|&&i| t[i] >= g).count())
        .collect();
    let mut runs = Vec::new();
    let mut start = 0;
    for i in 1..=values.len() {
        if i < values.len() && after[i] == after[start] {
            continue;
        }
        let run = &values[start..i];
        let n_after = after[start];
        start = i;
        // At least three fitted rows on each side, as the grid leaves on the rows it was
        // built from ([`named_candidates`]): on a part of the log a grid value can leave one
        // or two, and a step on them fits their noise (session 53: a fold's inner
        // cross-validation without the step's session put −0.8 % on the two feeds before the
        // held-out ones, and lost on every held-out feed).
        if n_after < MIN_STEP_SIDE || rows.len() - n_after < MIN_STEP_SIDE {
            continue;
        }
        let at = if run.len() == 1 {
            run[0]
        } else {
            // Halfway between the fitted trials either side of the split.
            let below = rows
                .iter()
                .map(|&r| t[r])
                .filter(|&x| x < run[0])
                .fold(f64::NEG_INFINITY, f64::max);
            let above = rows
                .iter()
                .map(|&r| t[r])
                .filter(|&x| x >= run[0])
                .fold(f64::INFINITY, f64::min);
            0.5 * (below + above)
        };
        runs.push((at, run));
    }
    runs
}

/// Fits a candidate on the given rows; `None` when nothing finite could be fitted.
pub fn fit(c: &Candidate, inp: &Inputs, rows: &[usize]) -> Option<Fit> {
    let n = rows.len();
    let k = c.k();
    if n <= k + 1 {
        return None;
    }
    let (theta, rss, grid, grid_ci) = match &c.grid {
        None => {
            let (th, rss) = fit_at(c, inp, rows, 0.0)?;
            (th, rss, None, None)
        }
        Some((_, values)) => {
            // One fit per position the rows can tell apart ([`grid_runs`]); every value of
            // its run shares its RSS.
            let mut all: Vec<(f64, Vec<f64>, f64)> = Vec::new();
            let mut best: Option<(f64, Vec<f64>, f64)> = None;
            for (g, run) in grid_runs(c.effect, inp, rows, values) {
                if let Some((th, rss)) = fit_at(c, inp, rows, g) {
                    if best.as_ref().is_none_or(|b| rss < b.2) {
                        best = Some((g, th.clone(), rss));
                    }
                    all.extend(run.iter().map(|&v| (v, th.clone(), rss)));
                }
            }
            let best = best?;
            // Profile interval: grid values whose RSS is within the F(1, n-k) 95 % bound.
            let f = FisherSnedecor::new(1.0, (n - k) as f64)
                .map(|d| d.inverse_cdf(0.95))
                .unwrap_or(4.0);
            let limit = best.2 * (1.0 + f / (n - k) as f64);
            let inside: Vec<f64> = all.iter().filter(|a| a.2 <= limit).map(|a| a.0).collect();
            let lo = inside.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = inside.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            (best.1, best.2, Some(best.0), Some((lo, hi)))
        }
    };
    // Wald intervals from the Jacobian in θ at the optimum.
    let prob = Problem {
        c,
        inp,
        rows,
        grid: grid.unwrap_or(0.0),
        u: DVector::zeros(c.params.len()),
    };
    let j = prob.jac_theta(&theta);
    let s2 = rss / (n - k) as f64;
    let tq = stats::t_quantile(0.95, (n - k) as f64);
    let resid = prob.resid_at(&theta);
    let cov = (j.transpose() * &j).try_inverse();
    let robust = cov
        .as_ref()
        .and_then(|bread| session_robust(&j, bread, &resid, rows, inp.session.as_deref(), n, k));
    let wald: Vec<(f64, f64)> = match cov {
        Some(cov) => theta
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let se = (s2 * cov[(i, i)]).max(0.0).sqrt();
                let mut half = tq * se;
                // Feeds of one session are not independent: the wider of the two.
                if let Some((v, tg)) = &robust {
                    let se_g = v[(i, i)].max(0.0).sqrt();
                    half = half.max(if tg[i].is_finite() {
                        tg[i] * se_g
                    } else {
                        f64::INFINITY
                    });
                }
                (t - half, t + half)
            })
            .collect(),
        None => theta.iter().map(|_| (f64::NAN, f64::NAN)).collect(),
    };
    // A parameter cannot leave its bounds, so neither does its interval: the Wald interval
    // is clipped to them, and the clipping recorded. An interval that cannot be computed
    // (a singular information matrix: the parameter is not identified) is the whole range,
    // clipped.
    let mut ci = Vec::with_capacity(wald.len());
    let mut ci_clipped = Vec::with_capacity(wald.len());
    for (p, &(lo, hi)) in c.params.iter().zip(&wald) {
        ci_clipped.push(!(lo >= p.lo && hi <= p.hi));
        ci.push((lo.max(p.lo), hi.min(p.hi)));
    }
    Some(Fit {
        theta,
        ci,
        ci_clipped,
        grid,
        grid_ci,
        rss,
        n,
    })
}

/// Fewest sessions among the fitted rows for a cluster-robust interval. Two: with G equal
/// sessions the CR1 interval of one level on t(G − 1) is the t interval of the session
/// means, exact under normal session offsets (t(1) = 12.7 for two). Until the second review
/// of session 50 it was four, and a log of two or three sessions kept the independent-feed
/// interval without a word (`rate_level` on three sessions under 1 % session noise covered
/// the hidden level in 13 of 40 logs).
const MIN_ROBUST_SESSIONS: usize = 2;

/// The cluster-robust (CR1 sandwich) covariance of the estimates over the sessions of the
/// fitted rows, with a t quantile per parameter on G_p − 1 degrees of freedom (at least 1,
/// `stats::t_quantile`), G_p the parameter's effective number of sessions (Σw)² / Σw², w a
/// session's sum of the parameter's Jacobian magnitudes (its feeds, for a level): G for
/// equal sessions, fewer for a class fed in some sessions only or for sessions of very
/// unequal size (Carter, Schnepel & Steigerwald 2017's G* for a session-wide offset; with
/// G − 1 for six sessions of 95, 5, 5, 5, 5 and 5 feeds `rate_level` covered in 13 of 40
/// logs under 1 % session noise, the one large session's offset unseen). A
/// parameter acting on one session's rows only has a session score of exactly zero at the
/// optimum (its scores sum to zero over its rows), so its sandwich variance is zero: it
/// cannot be told from that session's offset, and its quantile is infinite (the interval
/// is the whole range, clipped; second review, session 50: class C fed in one session of
/// six kept the independent-feed interval, which covered the truth in 26 of 40 logs under
/// 1 % session noise, `validation/tests/robust_review.rs`). `bread` is (JᵀJ)⁻¹. `None`
/// without sessions or with fewer than [`MIN_ROBUST_SESSIONS`]. Feeds of
/// one session share its hopper, pellets and set-up: a session's own offset moves every
/// residual of it together, which the independent-feed Wald interval does not see (review,
/// session 50: under 1 % session noise the `rate_level` interval covered the hidden level
/// in about a third of the logs).
fn session_robust(
    j: &DMatrix<f64>,
    bread: &DMatrix<f64>,
    resid: &DVector<f64>,
    rows: &[usize],
    session: Option<&[usize]>,
    n: usize,
    k: usize,
) -> Option<(DMatrix<f64>, Vec<f64>)> {
    let session = session?;
    let mut ids: Vec<usize> = rows.iter().map(|&i| session[i]).collect();
    ids.sort_unstable();
    ids.dedup();
    let g = ids.len();
    if g < MIN_ROBUST_SESSIONS || n <= k {
        return None;
    }
    // Each fitted row's session among `ids`.
    let at: Vec<usize> = rows
        .iter()
        .map(|&i| {
            ids.binary_search(&session[i])
                .expect("one of the rows' sessions")
        })
        .collect();
    let mut scores = DMatrix::zeros(g, j.ncols());
    for (r, &s) in at.iter().enumerate() {
        for c in 0..j.ncols() {
            scores[(s, c)] += j[(r, c)] * resid[r];
        }
    }
    let meat = scores.transpose() * &scores;
    let correction = g as f64 / (g - 1) as f64 * (n - 1) as f64 / (n - k) as f64;
    let v = bread * meat * bread * correction;
    let tq = (0..j.ncols())
        .map(|c| {
            // The parameter's weight in each session: the sum of its Jacobian's magnitude
            // over the session's rows (its feeds, for a level).
            let mut w = vec![0.0; g];
            for (r, &s) in at.iter().enumerate() {
                w[s] += j[(r, c)].abs();
            }
            let (sum, sq) = w.iter().fold((0.0, 0.0), |(a, b), x| (a + x, b + x * x));
            let effective = if sq > 0.0 { sum * sum / sq } else { 0.0 };
            if effective < 1.0 + 1e-9 {
                f64::INFINITY
            } else {
                stats::t_quantile(0.95, (effective - 1.0).min((g - 1) as f64))
            }
        })
        .collect();
    Some((v, tq))
}

/// How close to a bound (as a fraction of the bounds' width) an estimate counts as on it.
/// The logistic reparametrisation reaches a bound only in the limit, so a fit that wants to
/// go past it stops within about 1e-7 of it; an interior optimum that close is improbable.
pub const BOUND_TOLERANCE: f64 = 1e-4;

/// The first parameter of a fit whose estimate lies on its bound (within
/// [`BOUND_TOLERANCE`]): its name, estimate and the bound. Such a fit describes the data no
/// better than the effect's physical limit allows; its F-test and interval are those of a
/// constrained fit, and it is not named as a cause.
pub fn at_bound(c: &Candidate, f: &Fit) -> Option<(String, f64, f64)> {
    c.params.iter().zip(&f.theta).find_map(|(p, &t)| {
        let tol = BOUND_TOLERANCE * (p.hi - p.lo);
        if t - p.lo <= tol {
            Some((p.name.clone(), t, p.lo))
        } else if p.hi - t <= tol {
            Some((p.name.clone(), t, p.hi))
        } else {
            None
        }
    })
}

/// The extended prediction of row `i`, g.
pub fn predict(c: &Candidate, inp: &Inputs, f: &Fit, i: usize) -> f64 {
    inp.base[i] + c.delta(inp, i, &f.theta, f.grid.unwrap_or(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::{Baseline, Model};
    use crate::synth::{Hidden, generate};

    fn inputs() -> Inputs {
        let model = Model::paper();
        let log = generate(5, Hidden::None);
        let mut ds = crate::read_csv_str(&log.csv, "t", &model.classes()).unwrap();
        let base = Baseline::compute(&mut ds, &model).unwrap();
        Inputs::new(&ds, &base)
    }

    #[test]
    fn noiseless_corrections_are_recovered_by_the_fit() {
        let inp0 = inputs();
        let all: Vec<usize> = (0..inp0.n()).collect();
        let truth: Vec<(Effect, Vec<f64>, f64)> = vec![
            (Effect::DeadTime, vec![0.05], 0.0),
            (Effect::InFlight, vec![12.0], 0.0),
            (Effect::FillHead, vec![0.3, 900.0], 0.0),
            (Effect::Backlash, vec![0.8], 0.0),
            (Effect::Moisture, vec![0.004, 0.01], 0.0),
            (Effect::Drift, vec![0.04, -0.02], 0.0),
            (Effect::Step, vec![0.03], 61.0),
            (Effect::ClassScale, vec![0.02, -0.03, 0.01], 0.0),
            (Effect::RateLevel, vec![-0.3], 0.0),
        ];
        let cands = named_candidates(&inp0);
        assert_eq!(cands.len(), truth.len());
        for (e, th, g) in truth {
            let c = cands.iter().find(|c| c.effect == e).unwrap();
            let mut inp = inp0.clone();
            for i in 0..inp.n() {
                inp.measured[i] = inp.base[i] + c.delta(&inp0, i, &th, g);
            }
            let f = fit(c, &inp, &all).unwrap();
            // Exact data: the optimum is the truth; 1e-4 relative covers the LM tolerances.
            for (got, want) in f.theta.iter().zip(&th) {
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1e-3),
                    "{e:?}: {got} vs {want}"
                );
            }
            if e == Effect::Step {
                assert_eq!(f.grid, Some(61.0));
            }
            assert!(f.rss < 1e-12, "{e:?}: rss {}", f.rss);
        }
    }

    /// The step candidate, the test log with a noiseless 3 % step at trial `at`, and its
    /// trial numbers.
    fn stepped_log(at: f64) -> (Candidate, Inputs, Vec<f64>) {
        let inp0 = inputs();
        let c = named_candidates(&inp0)
            .into_iter()
            .find(|c| c.effect == Effect::Step)
            .unwrap();
        let t = inp0.trial.as_ref().unwrap().0.clone();
        let mut inp = inp0.clone();
        for i in 0..inp.n() {
            inp.measured[i] = inp.base[i] + c.delta(&inp0, i, &[0.03], at);
        }
        (c, inp, t)
    }

    /// A step fitted on a part of the log with a gap in its trials (the held-out session of
    /// a grouped cross-validation) goes halfway across the gap, where the fitted rows
    /// cannot tell where it is (session 53). Before, the first of the equally good grid
    /// values won, the gap's start: here trial 61, the whole held-out session 61-80 given
    /// the step of the session after it.
    #[test]
    fn a_step_across_a_gap_of_the_fitted_trials_goes_halfway_across_it() {
        // A 3 % step at trial 81, the first feed of session 5, without noise.
        let (c, inp, t) = stepped_log(81.0);
        // Session 4 (trials 61-80) held out.
        let train: Vec<usize> = (0..inp.n())
            .filter(|&i| !(61.0..=80.0).contains(&t[i]))
            .collect();
        let f = fit(&c, &inp, &train).unwrap();
        assert!((f.theta[0] - 0.03).abs() < 1e-4, "{:?}", f.theta);
        // Halfway between the fitted trials 60 and 81.
        assert_eq!(f.grid, Some(70.5));
        // Every position in the gap fits the training rows alike: the profile interval
        // spans it.
        assert_eq!(f.grid_ci, Some((61.0, 81.0)));
        // Half the held-out session gets the step.
        let stepped = (0..inp.n())
            .filter(|&i| (61.0..=80.0).contains(&t[i]))
            .filter(|&i| predict(&c, &inp, &f, i) != inp.base[i])
            .count();
        assert_eq!(stepped, 10);
        // On every row the step is where it is.
        let all: Vec<usize> = (0..inp.n()).collect();
        assert_eq!(fit(&c, &inp, &all).unwrap().grid, Some(81.0));
    }

    /// A fit leaves at least three fitted rows on each side of the step, as the grid does on
    /// the rows it was built from (session 53): on the trials 1-80 of a 120-feed log, a
    /// change on the last two feeds is not fitted as a step there. Before, the grid's 79
    /// (three feeds after it in the whole log, two among the fitted) fitted it exactly.
    #[test]
    fn a_fitted_step_leaves_three_fitted_rows_on_each_side() {
        let (c, inp, t) = stepped_log(79.0);
        let train: Vec<usize> = (0..inp.n()).filter(|&i| t[i] <= 80.0).collect();
        let f = fit(&c, &inp, &train).unwrap();
        let g = f.grid.unwrap();
        let after = train.iter().filter(|&&i| t[i] >= g).count();
        assert!(after >= 3 && train.len() - after >= 3, "step at {g}");
        assert!(f.rss > 0.0, "an exact fit on two feeds");
    }

    #[test]
    fn an_estimate_on_its_bound_is_found_and_intervals_stay_inside_the_bounds() {
        // A dead time of 0.8 s, past the library's 0.5 s (holds written in seconds look like
        // this): the fit stops on the bound, and its interval does not pass it.
        let inp0 = inputs();
        let all: Vec<usize> = (0..inp0.n()).collect();
        let c = named_candidates(&inp0)
            .into_iter()
            .find(|c| c.effect == Effect::DeadTime)
            .unwrap();
        let mut inp = inp0.clone();
        for i in 0..inp.n() {
            // 0.8 s of extra flow and a few per cent of alternating noise.
            let noise = if i % 2 == 0 { 1.03 } else { 0.97 };
            inp.measured[i] = (inp.base[i] + inp.rate[i] * 0.8) * noise;
        }
        let f = fit(&c, &inp, &all).unwrap();
        let (name, t, bound) = at_bound(&c, &f).expect("on the bound");
        assert_eq!((name.as_str(), bound), ("tau_s", 0.5));
        assert!((t - 0.5).abs() < 1e-4, "{t}");
        let (lo, hi) = f.ci[0];
        assert!(lo >= -0.5 && hi <= 0.5, "[{lo}, {hi}]");
        assert!(f.ci_clipped[0], "{:?}", f.ci);
        // The truth inside the bounds: not on them, nothing clipped.
        let mut inp = inp0.clone();
        for i in 0..inp.n() {
            inp.measured[i] = inp.base[i] + inp.rate[i] * 0.05;
        }
        let f = fit(&c, &inp, &all).unwrap();
        assert_eq!(at_bound(&c, &f), None);
        assert_eq!(f.ci_clipped, vec![false]);
    }

    #[test]
    fn confidence_interval_covers_the_truth_under_noise() {
        // Dead time of 40 ms under 0.5 % noise from the generator's plant: the 95 % CI must
        // contain the truth (the plant's dead time is exactly the library's form).
        let model = Model::paper();
        let log = generate(8, Hidden::Named(Effect::DeadTime));
        let tau: f64 = log.truth.trim_start_matches("tau_s = ").parse().unwrap();
        let mut ds = crate::read_csv_str(&log.csv, "t", &model.classes()).unwrap();
        let base = Baseline::compute(&mut ds, &model).unwrap();
        let inp = Inputs::new(&ds, &base);
        let c = named_candidates(&inp)
            .into_iter()
            .find(|c| c.effect == Effect::DeadTime)
            .unwrap();
        let f = fit(&c, &inp, &(0..inp.n()).collect::<Vec<_>>()).unwrap();
        let (lo, hi) = f.ci[0];
        assert!(lo <= tau && tau <= hi, "tau {tau} outside [{lo}, {hi}]");
        assert!(hi - lo < 0.01, "interval too wide: [{lo}, {hi}]");
    }
}
