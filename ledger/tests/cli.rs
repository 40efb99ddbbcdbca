//! The report subcommands end to end on a small ledger: argument parsing, date ranges in
//! the station's time zone, JSON/CSV/text output, and clear errors.

mod common;

use clap::Parser;
use common::{at, intent, new_ledger, result};
use ledger::cli::{ReportArgs, run_to};
use ledger::{LedgerError, SqliteStore};
use plc::ledger::FeedStore;
use std::path::{Path, PathBuf};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    report: ReportArgs,
}

fn run(db: &Path, args: &[&str]) -> Result<String, LedgerError> {
    run_with_notes(db, args).map(|(out, _)| out)
}

/// `feedstation report ARGS`: what it writes to stdout and what to stderr (its notes).
fn run_with_notes(db: &Path, args: &[&str]) -> Result<(String, String), LedgerError> {
    let mut argv = vec!["report"];
    argv.extend_from_slice(args);
    let cli = Cli::try_parse_from(argv).map_err(|e| LedgerError::Report(e.to_string()))?;
    let (mut out, mut notes) = (Vec::new(), Vec::new());
    run_to(cli.report, db, &mut out, &mut notes)?;
    Ok((
        String::from_utf8(out).unwrap(),
        String::from_utf8(notes).unwrap(),
    ))
}

/// Two feeding days for ewe 236: the 10th (300 g + 100 g measured, one interrupted 200 g)
/// and the 11th (a night feed at 01:00 on the 12th still belongs to the 11th).
fn ledger() -> (tempfile::TempDir, PathBuf) {
    let (dir, p, mut s) = new_ledger(0);
    let feeds = [
        (1, "2026-03-10T07:00", 300.0, Some(301.2)),
        (2, "2026-03-10T07:30", 100.0, Some(99.1)),
        (3, "2026-03-10T18:00", 200.0, None),
        (4, "2026-03-12T01:00", 250.0, Some(250.4)),
    ];
    for (id, t, g, m) in feeds {
        s.record_intent(&intent(id, 236, g, at(t))).unwrap();
        s.record_result(&result(id, g, m, at(t) + 1500)).unwrap();
    }
    (dir, p)
}

#[test]
fn feeds_report_filters_by_feeding_day_and_tag() {
    let (_d, p) = ledger();
    let all: serde_json::Value =
        serde_json::from_str(&run(&p, &["feeds", "--json"]).unwrap()).unwrap();
    assert_eq!(all.as_array().unwrap().len(), 4);
    // Feeding day 2026-03-11 (04:00 → 04:00 local) holds only the 01:00 feed of the 12th.
    let d11: serde_json::Value = serde_json::from_str(
        &run(
            &p,
            &[
                "feeds",
                "--from",
                "2026-03-11",
                "--to",
                "2026-03-11",
                "--json",
            ],
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(d11.as_array().unwrap().len(), 1);
    assert_eq!(d11[0]["feed_id"], 4);
    let none = run(&p, &["feeds", "--tag", "300", "--json"]).unwrap();
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&none)
            .unwrap()
            .as_array()
            .unwrap()
            .len(),
        0
    );
    let csv = run(&p, &["feeds", "--csv"]).unwrap();
    let mut lines = csv.lines();
    assert!(lines.next().unwrap().starts_with("feed_id,tag,animal"));
    assert_eq!(lines.count(), 4);
    let text = run(&p, &["feeds"]).unwrap();
    assert!(text.contains("completed") && text.contains("#3"), "{text}");
    // Text shows local station time (Asia/Shanghai), to the millisecond, in one column
    // width whatever the time (a whole second printed without its fraction shifted the
    // rest of its line).
    assert!(text.contains("2026-03-10T07:00:00.000 tag 236"), "{text}");
    // The first line names the zone and the reset the times and days are in.
    assert!(
        text.starts_with("times in Asia/Shanghai; feeding days from the 04:00 reset\n"),
        "{text}"
    );
    let widths: Vec<usize> = text
        .lines()
        .skip(1)
        .map(|l| l.find("target").unwrap())
        .collect();
    assert!(widths.windows(2).all(|w| w[0] == w[1]), "{text}");
}

#[test]
fn intake_report_sums_per_feeding_day_against_the_allowance() {
    let (_d, p) = ledger();
    let out = run(
        &p,
        &[
            "intake",
            "--from",
            "2026-03-10",
            "--to",
            "2026-03-11",
            "--tag",
            "236",
            "--json",
        ],
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["day"], "2026-03-10");
    // 301.2 + 99.1 measured + 200 estimated.
    assert!(
        (rows[0]["fed_g"].as_f64().unwrap() - 600.3).abs() < 1e-9,
        "{out}"
    );
    assert_eq!(rows[0]["feeds"], 3);
    assert_eq!(rows[0]["allowance_g"], 1000.0);
    assert!((rows[1]["fed_g"].as_f64().unwrap() - 250.4).abs() < 1e-9);
    let text = run(
        &p,
        &["intake", "--from", "2026-03-10", "--to", "2026-03-10"],
    )
    .unwrap();
    // Both roster animals, one line each.
    assert_eq!(text.lines().count(), 2, "{text}");
}

#[test]
fn accuracy_report_uses_completed_measured_feeds() {
    let (_d, p) = ledger();
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &["accuracy", "--json"]).unwrap()).unwrap();
    let g = &v["groups"][0];
    assert_eq!(g["label"], "tag 236");
    // Feed 3 has no measurement: 3 feeds.
    assert_eq!(g["mass_g"]["n"], 3);
    // One group: no ANOVA.
    assert!(v["anova"].is_null());
    assert_eq!(v["anova_unavailable"], "fewer than 2 groups (1)", "{v}");
    let text = run(&p, &["accuracy"]).unwrap();
    assert!(
        text.contains("one-way ANOVA on G: not computable: fewer than 2 groups (1)"),
        "{text}"
    );
    // By target: three groups of one feed each.
    let text = run(&p, &["accuracy", "--by", "target"]).unwrap();
    assert!(
        text.contains("300 g") && text.contains("not computable: no within-group degrees"),
        "{text}"
    );
}

#[test]
fn accuracy_names_why_three_groups_of_one_feed_have_no_anova() {
    // The reviewer's ledger: one feed each for tags 236, 300 and 477. The message said
    // "fewer than 2 groups or no spread", neither of which was the case.
    let (_dir, p, mut s) = new_ledger(0);
    let t = at("2026-03-10T07:00");
    for (id, tag, m) in [(1, 236, 301.0), (2, 300, 296.5), (3, 477, 305.0)] {
        let w = t + id as i64 * 60_000;
        s.record_intent(&intent(id, tag, 300.0, w)).unwrap();
        s.record_result(&result(id, 300.0, Some(m), w + 1500))
            .unwrap();
    }
    drop(s);
    let text = run(&p, &["accuracy"]).unwrap();
    assert!(
        text.contains(
            "one-way ANOVA on G: not computable: no within-group degrees of freedom: \
             every group has one feed (3 feeds in 3 groups, N - k = 0)"
        ),
        "{text}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &["accuracy", "--json"]).unwrap()).unwrap();
    assert!(v["anova"].is_null(), "{v}");
    assert!(
        v["anova_unavailable"]
            .as_str()
            .unwrap()
            .contains("every group has one feed"),
        "{v}"
    );
}

/// Records completed feeds `(id, tag, target, measured)` a minute apart from 2026-03-10
/// 07:00, each closed 1.5 s after its intent, and closes the store.
fn record_measured(mut s: SqliteStore, feeds: &[(u64, u64, f64, f64)]) {
    let t = at("2026-03-10T07:00");
    for &(id, tag, target, m) in feeds {
        let w = t + id as i64 * 60_000;
        s.record_intent(&intent(id, tag, target, w)).unwrap();
        s.record_result(&result(id, target, Some(m), w + 1500))
            .unwrap();
    }
}

#[test]
fn accuracy_by_target_groups_fractional_targets_by_the_rounded_target_it_shows() {
    // The policy hands out fractional targets: 300.0004 g is the 300 g group, not a third
    // one (the reviewer's ledger e7/d: F(2, 3) with the unrounded target as the label).
    let (_dir, p, s) = new_ledger(0);
    let feeds = [
        (1, 300, 300.0, 301.0),
        (2, 300, 300.0, 302.5),
        (3, 300, 300.0004, 299.0),
        (4, 300, 300.0004, 303.0),
        (5, 236, 450.0, 451.0),
        (6, 236, 450.0, 455.0),
    ];
    record_measured(s, &feeds);
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &["accuracy", "--by", "target", "--json"]).unwrap()).unwrap();
    let labels: Vec<&str> = v["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["300 g", "450 g"], "{v}");
    assert_eq!(v["groups"][0]["mass_g"]["n"], 4);
    assert_eq!(v["anova"]["df_between"], 1.0, "{}", v["anova"]);
    assert_eq!(v["anova"]["df_within"], 4.0, "{}", v["anova"]);
    assert!(v.get("anova_unavailable").is_none(), "{v}");
    let text = run(&p, &["accuracy", "--by", "target"]).unwrap();
    assert!(
        text.contains("F(1, 4)") && !text.contains("300.0004"),
        "{text}"
    );
}

#[test]
fn an_animal_without_feeds_has_zero_intake_not_minus_zero() {
    // Lamb 300 has no feeds in this ledger: a sum of nothing.
    let (_d, p) = ledger();
    let args = ["intake", "--from", "2026-03-10", "--to", "2026-03-10"];
    let text = run(&p, &args).unwrap();
    let lamb = text.lines().find(|l| l.starts_with("300 ")).unwrap();
    assert!(!lamb.contains("-0.0"), "{lamb}");
    assert!(
        lamb.contains(" 0.0 g of") && lamb.contains(" 0.0 %"),
        "{lamb}"
    );
    let json = run(&p, &[&args[..], &["--json"]].concat()).unwrap();
    assert!(!json.contains("-0.0"), "{json}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let row = v
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["tag"] == 300)
        .unwrap();
    for k in ["fed_g", "pct_of_allowance"] {
        let x = row[k].as_f64().unwrap();
        assert!(x == 0.0 && x.is_sign_positive(), "{k}: {row}");
    }
    let csv = run(&p, &[&args[..], &["--csv"]].concat()).unwrap();
    assert!(!csv.contains(",-0"), "{csv}");
}

#[test]
fn accuracy_report_recomputes_the_papers_table() {
    let csv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/feeding_accuracy.csv");
    let text = run(
        Path::new("/nonexistent.db"),
        &["accuracy", "--summary-csv", csv.to_str().unwrap()],
    )
    .unwrap();
    eprintln!("{text}");
    assert!(text.contains("printed: t = 1.75"), "{text}");
    assert!(text.contains("2.944"), "{text}");
    assert!(text.contains("F(2, 27)"), "{text}");
}

#[test]
fn bad_arguments_and_missing_ledgers_are_clear_errors() {
    let (_d, p) = ledger();
    let e = run(&p, &["feeds", "--from", "10/03/2026"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("--from") && e.contains("YYYY-MM-DD"), "{e}");
    let e = run(&p, &["feeds", "--from", "2026-03-12", "--to", "2026-03-10"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("after"), "{e}");
    let e = run(&p, &["feeds", "--json", "--csv"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot be used with"), "{e}");
    let e = run(Path::new("/nonexistent/ledger.db"), &["feeds"])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/ledger.db") && e.contains("no such ledger file"),
        "{e}"
    );
    // A report never creates a ledger.
    assert!(!Path::new("/nonexistent/ledger.db").exists());
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.db");
    rusqlite::Connection::open(&empty)
        .unwrap()
        .execute_batch("CREATE TABLE x (y)")
        .unwrap();
    let e = run(&empty, &["feeds"]).unwrap_err().to_string();
    assert!(e.contains("not a feedstation ledger"), "{e}");
    // A report can read while the daemon holds the ledger open.
    let mut s = SqliteStore::open(&p).unwrap();
    s.record_intent(&intent(9, 236, 100.0, at("2026-03-11T07:00")))
        .unwrap();
    let out = run(&p, &["feeds", "--json"]).unwrap();
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&out)
            .unwrap()
            .as_array()
            .unwrap()
            .len(),
        5
    );
}

/// A group of one feed has no SD (n − 1 = 0): the text shows `-`, JSON `null` and CSV an
/// empty field, for the mass and for G alike; a group of two or more shows its SD. Before,
/// n = 1 showed `± 0.000` (and 0 in JSON and CSV), as if the feeds had not varied.
#[test]
fn the_sd_of_a_group_of_one_is_not_shown_as_zero() {
    // By target: 100 g, 250 g and 300 g, one measured feed each.
    let (_d, p) = ledger();
    let text = run(&p, &["accuracy", "--by", "target"]).unwrap();
    let rows: Vec<&str> = text.lines().filter(|l| l.contains(" g ")).collect();
    assert_eq!(rows.len(), 3, "{text}");
    for r in &rows {
        assert!(!r.contains("0.000"), "{r}");
        assert_eq!(r.matches(" ± - ").count(), 3, "{r}");
    }
    // The columns stay where a group with an SD has them (by tag: one group of 3, with
    // mixed targets, so only its mass has none).
    let by_tag = run(&p, &["accuracy"]).unwrap();
    let with_sd = by_tag.lines().find(|l| l.starts_with("tag 236")).unwrap();
    assert_eq!(with_sd.matches("± -").count(), 1, "{by_tag}");
    let at = |l: &str| l.match_indices('±').map(|(i, _)| i).collect::<Vec<_>>();
    for r in &rows {
        assert_eq!(at(r), at(with_sd), "{text}{by_tag}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &["accuracy", "--by", "target", "--json"]).unwrap()).unwrap();
    for g in v["groups"].as_array().unwrap() {
        assert_eq!(g["mass_g"]["n"], 1, "{g}");
        assert!(g["mass_g"]["sd"].is_null(), "{g}");
        assert!(g["error_pct"]["sd"].is_null(), "{g}");
        assert!(g["mass_g"]["mean"].is_number(), "{g}");
    }
    let csv = run(&p, &["accuracy", "--by", "target", "--csv"]).unwrap();
    let mut r = csv::Reader::from_reader(csv.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let recs: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(recs.len(), 3, "{csv}");
    for rec in &recs {
        assert_eq!(
            (&rec[col("sd_g")], &rec[col("error_pct_sd")]),
            ("", ""),
            "{csv}"
        );
        assert!(!rec[col("mean_g")].is_empty(), "{csv}");
    }
    // By tag: one group of 3, whose SDs of the error are shown (its targets differ: no SD
    // of the mass).
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &["accuracy", "--json"]).unwrap()).unwrap();
    for sd in ["error_g", "error_pct"] {
        assert!(v["groups"][0][sd]["sd"].as_f64().unwrap() > 0.0, "{v}");
    }
    assert!(v["groups"][0]["mass_g"]["sd"].is_null(), "{v}");
}

/// `--summary-csv` reads a published table, not the ledger: the binary must not resolve a
/// ledger for it (nor say "no --config given: this is the simulated station's ledger").
#[test]
fn only_the_reports_that_read_the_ledger_say_they_read_it() {
    let parse = |args: &[&str]| {
        Cli::try_parse_from([&["report"], args].concat())
            .unwrap()
            .report
    };
    assert!(!parse(&["accuracy", "--summary-csv", "table.csv"]).reads_ledger());
    for args in [&["accuracy"][..], &["feeds"], &["intake", "--json"]] {
        assert!(parse(args).reads_ledger(), "{args:?}");
    }
}

/// `report feeds` says what kind of number each estimate is: `≤` and the unread time for an
/// upper bound (a feed whose servo link was lost), `~` with `(plan)` for a feed a crash left
/// open, `~` with `(left open)` for one recorded with its baffle left open, `?` for one whose
/// basis was not recorded, none for one estimated from positions read throughout. The
/// intake report says which of a day's feeds counted at such an estimate, so a day at
/// 436 % of its allowance can be read. Before, every line read `est 3259.5 g`.
#[test]
fn the_reports_mark_what_kind_of_number_an_estimate_is() {
    use plc::events::FeedOutcome;
    use plc::ledger::{EstimateBasis, FeedResult};
    let (_dir, p, mut s) = new_ledger(0);
    let t = at("2026-03-10T07:00");
    let feeds = [
        (1, Some(EstimateBasis::Positions), Some(0.0), 300.0),
        (2, Some(EstimateBasis::UpperBound), Some(18_415.0), 3259.5),
        (3, Some(EstimateBasis::LeftOpen), Some(320.0), 410.0),
        (4, None, None, 280.0),
    ];
    for (id, basis, unread_ms, g) in feeds {
        let at_ms = t + id as i64 * 60_000;
        s.record_intent(&intent(id, 236, 300.0, at_ms)).unwrap();
        s.record_result(&FeedResult {
            outcome: FeedOutcome::Interrupted,
            basis,
            unread_ms,
            ..result(id, g, None, at_ms + 1500)
        })
        .unwrap();
    }
    s.record_intent(&intent(5, 236, 450.0, t + 600_000))
        .unwrap();
    s.recover_open_feeds(|i| i.predicted_g, t + 900_000)
        .unwrap();
    drop(s);

    let text = run(&p, &["feeds"]).unwrap();
    let line = |id: u64| {
        text.lines()
            .find(|l| l.starts_with(&format!("#{id} ")))
            .unwrap_or_else(|| panic!("no feed #{id} in {text}"))
    };
    assert!(line(1).contains("est     300.0 g"), "{text}");
    assert!(!line(1).contains("upper bound"), "{text}");
    assert!(
        line(2).contains("est ≤  3259.5 g  (upper bound, position unread 18415 ms)"),
        "{text}"
    );
    assert!(
        line(3).contains("est ~   410.0 g  (left open, position unread 320 ms)"),
        "{text}"
    );
    assert!(line(4).contains("est ?   280.0 g"), "{text}");
    assert!(line(5).contains("est ~   450.0 g  (plan)"), "{text}");
    let rows: serde_json::Value =
        serde_json::from_str(&run(&p, &["feeds", "--json"]).unwrap()).unwrap();
    assert_eq!(rows[1]["estimate_basis"], "upper_bound");
    assert_eq!(rows[1]["unread_ms"], 18_415.0);
    assert!(rows[3]["estimate_basis"].is_null(), "{rows}");
    assert_eq!(rows[4]["estimate_basis"], "planned");
    let csv = run(&p, &["feeds", "--csv"]).unwrap();
    assert!(
        csv.lines().next().unwrap().contains("estimate_basis"),
        "{csv}"
    );
    assert!(csv.contains("upper_bound"), "{csv}");

    let day = ["intake", "--from", "2026-03-10", "--to", "2026-03-10"];
    let text = run(&p, &[&day[..], &["--tag", "236"]].concat()).unwrap();
    assert!(
        text.contains("(includes estimates: 1 upper bound, 1 left open, 1 planned)"),
        "{text}"
    );
    let json = run(&p, &[&day[..], &["--tag", "236", "--json"]].concat()).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v[0]["upper_bound_feeds"], 1, "{json}");
    assert_eq!(v[0]["planned_feeds"], 1, "{json}");
}

/// `report roster`: every animal the ledger holds, with its ration (as the latest start
/// gave it), its daily allowance (explicit, or from the dry-matter table, as the policy
/// works it out) and its roster dates in the station's zone; one removed from the file
/// too, with when; a tag alone; text, JSON and CSV.
#[test]
fn roster_report_lists_each_animal_with_its_ration_allowance_and_dates() {
    let since = at("2026-03-01T08:00");
    let (_d, p, mut s) = new_ledger(since);
    let mut cfg = common::config();
    cfg.animals[0].ration_g = Some(450.0);
    s.seed_roster(&cfg.animals[..1], at("2026-03-02T09:30"))
        .unwrap();
    drop(s);
    let rows: serde_json::Value =
        serde_json::from_str(&run(&p, &["roster", "--json"]).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    let (ewe, lamb) = (&rows[0], &rows[1]);
    assert_eq!(
        (ewe["tag"].as_u64(), ewe["ration_g"].as_f64()),
        (Some(236), Some(450.0))
    );
    assert_eq!(ewe["daily_allowance_g"], 1000.0);
    assert_eq!(ewe["allowance_from"], "explicit");
    assert_eq!(ewe["since_local"], "2026-03-01T08:00:00.000+08:00");
    assert!(ewe["removed_local"].is_null());
    // The lamb: no longer in the file since the second start; its allowance as the policy
    // computes it from the table (15.2 kg early weaned lamb).
    let rules = cfg.rules().unwrap();
    let lamb_entry = SqliteStore::open_read_only(&p).unwrap().roster().unwrap()[1].clone();
    let want = rules.daily_allowance_g(&lamb_entry);
    assert!(want > 0.0);
    assert_eq!(lamb["daily_allowance_g"].as_f64(), Some(want));
    assert_eq!(lamb["allowance_from"], "dry_matter_table");
    assert!(lamb["ration_g"].is_null(), "not known: never given one");
    assert_eq!(lamb["removed_local"], "2026-03-02T09:30:00.000+08:00");

    let text = run(&p, &["roster"]).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2, "{text}");
    assert!(
        lines[0].starts_with("236 ")
            && lines[0].contains("ration  450.0 g")
            && lines[0].contains("allowance  1000.0 g/day (explicit)"),
        "{text}"
    );
    assert!(
        lines[1].contains("ration ?") && lines[1].contains("removed 2026-03-02T09:30"),
        "{text}"
    );
    let csv = run(&p, &["roster", "--csv", "--tag", "300"]).unwrap();
    let mut csv_lines = csv.lines();
    assert!(
        csv_lines
            .next()
            .unwrap()
            .starts_with("tag,name,class,stage")
    );
    assert!(csv_lines.next().unwrap().starts_with("300,lamb-300,lamb,"));
    assert_eq!(csv_lines.next(), None);
}

/// The feeding day now under the test ledger's rules (Asia/Shanghai, 04:00 reset).
fn today() -> jiff::civil::Date {
    common::config()
        .rules()
        .unwrap()
        .feeding_day(jiff::Timestamp::now().as_millisecond())
}

/// `--to` defaults to today, so a `--from` after today without `--to` is refused as the
/// request written out (`--to` today) is, naming both days, by every report with a range.
/// Before, `intake` printed a row per animal for days that had not come (0 feeds, 0 g of
/// the allowance) and `feeds` and `accuracy` an empty report. `--from` today still reports.
#[test]
fn a_from_after_today_without_to_is_refused_as_with_to_today() {
    let (_d, p) = ledger();
    let before = today();
    let ahead = before.checked_add(jiff::Span::new().days(10)).unwrap();
    let ahead = ahead.to_string();
    for report in ["feeds", "intake", "accuracy"] {
        let e = run(&p, &[report, "--from", &ahead])
            .unwrap_err()
            .to_string();
        let after = today();
        assert!(
            [before, after].iter().any(|t| e.contains(&format!(
                "--from {ahead} is after --to {t}: --to defaults to today"
            ))),
            "{report}: {e}"
        );
        let written_out = [report, "--from", &ahead, "--to", &after.to_string()];
        let e = run(&p, &written_out).unwrap_err().to_string();
        assert!(e.contains(&format!("--from {ahead} is after --to")), "{e}");
    }
    let now = today();
    let t = now.to_string();
    let rows: serde_json::Value =
        serde_json::from_str(&run(&p, &["intake", "--from", &t, "--json"]).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2, "both animals today: {rows:?}");
    assert!(rows.iter().all(|r| r["day"] == t.as_str()), "{rows:?}");
    // An explicit --to after today is taken as given.
    let to = now.tomorrow().unwrap().to_string();
    assert!(run(&p, &["feeds", "--from", &t, "--to", &to]).is_ok());
}

/// `--tag` for a tag no animal on the roster has and no feed in the ledger has is refused,
/// by every report; before, each printed an empty report (text: nothing at all) as if the
/// animal had not been fed. An animal removed from the roster with feeds in the ledger still
/// reports, and so does a tag with feeds that was never on the roster.
#[test]
fn a_tag_unknown_to_the_roster_and_the_ledger_is_refused() {
    let (_d, p, mut s) = new_ledger(at("2026-03-01T08:00"));
    s.record_intent(&intent(1, 300, 200.0, at("2026-03-10T07:00")))
        .unwrap();
    s.record_result(&result(1, 200.0, Some(201.0), at("2026-03-10T07:01")))
        .unwrap();
    s.record_intent(&intent(2, 555, 100.0, at("2026-03-10T07:10")))
        .unwrap();
    s.record_result(&result(2, 100.0, Some(99.0), at("2026-03-10T07:11")))
        .unwrap();
    // The lamb (300) leaves the station file: removed from the roster, its feed kept.
    let cfg = common::config();
    s.seed_roster(&cfg.animals[..1], at("2026-03-11T09:00"))
        .unwrap();
    drop(s);
    let day = ["--from", "2026-03-10", "--to", "2026-03-10"];
    for report in ["feeds", "intake", "accuracy", "roster"] {
        let mut args = vec![report, "--tag", "999"];
        if report != "roster" {
            args.extend_from_slice(&day);
        }
        let e = run(&p, &args).unwrap_err().to_string();
        assert!(
            e.contains("no animal with tag 999 on the roster or in the ledger"),
            "{report}: {e}"
        );
    }
    let feeds = run(&p, &["feeds", "--tag", "300", "--json"]).unwrap();
    let feeds: serde_json::Value = serde_json::from_str(&feeds).unwrap();
    assert_eq!(feeds.as_array().unwrap().len(), 1, "{feeds}");
    let intake = run(
        &p,
        &[&["intake", "--tag", "300", "--json"][..], &day].concat(),
    )
    .unwrap();
    let intake: serde_json::Value = serde_json::from_str(&intake).unwrap();
    assert_eq!(intake.as_array().unwrap().len(), 1, "{intake}");
    assert!((intake[0]["fed_g"].as_f64().unwrap() - 201.0).abs() < 1e-9);
    let roster = run(&p, &["roster", "--tag", "300"]).unwrap();
    assert!(roster.contains("removed"), "{roster}");
    let never_on_roster = run(&p, &["feeds", "--tag", "555", "--json"]).unwrap();
    let never_on_roster: serde_json::Value = serde_json::from_str(&never_on_roster).unwrap();
    assert_eq!(never_on_roster.as_array().unwrap().len(), 1);
}

/// Feeds dated after today (a clock that ran a year ahead) that the default `--to`, today,
/// leaves out are named on the notes' stream (stderr), by every report on feeding days:
/// how many, their days, the `--to` that includes them and `ledger future`. Before, the
/// intake report left them out without a word (1.45 kg of the review's feeds), and the
/// feeds and accuracy reports read past today though their `--to` defaulted to it. No note
/// when `--to` is given; `--tag` counts that tag's only.
#[test]
fn feeds_the_default_to_leaves_out_are_named_on_stderr() {
    let (_d, p, mut s) = new_ledger(0);
    let year_ahead = jiff::Timestamp::now().as_millisecond() + 365 * 86_400_000;
    let feeds = [
        (1, 236, at("2026-03-10T07:00")),
        (2, 236, year_ahead),
        (3, 300, year_ahead + 60_000),
        (4, 236, year_ahead + 120_000),
    ];
    for (id, tag, t) in feeds {
        s.record_intent(&intent(id, tag, 300.0, t)).unwrap();
        s.record_result(&result(id, 300.0, Some(301.0), t + 1500))
            .unwrap();
    }
    drop(s);
    let before = today();
    let all: serde_json::Value =
        serde_json::from_str(&run(&p, &["feeds", "--to", "2099-01-01", "--json"]).unwrap())
            .unwrap();
    let days: Vec<&str> = all.as_array().unwrap()[1..]
        .iter()
        .map(|f| f["feeding_day"].as_str().unwrap())
        .collect();
    let (first, last) = (days[0], days[2]);
    for report in ["feeds", "intake", "accuracy"] {
        let (out, notes) = run_with_notes(&p, &[report, "--json"]).unwrap();
        let after = today();
        assert!(
            [before, after].iter().any(|t| notes.contains(&format!(
                "note: 3 feeds dated after today, {t} ({first} .. {last}), are not in this \
                 report: --to defaults to today (--to {last} includes them)"
            ))) && notes.contains("see `feedstation ledger future`"),
            "{report}: {notes:?}"
        );
        assert_eq!(notes.lines().count(), 1, "{report}: {notes:?}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        match report {
            "feeds" => assert_eq!(v.as_array().unwrap().len(), 1, "{v}"),
            "intake" => assert!(
                v.as_array().unwrap().iter().all(|r| r["day"] != first),
                "{v}"
            ),
            _ => assert_eq!(v["groups"][0]["mass_g"]["n"], 1, "{v}"),
        }
        // The user chose the days: no note.
        let (_, notes) = run_with_notes(&p, &[report, "--to", &after.to_string()]).unwrap();
        assert_eq!(notes, "", "{report} with --to");
        let (_, notes) = run_with_notes(&p, &[report, "--to", last]).unwrap();
        assert_eq!(notes, "", "{report} with --to {last}");
    }
    let (_, notes) = run_with_notes(&p, &["feeds", "--tag", "300"]).unwrap();
    assert!(
        notes.starts_with("note: 1 feed of tag 300 dated after today")
            && notes.contains("), is not in this report")
            && notes.contains("includes it)"),
        "{notes:?}"
    );
    // With no feed after today, nothing.
    let (_, notes) = run_with_notes(
        &p,
        &["feeds", "--from", "2026-03-10", "--tag", "236", "--json"],
    )
    .unwrap();
    assert!(notes.contains("2 feeds of tag 236"), "{notes:?}");
    let (_d2, q) = ledger();
    for report in ["feeds", "intake", "accuracy"] {
        assert_eq!(run_with_notes(&q, &[report]).unwrap().1, "", "{report}");
    }
}

/// `report accuracy --by tag` for an animal whose feeds had different targets (the
/// review's ram: 700 g, then 539 g when the allowance trimmed the second feed) prints the
/// range of its targets, not their mean (619.5 g, a target no feed had), and no SD of the
/// mass (± 111.4 g, the spread between the targets); the error in grams, each feed against
/// its own target, is shown for every group, in text, JSON and CSV alike. A group of one
/// target keeps its target and its mass SD, which equals that error's SD.
#[test]
fn accuracy_by_tag_with_mixed_targets_shows_their_range_and_the_error_in_grams() {
    let (_dir, p, s) = new_ledger(0);
    let feeds = [
        (1, 477, 700.0, 696.3),
        (2, 477, 539.0, 538.7),
        (3, 236, 450.0, 451.0),
        (4, 236, 450.0, 448.0),
    ];
    record_measured(s, &feeds);
    let to = ["--to", "2026-03-10"];
    let text = run(&p, &[&["accuracy"][..], &to].concat()).unwrap();
    let ram = text.lines().find(|l| l.starts_with("tag 477")).unwrap();
    let ewe = text.lines().find(|l| l.starts_with("tag 236")).unwrap();
    assert!(
        ram.contains("539.0-700.0") && !ram.contains("619.5") && !ram.contains("111.4"),
        "{text}"
    );
    // M − M0: -3.7 and -0.3 g, mean -2.00, SD 2.404; the mass's SD is not shown.
    assert!(
        ram.contains("617.50 ± -") && ram.contains("-2.00 ± 2.404"),
        "{text}"
    );
    assert!(
        ewe.contains("450.0") && ewe.contains("449.50 ± 2.121"),
        "{text}"
    );
    assert!(ewe.contains("-0.50 ± 2.121"), "{text}");
    assert!(
        text.contains("tag 477: targets from 539.0 to 700.0 g")
            && text.contains("no SD of the mass"),
        "{text}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&run(&p, &[&["accuracy", "--json"][..], &to].concat()).unwrap())
            .unwrap();
    let g = |label: &str| {
        v["groups"]
            .as_array()
            .unwrap()
            .iter()
            .find(|g| g["label"] == label)
            .unwrap()
            .clone()
    };
    let (ram, ewe) = (g("tag 477"), g("tag 236"));
    assert!(ram["target_g"].is_null(), "{ram}");
    assert_eq!(
        (ram["target_min_g"].as_f64(), ram["target_max_g"].as_f64()),
        (Some(539.0), Some(700.0))
    );
    assert!(ram["mass_g"]["sd"].is_null(), "{ram}");
    assert!((ram["mass_g"]["mean"].as_f64().unwrap() - 617.5).abs() < 1e-9);
    assert!(
        (ram["error_g"]["mean"].as_f64().unwrap() + 2.0).abs() < 1e-9,
        "{ram}"
    );
    assert!(
        (ram["error_g"]["sd"].as_f64().unwrap() - 2.4042).abs() < 1e-4,
        "{ram}"
    );
    assert_eq!(ewe["target_g"], 450.0, "{ewe}");
    assert_eq!(ewe["mass_g"]["sd"], ewe["error_g"]["sd"], "{ewe}");
    let csv = run(&p, &[&["accuracy", "--csv"][..], &to].concat()).unwrap();
    let mut r = csv::Reader::from_reader(csv.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| {
        h.iter()
            .position(|c| c == name)
            .unwrap_or_else(|| panic!("no {name} in {csv}"))
    };
    let recs: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    let ram = recs.iter().find(|r| &r[0] == "tag 477").unwrap();
    assert_eq!(
        (&ram[col("target_g")], &ram[col("sd_g")]),
        ("", ""),
        "{csv}"
    );
    assert_eq!(
        (&ram[col("target_min_g")], &ram[col("target_max_g")]),
        ("539", "700"),
        "{csv}"
    );
    assert!(ram[col("error_g_sd")].starts_with("2.404"), "{csv}");
    let ewe = recs.iter().find(|r| &r[0] == "tag 236").unwrap();
    assert_eq!(&ewe[col("target_g")], "450", "{csv}");
    assert_eq!(ewe[col("sd_g")], ewe[col("error_g_sd")], "{csv}");
}
