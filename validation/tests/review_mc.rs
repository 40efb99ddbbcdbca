//! Review harness (session 50): Monte Carlo explorations of the analysis' error rates and
//! interval coverage on synthetic logs, all ignored; they print what they measure, the tests
//! that assert it are in `session_intervals.rs`, `referenced_effects.rs` and
//! `input_checks.rs`. `MC_N` seeds, `MC_MODE` the variant, `MC_SESS` the session-noise SD:
//! `MC_MODE=nosession MC_N=200 cargo test --release -p validation --test review_mc
//! explore_null -- --ignored --nocapture` (1/200 named a cause; `small`, 40 rows: 1/200).
//! `explore_generic_vs_named` (session 51) checks the choice between a named effect and the
//! generic dependence counted on sessions; `explore_session_noise` (session 52) tallies every
//! named effect's verdicts under session noise, and `MC_SESS=0.01 explore_null` the null
//! logs' (2/200, both `unexplained` on `temp_c`, flagged "between sessions only").

mod common;

use validation::effects::Effect;
use validation::synth::{Hidden, generate};

/// Rewrites a synthetic log: `f(fields, header)` gives each row's factor on `measured_g`;
/// `drop` removes columns.
fn transform(csv: &str, drop: &[&str], f: &mut dyn FnMut(&[&str], &[&str]) -> f64) -> String {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let m = header.iter().position(|h| *h == "measured_g").unwrap();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !drop.contains(&header[i]))
        .collect();
    let mut out = keep
        .iter()
        .map(|&i| header[i])
        .collect::<Vec<_>>()
        .join(",")
        + "\n";
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        let k = f(&fields, &header);
        let v: f64 = fields[m].parse().unwrap();
        let nv = format!("{:.1}", v * k);
        let row: Vec<&str> = keep
            .iter()
            .map(|&i| if i == m { nv.as_str() } else { fields[i] })
            .collect();
        out.push_str(&(row.join(",") + "\n"));
    }
    out
}

fn analyse(csv: &str) -> validation::Analysis {
    common::analyse_csv(csv, "mc")
}

/// The environment variable `name` as a number, else `default`.
fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn describe(a: &validation::Analysis) -> String {
    match a.cause() {
        None => "nothing".into(),
        Some(s) => format!(
            "{} on {} p={:.2e} {:?}",
            s.cand.effect.name(),
            s.cand.column,
            a.cause_p,
            s.fit.theta
        ),
    }
}

fn session_offsets(seed: u64, sd: f64) -> Vec<f64> {
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5e55_1011);
    common::session_offsets(&mut rng, validation::synth::SESSIONS, sd)
}

#[test]
#[ignore = "exploration, prints what it measures: null logs' false-cause rate (MC_N, MC_MODE, MC_SESS; MC_SEED prints one log's candidates); the asserted figures are in session_intervals.rs and docs/validation.md"]
fn explore_null() {
    let n: u64 = env_or("MC_N", 40);
    let mode = std::env::var("MC_MODE").unwrap_or_default();
    let sess_sd: f64 = env_or("MC_SESS", 0.0);
    let (mut named, mut flagged_between) = (0, 0);
    for seed in 0..n {
        let log = generate(2_000_000 + seed, Hidden::None);
        let drop: Vec<&str> = if mode == "nosession" {
            vec!["session"]
        } else {
            vec![]
        };
        // Each session's masses × (1 + N(0, MC_SESS)), none by default.
        let off = session_offsets(seed, sess_sd);
        let csv = transform(&log.csv, &drop, &mut |f, h| {
            let cs = h.iter().position(|x| *x == "session").unwrap();
            let k: usize = f[cs].parse().unwrap();
            1.0 + off[k - 1]
        });
        let csv = if mode == "small" {
            csv.lines().take(41).collect::<Vec<_>>().join("\n") + "\n"
        } else {
            csv
        };
        let a = analyse(&csv);
        if std::env::var("MC_SEED").is_ok_and(|s| s == seed.to_string()) {
            print_candidates(&a);
        }
        // A test on the six session means (or the level test on them) below the gate:
        // what session noise alone can flag, at the screening's level.
        let between = a.tests.iter().any(|t| {
            matches!(
                t.test,
                "t_sessions" | "f_sessions" | "step_sessions" | "t_clusters"
            ) && t.p_adjusted < a.gate_alpha
        });
        flagged_between += usize::from(between);
        if a.cause().is_some() {
            named += 1;
            let note = if a.between_sessions.is_some() {
                " [between sessions only]"
            } else {
                ""
            };
            eprintln!("seed {seed}: {}{note}", describe(&a));
        }
    }
    eprintln!("a test on session means below the gate: {flagged_between}/{n}");
    eprintln!("null mode '{mode}', session SD {sess_sd}: {named}/{n} named a cause");
}

/// Hides an exact-form effect on a null log: returns (csv, truth).
fn hide(seed: u64, e: Effect, sess_sd: f64) -> (String, f64) {
    use rand::{Rng, SeedableRng};
    let log = generate(3_000_000 + seed, Hidden::None);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xc0ffee);
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let off = session_offsets(seed, sess_sd);
    let header: Vec<&str> = log.csv.lines().next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (ch, ct, cs, cm) = (
        col("humidity_pct"),
        col("trial"),
        col("session"),
        col("measured_g"),
    );
    let hum = common::column(&log.csv, "humidity_pct");
    let hm = hum.iter().sum::<f64>() / hum.len() as f64;
    let (tlo, thi) = (1.0, hum.len() as f64);
    let truth = sign
        * match e {
            Effect::Moisture => rng.random_range(0.002..0.006),
            Effect::Drift => rng.random_range(0.02..0.06),
            Effect::RateLevel => rng.random_range(0.02..0.06),
            Effect::InFlight => rng.random_range(6.0..25.0),
            _ => unreachable!(),
        };
    let csv = transform(&log.csv, &[], &mut |f, _| {
        let h: f64 = f[ch].parse().unwrap();
        let t: f64 = f[ct].parse().unwrap();
        let k: usize = f[cs].parse().unwrap();
        let v: f64 = f[cm].parse().unwrap();
        let eff = match e {
            Effect::Moisture => 1.0 + truth * (h - hm),
            Effect::Drift => 1.0 + truth * (t - 0.5 * (tlo + thi)) / (thi - tlo),
            Effect::RateLevel => 1.0 + truth,
            Effect::InFlight => 1.0 + truth / v,
            _ => unreachable!(),
        };
        eff * (1.0 + off[k - 1])
    });
    (csv, truth)
}

#[test]
#[ignore = "exploration, prints what it measures: interval coverage of exact-form effects (MC_N, MC_SESS, MC_E); asserted in session_intervals.rs and robust_review.rs"]
fn explore_coverage_exact() {
    let n: u64 = env_or("MC_N", 40);
    let sess_sd: f64 = env_or("MC_SESS", 0.0);
    let only = std::env::var("MC_E").unwrap_or_default();
    for e in [
        Effect::Moisture,
        Effect::Drift,
        Effect::RateLevel,
        Effect::InFlight,
    ]
    .into_iter()
    .filter(|e| only.is_empty() || e.name() == only)
    {
        let (mut named, mut cover, mut other) = (0, 0, 0);
        for seed in 0..n {
            let (csv, truth) = hide(seed, e, sess_sd);
            let a = analyse(&csv);
            match a.cause() {
                Some(s) if s.cand.effect == e => {
                    named += 1;
                    let (lo, hi) = s.fit.ci[0];
                    if lo <= truth && truth <= hi {
                        cover += 1;
                    } else if n <= 40 {
                        eprintln!("  miss {seed}: truth {truth:.5} ci [{lo:.5}, {hi:.5}]");
                    }
                }
                Some(_) => {
                    other += 1;
                    eprintln!("  other {seed}: {}", describe(&a));
                }
                None => {}
            }
        }
        eprintln!(
            "{}: sess {sess_sd}: named {named}/{n} (other {other}), CI covers {cover}/{named}",
            e.name()
        );
    }
}

#[test]
#[ignore = "exploration, prints what it measures: the step's size and change-point interval coverage (MC_N)"]
fn explore_step() {
    let n: u64 = env_or("MC_N", 40);
    let (mut named, mut cov_s, mut cov_t) = (0, 0, 0);
    for seed in 0..n {
        let log = generate(4_000_000 + seed, Hidden::Named(Effect::Step));
        // "step = s, at_trial = t"
        let parts: Vec<f64> = log
            .truth
            .split(',')
            .map(|p| p.split('=').nth(1).unwrap().trim().parse().unwrap())
            .collect();
        let a = analyse(&log.csv);
        if let Some(s) = a.cause().filter(|s| s.cand.effect == Effect::Step) {
            named += 1;
            let (lo, hi) = s.fit.ci[0];
            cov_s += usize::from(lo <= parts[0] && parts[0] <= hi);
            let (tlo, thi) = s.fit.grid_ci.unwrap();
            // The step acts from trial t0 on: any grid value in (prev trial, t0] is the same.
            if tlo <= parts[1] && parts[1] <= thi {
                cov_t += 1;
            } else {
                eprintln!(
                    "  t0 miss {seed}: {} grid {:?} ci [{tlo}, {thi}]",
                    log.truth, s.fit.grid
                );
            }
        }
    }
    eprintln!("step: named {named}/{n}, s CI covers {cov_s}, t0 profile CI covers {cov_t}");
}

#[test]
#[ignore = "exploration, prints what it measures: what effects outside the library are named (MC_N, MC_MODE); asserted ones in referenced_effects.rs"]
fn explore_misc() {
    let n: u64 = env_or("MC_N", 20);
    let mode = std::env::var("MC_MODE").unwrap_or_default();
    let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
    for seed in 0..n {
        let base = match mode.as_str() {
            "dead+moist" | "dead+drift" => {
                generate(5_000_000 + seed, Hidden::Named(Effect::DeadTime))
            }
            _ => generate(5_000_000 + seed, Hidden::None),
        };
        let csv = transform(&base.csv, &[], &mut |f, h| {
            let c = |n: &str| h.iter().position(|x| *x == n).unwrap();
            let num = |n: &str| f[c(n)].parse::<f64>().unwrap();
            match mode.as_str() {
                "dead+moist" => 1.0 + 0.004 * (num("humidity_pct") - 62.0),
                "dead+drift" => 1.0 + 0.04 * (num("trial") - 60.5) / 119.0,
                "baffle26" => 1.0 + 0.04 * f64::from(u8::from(num("baffle_mm") == 26.0)),
                "temp" => 1.0 + 0.003 * (num("temp_c") - 15.0),
                "quad_target" => 1.0 + 0.04 * ((num("target_g") - 625.0) / 375.0).powi(2),
                "moist_ref50" => 1.0 + 0.004 * (num("humidity_pct") - 50.0),
                "moist_ref_mean" => 1.0 + 0.004 * (num("humidity_pct") - 62.5),
                "drift_from_start" => 1.0 + 0.04 * (num("trial") - 1.0) / 119.0,
                "small_moist" => 1.0 + 0.0008 * (num("humidity_pct") - 62.0),
                _ => 1.0,
            }
        });
        let a = analyse(&csv);
        let d = match a.cause() {
            None => "nothing".to_string(),
            Some(s) => format!("{} on {}", s.cand.effect.name(), s.cand.column),
        };
        if seed < 3 {
            eprintln!("  seed {seed}: {} | {}", describe(&a), base.truth);
        }
        *tally.entry(d).or_default() += 1;
    }
    eprintln!("mode {mode}: {tally:?}");
}

#[test]
#[ignore = "exploration: one log's analysis printed (MC_SEED, MC_K)"]
fn explore_debug() {
    let seed: u64 = env_or("MC_SEED", 0);
    let k: f64 = env_or("MC_K", 0.0008);
    let base = generate(5_000_000 + seed, Hidden::None);
    let csv = transform(&base.csv, &[], &mut |f, h| {
        let c = |n: &str| h.iter().position(|x| *x == n).unwrap();
        1.0 + k * (f[c("humidity_pct")].parse::<f64>().unwrap() - 62.0)
    });
    let a = analyse(&csv);
    print_candidates(&a);
}

/// Prints an analysis' verdict, candidates, screening tests below Holm p = 0.5 and the
/// comparison on sessions.
fn print_candidates(a: &validation::Analysis) {
    eprintln!("{}", describe(a));
    for s in &a.candidates {
        eprintln!(
            "  {} on {}: dAICc {:.2} p_f {:.2e} p_f_adj {:.2e} gate {:.2e} cv {:?} elig {} theta {:?}",
            s.cand.effect.name(),
            s.cand.column,
            s.delta_aicc,
            s.p_f,
            s.p_f_adj,
            s.gate_p,
            s.cv_rmse_g,
            s.eligible,
            s.fit.theta
        );
    }
    for t in &a.tests {
        if t.p_adjusted < 0.5 {
            eprintln!(
                "  test {} {} p {:.2e} holm {:.2e}",
                t.column, t.test, t.p_value, t.p_adjusted
            );
        }
    }
    eprintln!("  baseline rmse {}", a.base.rmse_g);
    if let Some(c) = &a.generic_vs_named {
        eprintln!("  {c:?}");
    }
}

/// A log hiding `hidden` (seed 6 000 000 + `seed`) with a smooth dependence on
/// `vibration_mm_s` added, measured × (1 + `amp` tanh((v − 5) / 1.5)), and each session's
/// masses × (1 + N(0, `sess_sd`)).
fn with_vibration(seed: u64, hidden: Hidden, amp: f64, sess_sd: f64) -> String {
    use rand::SeedableRng;
    let log = generate(6_000_000 + seed, hidden);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xabc);
    let off = common::session_offsets(&mut rng, validation::synth::SESSIONS, sess_sd);
    common::rewrite_rows(&log.csv, |_, r, col| {
        let v: f64 = r[col("vibration_mm_s")].parse().unwrap();
        let s: usize = r[col("session")].parse().unwrap();
        common::scale_measured(
            r,
            col("measured_g"),
            &[1.0 + amp * ((v - 5.0) / 1.5).tanh(), 1.0 + off[s - 1]],
        );
        true
    })
}

/// The choice between a named effect and the generic dependence counted on sessions
/// (session 51): logs hiding a named effect and a dependence on `vibration_mm_s` (`MC_MODE`
/// `dead+vib`, `moist+vib`, `moist+vib+sess`, `drift+vib+sess`, or `vib+sess` for the
/// dependence alone; `+sess`: 1 % session noise). Prints each log where both were eligible
/// (the comparison on sessions, and whether the feed-counted rule alone would have chosen
/// the dependence) and the tally of verdicts.
#[test]
#[ignore = "exploration, prints what it measures: named effect against generic dependence with two hidden effects (MC_N, MC_MODE); asserted cases in session_intervals.rs"]
fn explore_generic_vs_named() {
    let n: u64 = env_or("MC_N", 40);
    let mode = std::env::var("MC_MODE").unwrap_or_else(|_| "dead+vib".into());
    let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
    let (mut feeds_rule, mut chosen) = (0, 0);
    for seed in 0..n {
        let csv = match mode.as_str() {
            "dead+vib" => with_vibration(seed, Hidden::Named(Effect::DeadTime), 0.03, 0.0),
            "moist+vib" => with_vibration(seed, Hidden::Named(Effect::Moisture), 0.03, 0.0),
            "moist+vib+sess" => with_vibration(seed, Hidden::Named(Effect::Moisture), 0.03, 0.01),
            "drift+vib+sess" => with_vibration(seed, Hidden::Named(Effect::Drift), 0.03, 0.01),
            "vib+sess" => with_vibration(seed, Hidden::None, 0.03, 0.01),
            m => panic!("unknown MC_MODE {m}"),
        };
        let a = analyse(&csv);
        let verdict = a.cause().map_or("nothing".to_string(), |s| {
            format!("{} on {}", s.cand.effect.name(), s.cand.column)
        });
        if let Some(c) = &a.generic_vs_named {
            let (nm, g) = (&a.candidates[c.named], &a.candidates[c.generic]);
            let by_feeds = g.aicc < nm.aicc - 10.0 && g.cv_rmse_g < nm.cv_rmse_g;
            feeds_rule += usize::from(by_feeds);
            chosen += usize::from(a.cause == Some(c.generic));
            eprintln!(
                "  seed {seed}: {verdict} | {} vs unexplained on {}: AICc {:.1} lower, CV {:.2} \
                 vs {:.2} g, feeds alone choose the dependence: {by_feeds}; sessions {} of {} \
                 better, ratio {:.3}, p = {:.4}",
                nm.cand.effect.name(),
                g.cand.column,
                nm.aicc - g.aicc,
                nm.cv_rmse_g.unwrap_or(f64::NAN),
                g.cv_rmse_g.unwrap_or(f64::NAN),
                c.generic_better,
                c.named_rmse_g.len(),
                c.ratio,
                c.p
            );
        }
        *tally.entry(verdict).or_default() += 1;
    }
    eprintln!(
        "mode {mode}: {tally:?}; both eligible and the feed-counted rule alone choosing the \
         dependence: {feeds_rule}, the dependence chosen: {chosen}"
    );
}

/// Every named effect under session noise (session 52): `generate` hiding the effect (seed
/// 7 000 000 + `seed`), each session's masses × (1 + N(0, `MC_SESS`), default 1 %); `MC_N`
/// seeds (40) per effect, `MC_E` one effect only, `MC_SEED` one seed's candidates. Prints
/// per effect how often the right cause was named, an `unexplained` dependence on the right
/// column, another named effect on it, a wrong column (which), or nothing, each marked
/// `[between sessions only]` when the report says the cause rests on the session means
/// alone (`BetweenSessions`), and each log naming something else than the right cause.
/// `cargo test --release -p validation --test review_mc explore_session_noise -- --ignored
/// --nocapture`: about 50 s.
#[test]
#[ignore = "exploration, prints what it measures: every named effect's verdicts under session noise (MC_N, MC_SESS, MC_E)"]
fn explore_session_noise() {
    let n: u64 = env_or("MC_N", 40);
    let sess_sd: f64 = env_or("MC_SESS", 0.01);
    let only = std::env::var("MC_E").unwrap_or_default();
    let show: Option<u64> = std::env::var("MC_SEED").ok().and_then(|s| s.parse().ok());
    for (k, e) in Effect::NAMED
        .into_iter()
        .enumerate()
        .filter(|(_, e)| only.is_empty() || e.name() == only)
    {
        let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
        for seed in 0..n {
            let log = generate(7_000_000 + seed, Hidden::Named(e));
            let off = session_offsets(16 * seed + k as u64, sess_sd);
            let csv = common::rewrite_rows(&log.csv, |_, r, col| {
                let s: usize = r[col("session")].parse().unwrap();
                common::scale_measured(r, col("measured_g"), &[1.0 + off[s - 1]]);
                true
            });
            let a = analyse(&csv);
            if show == Some(seed) {
                print_candidates(&a);
            }
            let mut class = common::verdict_class(&a, e);
            if a.between_sessions.is_some() {
                class += " [between sessions only]";
            }
            let plain = class.trim_end_matches(" [between sessions only]");
            if plain != "right" && plain != "nothing" {
                let cmp = a.generic_vs_named.as_ref().map_or(String::new(), |c| {
                    format!(
                        " | against {} on {}: sessions {} of {} better, p = {:.3}",
                        a.candidates[c.named].cand.effect.name(),
                        a.candidates[c.named].cand.column,
                        c.generic_better,
                        c.named_rmse_g.len(),
                        c.p
                    )
                });
                eprintln!(
                    "  {} seed {seed}: {}{cmp} | {}",
                    e.name(),
                    describe(&a),
                    log.truth
                );
            }
            *tally.entry(class).or_default() += 1;
        }
        eprintln!("{} (session SD {sess_sd}, {n} logs): {tally:?}", e.name());
    }
}
