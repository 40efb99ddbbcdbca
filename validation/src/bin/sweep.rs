//! Larger seed sweeps than the test suite runs, for measuring the analysis' hit and
//! false-alarm rates: `sweep FIRST_SEED COUNT` prints, per hidden effect, how often the right
//! cause was named, its median held-out gain (nested, and refit-only beside it) and how many
//! folds chose the same cause again, and how often a null log named anything. A seed counts
//! as right if it names the hidden cause with a positive nested gain; the medians are over
//! those seeds, and the nested median over every seed naming the right cause, whatever its
//! gain, is printed beside them. Use a release build.
//!
//! `sweep FIRST_SEED COUNT EFFECT` (an effect's name, e.g. `step`) runs only the seeds of
//! that range hiding EFFECT, without the null and unnamed-column logs: `sweep 0 450 step`
//! is the 50 step seeds of the 450-seed sweep, each seed's verdict printed.

use validation::analysis::{AnalysisOptions, analyze};
use validation::baseline::Model;
use validation::effects::Effect;
use validation::synth::{Hidden, UNNAMED_COLUMN, effect_for_seed, generate};

/// The least nested gain, %, that counts as one. The nested and the baseline's held-out
/// errors sum the same squares in different orders: a log whose every fold scores the
/// baseline's error comes out within about 1e-13 % of zero, either side (until session 53
/// two step seeds counted as right on such a gain, printed as 0.0 %).
const MIN_GAIN_PCT: f64 = 1e-9;

/// The named cause, with the nested and refit-only held-out gains and the folds that chose
/// it again out of all folds.
struct Named {
    effect: Effect,
    column: String,
    gain: f64,
    refit: f64,
    same: usize,
    folds: usize,
}

fn run(seed: u64, hidden: Hidden) -> Option<Named> {
    let log = generate(seed, hidden);
    let model = Model::paper();
    let ds = validation::read_csv_str(&log.csv, "synth", &model.classes()).ok()?;
    let a = analyze(ds, &AnalysisOptions::default()).ok()?;
    let (same, folds) = a
        .nested
        .as_ref()
        .map_or((0, 0), |n| (n.same, n.folds.len()));
    a.cause().map(|s| Named {
        effect: s.cand.effect,
        column: s.cand.column.clone(),
        gain: a.gain_pct,
        refit: a.refit_only_gain_pct,
        same,
        folds,
    })
}

fn describe(n: &Option<Named>) -> String {
    match n {
        None => "nothing".into(),
        Some(n) => format!(
            "{} on {} (nested gain {:.1} %, refit-only {:.1} %, {} of {} folds)",
            n.effect.name(),
            n.column,
            n.gain,
            n.refit,
            n.same,
            n.folds
        ),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

fn main() {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    let args: Vec<u64> = raw.iter().filter_map(|s| s.parse().ok()).collect();
    let mut only = None;
    for s in raw.iter().filter(|s| s.parse::<u64>().is_err()) {
        match Effect::NAMED.iter().find(|e| e.name() == s.as_str()) {
            Some(&e) => only = Some(e),
            None => {
                let names: Vec<&str> = Effect::NAMED.iter().map(|e| e.name()).collect();
                eprintln!(
                    "sweep: `{s}` is neither a seed count nor an effect ({})",
                    names.join(", ")
                );
                std::process::exit(2);
            }
        }
    }
    let (first, count) = (
        args.first().copied().unwrap_or(0),
        args.get(1).copied().unwrap_or(80),
    );
    // Per effect: seeds, right, nested gains, refit-only gains, folds choosing it, folds,
    // and the nested gains of every seed naming the right cause (a gain ≤ 0 included).
    type Tally = (
        Effect,
        usize,
        usize,
        Vec<f64>,
        Vec<f64>,
        usize,
        usize,
        Vec<f64>,
    );
    let mut per: Vec<Tally> = Effect::NAMED
        .iter()
        .map(|&e| (e, 0, 0, Vec::new(), Vec::new(), 0, 0, Vec::new()))
        .collect();
    let (mut null_named, mut unnamed_right) = (0, 0);
    let mut null_gains = Vec::new();
    for seed in first..first + count {
        let e = effect_for_seed(seed);
        if only.is_some_and(|o| o != e) {
            continue;
        }
        let slot = per.iter_mut().find(|p| p.0 == e).expect("named effect");
        slot.1 += 1;
        let named = run(seed, Hidden::Named(e));
        if only.is_some() {
            println!("seed {seed}: hidden {} -> {}", e.name(), describe(&named));
        }
        if let Some(n) = &named
            && n.effect == e
            && n.column == e.column()
        {
            slot.7.push(n.gain);
        }
        match named {
            Some(n) if n.effect == e && n.column == e.column() && n.gain > MIN_GAIN_PCT => {
                slot.2 += 1;
                slot.3.push(n.gain);
                slot.4.push(n.refit);
                slot.5 += n.same;
                slot.6 += n.folds;
            }
            other if only.is_none() => {
                println!("seed {seed}: hidden {} -> {}", e.name(), describe(&other))
            }
            _ => {}
        }
        if only.is_some() {
            continue;
        }
        let null = run(seed + 1_000_000, Hidden::None);
        if let Some(n) = &null {
            null_named += 1;
            null_gains.push((n.gain, n.refit));
            println!("null seed {}: named {}", seed + 1_000_000, describe(&null));
        }
        match run(seed + 2_000_000, Hidden::Unnamed) {
            Some(n)
                if n.effect == Effect::Unexplained
                    && n.column == UNNAMED_COLUMN
                    && n.gain > MIN_GAIN_PCT =>
            {
                unnamed_right += 1
            }
            other => println!("unnamed seed {}: {}", seed + 2_000_000, describe(&other)),
        }
    }
    for (e, n, right, gains, refit, same, folds, all) in per {
        if only.is_some_and(|o| o != e) {
            continue;
        }
        println!(
            "{:<12} {right}/{n} right, median held-out gain {:.1} % nested ({:.1} % refit-only), \
             {same} of {folds} folds chose it again; {} named it, median nested gain {:.1} %",
            e.name(),
            median(gains),
            median(refit),
            all.len(),
            median(all)
        );
    }
    if only.is_some() {
        return;
    }
    println!("null logs naming a cause: {null_named}/{count}");
    for (g, r) in null_gains {
        println!("  a null log's cause: nested gain {g:.1} %, refit-only {r:.1} %");
    }
    println!("unnamed column reported as unexplained: {unnamed_right}/{count}");
}
