//! `feedstation check` and the command line refuse what would panic or misbehave at run
//! time, each problem with file:line:column: field: message: the shutdown timeout (negative,
//! NaN, zero), a negative or NaN `--duration`, two signals on one discrete input, an
//! unbounded late guard, a TCP address without a valid port, two lines on one port, a
//! "plain" tag check that would ignore the reader's XOR check word, a `[plant]` rate table
//! that is missing or has no rows at `plant.slope_deg` (also for `run` and `simulate`), a
//! roster ration below the ledger's minimum meal.

mod common;

use common::tcp_line;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_feedstation"))
}

/// The simulated station with its devices on the example field bus (an RTU line), with
/// `edit` applied to the text.
fn station(dir: &Path, edit: impl FnOnce(String) -> String) -> (PathBuf, String) {
    let text = edit(common::bus_station_text());
    let path = dir.join("station.toml");
    std::fs::write(&path, &text).unwrap();
    (path, text)
}

fn check(path: &Path) -> Output {
    bin()
        .args(["check", "--config", path.to_str().unwrap()])
        .output()
        .unwrap()
}

/// 1-based line and column of the first occurrence of `needle` in `text`, at `value`'s
/// start within it.
fn at(text: &str, needle: &str, value: &str) -> (usize, usize) {
    let off = text
        .find(needle)
        .unwrap_or_else(|| panic!("{needle:?} not in the file"));
    let off = off + needle.find(value).unwrap();
    let line = text[..off].matches('\n').count() + 1;
    let col = off - text[..off].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// Runs `check` on the edited station and returns its stderr, asserting a refusal.
fn refused(edit: impl FnOnce(String) -> String) -> (String, String, String) {
    let dir = tempfile::tempdir().unwrap();
    let (path, text) = station(dir.path(), edit);
    let out = check(&path);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    (err, text, path.display().to_string())
}

#[test]
fn the_example_bus_station_checks() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = station(dir.path(), |t| t);
    let out = check(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_shutdown_timeout_that_is_negative_nan_or_zero_is_refused() {
    for v in ["-1.0", "nan", "0.0", "inf"] {
        let (err, text, file) = refused(|t| {
            t.replace(
                "shutdown_timeout_ms = 5000.0",
                &format!("shutdown_timeout_ms = {v}"),
            )
        });
        let (line, col) = at(&text, &format!("shutdown_timeout_ms = {v}"), v);
        let want = format!(
            "{file}:{line}:{col}: station.shutdown_timeout_ms: must be within 500..=30000 ms"
        );
        assert!(err.contains(&want), "{v}: {err}");
    }
}

#[test]
fn a_negative_nan_or_endless_duration_is_refused_by_the_command_line() {
    for v in ["-1", "NaN", "inf", "1e300", "soon"] {
        for args in [
            vec!["run".to_string(), "--duration".into(), v.into()],
            vec!["run".to_string(), format!("--duration={v}")],
            vec![
                "bench".to_string(),
                "scan".into(),
                "--seconds".into(),
                v.into(),
            ],
            // These two panicked (exit 101, or a simulator left running) on inf and 1e300.
            vec!["simulate".to_string(), format!("--run-for-s={v}")],
            vec![
                "bench".to_string(),
                "scan".into(),
                format!("--panel-interval-ms={v}"),
            ],
        ] {
            let out = bin().args(&args).output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(!err.contains("panicked"), "{args:?}: {err}");
            assert!(err.contains("invalid value"), "{args:?}: {err}");
            assert!(
                err.contains("seconds") || err.contains("milliseconds"),
                "{args:?}: the message does not say what is expected: {err}"
            );
        }
    }
}

/// A duration too large for the program says so, with the limit: 1e20 is finite, and "need
/// a finite number" sent the user looking for an infinity (review 52, finding 14).
#[test]
fn a_duration_too_large_says_it_is_too_long() {
    for v in ["1e20", "1e300"] {
        for args in [
            vec!["run".to_string(), format!("--duration={v}")],
            vec!["simulate".to_string(), format!("--run-for-s={v}")],
        ] {
            let out = bin().args(&args).output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(
                err.contains(&format!(
                    "\"{v}\" seconds is too long: at most 1.8446744073709552e19 seconds"
                )),
                "{args:?}: {err}"
            );
        }
    }
    let out = bin().args(["run", "--duration=-1"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("need 0 or more seconds"), "{err}");
}

/// A panel address that is not an IP:PORT says that one is needed, with examples, and a
/// port out of range says that (std's message was only "invalid socket address syntax").
#[test]
fn a_panel_address_that_is_not_an_ip_and_port_says_what_is_needed() {
    for (addr, says) in [
        (
            "localhost:8080",
            "is not an IP address and port: an IP:PORT is needed (e.g. 127.0.0.1:8080",
        ),
        ("127.0.0.1", "an IP:PORT is needed"),
        ("127.0.0.1:99999", "port 99999 is out of range (0 to 65535)"),
        ("[::1]:70000", "port 70000 is out of range (0 to 65535)"),
    ] {
        // In the file: at the value, naming the field.
        let (err, text, file) = refused(|t| t + &format!("\n[hmi]\nlisten = \"{addr}\"\n"));
        let (line, col) = at(&text, &format!("listen = \"{addr}\""), "\"");
        let want = format!("{file}:{line}:{col}: hmi.listen: \"{addr}\"");
        assert!(err.contains(&want) && err.contains(says), "{addr}: {err}");
        assert!(!err.contains("invalid socket address syntax"), "{err}");
        // On the command line.
        let out = bin().args(["run", "--hmi", addr]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{addr}: {err}");
        assert!(err.contains(says) && err.contains("--hmi"), "{addr}: {err}");
    }
}

#[test]
fn two_signals_on_one_discrete_input_are_refused() {
    let (err, text, file) = refused(|t| t.replacen("auto_mode = 1", "auto_mode = 0", 1));
    let (line, col) = at(&text, "auto_mode = 0", "0");
    let want = format!(
        "{file}:{line}:{col}: bus.io_map.inputs.auto_mode: input 0 is also mapped to estop_ok"
    );
    assert!(err.contains(&want), "{err}");
}

#[test]
fn an_unbounded_late_guard_is_refused() {
    let (err, text, file) =
        refused(|t| t.replacen("late_guard_ms = 0 ", "late_guard_ms = 9000000000000000 ", 1));
    let (line, col) = at(&text, "late_guard_ms = 9000000000000000", "9");
    let want = format!(
        "{file}:{line}:{col}: bus.line[0].late_guard_ms: 9000000000000000 is outside 0..=60000"
    );
    assert!(err.contains(&want), "{err}");
}

#[test]
fn a_tcp_address_without_a_valid_port_is_refused() {
    for (addr, why) in [
        (
            "localhost:99999",
            "port \"99999\" is not a number in 1..=65535",
        ),
        ("localhost", "is not host:port"),
        ("127.0.0.1:0", "port 0"),
        ("gate way:502", "is not a host name or IP address"),
    ] {
        let (err, text, file) = refused(|t| tcp_line(t, addr));
        let (line, col) = at(&text, &format!("address = \"{addr}\""), "\"");
        let want = format!("{file}:{line}:{col}: bus.line[0].address: ");
        assert!(err.contains(&want) && err.contains(why), "{addr}: {err}");
    }
}

/// A CRC-corruption share for a simulated device on a Modbus TCP line is refused at the
/// share's value, naming the device and the line: as the only line, and on the second of
/// two lines (the devices on the first, rtu, line keep theirs). The old check accepted it
/// (TCP frames have no CRC; `simulate --corrupt-crc-share` is refused with --tcp).
#[test]
fn a_crc_corruption_share_on_a_tcp_line_is_refused_at_the_share() {
    // The example's reader already has a share, 0 (accepted on TCP too).
    let faults = |t: String| {
        t.replacen("corrupt_crc_share = 0.0", "corrupt_crc_share = 0.1", 1)
            + "\n[bus.faults.servo]\ncorrupt_crc_share = 0.25\n"
    };
    // On the example's rtu line it is accepted.
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = station(dir.path(), faults);
    let out = check(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The only line a TCP one: both refused.
    let (err, text, file) = refused(|t| faults(tcp_line(t, "10.0.0.5:502")));
    for (dev, v) in [("reader", "0.1"), ("servo", "0.25")] {
        let table = text.find(&format!("[bus.faults.{dev}]")).unwrap();
        let (line, col) = at(&text[table..], &format!("corrupt_crc_share = {v}"), v);
        let line = line + text[..table].matches('\n').count();
        let want = format!(
            "{file}:{line}:{col}: bus.faults.{dev}.corrupt_crc_share: {v}, but the {dev} is \
             on line \"rs485\", a Modbus TCP line: TCP frames carry no CRC"
        );
        assert!(err.contains(&want), "{want}\n{err}");
    }
    // A second, TCP, line carrying the servo: only the servo's share is refused.
    let (err, _, _) = refused(|t| {
        let second = "\n[[bus.line]]\nname = \"gateway\"\ntransport = \"tcp\"\n\
                      address = \"10.0.0.5:502\"\ntimeout_ms = 50\nretries = 2\n";
        let t = t.replacen(
            "[bus.reader]",
            &format!("{}\n[bus.reader]", &second[1..]),
            1,
        );
        let servo = t.find("[bus.servo]").unwrap();
        let at_line = servo + t[servo..].find("line = \"rs485\"").unwrap();
        faults(format!(
            "{}line = \"gateway\"{}",
            &t[..at_line],
            &t[at_line + "line = \"rs485\"".len()..]
        ))
    });
    assert!(
        err.contains(
            "bus.faults.servo.corrupt_crc_share: 0.25, but the servo is on line \"gateway\""
        ),
        "{err}"
    );
    assert!(!err.contains("faults.reader"), "{err}");
}

/// A second line named `second` with the first line's transport settings.
fn second_line(t: String) -> String {
    let start = t.find("[[bus.line]]").unwrap();
    let end = t.find("[bus.reader]").unwrap();
    let line = t[start..end].replacen("name = \"rs485\"", "name = \"second\"", 1);
    format!("{}{line}{}", &t[..end], &t[end..])
}

#[test]
fn two_lines_on_one_serial_port_or_tcp_address_are_refused() {
    let (err, text, file) = refused(second_line);
    let second = text.rfind("[[bus.line]]").unwrap();
    let (line, col) = {
        let (l, c) = at(&text[second..], "path = \"/dev/ttyUSB0\"", "\"");
        (l + text[..second].matches('\n').count(), c)
    };
    let want = format!(
        "{file}:{line}:{col}: bus.line[1].path: \"/dev/ttyUSB0\" is also used by line[0] (\"rs485\")"
    );
    assert!(err.contains(&want), "{err}");

    let (err, _, _) = refused(|t| second_line(tcp_line(t, "10.0.0.5:502")));
    assert!(
        err.contains("bus.line[1].address: \"10.0.0.5:502\" is also used by line[0] (\"rs485\")"),
        "{err}"
    );
}

#[test]
fn a_plain_tag_check_with_the_seed_s_xor_frames_is_refused() {
    let (err, text, file) =
        refused(|t| t.replacen("tag_check = \"seed_xor\"", "tag_check = \"plain\"", 1));
    let (line, col) = at(&text, "tag_check = \"plain\"", "\"plain\"");
    let want = format!(
        "{file}:{line}:{col}: acquisition.tag_check: \"plain\" ignores the check word of the \
         reader's \"seed_xor\" frames (bus.reader.profile); use \"seed_xor\""
    );
    assert!(err.contains(&want), "{err}");
}

/// `run` (with `io = "sim"`) and `simulate` on the station file at `path`: their stderr,
/// asserting each failed.
fn run_and_simulate(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let sim = path.with_file_name("sim-station.toml");
    std::fs::write(&sim, text.replacen("io = \"bus\"", "io = \"sim\"", 1)).unwrap();
    let state = path.with_file_name("state");
    let runs = [
        vec!["run", "--duration", "1", "--config", sim.to_str().unwrap()],
        vec![
            "simulate",
            "--tcp",
            "127.0.0.1:0",
            "--run-for-s=1",
            "--config",
            path.to_str().unwrap(),
        ],
    ];
    runs.iter()
        .map(|args| {
            let out = bin()
                .args(args)
                .env("FEEDSTATION_STATE_DIR", &state)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr).to_string();
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            // `run` names the file it was given, the io = "sim" copy.
            err.replace(sim.to_str().unwrap(), path.to_str().unwrap())
        })
        .collect()
}

/// A `[plant] rates_file` that does not exist is refused by `check`, at the field, and `run`
/// and `simulate` give the same located error. The old code passed `check` (the plant's
/// table was first read by `Plant::new`), and `run` with `io = "sim"` and `simulate` failed
/// with `error: plant rate table: <path>: cannot read: ...`, naming neither the station
/// file, a line, nor the field.
#[test]
fn a_missing_plant_rate_table_is_refused_at_its_field() {
    let dir = tempfile::tempdir().unwrap();
    let (path, text) = station(dir.path(), |t| {
        t.replacen(
            "\n[plant]\n",
            "\n[plant]\nrates_file = \"missing.toml\"\n",
            1,
        )
    });
    let out = check(&path);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{err}");
    let (line, col) = at(&text, "rates_file = \"missing.toml\"", "\"");
    let want = format!(
        "{}:{line}:{col}: plant.rates_file: {}: cannot read: ",
        path.display(),
        dir.path().join("missing.toml").display()
    );
    assert!(err.contains(&want), "{err}");
    for err in run_and_simulate(&path) {
        assert!(err.contains(&want), "{err}");
    }
}

/// A `[plant] slope_deg` the plant's table has no rows for is refused by `check` at that
/// field. The old code passed `check`; `run` (sim) and `simulate` then failed with `error:
/// plant rate table: rate table has no flowing entry for class A at slope 45 deg`, with no
/// file, line or field.
#[test]
fn a_plant_slope_the_rate_table_has_no_rows_for_is_refused_at_its_field() {
    let dir = tempfile::tempdir().unwrap();
    let (path, text) = station(dir.path(), |t| {
        t.replacen("\n[plant]\n", "\n[plant]\nslope_deg = 45.0\n", 1)
    });
    let out = check(&path);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{err}");
    let (line, col) = at(&text, "slope_deg = 45.0", "45");
    let want = format!(
        "{}:{line}:{col}: plant.slope_deg: rate table has no flowing entry for class A at \
         slope 45 deg in the paper's table (no plant.rates_file)",
        path.display()
    );
    assert!(err.contains(&want), "{err}");
    for err in run_and_simulate(&path) {
        assert!(err.contains(&want), "{err}");
    }
}

/// A profile whose pellet class the plant's rate table lacks is refused at the profile's
/// `pellet_class` where the plant is run or served: the simulated hopper flowed silently at
/// another class's rate for it. A bus station does not run the plant: `check` takes it
/// (session 49: a real station with a class of its own was refused for the simulated
/// plant's default table), `run` with `io = "sim"` and `simulate` refuse it.
#[test]
fn a_profile_class_the_plant_table_lacks_is_refused_where_the_plant_runs() {
    let dir = tempfile::tempdir().unwrap();
    // The paper's table without class A, as the plant's.
    let paper = include_str!("../config/rates-paper.toml");
    let mut blocks = paper.split("\n[[entry]]\n");
    let head = blocks.next().unwrap().to_string();
    let without_a: String = blocks
        .filter(|b| !b.starts_with("class = \"A\""))
        .map(|b| format!("\n[[entry]]\n{b}"))
        .collect();
    assert!(without_a.contains("class = \"B\"") && !without_a.contains("class = \"A\""));
    std::fs::write(dir.path().join("bc.toml"), head + &without_a).unwrap();
    let (path, text) = station(dir.path(), |t| {
        t.replacen("\n[plant]\n", "\n[plant]\nrates_file = \"bc.toml\"\n", 1)
    });
    let out = check(&path);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(0), "{err}");
    let (line, col) = at(&text, "pellet_class = \"A\"", "\"A\"");
    let want = format!(
        "{}:{line}:{col}: profile[0].pellet_class: class A (profile \"Lamb\") is not in the \
         plant's rate table (plant.rates_file bc.toml; it has B, C)",
        path.display()
    );
    for err in run_and_simulate(&path) {
        assert!(err.contains(&want), "{err}");
    }
}

/// An animal whose `ration_g` is below `ledger.min_meal_g` (150 g) is refused at its
/// `ration_g`. The old code accepted it, and the allowance policy then refused the animal at
/// every visit ("roster ration 100 g is below the minimum meal 150 g"), with nothing at
/// `check` or start-up.
#[test]
fn a_roster_ration_below_the_minimum_meal_is_refused() {
    let (err, text, file) = refused(|t| t.replacen("ration_g = 450.0", "ration_g = 100.0", 1));
    let (line, col) = at(&text, "ration_g = 100.0", "100");
    let want = format!(
        "{file}:{line}:{col}: animal[1].ration_g: 100 g is below ledger.min_meal_g (150 g): \
         the animal would be refused at every visit"
    );
    assert!(err.contains(&want), "{err}");
}

/// An error inside a `[[bus.line]]` is named at its place and field, in the line it is in:
/// every one was put at the first `[[bus.line]]` header as `bus.line` (review 52, finding
/// 3): a typo in the second line, a wrong type, an unknown parity, a missing path.
#[test]
fn an_error_in_a_bus_line_names_that_line_and_field() {
    let second = "\n[[bus.line]]\nname = \"tcp2\"\ntransport = \"tcp\"\n\
                  address = \"127.0.0.1:1502\"\ntimeout_ms = 50\nretires = 2\n";
    let (err, text, file) = refused(|t| t + second);
    let (line, col) = at(&text, "retires = 2", "2");
    let want = format!(
        "{file}:{line}:{col}: bus.line[1].retires: unknown field `retires`, expected `name`"
    );
    assert!(err.contains(&want), "{err}");
    for (from, to, value, field, says) in [
        (
            "baud = 115200",
            "baud = \"fast\"",
            "\"fast\"",
            "bus.line[0].baud",
            "invalid type: string \"fast\", expected u32",
        ),
        (
            "parity = \"none\"",
            "parity = \"mark\"",
            "\"mark\"",
            "bus.line[0].parity",
            "unknown variant `mark`, expected one of `none`, `even`, `odd`",
        ),
        (
            "transport = \"rtu\"",
            "transport = \"udp\"",
            "\"udp\"",
            "bus.line[0].transport",
            "unknown variant `udp`, expected `rtu` or `tcp`",
        ),
    ] {
        let (err, text, file) = refused(|t| t.replacen(from, to, 1));
        let (line, col) = at(&text, to, value);
        let want = format!("{file}:{line}:{col}: {field}: {says}");
        assert!(err.contains(&want), "{to}: {err}");
    }
    let (err, text, file) = refused(|t| t.replacen("path = \"/dev/ttyUSB0\"\n", "", 1));
    let (line, _) = at(&text, "[[bus.line]]", "[");
    let want = format!("{file}:{line}:1: bus.line[0].path: missing field `path` (an rtu line has");
    assert!(err.contains(&want), "{err}");
}

/// A key of the other transport in a `[[bus.line]]` (a `baud` on a tcp line) is refused at
/// that key's value, wherever it stands in the line. Before, it was refused at the line's
/// `transport` value (toml hands the keys over sorted, `transport` after `baud`), a line or
/// more from the key it named.
#[test]
fn a_key_of_the_other_transport_is_refused_at_the_key() {
    let second = "\n[[bus.line]]\nname = \"tcp2\"\nbaud = 9600\ntransport = \"tcp\"\n\
                  address = \"127.0.0.1:1502\"\ntimeout_ms = 50\nretries = 2\n\
                  stop_bits = 1\n";
    let (err, text, file) = refused(|t| t + second);
    let tail = text.rfind("[[bus.line]]").unwrap();
    let before = text[..tail].matches('\n').count();
    for (key, value) in [("baud", "9600"), ("stop_bits", "1")] {
        let (line, col) = at(&text[tail..], &format!("{key} = {value}"), value);
        let want = format!(
            "{file}:{}:{col}: bus.line[1].{key}: `{key}` is a field of an rtu line; this is a \
             tcp line, which has `name`, `transport`",
            line + before
        );
        assert!(err.contains(&want), "{want}\n{err}");
    }
    assert!(!err.contains("bus.line[1].transport"), "{err}");
}

/// Two animals of one name, and a program roster that names a tag otherwise than the
/// ledger's roster, are refused, naming both entries. The old code accepted both: ewe 236's
/// feed was then recorded as "lamb-300" and reported as "ewe-236" (review 52, finding 6).
/// With one roster (the `[[animal]]` tables the ledger's too) the duplicate is said once;
/// with the ledger's roster apart (`[[ledger.animal]]`), the disagreement as well.
#[test]
fn duplicate_names_and_names_that_differ_from_the_ledger_are_refused() {
    for two_rosters in [false, true] {
        let (err, text, file) = refused(|t| {
            let t = if two_rosters {
                common::on_the_example_bus(common::TWO_ROSTERS)
            } else {
                t
            };
            // The program's animal[1] (tag 236) named as the lamb.
            t.replacen("name = \"ewe-236\"", "name = \"lamb-300\"", 1)
        });
        let (line, col) = at(&text, "tag = 236\nname = \"lamb-300\"", "\"lamb");
        let want = format!(
            "{file}:{line}:{col}: animal[1].name: duplicate name \"lamb-300\": animal[0] (tag \
             300) has it too (tag 236)"
        );
        assert!(err.contains(&want), "{err}");
        assert_eq!(
            err.matches("animal[1].name").count(),
            1 + usize::from(two_rosters),
            "{err}"
        );
        if two_rosters {
            // The ledger still says ewe-236.
            let (line, col) = at(&text, "tag = 236\nname = \"ewe-236\"", "\"ewe");
            let want = format!(
                "{file}:{line}:{col}: ledger.animal[1].name: \"ewe-236\" for tag 236, but \
                 animal[1] of the program's roster names it \"lamb-300\""
            );
            assert!(err.contains(&want), "{err}");
        }
    }
}

/// An explicit daily allowance below `ledger.min_meal_g` is refused at it, as a ration below
/// the minimum is: the old code accepted 100 g (minimum 150 g) and the lamb was refused at
/// every visit, as "daily allowance used: fed 0 g of 100 g" (review 52, finding 7). In the
/// one-roster form the allowance is a key of the lamb's `[[animal]]`.
#[test]
fn a_daily_allowance_below_the_minimum_meal_is_refused() {
    let (err, text, file) = refused(|t| {
        t.replacen(
            "body_weight_kg = 15.2\n",
            "body_weight_kg = 15.2\ndaily_allowance_g = 100.0\n",
            1,
        )
    });
    let (line, col) = at(&text, "daily_allowance_g = 100.0", "100");
    let want = format!(
        "{file}:{line}:{col}: animal[0].daily_allowance_g: 100 g is below \
         ledger.min_meal_g (150 g): \"lamb-300\" (tag 300) would be refused at every visit"
    );
    assert!(err.contains(&want), "{err}");
}

/// An `[hmi] hosts` entry that is not a plain host name (a URL, a port) is refused at its
/// index: it could never match a `Host` header, and the panel would refuse the commands
/// of the name the technician meant.
#[test]
fn an_hmi_host_that_is_not_a_host_name_is_refused_at_its_index() {
    let (err, text, file) = refused(|t| {
        t + "\n[hmi]\nlisten = \"127.0.0.1:0\"\nhosts = [\"panel.lan\", \"http://station-3:8080\"]\n"
    });
    let (line, _) = at(&text, "hosts = [", "hosts");
    let want = format!("{file}:{line}:");
    assert!(
        err.contains(&want)
            && err.contains("hmi.hosts[1]: \"http://station-3:8080\" is not a host name"),
        "{err}"
    );
    assert!(!err.contains("hmi.hosts[0]"), "{err}");
}

/// Without the reader's read counter a two-read debounce is refused at
/// `acquisition.debounce_reads`: a tag the reader holds is one read, so the example station
/// over the bus fed nothing in 30 s (with the counter, 3 feeds); `check` said ok.
#[test]
fn a_debounce_that_needs_the_read_counter_is_refused_without_it() {
    let (err, text, file) = refused(|t| t.replace("seq_register = 6", "# seq_register = 6"));
    let (line, col) = at(&text, "debounce_reads = 2", "2");
    let want = format!(
        "{file}:{line}:{col}: acquisition.debounce_reads: 2 reads need the reader's read \
         counter (bus.reader.seq_register)"
    );
    assert!(err.contains(&want), "{err}");
}

/// An input left out of `[bus.io_map.inputs]` is refused, naming the signal, at the map in
/// the file (it read false for ever: without `upper_limit` the over-travel halt never
/// fired, and `check` said ok); the entrance sensor may be listed as unwired only when tags
/// are taken without it.
#[test]
fn an_unmapped_input_is_refused_in_the_file() {
    let (err, _, file) = refused(|t| {
        let i = t.find("\nupper_limit = ").unwrap();
        let j = i + 1 + t[i + 1..].find('\n').unwrap();
        format!("{}{}", &t[..i], &t[j..])
    });
    assert!(err.contains(&format!("{file}:")), "{err}");
    assert!(err.contains("upper_limit"), "{err}");
    let (err, _, _) = refused(|t| t.replace("unwired = []", "unwired = [\"animal_at_entrance\"]"));
    assert!(
        err.contains("bus.io_map.unwired: animal_at_entrance is unwired but acquisition.require_presence = true"),
        "{err}"
    );
}

/// A `[plant] rate_scale` for a class the plant's table lacks (a typo: `b` for `B`) is
/// refused at that key: it scaled nothing, silently.
#[test]
fn a_plant_rate_scale_for_a_class_the_table_lacks_is_refused() {
    let (err, text, file) =
        refused(|t| t.replacen("\n[plant]\n", "\n[plant]\nrate_scale = { b = 1.1 }\n", 1));
    let (line, _) = at(&text, "rate_scale = { b", "rate_scale");
    assert!(
        err.contains(&format!("{file}:{line}:"))
            && err.contains(
                "plant.rate_scale.b: class b is not in the plant's rate table (it has A, B, C)"
            ),
        "{err}"
    );
}

/// The lockstep simulation (`bench accuracy`, the replays' plant) drives the simulated plant
/// whatever `station.io` says, so its load cell is the plant's: a bus file whose plant has
/// none feeds (timed) without a ScaleLost alarm. The program was told of `[bus.scale]`,
/// which the lockstep never asks, raised ScaleLost after 2 s and fed nothing (review).
#[test]
fn the_lockstep_plant_decides_whether_there_is_a_load_cell() {
    let dir = tempfile::tempdir().unwrap();
    let (_, text) = station(dir.path(), |t| {
        t.replacen("load_cell = true", "load_cell = false", 1)
    });
    let loaded = feedstation::config::parse(&text, "bus-no-cell.toml", None).unwrap();
    assert!(loaded.config.bus.is_some() && !loaded.config.plant.load_cell);
    let mut ls = feedstation::sim::Lockstep::new(&loaded).unwrap();
    ls.run_for(30.0);
    let lost = ls.events.iter().any(|e| {
        matches!(
            e.kind,
            plc::events::EventKind::AlarmRaised {
                alarm: plc::events::Alarm::ScaleLost,
                ..
            }
        )
    });
    assert!(!lost, "ScaleLost with no load cell on the plant");
    assert!(!ls.results.is_empty(), "nothing fed in 30 s");
}

/// Review s54 (5): a tag age shorter than the reader's poll period never sees two frames
/// as consecutive (nothing is fed, silently); `check` refuses it at the tag age, naming the
/// poll period. At the poll period it is accepted. Before, any positive age passed.
#[test]
fn a_tag_age_below_the_reader_s_poll_period_is_refused() {
    let slow_reader = |t: String, age: &str| {
        t.replacen("poll_period_ms = 50", "poll_period_ms = 400", 1)
            .replacen(
                "tag_max_age_ms = 2000.0",
                &format!("tag_max_age_ms = {age}"),
                1,
            )
    };
    let (err, text, file) = refused(|t| slow_reader(t, "300.0"));
    let (line, col) = at(&text, "tag_max_age_ms = 300.0", "3");
    let want = format!(
        "{file}:{line}:{col}: acquisition.tag_max_age_ms: 300 ms is shorter than the reader's \
         poll period (bus.reader.poll_period_ms, 400 ms)"
    );
    assert!(err.contains(&want), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = station(dir.path(), |t| slow_reader(t, "400.0"));
    let out = check(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `FEEDSTATION_STATE_DIR` sets a station file's `state_dir` aside, and every command that
/// loads the file says so at the field's line, naming both directories: `check`, `report`
/// and `ledger` (review s57: `report feeds --config tcp.toml` printed the simulated
/// station's feeds, and `ledger retime --apply` would have corrected that ledger, with no
/// word). The variable naming the file's own directory, or unset, says nothing.
#[test]
fn a_state_dir_set_aside_by_the_environment_is_said_at_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let (path, text) = station(dir.path(), |t| t);
    let line = text
        .lines()
        .position(|l| l.starts_with("state_dir"))
        .expect("no state_dir line")
        + 1;
    let other = dir.path().join("elsewhere");
    let located = format!("{}:{line}:", path.display());
    for args in [
        vec!["check"],
        vec!["report", "feeds"],
        vec!["ledger", "future"],
    ] {
        let run = |env: Option<&Path>| {
            let mut c = bin();
            c.args(&args).args(["--config", path.to_str().unwrap()]);
            c.env_remove("FEEDSTATION_STATE_DIR");
            if let Some(d) = env {
                c.env("FEEDSTATION_STATE_DIR", d);
            }
            let out = c.output().unwrap();
            String::from_utf8_lossy(&out.stderr).to_string()
        };
        let err = run(Some(&other));
        let warning = err
            .lines()
            .find(|l| l.contains("station.state_dir: set aside"))
            .unwrap_or_else(|| panic!("{args:?}: no warning: {err}"));
        assert!(warning.contains(&located), "{args:?}: {warning}");
        assert!(
            warning.contains(other.to_str().unwrap()),
            "{args:?}: {warning}"
        );
        let own = run(None);
        assert!(!own.contains("set aside"), "{args:?}: {own}");
        let same = run(Some(&dir.path().join("feedstation-sim")));
        assert!(!same.contains("set aside"), "{args:?}: {same}");
    }
}
