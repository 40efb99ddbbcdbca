//! Online flow learning for mode `learning`, as plain data the daemon persists
//! (`state_dir/learned.json`).
//!
//! Two terms multiply the rate table's flow:
//! - a **rate factor per pellet class and opening** (the learning key), estimated by a scalar
//!   Kalman filter on the log of measured/predicted mass: the first feeds of a key move the
//!   factor almost the whole way (the prior is wide), later ones by little (the gain falls
//!   towards the floor set by the allowed drift), so feed-to-feed scatter is averaged instead
//!   of followed. Every step is bounded (`max_step_pct`); a bounded step keeps the part it
//!   could not apply as uncertainty, so the next gains stay high.
//! - a **hopper fill term** shared by all keys: the rate of a bin falls as it nears empty,
//!   for every pellet class at once. A one-sided CUSUM of the feeds' normalised innovations
//!   detects a sustained common fall; the fall is then modelled as a hinge in the mass
//!   dispensed since the last refill (knee and slope fitted by least squares to the last few
//!   feeds' innovations). While the term is active the class factors do not learn, and the
//!   class updates made by the feeds beyond the fitted knee are undone, so after a refill
//!   (seen as the bin level sensor turning from empty to fed) the class factors are the ones of
//!   a full bin. The hinge of a cycle is kept as the prior of the next one (refills are assumed
//!   to go to the same level). A term that does not fit a significant fall is dropped.
//!
//! A key is a pellet class and an exact opening ([`learn_key`]); its factor multiplies the
//! curve of the key's first profile (`Program::key_reference_g_per_s`), so profiles that
//! differ only in their expected rate learn one flow. Each feed's observation passes an
//! outlier screen first ([`Learned::screen`]): against the median of the key's recent
//! accepted observations, or the plan's assumption before there are any; a single outlier
//! teaches nothing, [`RESEED_AFTER`] consistent ones in a row are a lasting change.
//!
//! **A saved factor means a flow in g/s, whatever the configuration it is loaded under.**
//! The reference a key's values are relative to is saved with them
//! ([`Learned::reference_g_per_s`]), and a program re-anchors them to its own reference when
//! it takes a saved state ([`Learned::anchor`]): the class factor, the load cell's flow
//! ratio, the hopper detector's recent feeds of the key and, in mode `learning`, the
//! screen's observations are scaled by saved over current reference, so factor × reference
//! (the flow the feeds are planned on) is what it was. Reordering profiles that share a key
//! but differ in rate plans the same feeds as before (the plain rule alone, the first
//! profile's curve, let a reordering change every plan of the key), and so does anything
//! else that moves the reference (the first profile's `rate_g_per_s` edited or the profile
//! removed, a new rate table): a learned flow is a measurement of the hopper, and stands
//! until the feeds show otherwise. What is not relative to the reference is left as it is:
//! preacts (g), the factors' uncertainty (of a logarithm), the fill term. A state without a
//! reference for a key (a file of an earlier version, which had no such field) is taken to
//! be relative to the program's current reference for it, the rule those versions used: it
//! holds if the profiles have not been reordered or edited since the file was written.
//!
//! The daemon saves the state at every feed that the screen accepts or keeps as a rejection,
//! not only at an orderly stop: the program's `Learned` and `LearnRejected` events carry a
//! copy of what is persisted ([`Learned::persisted`]: factors, preacts, the screen's
//! windows, the fill term), in-process only, and the event logger writes it (the scan does
//! no I/O). A crash loses only what changed after the latest such event: the mass of later
//! feeds that taught nothing and a refill seen since (the fill term's cycle).
//!
//! Everything is a function of the feeds' measurements and the bin sensor: no clock, no I/O.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::config::{DosingMode, LearningConfig};

/// Observations kept per key for the outlier screen.
pub const LEARN_HISTORY: usize = 9;

/// Consecutive rejected observations of a key that, agreeing with each other within the
/// outlier band, are taken for a lasting change: the screen's history is re-seeded from
/// them and the feed that completes them is learned from. Four, so that three disturbed
/// feeds in a row (stones in the trough) still teach nothing.
pub const RESEED_AFTER: usize = 4;

/// The median of the values that are numbers (NaN stands for none): the mean of the two
/// middle ones for an even count; None without any.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

/// Gravimetric: the measured feeds whose delivered flow a key keeps (its plan's flow is their
/// median). Five: two disturbed feeds in a row do not move it past the undisturbed ones, and
/// a lasting change is the median after three.
pub const DELIVERED_WINDOW: usize = 5;

/// The learning key of a pellet class and opening, exact: the opening as written with one
/// decimal when that is the opening itself (the form of every earlier version, so a stored
/// `A@28.0mm` is still found), else in full (`A@28.04mm`: openings within 0.1 mm shared one
/// key before, `{:.1}`).
pub fn learn_key(class: &str, baffle_mm: f64) -> String {
    let short = format!("{baffle_mm:.1}");
    if short.parse::<f64>() == Ok(baffle_mm) {
        format!("{class}@{short}mm")
    } else {
        format!("{class}@{baffle_mm}mm")
    }
}

/// The key earlier versions gave a pellet class and opening (`{:.1}`, colliding within
/// 0.1 mm), for [`Learned::adopt_legacy_key`].
pub fn legacy_learn_key(class: &str, baffle_mm: f64) -> String {
    format!("{class}@{baffle_mm:.1}mm")
}

/// How the outlier screen measures the distance between two observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Spread {
    /// Relative to the reference (a rate factor): |a − b| / b.
    Relative,
    /// In units of this many (a preact in grams against the feed's target): |a − b| / unit.
    Per(f64),
}

impl Spread {
    fn distance(self, a: f64, reference: f64) -> f64 {
        match self {
            Spread::Relative => (a - reference).abs() / reference.abs().max(1e-12),
            Spread::Per(unit) => (a - reference).abs() / unit.abs().max(1e-12),
        }
    }
}

/// What the outlier screen made of one feed's observation.
#[derive(Debug, Clone, PartialEq)]
pub enum Screened {
    /// Within the band of the reference: learn from it.
    Accepted,
    /// Outside: teaches nothing (kept among the consecutive rejections).
    Rejected,
    /// The [`RESEED_AFTER`]-th consecutive rejection, all of them within the band of each
    /// other: a lasting change. The history now holds them (their median given); learn from
    /// this feed, as from the first feeds of a key.
    Reseeded { median: f64 },
}

/// What the program has learned, per pellet class and opening (persisted by the daemon).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Learned {
    /// Class factor: measured over the rate table's flow (the fill term excluded).
    pub rate_factor: BTreeMap<String, f64>,
    /// Gravimetric preact, g.
    pub preact_g: BTreeMap<String, f64>,
    /// Gravimetric: the load cell's usual slope at the close over the table's rate.
    #[serde(default)]
    pub flow_ratio: BTreeMap<String, f64>,
    /// Gravimetric: the flow each key's latest measured feeds delivered over the table's,
    /// on the key's reference curve, at most [`DELIVERED_WINDOW`], oldest first: a feed's
    /// settled mass over what the table gives for its strokes and its actual hold. The load
    /// cell's slope (`flow_ratio`) reads low when the cell lags more than its configured
    /// lag; the settled mass has every grain, landed. Feeds are planned on their median
    /// ([`Learned::delivered_flow`]).
    #[serde(default)]
    pub delivered: BTreeMap<String, Vec<f64>>,
    /// Gravimetric: each profile's mean net reading at each ms of the hold (the matched
    /// filter's template; rebuilt by the first feed after a start, not persisted).
    #[serde(skip)]
    pub templates: BTreeMap<String, Vec<f64>>,
    /// Gravimetric feeds each preact has learned from.
    #[serde(default)]
    pub preact_feeds: BTreeMap<String, u32>,
    /// The latest accepted observations of each key (the outlier screen's history): mode
    /// `learning`, the class factor each feed showed (measured over the key's reference
    /// curve, the fill term removed); mode `gravimetric`, the preact each feed showed, g.
    /// Earlier versions kept the feeds' measured/predicted ratios as `history`, a field no
    /// longer read: a converged key's ratios are about 1 whatever its factor, so a median of
    /// them could not follow a change (the screen starts again from the key's factor).
    #[serde(default)]
    pub observed: BTreeMap<String, Vec<f64>>,
    /// The observations rejected since each key's last accepted one, at most
    /// [`RESEED_AFTER`] (the latest).
    #[serde(default)]
    pub rejected: BTreeMap<String, Vec<f64>>,
    /// Variance of each class factor's log and the feeds it has learned from.
    #[serde(default)]
    pub uncertainty: BTreeMap<String, Uncertainty>,
    /// The hopper fill term.
    #[serde(default)]
    pub hopper: HopperTerm,
    /// Each key's reference rate at its opening, g/s, when the state was saved: what its
    /// class factor, flow ratio, the detector's recent feeds of it and (mode `learning`) its
    /// screen's observations are relative to (see [`Learned::anchor`]). Absent in files of
    /// earlier versions: those values are then taken as relative to the current reference.
    #[serde(default)]
    pub reference_g_per_s: BTreeMap<String, f64>,
    /// The mode whose observations `observed` and `rejected` hold (`learning`: class
    /// factors; `gravimetric`: preacts in g), set as the screen takes one. Absent in files of
    /// earlier versions: they are then taken as the current mode's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_mode: Option<DosingMode>,
}

/// How well a class factor is known.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// Variance of ln(factor).
    pub var_ln: f64,
    /// Feeds learned from.
    pub feeds: u32,
}

/// A fall of the rate with the mass dispensed since the refill: ln(h) = slope · (d − knee)
/// beyond the knee, 0 before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hinge {
    /// Mass dispensed since the refill where the fall begins, g.
    pub knee_g: f64,
    /// d ln(rate) / d(mass dispensed), per kg (negative for a fall).
    pub slope_per_kg: f64,
    /// The previous cycle's slope this fit is pulled towards (one point's weight at 1 kg).
    #[serde(default)]
    pub prior_slope_per_kg: Option<f64>,
    /// (mass dispensed at the feed's middle g, ln residual against the class factor),
    /// including a few feeds before the fall (they place the knee).
    #[serde(default)]
    pub points: Vec<(f64, f64)>,
    /// Without a prior the knee is fitted too, no later than this (the start of the
    /// detecting feed), g.
    #[serde(default)]
    pub knee_latest_g: Option<f64>,
}

impl Hinge {
    /// ln of the fill factor at `dispensed_g`.
    pub fn ln_factor(&self, dispensed_g: f64) -> f64 {
        self.slope_per_kg * ((dispensed_g - self.knee_g).max(0.0) / 1000.0)
    }

    /// Sums of x·y and x² over the points, x = kg beyond the knee.
    fn sums(&self) -> (f64, f64) {
        self.points.iter().fold((0.0, 0.0), |(sxy, sxx), &(d, y)| {
            let x = (d - self.knee_g).max(0.0) / 1000.0;
            (sxy + x * y, sxx + x * x)
        })
    }

    /// Least-squares slope through the knee, pulled towards the prior if there is one; without
    /// a prior the knee is the one (on a 25 g grid, up to `knee_latest_g`) whose hinge leaves
    /// the least squared residual.
    fn refit(&mut self) {
        if let (None, Some(latest)) = (self.prior_slope_per_kg, self.knee_latest_g) {
            let first = self
                .points
                .iter()
                .map(|p| p.0)
                .fold(f64::INFINITY, f64::min)
                .min(latest);
            let mut best = (f64::INFINITY, self.knee_g);
            let steps = ((latest - first) / 25.0).ceil().max(0.0) as usize;
            for i in 0..=steps {
                self.knee_g = (first + 25.0 * i as f64).min(latest);
                let (sxy, sxx) = self.sums();
                let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
                let sse: f64 = self
                    .points
                    .iter()
                    .map(|&(d, y)| (y - b * (d - self.knee_g).max(0.0) / 1000.0).powi(2))
                    .sum();
                if sse < best.0 {
                    best = (sse, self.knee_g);
                }
            }
            self.knee_g = best.1;
        }
        let (mut sxy, mut sxx) = self.sums();
        if let Some(b0) = self.prior_slope_per_kg {
            sxy += b0;
            sxx += 1.0;
        }
        if sxx > 0.0 {
            self.slope_per_kg = sxy / sxx;
        }
    }

    /// The points alone show a fall at two standard errors (noise `sd_ln` per feed), and the
    /// hinge explains them: the RMS of what it leaves of the points beyond the knee is within
    /// 2.5 noise SD (a class-specific error is not a common fall). With a prior and fewer
    /// than `FILL_MIN_POINTS` points, the prior is trusted.
    fn significant(&self, sd_ln: f64) -> bool {
        if self.prior_slope_per_kg.is_some() && self.points.len() < FILL_MIN_POINTS {
            return self.slope_per_kg < 0.0;
        }
        let (sxy, sxx) = self.sums();
        if !(sxx > 0.0 && -(sxy / sxx) >= 2.0 * sd_ln / sxx.sqrt()) {
            return false;
        }
        let beyond: Vec<f64> = self
            .points
            .iter()
            .filter(|p| p.0 > self.knee_g)
            .map(|&(d, y)| y - self.ln_factor(d))
            .collect();
        let rms = (beyond.iter().map(|r| r * r).sum::<f64>() / beyond.len().max(1) as f64).sqrt();
        rms <= 2.5 * sd_ln
    }
}

/// One of the latest feeds, kept so that a detection can fit the knee and undo the class
/// updates made beyond it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunFeed {
    pub key: String,
    /// Mass dispensed since the refill before and at the middle of the feed, g.
    pub before_g: f64,
    pub mid_g: f64,
    /// ln(measured / the rate table's prediction).
    pub ln_total: f64,
    /// The key's class factor and uncertainty before this feed (None: the key was new).
    pub factor_before: Option<(f64, Uncertainty)>,
}

/// The hopper fill term's state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HopperTerm {
    /// Mass dispensed since the last refill seen by the bin level sensor, g.
    pub dispensed_g: f64,
    /// Low-side CUSUM of the normalised innovations (≤ 0).
    pub cusum: f64,
    /// ln of the fill factor the last learned-from feed was planned with.
    #[serde(default)]
    pub last_fill_ln: f64,
    /// The latest feeds the detector watched, at most `FILL_CONTEXT`.
    #[serde(default)]
    pub recent: Vec<RunFeed>,
    /// The fall of this cycle, once detected.
    pub active: Option<Hinge>,
    /// The fall of the previous cycle (prior for this one).
    pub last_cycle: Option<Hinge>,
}

/// What one measurement did to the learned state.
#[derive(Debug, Clone, PartialEq)]
pub enum RateUpdate {
    /// The class factor learned (new factor).
    Class { factor: f64 },
    /// The fill term learned (class factor unchanged); `detected` on the feed that found it.
    Fill {
        detected: bool,
        knee_g: f64,
        slope_per_kg: f64,
    },
    /// The fill term was dropped: its fit shows no fall.
    FillDropped,
}

/// The CUSUM's allowance (in innovation standard deviations) and its detection threshold:
/// with k = 0.5 and h = 4 a Gaussian stream without a fall raises a false alarm about once
/// in 340 feeds (and the hinge fit of a false alarm fails its checks within a few feeds),
/// while a fall of 3 SD per feed is found within two feeds. A lower threshold (h = 3, or
/// k = 0.25) found the bench's fall no earlier and its false alarms cost more.
const CUSUM_K: f64 = 0.5;
const CUSUM_H: f64 = 4.0;
/// High-side CUSUM of an active term's misses (in noise SD, allowance `DROP_K`) at which it
/// is dropped: about three feeds that each fell 2.5 SD less than predicted. A young term's
/// slope is noisy, so single misses of 2 SD must not drop a real fall.
const DROP_K: f64 = 1.0;
const CUSUM_DROP: f64 = 4.5;
/// After a cycle with a fall, the detector watches from this much before its knee, g.
const FILL_EARLY_G: f64 = 2000.0;
/// Points before an active term without a prior must show its fall.
const FILL_MIN_POINTS: usize = 3;
/// Feeds a key must have learned from before its innovations count for the fill detector.
const FILL_MIN_FEEDS: u32 = 5;
/// Feeds the detector must have watched (since the start, a refill or a dropped term) to
/// place a knee.
const FILL_MIN_CONTEXT: usize = 4;
/// The latest feeds that the knee fit sees.
const FILL_CONTEXT: usize = 8;

/// Standard deviations of the plan's uncertainty within which a key's first observations
/// (screened against the plan) are accepted ([`Learned::rate_screen_band`]).
pub const PRIOR_SCREEN_SD: f64 = 3.0;

impl Learned {
    /// The outlier screen of one feed's observation `obs` of `key` (see [`Learned::observed`]):
    /// against the median of the key's recent accepted observations or, with none yet, the
    /// `prior` (what the feed's plan assumed; `None`: nothing trustworthy, the observation is
    /// accepted). Further than `band` (a fraction, by `spread`) is a rejection; the
    /// [`RESEED_AFTER`]-th consecutive one re-seeds the history if the rejections agree with
    /// each other within the band (see [`Screened::Reseeded`]). The first feeds of a key are
    /// screened too, against the prior and then against each other, so they cannot fix a
    /// median the later feeds are measured against: one outlier among them is rejected, and a
    /// prior that is far off costs [`RESEED_AFTER`] − 1 feeds before the change is learned.
    pub fn screen(
        &mut self,
        key: &str,
        obs: f64,
        prior: Option<f64>,
        band: f64,
        spread: Spread,
    ) -> Screened {
        let history = self.observed.entry(key.to_string()).or_default();
        let reference = if history.is_empty() {
            prior
        } else {
            let mut h = history.clone();
            h.sort_by(f64::total_cmp);
            Some(h[h.len() / 2])
        };
        self.screen_against(key, obs, reference, band, spread)
    }

    /// The screen of mode `learning`'s class-factor observation `obs` of `key`, `plan` the
    /// factor the feed's plan used (the filter's estimate). Until the key has
    /// [`RESEED_AFTER`] accepted observations it is screened against the plan, with
    /// [`Learned::rate_screen_band`]; from then on as [`Learned::screen`], against the median
    /// of its recent accepted ones with `outlier_pct`. So a profile whose flow is well off the
    /// table is learned from its first feed, and one disturbed first feed (a stone in the
    /// trough) moves the factor by one bounded step without becoming the reference the next
    /// feeds are held to (with the median of one observation as the reference, the three
    /// good feeds after a first one 13 % high were rejected).
    pub fn screen_rate(
        &mut self,
        cfg: &LearningConfig,
        key: &str,
        obs: f64,
        plan: f64,
    ) -> Screened {
        let band = self.rate_screen_band(cfg, key);
        if self.screening_on_the_plan(key) {
            self.screen_against(key, obs, Some(plan), band, Spread::Relative)
        } else {
            self.screen(key, obs, Some(plan), band, Spread::Relative)
        }
    }

    /// Whether `key`'s class-factor observations are still screened against the plan: it has
    /// fewer than [`RESEED_AFTER`] accepted ones ([`Learned::screen_rate`]).
    fn screening_on_the_plan(&self, key: &str) -> bool {
        self.observed.get(key).map_or(0, Vec::len) < RESEED_AFTER
    }

    /// The screen's decision against `reference` (none: accepted), with its history, its
    /// rejections and their re-seed ([`Learned::screen`]).
    fn screen_against(
        &mut self,
        key: &str,
        obs: f64,
        reference: Option<f64>,
        band: f64,
        spread: Spread,
    ) -> Screened {
        let history = self.observed.entry(key.to_string()).or_default();
        let accept = |history: &mut Vec<f64>, obs: f64| {
            history.push(obs);
            if history.len() > LEARN_HISTORY {
                history.remove(0);
            }
        };
        match reference {
            Some(r) if spread.distance(obs, r) > band => {}
            _ => {
                accept(history, obs);
                self.rejected.remove(key);
                return Screened::Accepted;
            }
        }
        let rejected = self.rejected.entry(key.to_string()).or_default();
        rejected.push(obs);
        if rejected.len() > RESEED_AFTER {
            rejected.remove(0);
        }
        if rejected.len() < RESEED_AFTER {
            return Screened::Rejected;
        }
        let mut r = rejected.clone();
        r.sort_by(f64::total_cmp);
        let median = r[r.len() / 2];
        // Agreeing with each other: no two further apart than the band.
        if spread.distance(r[r.len() - 1], r[0]) > band {
            return Screened::Rejected;
        }
        let seed = std::mem::take(rejected);
        self.rejected.remove(key);
        let history = self.observed.entry(key.to_string()).or_default();
        *history = seed;
        Screened::Reseeded { median }
    }

    /// The outlier band (a fraction) for a feed's class-factor observation of `key` in mode
    /// `learning` ([`Learned::screen_rate`]). Against the key's own accepted observations
    /// (from the [`RESEED_AFTER`]-th) it is `outlier_pct`. Before, the reference is the
    /// plan's factor, which is itself uncertain: by the key's estimate's SD, at most
    /// `prior_sd_pct` (the filter's prior, a new key's). A flow that far from the plan is what
    /// the filter expects to see, not an outlier, so the band is at least
    /// [`PRIOR_SCREEN_SD`] of those SDs. Before session 48 the band was `outlier_pct` (10 %)
    /// against a 5 % prior: the bench's ram, whose class C flows 11 % under its profile, had
    /// its first three feeds rejected and the fourth re-seed the screen, so its factor began
    /// learning three feeds late.
    pub fn rate_screen_band(&self, cfg: &LearningConfig, key: &str) -> f64 {
        let band = cfg.outlier_pct / 100.0;
        if !self.screening_on_the_plan(key) {
            return band;
        }
        // The estimate's own uncertainty, at most the prior's (a clamped step inflates it:
        // a band of 3 × 9 % after one disturbed feed would let anything through).
        let prior_sd = cfg.prior_sd_pct / 100.0;
        let sd = self
            .uncertainty
            .get(key)
            .map_or(prior_sd, |u| u.var_ln.sqrt())
            .min(prior_sd);
        // (A NaN variance, from a corrupt saved state, gives the prior's: `f64::min` takes
        // the number.)
        band.max(PRIOR_SCREEN_SD * sd)
    }

    /// After a re-seed in mode `learning`: the class factor of `key` is known no better than
    /// a new key's, so the next feeds move it with the first feeds' gains (bounded steps).
    pub fn forget_class_confidence(&mut self, cfg: &LearningConfig, key: &str) {
        let var_ln = (cfg.prior_sd_pct / 100.0).powi(2);
        if let Some(u) = self.uncertainty.get_mut(key) {
            u.var_ln = u.var_ln.max(var_ln);
        }
    }

    /// Earlier versions keyed an opening by `{:.1}`: a profile whose exact key has nothing
    /// learned takes over what its old key has (rate factor, its uncertainty, preact, flow
    /// ratio, the screen's history). Returns whether anything was taken. The old key's
    /// reference rate is not taken: a factor of another opening carries over as a factor (the
    /// flow relative to the model), so what is taken counts as relative to the exact key's
    /// current reference when [`Learned::anchor`] comes to it.
    pub fn adopt_legacy_key(&mut self, legacy: &str, exact: &str) -> bool {
        if legacy == exact
            || self.rate_factor.contains_key(exact)
            || self.preact_g.contains_key(exact)
        {
            return false;
        }
        let mut taken = false;
        fn copy<T: Clone>(m: &mut BTreeMap<String, T>, from: &str, to: &str) -> bool {
            match m.get(from).cloned() {
                Some(v) => {
                    m.entry(to.to_string()).or_insert(v);
                    true
                }
                None => false,
            }
        }
        taken |= copy(&mut self.rate_factor, legacy, exact);
        taken |= copy(&mut self.preact_g, legacy, exact);
        copy(&mut self.uncertainty, legacy, exact);
        copy(&mut self.flow_ratio, legacy, exact);
        copy(&mut self.delivered, legacy, exact);
        copy(&mut self.preact_feeds, legacy, exact);
        copy(&mut self.observed, legacy, exact);
        taken
    }

    /// Re-anchors `key`'s values to the reference rate `current_g_per_s` (the rate at the
    /// key's opening that its class factor multiplies in the configuration now in force) and
    /// records it. With a saved reference r₀ ≠ r the values relative to the reference are
    /// multiplied by s = r₀ / r, so each keeps the flow in g/s it stood for: the class factor,
    /// the flow ratio (the load cell's slope over the reference rate), the delivered flow, the
    /// fill detector's recent feeds of the key (their ln(measured / predicted) and factor
    /// before) and, if `observed_are_factors` (mode `learning`; in mode `gravimetric` they
    /// are preacts in g), the screen's accepted and rejected observations. Preacts, the
    /// uncertainty of ln(factor) and the fill term's hinge (residuals against the factor) do
    /// not depend on it. Without a saved reference (a file of an earlier version) or with one
    /// that is not a positive rate, the values are taken as relative to `current_g_per_s`, as
    /// before. A current rate that is not positive changes nothing. Returns the scale applied
    /// (1: none).
    pub fn anchor(&mut self, key: &str, current_g_per_s: f64, observed_are_factors: bool) -> f64 {
        if !(current_g_per_s.is_finite() && current_g_per_s > 0.0) {
            return 1.0;
        }
        let s = match self.reference_g_per_s.get(key) {
            Some(&saved) if saved.is_finite() && saved > 0.0 => saved / current_g_per_s,
            _ => 1.0,
        };
        if s != 1.0 {
            let scale = |v: Option<&mut f64>| {
                if let Some(v) = v {
                    *v *= s;
                }
            };
            scale(self.rate_factor.get_mut(key));
            scale(self.flow_ratio.get_mut(key));
            for v in self.delivered.get_mut(key).into_iter().flatten() {
                *v *= s;
            }
            if observed_are_factors {
                for v in self.observed.get_mut(key).into_iter().flatten() {
                    *v *= s;
                }
                for v in self.rejected.get_mut(key).into_iter().flatten() {
                    *v *= s;
                }
            }
            for f in self.hopper.recent.iter_mut().filter(|f| f.key == key) {
                f.ln_total += s.ln();
                if let Some((factor, _)) = &mut f.factor_before {
                    *factor *= s;
                }
            }
        }
        self.reference_g_per_s
            .insert(key.to_string(), current_g_per_s);
        s
    }

    /// What `learned.json` keeps of this state: all of it but the gravimetric templates
    /// (rebuilt after a start, and the largest part by far). The program's `Learned` and
    /// `LearnRejected` events carry this copy for the daemon's crash-time save.
    pub fn persisted(&self) -> Learned {
        let Learned {
            rate_factor,
            preact_g,
            flow_ratio,
            delivered,
            templates: _,
            preact_feeds,
            observed,
            rejected,
            uncertainty,
            hopper,
            reference_g_per_s,
            observed_mode,
        } = self;
        Learned {
            rate_factor: rate_factor.clone(),
            preact_g: preact_g.clone(),
            flow_ratio: flow_ratio.clone(),
            delivered: delivered.clone(),
            templates: BTreeMap::new(),
            preact_feeds: preact_feeds.clone(),
            observed: observed.clone(),
            rejected: rejected.clone(),
            uncertainty: uncertainty.clone(),
            hopper: hopper.clone(),
            reference_g_per_s: reference_g_per_s.clone(),
            observed_mode: *observed_mode,
        }
    }

    /// The class factor and the fill factor to plan a feed of `key` of `grams`.
    /// The fill factor moves by at most `max_step_pct` from the one the last feed used, as
    /// a class factor does.
    pub fn planning_factors(&self, cfg: &LearningConfig, key: &str, grams: f64) -> (f64, f64) {
        let class = self.rate_factor.get(key).copied().unwrap_or(1.0);
        let mid = self.hopper.dispensed_g + grams / 2.0;
        let hinge = self
            .hopper
            .active
            .as_ref()
            .or(self.hopper.last_cycle.as_ref());
        let bound = (1.0 + cfg.max_step_pct / 100.0).ln();
        let last = self.hopper.last_fill_ln;
        let fill = hinge.map_or(0.0, |h| h.ln_factor(mid));
        (class, fill.clamp(last - bound, last + bound).exp())
    }

    /// Gravimetric: the flow `key`'s latest measured feeds delivered, over the key's
    /// reference curve: the median of [`Learned::delivered`] (one feed that a stone in the
    /// trough or an animal's nose disturbed moves it little, a lasting change takes over in
    /// three feeds); None before one was measured.
    pub fn delivered_flow(&self, key: &str) -> Option<f64> {
        median(self.delivered.get(key)?)
    }

    /// Gravimetric: one measured feed's delivered flow for `key` (see [`Learned::delivered`]).
    pub fn deliver(&mut self, key: &str, flow: f64) {
        let w = self.delivered.entry(key.to_owned()).or_default();
        w.push(flow);
        if w.len() > DELIVERED_WINDOW {
            w.drain(..w.len() - DELIVERED_WINDOW);
        }
    }

    /// Mass left the hopper (every completed feed, whatever the mode).
    pub fn dispensed(&mut self, grams: f64) {
        if grams.is_finite() && grams > 0.0 {
            self.hopper.dispensed_g += grams;
        }
    }

    /// The bin level sensor saw a refill: the fall of this cycle becomes the next one's prior.
    pub fn refill_seen(&mut self, noise_sd_pct: f64) {
        let h = &mut self.hopper;
        if let Some(mut hinge) = h.active.take() {
            // Only a fall its own points show is carried to the next cycle.
            hinge.prior_slope_per_kg = None;
            if hinge.points.len() >= 2 && hinge.significant(noise_sd_pct / 100.0) {
                let (sxy, sxx) = hinge.sums();
                hinge.slope_per_kg = sxy / sxx;
                hinge.points.clear();
                h.last_cycle = Some(hinge);
            }
        }
        h.dispensed_g = 0.0;
        h.last_fill_ln = 0.0;
        h.cusum = 0.0;
        h.recent.clear();
    }

    /// Learns from an accepted (not outlier) feed of `key`: `ratio` is measured over
    /// predicted, the prediction having used `class_used` × `fill_used`; `grams_before` is
    /// the mass dispensed since the refill when the feed was planned, `grams` its target.
    pub fn observe_rate(
        &mut self,
        cfg: &LearningConfig,
        key: &str,
        ratio: f64,
        (class_used, fill_used): (f64, f64),
        grams_before: f64,
        grams: f64,
    ) -> RateUpdate {
        let sd_v = cfg.noise_sd_pct / 100.0;
        let ln_total = ratio.ln() + class_used.ln() + fill_used.ln();
        let mid = grams_before + grams / 2.0;
        let x = self.rate_factor.get(key).copied().unwrap_or(1.0).ln();
        let h = &mut self.hopper;
        h.last_fill_ln = fill_used.ln();
        // A cycle that reaches the previous cycle's knee starts from that fall.
        if h.active.is_none()
            && cfg.fill_term
            && let Some(prior) = &h.last_cycle
            && mid > prior.knee_g
        {
            h.active = Some(Hinge {
                knee_g: prior.knee_g,
                slope_per_kg: prior.slope_per_kg,
                prior_slope_per_kg: Some(prior.slope_per_kg),
                points: Vec::new(),
                knee_latest_g: None,
            });
            h.cusum = 0.0;
        }
        if let Some(hinge) = &mut h.active {
            // What the hinge predicted for this feed, before it learns from it: a term that
            // keeps predicting more fall than there is (high-side CUSUM) is dropped.
            let miss = (ln_total - x - hinge.ln_factor(mid)) / sd_v;
            h.cusum = (h.cusum + miss - DROP_K).max(0.0);
            hinge.points.push((mid, ln_total - x));
            hinge.refit();
            let (knee_g, slope_per_kg) = (hinge.knee_g, hinge.slope_per_kg);
            if !hinge.significant(sd_v) || h.cusum >= CUSUM_DROP {
                h.cusum = 0.0;
                // A fall that does not show (again): neither this cycle's nor the prior.
                if hinge.prior_slope_per_kg.is_some() {
                    h.last_cycle = None;
                }
                h.active = None;
                return RateUpdate::FillDropped;
            }
            return RateUpdate::Fill {
                detected: false,
                knee_g,
                slope_per_kg,
            };
        }
        let before = self.uncertainty.get(key).copied();
        let prior = before.unwrap_or(Uncertainty {
            var_ln: (cfg.prior_sd_pct / 100.0).powi(2),
            feeds: 0,
        });
        let var = prior.var_ln + (cfg.drift_sd_pct / 100.0).powi(2);
        let s = var + sd_v * sd_v;
        let e = ln_total - x;
        // The CUSUM watches feeds whose factor is known to within about the feed-to-feed
        // scatter, so that a fall is not confused with a key still being learned; after a
        // cycle with a fall, only near where that fall began (refills go to the same level).
        let near_last = h
            .last_cycle
            .as_ref()
            .is_none_or(|last| mid >= last.knee_g - FILL_EARLY_G);
        if cfg.fill_term
            && near_last
            && prior.feeds >= FILL_MIN_FEEDS
            && prior.var_ln <= 2.0 * sd_v * sd_v
        {
            h.recent.push(RunFeed {
                key: key.to_string(),
                before_g: grams_before,
                mid_g: mid,
                ln_total,
                factor_before: before.map(|u| (x.exp(), u)),
            });
            if h.recent.len() > FILL_CONTEXT {
                h.recent.remove(0);
            }
            let c = (h.cusum + e / s.sqrt() + CUSUM_K).min(0.0);
            h.cusum = c;
            if c <= -CUSUM_H && h.recent.len() >= FILL_MIN_CONTEXT {
                let update = self.detect_fill(sd_v);
                if update != RateUpdate::FillDropped {
                    return update;
                }
                // No fall fits: the feed teaches its class as any other.
            }
        }
        let k = var / s;
        let bound = (1.0 + cfg.max_step_pct / 100.0).ln();
        let step = (k * e).clamp(-bound, bound);
        let new = Uncertainty {
            var_ln: (1.0 - k) * var + (k * e - step).powi(2),
            feeds: prior.feeds + 1,
        };
        self.uncertainty.insert(key.to_string(), new);
        let factor = (x + step).exp();
        self.rate_factor.insert(key.to_string(), factor);
        RateUpdate::Class { factor }
    }

    /// The CUSUM found a common fall: fit the hinge to the latest feeds' innovations and
    /// undo the class updates made beyond its knee.
    fn detect_fill(&mut self, sd_v: f64) -> RateUpdate {
        self.hopper.cusum = 0.0;
        let recent = self.hopper.recent.clone();
        let latest = recent.last().map(|f| f.before_g).unwrap_or(0.0);
        let mut hinge = Hinge {
            knee_g: latest,
            slope_per_kg: 0.0,
            prior_slope_per_kg: None,
            // The innovation of each feed against the class factor it was planned with.
            points: recent
                .iter()
                .map(|f| {
                    let x = f.factor_before.map_or(0.0, |(factor, _)| factor.ln());
                    (f.mid_g, f.ln_total - x)
                })
                .collect(),
            knee_latest_g: Some(latest),
        };
        hinge.refit();
        if hinge.slope_per_kg >= 0.0 || !hinge.significant(sd_v) {
            return RateUpdate::FillDropped;
        }
        let knee_g = hinge.knee_g;
        let mut restored: BTreeMap<&str, Option<(f64, Uncertainty)>> = BTreeMap::new();
        for f in recent.iter().filter(|f| f.mid_g > knee_g) {
            restored.entry(&f.key).or_insert(f.factor_before);
        }
        for (key, before) in &restored {
            match before {
                Some((factor, u)) => {
                    self.rate_factor.insert(key.to_string(), *factor);
                    self.uncertainty.insert(key.to_string(), *u);
                }
                None => {
                    self.rate_factor.remove(*key);
                    self.uncertainty.remove(*key);
                }
            }
        }
        let slope_per_kg = hinge.slope_per_kg;
        self.hopper.active = Some(hinge);
        self.hopper.recent.clear();
        self.hopper.cusum = 0.0;
        RateUpdate::Fill {
            detected: true,
            knee_g,
            slope_per_kg,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> LearningConfig {
        LearningConfig::default()
    }

    /// Deterministic standard normal draws (Box–Muller on a fixed LCG).
    fn normals(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * std::f64::consts::PI * u()).cos())
            .collect()
    }

    /// Feeds `key` with a true factor and 0.3 % scatter, no fill effect; returns the errors.
    fn run_class(l: &mut Learned, key: &str, truth: f64, noise: &[f64]) -> Vec<f64> {
        let c = cfg();
        noise
            .iter()
            .map(|z| {
                let used = l.planning_factors(&c, key, 500.0);
                let actual = truth * (1.0 + 0.003 * z);
                let ratio = actual / (used.0 * used.1);
                let before = l.hopper.dispensed_g;
                l.observe_rate(&c, key, ratio, used, before, 500.0);
                l.dispensed(500.0);
                ratio - 1.0
            })
            .collect()
    }

    /// The screen of a key's observations, `band` 10 %: what each of `obs` came to.
    fn screened(l: &mut Learned, prior: f64, obs: &[f64]) -> Vec<Screened> {
        obs.iter()
            .map(|&o| l.screen("A", o, Some(prior), 0.10, Spread::Relative))
            .collect()
    }

    #[test]
    fn one_outlier_is_rejected_and_a_lasting_change_reseeds_after_four() {
        use Screened::*;
        let mut l = Learned::default();
        // A stone in the trough once: rejected, and the next feed is accepted again.
        let got = screened(&mut l, 1.0, &[1.0, 1.002, 1.25, 0.999]);
        assert_eq!(got, [Accepted, Accepted, Rejected, Accepted]);
        // Three stones in a row teach nothing either.
        let got = screened(&mut l, 1.0, &[1.25, 1.26, 1.24, 1.0]);
        assert_eq!(got, [Rejected, Rejected, Rejected, Accepted]);
        // A lasting change of +12 %: the fourth consistent rejection re-seeds, and the
        // change is the reference from then on.
        let got = screened(&mut l, 1.0, &[1.12, 1.121, 1.119, 1.12, 1.12]);
        assert!(matches!(got[3], Reseeded { median } if (median - 1.12).abs() < 0.002));
        assert_eq!(got[..3], [Rejected, Rejected, Rejected]);
        assert_eq!(got[4], Accepted);
        assert_eq!(l.observed["A"].len(), RESEED_AFTER + 1);
        // Rejections that disagree with each other (scatter, not a change) re-seed nothing.
        let got = screened(&mut l, 1.0, &[0.9, 1.4, 0.85, 1.45, 0.9]);
        assert!(got.iter().all(|g| *g == Rejected), "{got:?}");
    }

    #[test]
    fn start_up_observations_are_screened_against_the_prior_then_each_other() {
        use Screened::*;
        // Against the prior while there is no history: a first outlier cannot become the
        // reference (before, the first three were taken unscreened and fixed the median).
        let mut l = Learned::default();
        let got = screened(&mut l, 1.0, &[0.645, 1.0, 1.03]);
        assert_eq!(got, [Rejected, Accepted, Accepted]);
        // Without a trusted prior the first is taken, and the next against it.
        let mut l = Learned::default();
        let g = |l: &mut Learned, o: f64| l.screen("G", o, None, 0.10, Spread::Per(300.0));
        assert_eq!(g(&mut l, 135.0), Accepted);
        assert_eq!(g(&mut l, 135.0 - 106.0), Rejected);
        assert_eq!(g(&mut l, 158.0), Accepted);
    }

    /// A key's first observations are screened against the plan with a band of three SDs of
    /// the estimate (at most the prior's: 15 % with the default 5 %), so a profile 11 % off
    /// its table rate is learned from its first feed; from the [`RESEED_AFTER`]-th accepted
    /// one, against their median with `outlier_pct`. A first feed 13 % high (a stone) is
    /// taken, but the plan, not it, is the next feeds' reference: the good feeds after it are
    /// accepted (with its median as the reference they were rejected). A key known better
    /// than the prior (a saved state without its screen's history) gets `outlier_pct`.
    #[test]
    fn the_first_feeds_are_screened_against_the_plan_with_its_uncertainty() {
        use Screened::*;
        let c = cfg();
        let mut l = Learned::default();
        assert!((l.rate_screen_band(&c, "C") - 0.15).abs() < 1e-12);
        assert_eq!(l.screen_rate(&c, "C", 0.887, 1.0), Accepted);
        // Against the plan (0.97 after a step) while there are fewer than four.
        assert_eq!(l.screen_rate(&c, "C", 0.76, 0.97), Rejected);
        for _ in 0..3 {
            assert_eq!(l.screen_rate(&c, "C", 0.89, 0.95), Accepted);
        }
        // Four accepted: the median and `outlier_pct`.
        assert_eq!(l.rate_screen_band(&c, "C"), 0.10);
        assert_eq!(l.screen_rate(&c, "C", 0.78, 0.89), Rejected);
        assert_eq!(l.screen_rate(&c, "C", 0.88, 0.89), Accepted);

        // A disturbed first feed does not hold the good ones after it.
        let mut l = Learned::default();
        assert_eq!(l.screen_rate(&c, "A", 1.13, 1.0), Accepted);
        for plan in [1.03, 1.0, 1.0] {
            assert_eq!(l.screen_rate(&c, "A", 1.0, plan), Accepted);
        }
        // Far outside the prior is still an outlier.
        let mut l = Learned::default();
        assert_eq!(l.screen_rate(&c, "A", 0.645, 1.0), Rejected);
        assert_eq!(l.screen_rate(&c, "A", 1.2, 1.0), Rejected);
        // An inflated (clamped-step) variance does not widen the band past the prior's.
        let mut l = Learned::default();
        l.uncertainty.insert(
            "A".into(),
            Uncertainty {
                var_ln: 0.0085,
                feeds: 1,
            },
        );
        assert!((l.rate_screen_band(&c, "A") - 0.15).abs() < 1e-12);
        // A learned key without a history: its own uncertainty, here below the band.
        l.uncertainty.insert(
            "B".into(),
            Uncertainty {
                var_ln: (0.001f64).powi(2),
                feeds: 20,
            },
        );
        assert_eq!(l.rate_screen_band(&c, "B"), 0.10);
        l.uncertainty.insert(
            "N".into(),
            Uncertainty {
                var_ln: f64::NAN,
                feeds: 3,
            },
        );
        assert!((l.rate_screen_band(&c, "N") - 0.15).abs() < 1e-12);
    }

    #[test]
    fn a_legacy_key_is_adopted_by_an_exact_key_with_nothing_learned() {
        assert_eq!(learn_key("A", 28.0), "A@28.0mm");
        assert_eq!(learn_key("A", 28.04), "A@28.04mm");
        assert_eq!(legacy_learn_key("A", 28.04), "A@28.0mm");
        let mut l = Learned::default();
        l.rate_factor.insert("A@28.0mm".into(), 1.07);
        l.preact_g.insert("A@28.0mm".into(), 140.0);
        assert!(l.adopt_legacy_key("A@28.0mm", "A@28.04mm"));
        assert_eq!(l.rate_factor["A@28.04mm"], 1.07);
        assert_eq!(l.preact_g["A@28.04mm"], 140.0);
        // Once the exact key has learned, the legacy key is left alone.
        l.rate_factor.insert("A@28.04mm".into(), 1.01);
        assert!(!l.adopt_legacy_key("A@28.0mm", "A@28.04mm"));
        assert_eq!(l.rate_factor["A@28.04mm"], 1.01);
        assert!(!l.adopt_legacy_key("A@28.0mm", "A@28.0mm"));
    }

    /// The delivered flow a gravimetric plan runs at is the median of the key's last
    /// [`DELIVERED_WINDOW`] measured feeds: two disturbed feeds do not move it past the
    /// others, a lasting change takes over at the third feed, and the window keeps five.
    #[test]
    fn the_delivered_flow_is_the_median_of_the_last_five_feeds() {
        let key = "A@28.0mm";
        let mut l = Learned::default();
        assert_eq!(l.delivered_flow(key), None);
        l.deliver(key, 0.9);
        assert_eq!(l.delivered_flow(key), Some(0.9));
        l.deliver(key, 0.92);
        assert!((l.delivered_flow(key).unwrap() - 0.91).abs() < 1e-12);
        for f in [0.9, 1.125, 1.125] {
            l.deliver(key, f);
        }
        // 0.9, 0.92, 0.9, 1.125, 1.125: two stones in the trough.
        assert_eq!(l.delivered_flow(key), Some(0.92));
        // A hopper that now runs at 0.8: the median after the third such feed.
        l.deliver(key, 0.8);
        l.deliver(key, 0.8);
        assert_eq!(l.delivered_flow(key), Some(0.9));
        l.deliver(key, 0.8);
        assert_eq!(l.delivered_flow(key), Some(0.8));
        assert_eq!(l.delivered[key].len(), DELIVERED_WINDOW);
        // Restored from a file with a value that is not a number: the others decide.
        l.delivered.get_mut(key).unwrap()[0] = f64::NAN;
        assert_eq!(l.delivered_flow(key), Some(0.8));
    }

    /// A key's values relative to its reference are re-anchored to a new reference so that
    /// each keeps its flow; a state without a saved reference (an earlier version's file) is
    /// taken as relative to the current one. (New: the old state had no reference, and a
    /// changed reference changed what its factor meant.)
    #[test]
    fn anchoring_to_a_new_reference_keeps_the_learned_flow() {
        let key = "A@28.0mm";
        let mut l = Learned::default();
        l.rate_factor.insert(key.into(), 1.02);
        l.flow_ratio.insert(key.into(), 0.95);
        l.delivered.insert(key.into(), vec![0.96, 0.97, 0.99]);
        l.preact_g.insert(key.into(), 130.0);
        l.observed.insert(key.into(), vec![1.0, 1.02, 1.04]);
        l.rejected.insert(key.into(), vec![1.3]);
        l.hopper.recent.push(RunFeed {
            key: key.into(),
            before_g: 0.0,
            mid_g: 150.0,
            ln_total: 0.01,
            factor_before: Some((
                1.01,
                Uncertainty {
                    var_ln: 1e-5,
                    feeds: 9,
                },
            )),
        });
        // First anchoring: no saved reference, nothing moves.
        assert_eq!(l.anchor(key, 604.0, true), 1.0);
        assert_eq!(l.rate_factor[key], 1.02);
        assert_eq!(l.reference_g_per_s[key], 604.0);
        // The same state under a reference of 680 g/s: the same flows.
        let mut m = l.clone();
        let s = m.anchor(key, 680.0, true);
        assert!((s - 604.0 / 680.0).abs() < 1e-15);
        let flow = |x: &Learned, v: f64| v * x.reference_g_per_s[key];
        assert!((flow(&m, m.rate_factor[key]) - 1.02 * 604.0).abs() < 1e-9);
        assert!((flow(&m, m.flow_ratio[key]) - 0.95 * 604.0).abs() < 1e-9);
        assert!((flow(&m, m.delivered_flow(key).unwrap()) - 0.97 * 604.0).abs() < 1e-9);
        assert!((flow(&m, m.observed[key][2]) - 1.04 * 604.0).abs() < 1e-9);
        assert!((flow(&m, m.rejected[key][0]) - 1.3 * 604.0).abs() < 1e-9);
        let f = &m.hopper.recent[0];
        assert!((f.ln_total - (0.01 + s.ln())).abs() < 1e-15);
        assert!((flow(&m, f.factor_before.unwrap().0) - 1.01 * 604.0).abs() < 1e-9);
        assert_eq!(m.preact_g[key], 130.0);
        // Back to 604: the original values (within rounding).
        m.anchor(key, 604.0, true);
        assert!((m.rate_factor[key] - 1.02).abs() < 1e-12);
        // Gravimetric: the screen's observations are preacts, in g, and stay.
        let mut g = l.clone();
        g.observed.insert(key.into(), vec![130.0, 131.0]);
        g.anchor(key, 680.0, false);
        assert_eq!(g.observed[key], [130.0, 131.0]);
        assert!((g.rate_factor[key] - 1.02 * 604.0 / 680.0).abs() < 1e-12);
        // A reference that is no rate changes nothing.
        let mut z = l.clone();
        assert_eq!(z.anchor(key, 0.0, true), 1.0);
        z.reference_g_per_s.insert(key.into(), f64::NAN);
        assert_eq!(z.anchor(key, 680.0, true), 1.0);
        assert_eq!(z.rate_factor[key], 1.02);
        assert_eq!(z.reference_g_per_s[key], 680.0);
    }

    /// A file without `reference_g_per_s` (every earlier version's) loads, with no reference
    /// for any key; what is persisted round-trips and leaves the templates out.
    #[test]
    fn a_state_without_references_loads_and_the_persisted_part_round_trips() {
        let old = r#"{"rate_factor": {"A@28.0mm": 1.08}, "preact_g": {}}"#;
        let l: Learned = serde_json::from_str(old).unwrap();
        assert_eq!(l.rate_factor["A@28.0mm"], 1.08);
        assert!(l.reference_g_per_s.is_empty());
        let mut l = l;
        l.anchor("A@28.0mm", 604.0, true);
        l.templates.insert("A@28.0mm".into(), vec![1.0; 100]);
        let p = l.persisted();
        assert!(p.templates.is_empty());
        let back: Learned = serde_json::from_str(&serde_json::to_string(&l).unwrap()).unwrap();
        assert_eq!(back, p);
        assert_eq!(back.reference_g_per_s["A@28.0mm"], 604.0);
    }

    #[test]
    fn the_first_feed_moves_the_factor_by_at_most_the_bound_and_later_ones_average() {
        let mut l = Learned::default();
        let errs = run_class(&mut l, "A", 0.90, &normals(40, 1));
        // -10 %: bounded steps of 3 % (ln 1.03) for the first feeds...
        assert!((errs[0] + 0.10).abs() < 0.01, "{errs:?}");
        assert!(
            (errs[1] - (0.90 * 1.03 - 1.0) / 1.03).abs() < 0.01,
            "{errs:?}"
        );
        // ...then the scatter is averaged: the factor ends within 0.2 % of the truth (the
        // steady gain leaves ~0.1 % SD of estimation noise), not following the last feed.
        let f = l.rate_factor["A"];
        assert!((f / 0.90 - 1.0).abs() < 0.002, "{f}");
        assert!(l.uncertainty["A"].var_ln < (0.003f64).powi(2));
    }

    #[test]
    fn a_common_fall_is_detected_and_the_class_factors_are_those_of_a_full_bin_after_refill() {
        let mut l = Learned::default();
        let noise = normals(200, 7);
        let c = cfg();
        let truth = [("A", 1.03), ("B", 0.97), ("C", 0.92)];
        let mut detected = 0;
        let mut errs_fall = Vec::new();
        for (i, z) in noise.iter().enumerate().take(60) {
            let (key, t) = truth[i % 3];
            let before = l.hopper.dispensed_g;
            let mid = before + 250.0;
            // The rate falls 1.25 %/kg after 20 kg.
            let fall = 1.0 - 0.0125 * ((mid - 20_000.0).max(0.0) / 1000.0);
            let used = l.planning_factors(&c, key, 500.0);
            let actual = t * fall * (1.0 + 0.003 * z);
            let ratio = actual / (used.0 * used.1);
            if mid > 20_000.0 {
                errs_fall.push(ratio - 1.0);
            }
            let u = l.observe_rate(&c, key, ratio, used, before, 500.0);
            if let RateUpdate::Fill { detected: true, .. } = u {
                detected += 1;
            }
            l.dispensed(500.0);
        }
        assert_eq!(detected, 1, "one detection");
        let hinge = l.hopper.active.clone().expect("active fill term");
        assert!((hinge.knee_g - 20_000.0).abs() < 1_500.0, "{hinge:?}");
        assert!((hinge.slope_per_kg + 0.0125).abs() < 0.005, "{hinge:?}");
        // The class factors kept the full bin's values.
        for (key, t) in truth {
            let f = l.rate_factor[key];
            assert!((f / t - 1.0).abs() < 0.004, "{key}: {f} vs {t}");
        }
        // Once tracked, the last feeds of the fall are within 0.8 % although the fall is 5 %.
        for e in &errs_fall[errs_fall.len() - 4..] {
            assert!(e.abs() < 0.008, "{errs_fall:?}");
        }
        l.refill_seen(0.3);
        assert_eq!(l.hopper.dispensed_g, 0.0);
        assert!(l.hopper.active.is_none() && l.hopper.last_cycle.is_some());
        assert_eq!(l.planning_factors(&c, "A", 500.0).1, 1.0);
    }

    #[test]
    fn scatter_alone_raises_no_fill_term_that_survives() {
        // 600 feeds of three keys without any fall: a false alarm may happen (about one in
        // 900 feeds), but its fit shows no significant fall and is dropped.
        let mut l = Learned::default();
        let c = cfg();
        let noise = normals(600, 3);
        let mut active_feeds = 0;
        for (i, z) in noise.iter().enumerate() {
            let key = ["A", "B", "C"][i % 3];
            let used = l.planning_factors(&c, key, 500.0);
            let ratio = (1.0 + 0.003 * z) / (used.0 * used.1);
            let before = l.hopper.dispensed_g;
            l.observe_rate(&c, key, ratio, used, before, 500.0);
            l.dispensed(500.0);
            if l.hopper.active.is_some() {
                active_feeds += 1;
            }
            if i % 50 == 49 {
                l.refill_seen(0.3);
            }
        }
        assert!(
            active_feeds <= 12,
            "fill term active for {active_feeds} feeds"
        );
    }
}
