//! Synthetic bench logs from a "true plant" that differs from the project's feed model by one
//! hidden effect (or none), for the tests that check the analysis finds it.
//!
//! A log is 6 sessions of 20 timed feeds (120 rows): classes A, B, C at the paper's flowing
//! baffle heights, rations of 250 to 1000 g planned with the model (`rates::stroke::plan_feed`,
//! so `open_ms` is the hold the station would command), 0.5 % multiplicative measurement
//! noise, and distracting columns that carry no effect unless the hidden effect uses them:
//! `fill_g` (hopper content, falling through each session to nearly empty), `humidity_pct`, `temp_c`,
//! `prev_baffle_mm`, `lot`, `vibration_mm_s`. The plant's effects are written here
//! independently of `effects.rs` (the backlash, for instance, also changes the stroke mass),
//! with random sign and magnitude.

use crate::baseline::Model;
use crate::effects::Effect;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rates::stroke::{plan_feed, predicted_mass_g};
use std::fmt::Write as _;

/// The column the library has no name for (used by [`Hidden::Unnamed`]).
pub const UNNAMED_COLUMN: &str = "vibration_mm_s";
/// Relative SD of the measurement noise.
pub const NOISE_REL: f64 = 0.005;
pub const SESSIONS: usize = 6;
pub const FEEDS_PER_SESSION: usize = 20;

/// What the plant hides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hidden {
    /// The plant is the model (plus noise).
    None,
    /// One named effect of the library.
    Named(Effect),
    /// A smooth dependence on [`UNNAMED_COLUMN`].
    Unnamed,
}

/// The named effect a seed hides: the library in turn, so a sweep covers all of it.
pub fn effect_for_seed(seed: u64) -> Effect {
    Effect::NAMED[(seed % Effect::NAMED.len() as u64) as usize]
}

/// A generated log and what it hides.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthLog {
    pub csv: String,
    pub hidden: Hidden,
    /// The expected column of the cause (`None` for null logs).
    pub column: Option<String>,
    /// The true parameters, as text.
    pub truth: String,
}

struct Feed {
    trial: usize,
    session: usize,
    class: &'static str,
    baffle: f64,
    target: f64,
    open_ms: f64,
    humidity: f64,
    temp: f64,
    prev: f64,
    lot: String,
    vib: f64,
}

fn signed(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    let m = rng.random_range(lo..hi);
    if rng.random_bool(0.5) { m } else { -m }
}

/// Generates the log of seed `seed` hiding `hidden`.
pub fn generate(seed: u64, hidden: Hidden) -> SynthLog {
    let model = Model::paper();
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_f00d);
    let noise = Normal::new(0.0, 1.0).expect("unit normal");
    let heights = |c: &str| -> &'static [f64] {
        if c == "C" {
            &[30.0, 32.0]
        } else {
            &[26.0, 28.0, 30.0]
        }
    };
    let curves: Vec<_> = ["A", "B", "C"]
        .iter()
        .map(|c| model.table.curve(c, 63.0).expect("paper table flows"))
        .collect();
    let cidx = |c: &str| match c {
        "A" => 0,
        "B" => 1,
        _ => 2,
    };

    // Design and distractors.
    let mut feeds = Vec::new();
    let mut prev = 28.0;
    for s in 0..SESSIONS {
        let hum_level: f64 = rng.random_range(40.0..85.0);
        let temp_level: f64 = rng.random_range(5.0..25.0);
        for j in 0..FEEDS_PER_SESSION {
            let class = ["A", "B", "C"][rng.random_range(0..3)];
            let hs = heights(class);
            let baffle = hs[rng.random_range(0..hs.len())];
            let target = (rng.random_range(250.0f64..1000.0) / 5.0).round() * 5.0;
            let plan = plan_feed(&curves[cidx(class)], model.limits, 0.0, baffle, target)
                .expect("rations above the stroke mass");
            feeds.push(Feed {
                trial: s * FEEDS_PER_SESSION + j + 1,
                session: s + 1,
                class,
                baffle,
                target,
                open_ms: (plan.hold_s * 1000.0).round(),
                humidity: (hum_level + 3.0 * noise.sample(&mut rng)).clamp(20.0, 98.0),
                temp: temp_level + 0.15 * j as f64 + 0.8 * noise.sample(&mut rng),
                prev,
                lot: format!("L{}", s / 2 + 1),
                vib: rng.random_range(0.5..9.5),
            });
            prev = baffle;
        }
    }
    let hum_mean = feeds.iter().map(|f| f.humidity).sum::<f64>() / feeds.len() as f64;
    let n_trials = feeds.len() as f64;
    let trial_mid = 0.5 * (1.0 + n_trials);
    let trial_span = n_trials - 1.0;

    // Hidden effect parameters.
    let mut truth = String::from("none");
    let mut column = None;
    #[derive(Clone, Copy)]
    enum P {
        None,
        Dead(f64),
        Flight(f64),
        Fill(f64, f64),
        Back(f64),
        Moist(f64),
        Drift(f64),
        Step(f64, f64),
        Scale([f64; 3]),
        Level(f64),
        Unnamed(f64),
    }
    let p = match hidden {
        Hidden::None => P::None,
        Hidden::Unnamed => P::Unnamed(signed(&mut rng, 0.02, 0.05)),
        Hidden::Named(e) => match e {
            Effect::DeadTime => P::Dead(signed(&mut rng, 0.02, 0.08)),
            Effect::InFlight => P::Flight(signed(&mut rng, 6.0, 25.0)),
            Effect::FillHead => {
                P::Fill(rng.random_range(0.15..0.4), rng.random_range(400.0..1500.0))
            }
            Effect::Backlash => P::Back(signed(&mut rng, 0.5, 1.5)),
            Effect::Moisture => P::Moist(signed(&mut rng, 0.002, 0.006)),
            Effect::Drift => P::Drift(signed(&mut rng, 0.02, 0.06)),
            Effect::Step => P::Step(
                signed(&mut rng, 0.02, 0.05),
                rng.random_range(25..=95) as f64,
            ),
            Effect::ClassScale => {
                let mut s = [0.0; 3];
                for v in &mut s {
                    *v = rng.random_range(-0.04..0.04);
                }
                // One class 2 to 4 % off the others' mean: a class effect, which an equal
                // shift of every class (the `rate_level` effect) is not.
                let k = rng.random_range(0..3);
                let others = (s.iter().sum::<f64>() - s[k]) / 2.0;
                s[k] = others + signed(&mut rng, 0.02, 0.04);
                P::Scale(s)
            }
            Effect::RateLevel => P::Level(signed(&mut rng, 0.02, 0.06)),
            Effect::Unexplained => P::Unnamed(signed(&mut rng, 0.02, 0.05)),
        },
    };
    match p {
        P::None => {}
        P::Dead(t) => truth = format!("tau_s = {t:.4}"),
        P::Flight(m) => truth = format!("mass_g = {m:.2}"),
        P::Fill(a, f) => truth = format!("loss_at_empty = {a:.3}, head_scale_g = {f:.0}"),
        P::Back(b) => truth = format!("backlash_mm = {b:.3}"),
        P::Moist(k) => truth = format!("rate_change_per_pct_rh = {k:.4}"),
        P::Drift(d) => truth = format!("total_change = {d:.4}"),
        P::Step(s, t) => truth = format!("step = {s:.4}, at_trial = {t}"),
        P::Scale(s) => {
            truth = format!(
                "scale_A = {:.4}, scale_B = {:.4}, scale_C = {:.4}",
                s[0], s[1], s[2]
            )
        }
        P::Level(s) => truth = format!("scale = {s:.4}"),
        P::Unnamed(c) => truth = format!("tanh amplitude = {c:.4}"),
    }
    match hidden {
        Hidden::None => {}
        Hidden::Unnamed => column = Some(UNNAMED_COLUMN.to_string()),
        Hidden::Named(e) => column = Some(e.column().to_string()),
    }

    // Masses, with the hopper emptying through each session.
    let mut csv = String::from(
        "trial,session,class,baffle_mm,target_g,open_ms,measured_g,fill_g,humidity_pct,temp_c,prev_baffle_mm,lot,vibration_mm_s\n",
    );
    for s in 1..=SESSIONS {
        let sess: Vec<&Feed> = feeds.iter().filter(|f| f.session == s).collect();
        // The hopper is filled so that it runs nearly empty by the end of the session: the
        // content before each feed is what is left afterwards (100 to 600 g) plus everything
        // still to be dispensed. Computed backwards from the end; the noise is drawn forwards.
        let leftover = rng.random_range(100.0..600.0);
        let eps: Vec<f64> = sess.iter().map(|_| noise.sample(&mut rng)).collect();
        let mut after = leftover;
        let mut rows: Vec<(f64, f64)> = vec![(0.0, 0.0); sess.len()];
        for (j, f) in sess.iter().enumerate().rev() {
            let c = &curves[cidx(f.class)];
            let hold = f.open_ms / 1000.0;
            let base = predicted_mass_g(c, model.limits, 0.0, f.baffle, hold);
            let truth_at = |fill: f64| match p {
                P::None => base,
                P::Dead(t) => predicted_mass_g(c, model.limits, 0.0, f.baffle, hold + t),
                P::Flight(m) => base + m,
                P::Fill(a, f0) => base * (1.0 - a * (-fill / f0).exp()),
                P::Back(b) => {
                    if f.prev > f.baffle {
                        predicted_mass_g(c, model.limits, 0.0, f.baffle + b, hold)
                    } else {
                        base
                    }
                }
                P::Moist(k) => base * (1.0 + k * (f.humidity - hum_mean)),
                P::Drift(d) => base * (1.0 + d * (f.trial as f64 - trial_mid) / trial_span),
                P::Step(st, t0) => base * (1.0 + if f.trial as f64 >= t0 { st } else { 0.0 }),
                P::Scale(sc) => base * (1.0 + sc[cidx(f.class)]),
                P::Level(s) => base * (1.0 + s),
                P::Unnamed(a) => base * (1.0 + a * ((f.vib - 5.0) / 1.5).tanh()),
            };
            // measured = truth(fill before = after + measured) · (1 + noise): a contraction
            // (the head effect changes by far less than 1 g per g of fill), so iterate.
            let mut measured = base;
            for _ in 0..30 {
                measured = (truth_at(after + measured) * (1.0 + NOISE_REL * eps[j])).max(0.0);
            }
            rows[j] = (measured, after + measured);
            after += measured;
        }
        for (f, (measured, fill)) in sess.iter().zip(rows) {
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{:.1},{:.0},{:.1},{:.1},{},{},{:.2}",
                f.trial,
                f.session,
                f.class,
                f.baffle,
                f.target,
                f.open_ms,
                measured,
                fill,
                f.humidity,
                f.temp,
                f.prev,
                f.lot,
                f.vib
            );
        }
    }
    SynthLog {
        csv,
        hidden,
        column,
        truth,
    }
}
