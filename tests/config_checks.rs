//! The station file's check refuses settings that would make the station misbehave or never
//! feed, each problem as file:line:column: field: message (review of session 49, F1-F11): a
//! closed tolerance that hides an open baffle from the watchdog, openings the pulse
//! resolution cannot command, rations the program's own plan refuses, time-outs shorter
//! than the motions, tags the reader cannot deliver, unbounded learning and link-loss
//! settings, rate-table errors on one line each; and it does not refuse a real station for
//! the simulated plant it does not run.

mod common;

use feedstation::config::{self, ConfigError, Loaded, SIM_TOML};
use feedstation::sim::Lockstep;
use plant::ScriptAction;
use plc::events::EventKind;
use std::path::{Path, PathBuf};

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config")
}

fn station_toml() -> String {
    std::fs::read_to_string(shipped().join("station.toml")).unwrap()
}

fn edit(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from:?} not in the text");
    text.replacen(from, to, 1)
}

/// 1-based line and column (characters) of the first `needle` in `text`, at `value`'s start
/// within it.
fn at(text: &str, needle: &str, value: &str) -> (usize, usize) {
    let off = text
        .find(needle)
        .unwrap_or_else(|| panic!("{needle:?} not in the text"))
        + needle.find(value).unwrap();
    let line_start = text[..off].rfind('\n').map_or(0, |i| i + 1);
    (
        text[..off].matches('\n').count() + 1,
        text[line_start..off].chars().count() + 1,
    )
}

fn refused(text: &str, origin: &str, base: Option<&Path>) -> ConfigError {
    match config::parse(text, origin, base) {
        Ok(_) => panic!("{origin}: accepted"),
        Err(e) => e,
    }
}

/// The one problem of `e` at `field`, asserting its location and that the whole error is
/// one line per problem.
fn problem_at<'a>(e: &'a ConfigError, field: &str, line_col: (usize, usize)) -> &'a str {
    let hits: Vec<_> = e.problems.iter().filter(|p| p.field == field).collect();
    assert_eq!(hits.len(), 1, "{field}: {e}");
    let p = hits[0];
    assert_eq!((p.line, p.column), line_col, "{field}: {e}");
    assert_eq!(e.to_string().lines().count(), e.problems.len(), "{e}");
    assert!(!p.message.contains('\n'), "{e}");
    &p.message
}

fn fields(e: &ConfigError) -> Vec<&str> {
    e.problems.iter().map(|p| p.field.as_str()).collect()
}

/// F1. A closed tolerance of 30 mm (a value in pulses) made the watchdog count a baffle held
/// at 28 mm as closed; it is refused, as is one below half a pulse. 1 mm is accepted.
#[test]
fn a_closed_tolerance_near_an_opening_or_below_half_a_pulse_is_refused() {
    let text = edit(
        SIM_TOML,
        "closed_tolerance_mm = 0.2",
        "closed_tolerance_mm = 30.0",
    );
    let e = refused(&text, "tol.toml", None);
    assert_eq!(fields(&e), ["servo.closed_tolerance_mm"], "{e}");
    let m = problem_at(
        &e,
        "servo.closed_tolerance_mm",
        at(&text, "closed_tolerance_mm = 30.0", "30"),
    );
    assert!(
        m.contains("30 mm is more than 1 mm") && m.contains("maximum-open-time watchdog"),
        "{m}"
    );
    assert!(
        e.to_string()
            .starts_with(&format!("tol.toml:{}:", at(&text, "closed_tol", "c").0)),
        "{e}"
    );
    // At 1 pulse per mm, 0.2 mm is less than half a pulse.
    let text = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 1.0");
    let e = refused(&text, "p.toml", None);
    assert_eq!(fields(&e), ["servo.closed_tolerance_mm"], "{e}");
    assert!(
        e.problems[0]
            .message
            .contains("less than half a drive pulse (0.5 mm"),
        "{e}"
    );
    let ok = edit(
        SIM_TOML,
        "closed_tolerance_mm = 0.2",
        "closed_tolerance_mm = 1.0",
    );
    config::parse(&ok, "ok.toml", None).unwrap();
}

/// F2. At 0.1 pulses/mm the 28 mm openings are commanded as 3 pulses = 30 mm (29 % over);
/// refused at `servo.pulses_per_mm` with the profile, the pulses and the error. A gearing
/// whose positions or speeds overflow the drive's integers is refused too; 4.1 pulses/mm
/// (28 mm within 0.049 mm) is accepted.
#[test]
fn an_opening_the_pulse_resolution_cannot_command_is_refused() {
    let text = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 0.1");
    let e = refused(&text, "coarse.toml", None);
    let at_ppm = at(&text, "pulses_per_mm = 0.1", "0.1");
    let coarse: Vec<_> = e
        .problems
        .iter()
        .filter(|p| p.field == "servo.pulses_per_mm")
        .collect();
    // Lamb and Ewe (28 mm); the Ram's 30 mm is 3 pulses exactly.
    assert_eq!(coarse.len(), 2, "{e}");
    assert_eq!((coarse[0].line, coarse[0].column), at_ppm, "{e}");
    assert!(
        coarse[0].message.contains(
            "the opening of profile \"Lamb\" (28 mm above it), 28 mm, is commanded as 3 pulses \
             = 30 mm, 2.000 mm off (at most 0.05 mm"
        ),
        "{e}"
    );
    let text = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 1e8");
    let e = refused(&text, "fine.toml", None);
    assert!(
        e.problems[0].field == "servo.pulses_per_mm"
            && e.problems[0]
                .message
                .contains("more than a drive position holds (2147483647)"),
        "{e}"
    );
    let text = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 5e7");
    let e = refused(&text, "fast.toml", None);
    let m = problem_at(
        &e,
        "servo.speed_mm_per_s",
        at(&text, "\nspeed_mm_per_s = 200.0", "200"),
    );
    assert!(
        m.contains("more than the drive command holds (4294967295)"),
        "{m}"
    );
    assert!(fields(&e).contains(&"servo.accel_mm_per_s2"), "{e}");
    let ok = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 4.1");
    config::parse(&ok, "ok.toml", None).unwrap();
    let text = edit(SIM_TOML, "pulses_per_mm = 100.0", "pulses_per_mm = 3.7");
    assert!(fields(&refused(&text, "r.toml", None)).contains(&"servo.pulses_per_mm"));
}

/// F3. Rations the program refuses at every visit (`RationNotFeasible`) are refused at the
/// animal's `ration_g` with the program's own reason: below the stroke mass, a hold beyond
/// `max_open_ms`, a profile rate in kg/s, a servo speed in m/s.
#[test]
fn a_ration_the_program_can_never_feed_is_refused_at_the_animal() {
    let jsonl = common::on_jsonl(SIM_TOML);
    let cases = [
        (
            edit(&jsonl, "ration_g = 300.0", "ration_g = 60.0"),
            "ration_g = 60.0",
            "60 g for \"lamb-300\" (profile \"Lamb\": class A at 28 mm, 604.0 g/s; servo 200 \
             mm/s, 4000 mm/s²; max_open_ms 5000): ration 60.0 g is below the",
        ),
        (
            edit(&jsonl, "ration_g = 300.0", "ration_g = 5000.0"),
            "ration_g = 5000.0",
            "more than the maximum open time 5000 ms less 100 ms",
        ),
        (
            edit(SIM_TOML, "rate_g_per_s = 604.0", "rate_g_per_s = 0.604"),
            "ration_g = 300.0",
            "class A at 28 mm, 0.6 g/s",
        ),
        (
            edit(SIM_TOML, "speed_mm_per_s = 200.0", "speed_mm_per_s = 0.2"),
            "ration_g = 300.0",
            "servo 0.2 mm/s",
        ),
    ];
    for (text, line, want) in cases {
        let e = refused(&text, "r.toml", None);
        // At the value: "ration_g = " is 11 characters.
        let m = problem_at(&e, "animal[0].ration_g", at(&text, line, &line[11..]));
        assert!(
            m.contains(want) && m.contains("at every visit"),
            "{want}: {e}"
        );
    }
}

/// F3: the check's reason is the program's own (one planning function): the same ration
/// given to the running program after the load is refused at the visit with the reason the
/// check gives.
#[test]
fn the_ration_check_gives_the_reason_the_program_gives_at_the_visit() {
    let jsonl = common::on_jsonl(SIM_TOML);
    let bad = edit(&jsonl, "ration_g = 300.0", "ration_g = 60.0");
    let e = refused(&bad, "r.toml", None);
    let checked = e.problems[0].message.clone();
    let mut l: Loaded = config::parse(&jsonl, "r.toml", None).unwrap();
    l.config.plant.first_arrival_s = Some(1e9);
    l.config.roster[0].ration_g = 60.0;
    let mut s = Lockstep::new(&l).expect("station builds");
    assert!(s.run_until(5.0, |s| s.state() == "idle"), "{}", s.state());
    s.plant.apply(ScriptAction::ArriveNow);
    s.run_for(2.0);
    let reason = s
        .events
        .iter()
        .find_map(|e| match &e.kind {
            EventKind::RationNotFeasible { reason, .. } => Some(reason.clone()),
            _ => None,
        })
        .expect("refused at the visit");
    assert!(checked.contains(&reason), "{checked} / {reason}");
}

/// F4. A move time-out shorter than the longest move, and a homing time-out shorter than a
/// reference run from the top of the travel, are refused with the least accepted value.
#[test]
fn time_outs_shorter_than_their_motions_are_refused() {
    // travel 0-38 mm at 200 mm/s and 4000 mm/s²: 240 ms; 1.5 x 240 + 200 = 560 ms.
    let text = edit(
        SIM_TOML,
        "move_timeout_ms = 1000.0",
        "move_timeout_ms = 100.0",
    );
    let e = refused(&text, "mto.toml", None);
    assert_eq!(fields(&e), ["servo.move_timeout_ms"], "{e}");
    let m = problem_at(
        &e,
        "servo.move_timeout_ms",
        at(&text, "move_timeout_ms = 100.0", "100"),
    );
    assert!(
        m.contains("the longest move, 240 ms") && m.contains("at least 560 ms"),
        "{m}"
    );
    config::parse(
        &edit(
            SIM_TOML,
            "move_timeout_ms = 1000.0",
            "move_timeout_ms = 560.0",
        ),
        "ok.toml",
        None,
    )
    .unwrap();
    // 38 mm at 10 mm/s: 3.8 s; 1.5 x 3800 + 200 = 5900 ms.
    let text = edit(
        SIM_TOML,
        "homing_timeout_ms = 10000.0",
        "homing_timeout_ms = 5000.0",
    );
    let e = refused(&text, "hto.toml", None);
    let m = problem_at(
        &e,
        "servo.homing_timeout_ms",
        at(&text, "homing_timeout_ms = 5000.0", "5000"),
    );
    assert!(
        m.contains("3800 ms") && m.contains("at least 5900 ms"),
        "{m}"
    );
    config::parse(
        &edit(
            SIM_TOML,
            "homing_timeout_ms = 10000.0",
            "homing_timeout_ms = 5900.0",
        ),
        "ok.toml",
        None,
    )
    .unwrap();
}

/// The shipped station with `rates_file` naming `table` (written into a temporary
/// directory), edited by `more`.
fn station_with_rates(table: &str, more: impl Fn(String) -> String) -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("r.toml"), table).unwrap();
    let st = edit(
        &station_toml(),
        "rates_file = \"rates-paper.toml\"",
        "rates_file = \"r.toml\"",
    );
    (dir, more(st))
}

/// F5. A bus station whose own rate table has a class the simulated plant's lacks is
/// accepted (checked against its own table); `Loaded::check_plant` refuses it for a command
/// that builds the plant, and the same file with `io = "sim"` is refused at the profile.
#[test]
fn a_bus_station_with_its_own_class_is_checked_against_its_own_table_only() {
    let table = format!(
        "{}\n[[entry]]\nclass = \"D\"\nslope_deg = 63.0\nbaffle_mm = 26.0\nrate_g_per_s = 500.0\n\n\
         [[entry]]\nclass = \"D\"\nslope_deg = 63.0\nbaffle_mm = 30.0\nrate_g_per_s = 700.0\n",
        rates::PAPER_TOML
    );
    let (dir, st) = station_with_rates(&table, |t| {
        edit(&t, "pellet_class = \"C\"", "pellet_class = \"D\"")
    });
    let l = config::parse(&st, "st.toml", Some(dir.path())).unwrap_or_else(|e| panic!("{e}"));
    let e = l.check_plant().unwrap_err();
    let (line, col) = at(&st, "pellet_class = \"D\"", "\"D\"");
    assert_eq!(
        e.to_string(),
        format!(
            "st.toml:{line}:{col}: profile[2].pellet_class: class D (profile \"Ram\") is not in \
             the plant's rate table (the paper's table; it has A, B, C)"
        )
    );
    let sim = edit(&st, "io = \"bus\"", "io = \"sim\"");
    let e = refused(&sim, "st.toml", Some(dir.path()));
    assert_eq!(fields(&e), ["profile[2].pellet_class"], "{e}");
    // A class neither table has is refused at the profile for the station's own table.
    let (dir, st) = station_with_rates(rates::PAPER_TOML, |t| {
        edit(&t, "pellet_class = \"C\"", "pellet_class = \"Z\"")
    });
    let e = refused(&st, "st.toml", Some(dir.path()));
    assert_eq!(fields(&e), ["profile[2].pellet_class"], "{e}");
    assert!(e.problems[0].message.contains("class Z"), "{e}");
}

/// F6. A type error in the rate table is one line with the rate file's line, column and
/// field (it was toml's five-line excerpt); every bad entry is a problem of its own.
#[test]
fn a_rate_table_error_is_one_line_per_problem_with_its_place() {
    let bad = edit(
        rates::PAPER_TOML,
        "rate_g_per_s = 625.3",
        "rate_g_per_s = \"625.3\"",
    );
    let (dir, st) = station_with_rates(&bad, |t| t);
    let e = refused(&st, "st.toml", Some(dir.path()));
    assert_eq!(e.to_string().lines().count(), 1, "{e}");
    let (line, col) = at(&st, "rates_file = \"r.toml\"", "\"");
    let r = dir.path().join("r.toml");
    assert_eq!(
        e.to_string(),
        format!(
            "st.toml:{line}:{col}: feed.rates_file: {}:26:16: entry[1].rate_g_per_s: invalid \
             type: string \"625.3\", expected f64",
            r.display()
        )
    );
    let two = edit(
        &edit(
            rates::PAPER_TOML,
            "rate_g_per_s = 625.3",
            "rate_g_per_s = -1.0",
        ),
        "rate_g_per_s = 785.1",
        "rate_g_per_s = nan",
    );
    let (dir, st) = station_with_rates(&two, |t| t);
    let e = refused(&st, "st.toml", Some(dir.path()));
    assert_eq!(fields(&e), ["feed.rates_file", "feed.rates_file"], "{e}");
    assert_eq!(e.to_string().lines().count(), 2, "{e}");
    assert!(
        e.problems[0]
            .message
            .contains("rate table entry 2 (class A, baffle 28 mm)")
            && e.problems[1]
                .message
                .contains("rate table entry 3 (class A, baffle 30 mm)"),
        "{e}"
    );
}

/// F7. A clogged entry above flowing ones is refused at the table, naming the entry and the
/// contradiction (it read "no flowing entry for class A").
#[test]
fn a_clog_above_flowing_openings_is_refused_naming_the_entry() {
    let table = format!(
        "{}\n[[entry]]\nclass = \"A\"\nslope_deg = 63.0\nbaffle_mm = 32.0\nrate_g_per_s = 0.0\nclogged = true\n",
        rates::PAPER_TOML
    );
    let (dir, st) = station_with_rates(&table, |t| t);
    let e = refused(&st, "st.toml", Some(dir.path()));
    assert_eq!(fields(&e), ["feed.rates_file"], "{e}");
    let m = &e.problems[0].message;
    assert!(
        m.contains(
            "rate table entry 10 (class A, baffle 32 mm): clogged at 32 mm, above flowing \
                    openings of class A at 63 deg (26, 28, 30 mm)"
        ),
        "{m}"
    );
}

/// F8. A roster tag the reader's frame cannot carry is refused at the animal's tag: 48 bits
/// for the seed frame (the simulated plant, `bus.reader.profile = "seed_xor"`); for FDX-B a
/// country code 1..=999 and a national id in 1..2^38.
#[test]
fn a_tag_the_reader_cannot_carry_is_refused() {
    let big = (1u64 << 48) + 300;
    let text = SIM_TOML.replace("tag = 300\n", &format!("tag = {big}\n"));
    let e = refused(&text, "tag.toml", None);
    assert_eq!(fields(&e), ["animal[0].tag"], "{e}");
    let m = problem_at(&e, "animal[0].tag", at(&text, &format!("tag = {big}"), "2"));
    assert!(
        m.contains("does not fit the seed reader frame's 48 bits") && m.contains("read as 300"),
        "{m}"
    );
    let largest = (1u64 << 48) - 1;
    config::parse(
        &SIM_TOML.replace("tag = 300\n", &format!("tag = {largest}\n")),
        "ok.toml",
        None,
    )
    .unwrap();
    // FDX-B on the bus: 300 has country 0; 826 000 000 000 300 is a UK tag.
    let fdx = edit(
        &station_toml(),
        "profile = \"seed_xor\"",
        "profile = \"fdx_b\"",
    );
    let fdx = edit(&fdx, "tag_check = \"seed_xor\"", "tag_check = \"plain\"");
    let e = refused(&fdx, "fdx.toml", Some(&shipped()));
    assert_eq!(
        fields(&e),
        ["animal[0].tag", "animal[1].tag", "animal[2].tag"],
        "{e}"
    );
    assert!(e.problems[0].message.contains("country code 0"), "{e}");
    let uk = fdx.replace("tag = 300\n", "tag = 826000000000300\n");
    let uk = uk.replace("tag = 236\n", "tag = 826274877906944\n"); // national id 2^38
    let e = refused(&uk, "fdx.toml", Some(&shipped()));
    assert_eq!(fields(&e), ["animal[1].tag", "animal[2].tag"], "{e}");
    assert!(
        e.problems[0].message.contains("national id 274877906944"),
        "{e}"
    );
}

/// F9. A `[[plant.animals]]` entry of a class the plant's table lacks is refused at its
/// `pellet_class` (the plant fed it at class A's rate).
#[test]
fn a_plant_animal_of_an_unknown_class_is_refused() {
    let text = format!("{SIM_TOML}\n[[plant.animals]]\ntag = 300\npellet_class = \"Z\"\n");
    let e = refused(&text, "pa.toml", None);
    let m = problem_at(
        &e,
        "plant.animals[0].pellet_class",
        at(&text, "pellet_class = \"Z\"", "\"Z\""),
    );
    assert!(
        m.contains("class Z (tag 300) is not in the plant's rate table") && m.contains("class A's"),
        "{m}"
    );
}

/// F10. Learning SDs whose squares overflow (1e200 %) made NaN learned factors; refused with
/// their bounds. The bounds themselves are accepted.
#[test]
fn learning_sds_beyond_their_bounds_are_refused() {
    for (field, key, bad, ok) in [
        (
            "feed.learning.prior_sd_pct",
            "prior_sd_pct",
            "1e200",
            "100.0",
        ),
        (
            "feed.learning.noise_sd_pct",
            "noise_sd_pct",
            "101.0",
            "100.0",
        ),
        (
            "feed.learning.drift_sd_pct",
            "drift_sd_pct",
            "1e200",
            "10.0",
        ),
    ] {
        let with = |v: &str| {
            edit(
                SIM_TOML,
                "slope_deg = 63.0\n",
                &format!("slope_deg = 63.0\n[feed.learning]\n{key} = {v}\n"),
            )
        };
        let text = with(bad);
        let e = refused(&text, "l.toml", None);
        assert_eq!(fields(&e), [field], "{e}");
        let m = problem_at(&e, field, at(&text, &format!("{key} = {bad}"), bad));
        assert!(m.contains("at most") || m.contains("within"), "{m}");
        config::parse(&with(ok), "ok.toml", None).unwrap_or_else(|e| panic!("{e}"));
    }
}

/// F11. A link-loss time of ten minutes (a dead I/O module, the e-stop's input, unnoticed
/// that long) is refused; 5 s is accepted.
#[test]
fn an_unbounded_comm_loss_time_is_refused() {
    let text = edit(SIM_TOML, "comm_loss_ms = 200.0", "comm_loss_ms = 600000.0");
    let e = refused(&text, "c.toml", None);
    let m = problem_at(
        &e,
        "safety.comm_loss_ms",
        at(&text, "comm_loss_ms = 600000.0", "6"),
    );
    assert!(m.contains("at most 5000 ms"), "{m}");
    config::parse(
        &edit(SIM_TOML, "comm_loss_ms = 200.0", "comm_loss_ms = 5000.0"),
        "ok.toml",
        None,
    )
    .unwrap();
}

/// The open-time watchdog had no upper bound: 1e300 ms (a value in the wrong unit) was
/// accepted and turned it off (review 52, finding 2). The repeat window and the learning
/// step likewise. Each is refused at its value, naming the limit; the limit is accepted.
#[test]
fn an_unbounded_open_time_repeat_window_or_learning_step_is_refused() {
    for (from, to, field, says, limit) in [
        (
            "max_open_ms = 5000.0",
            "max_open_ms = 1e300",
            "safety.max_open_ms",
            "at most 60000 ms",
            "max_open_ms = 60000.0",
        ),
        (
            "repeat_window_ms = 60000.0",
            "repeat_window_ms = 1e300",
            "acquisition.repeat_window_ms",
            "within 0..=86400000 ms",
            "repeat_window_ms = 86400000.0",
        ),
    ] {
        let text = edit(SIM_TOML, from, to);
        let e = refused(&text, "b.toml", None);
        assert_eq!(fields(&e), [field], "{e}");
        let m = problem_at(&e, field, at(&text, to, "1e300"));
        assert!(m.contains(says) && m.contains("got 1000000"), "{m}");
        config::parse(&edit(SIM_TOML, from, limit), "ok.toml", None).unwrap();
    }
    let text = edit(
        &station_toml(),
        "max_step_pct = 3.0 ",
        "max_step_pct = 500.0",
    );
    let e = refused(&text, "s.toml", Some(&shipped()));
    assert_eq!(fields(&e), ["feed.learning.max_step_pct"], "{e}");
    let m = problem_at(
        &e,
        "feed.learning.max_step_pct",
        at(&text, "max_step_pct = 500.0", "500"),
    );
    assert!(m.contains("at most 100 %"), "{m}");
}

/// The shipped station files still check out, with no plant problem kept.
#[test]
fn the_shipped_station_files_check_out() {
    for f in ["station.toml", "sim.toml", "bench-accuracy.toml"] {
        let l = config::load(&shipped().join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        l.check_plant().unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

/// Review s54 (1, 5, 11): slips a technician writing a station file makes, each refused at
/// its value with the field and a hint: jog and homing speeds in pulses/s (1000 was taken
/// as mm/s), a dry matter as a fraction, times in seconds for ms, a minimum meal in kg, bus
/// times in µs, a pellet class in the wrong case, a watchdog too short for the stuck-cell
/// check (said at safety.max_open_ms, not as "below -195 ms" at stuck_ms). Each one was
/// accepted (or said elsewhere) before.
#[test]
fn unit_slips_are_refused_at_their_value_with_a_hint() {
    let cases: [(&str, &str, &str, &str, &str); 15] = [
        (
            "jog_speed_mm_per_s = 10.0",
            "jog_speed_mm_per_s = 1000.0",
            "servo.jog_speed_mm_per_s",
            "1000.0",
            "(a value in pulses/s? 1000 pulses/s is 10 mm/s at 100 pulses/mm)",
        ),
        (
            "home_speed_mm_per_s = 10.0",
            "home_speed_mm_per_s = 1000.0",
            "servo.home_speed_mm_per_s",
            "1000.0",
            "above the feed speed servo.speed_mm_per_s (200 mm/s)",
        ),
        (
            "feed_dry_matter_pct = 92.7",
            "feed_dry_matter_pct = 0.927",
            "ledger.feed_dry_matter_pct",
            "0.927",
            "(a fraction? write 92.7)",
        ),
        (
            "tag_max_age_ms = 2000.0",
            "tag_max_age_ms = 2.0",
            "acquisition.tag_max_age_ms",
            "2.0",
            "(seconds? the value is in ms)",
        ),
        (
            "repeat_window_ms = 60000.0",
            "repeat_window_ms = 60.0",
            "acquisition.repeat_window_ms",
            "60.0",
            "0 (off) or at least 1000 ms (seconds?",
        ),
        (
            "stuck_ms = 250.0",
            "stuck_ms = 0.25",
            "feed.gravimetric.stuck_ms",
            "0.25",
            "at least 10 ms (10 scans of 1 ms, and at least 10 ms) (seconds?",
        ),
        (
            "settle_min_ms = 300.0",
            "settle_min_ms = 0.3",
            "feed.settle_min_ms",
            "0.3",
            "(seconds?",
        ),
        (
            "comm_loss_ms = 200.0",
            "comm_loss_ms = 0.2",
            "safety.comm_loss_ms",
            "0.2",
            "(seconds?",
        ),
        (
            "min_meal_g = 150.0",
            "min_meal_g = 0.15",
            "ledger.min_meal_g",
            "0.15",
            "(kilograms? write 150)",
        ),
        (
            "timeout_ms = 50 ",
            "timeout_ms = 50000 ",
            "bus.line[0].timeout_ms",
            "50000",
            "more than 10000 ms",
        ),
        (
            "poll_period_ms = 10 ",
            "poll_period_ms = 10000 ",
            "bus.servo.poll_period_ms",
            "10000",
            "not watched (µs? the value is in ms)",
        ),
        (
            "poll_period_ms = 50 ",
            "poll_period_ms = 50000 ",
            "bus.reader.poll_period_ms",
            "50000",
            "more than 5000 ms",
        ),
        (
            "pellet_class = \"C\"",
            "pellet_class = \"c\"",
            "profile[2].pellet_class",
            "\"c\"",
            "(classes are case-sensitive: \"C\"?)",
        ),
        (
            "max_open_ms = 5000.0",
            "max_open_ms = 5.0",
            "safety.max_open_ms",
            "5.0",
            "must be above 450 ms (a value in seconds?",
        ),
        ("backoff_max_ms = 2000", "backoff_max_ms = 2000", "", "", ""),
    ];
    let station = station_toml();
    // The shipped file itself checks (the last case changes nothing).
    config::parse(&station, "station.toml", Some(&shipped())).unwrap();
    for (from, to, field, value, hint) in cases {
        let text = edit(&station, from, to);
        if field.is_empty() {
            config::parse(&text, "s.toml", Some(&shipped())).unwrap();
            continue;
        }
        let e = refused(&text, "s.toml", Some(&shipped()));
        let m = problem_at(&e, field, at(&text, to.trim_end(), value));
        assert!(m.contains(hint), "{field}: {m}");
        // Only the watchdog's slip refuses more (every ration then exceeds it).
        if field != "safety.max_open_ms" {
            assert_eq!(fields(&e), [field], "{e}");
        } else {
            assert!(!fields(&e).contains(&"feed.gravimetric.stuck_ms"), "{e}");
        }
    }
    // A refused scan period is said once, not again as a floor of ten scans under every
    // time in ms.
    let text = edit(&station, "scan_period_ms = 1.0", "scan_period_ms = 1000.0");
    let e = refused(&text, "s.toml", Some(&shipped()));
    assert_eq!(fields(&e), ["station.scan_period_ms"], "{e}");
}

/// Review s57 (7): an explicit `daily_allowance_g` far above what the animal can eat (80 kg
/// a day for the 15.2 kg lamb) is refused at its value, naming the figure it was compared
/// with; before, the file checked out and the allowance limited nothing. The lamb's table
/// figure written out passes.
#[test]
fn an_allowance_the_animal_cannot_eat_is_refused_at_its_value() {
    let station = station_toml();
    let typo = edit(
        &station,
        "# daily_allowance_g = 800.0",
        "daily_allowance_g = 80000.0",
    );
    let e = refused(&typo, "s.toml", Some(&shipped()));
    assert_eq!(fields(&e), ["animal[0].daily_allowance_g"], "{e}");
    let m = problem_at(
        &e,
        "animal[0].daily_allowance_g",
        at(&typo, "daily_allowance_g = 80000.0", "80000.0"),
    );
    assert!(
        m.starts_with("80000 g is more than 1640 g, the most a sheep of 15.2 kg"),
        "{m}"
    );
    let normal = edit(
        &station,
        "# daily_allowance_g = 800.0",
        "daily_allowance_g = 800.0",
    );
    config::parse(&normal, "s.toml", Some(&shipped())).unwrap();
}

/// Review s54 (11): a station file written from scratch (the reviewer's chk/scratch.toml:
/// station name, io, state dir, ledger; a feed mode; one profile, one animal; a ledger zone
/// and one ledger animal) has every missing key of every table named in one `check` run,
/// each with its table and key. It took nine rounds, one key each.
#[test]
fn a_station_file_from_scratch_names_every_missing_key_at_once() {
    let text = r#"
[station]
name = "scratch"
io = "sim"
state_dir = "state"
ledger = "sqlite"

[feed]
mode = "timed"

[[profile]]
name = "Lamb"
pellet_class = "A"
baffle_mm = 28.0

[[animal]]
tag = 300
name = "lamb-300"
profile = "Lamb"
ration_g = 300.0

[ledger]
time_zone = "UTC"

[[ledger.animal]]
tag = 300
name = "lamb-300"
class = "lamb"
stage = "early_weaned_lamb"
body_weight_kg = 15.2
profile = "Lamb"
"#;
    let e = refused(text, "scratch.toml", None);
    let got = e.to_string();
    let want = [
        ("", "missing field `servo` (required in the file)"),
        ("", "missing field `acquisition` (required in the file)"),
        ("", "missing field `safety` (required in the file)"),
        ("station.scan_period_ms", "(required in [station])"),
        ("feed.slope_deg", "(required in [feed])"),
        ("ledger.path", "(required in [ledger])"),
        ("ledger.day_reset_local", "(required in [ledger])"),
        ("ledger.min_meal_g", "(required in [ledger])"),
    ];
    assert_eq!(e.problems.len(), want.len(), "{got}");
    for (field, says) in want {
        assert!(
            e.problems
                .iter()
                .any(|p| p.field == field && p.message.contains(says)),
            "{field} {says}: {got}"
        );
    }
    // Each at its table's header (the whole file's at 1:1).
    let line = |l: &str| text.lines().position(|x| x == l).unwrap() + 1;
    for p in &e.problems {
        let want = match p.field.split('.').next().unwrap() {
            "" => 1,
            "station" => line("[station]"),
            "feed" => line("[feed]"),
            _ => line("[ledger]"),
        };
        assert_eq!(p.line, want, "{p}");
    }
    // The same file with one roster (no [[ledger.animal]], the [[animal]] the ledger's
    // roster too): the animal's class, stage and weight are named with the rest, at its
    // table.
    let one = &text[..text.find("\n[[ledger.animal]]").unwrap()];
    let e = refused(one, "scratch.toml", None);
    let got = e.to_string();
    assert_eq!(e.problems.len(), want.len() + 3, "{got}");
    for key in ["class", "stage", "body_weight_kg"] {
        let field = format!("animal[0].{key}");
        let p = e.problems.iter().find(|p| p.field == field);
        assert!(
            p.is_some_and(|p| p.line == line("[[animal]]")
                && p.message
                    .contains("(required in each [[animal]] with station.ledger")),
            "{field}: {got}"
        );
    }
}

/// A tag written twice in the one roster is one problem, at the second animal's tag. Before
/// (review s57), the ledger's seed, taken from that roster, was compared with it as if it
/// were a second one, and two more problems named a `ledger.animal[1]` table the file does
/// not have.
#[test]
fn a_tag_written_twice_in_the_one_roster_is_one_problem() {
    let text = edit(&station_toml(), "tag = 236", "tag = 300");
    let e = refused(&text, "station.toml", Some(&shipped()));
    assert_eq!(fields(&e), ["animal[1].tag"], "{e}");
    assert!(e.to_string().contains("duplicate tag 300"), "{e}");
}
