//! The pre-flight of `rates` and `discharge` as the binary runs it: a case whose world cannot
//! be built (here a fill the bin cannot hold) is refused before any case runs, named by
//! class, opening and seed with the build's error, and nothing is computed or written: no
//! table, no case in the cache, no frame directory.

use std::path::{Path, PathBuf};

/// The dozen pellets' case (class C, 34 mm, seed 3; `HopperCase::dozen_pellets`) with 20 kg
/// in its 40 mm slice of a 50 mm bin, far more than its lattice holds.
const OVERFILLED: [&str; 16] = [
    "--class",
    "C",
    "--baffle-mm",
    "34",
    "--seed",
    "3",
    "--fill-g",
    "20000",
    "--width-mm",
    "50",
    "--slice-mm",
    "40",
    "--stiffness-scale",
    "0.001",
    "--cohesion-exponent",
    "0.4",
];

/// Runs the `dem` binary with `args` and no terminal; (success, stderr).
fn dem(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Files under `dir`, recursively.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return vec![];
    };
    rd.flatten()
        .flat_map(|e| {
            let p = e.path();
            if p.is_dir() { files_under(&p) } else { vec![p] }
        })
        .collect()
}

const NAMED: &str = "the case class C at 34 mm, seed 3 cannot be built";
const CAUSE: &str = "does not fit above the bin";

#[test]
fn rates_refuses_a_table_whose_case_cannot_be_built_before_any_case_runs() {
    // The case used to be found only when it was built in its turn, its "[k/n] ... failed"
    // line printed among the others' while they ran on.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("t.toml");
    let os = std::ffi::OsStr::new;
    let mut args = vec![os("rates")];
    args.extend(OVERFILLED.map(os));
    args.extend([
        os("--replicates"),
        os("2"),
        os("--threads"),
        os("1"),
        os("--cache-dir"),
        cache.as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    let t0 = std::time::Instant::now();
    let (ok, err) = dem(&args);
    assert!(!ok && err.contains(NAMED) && err.contains(CAUSE), "{err}");
    assert!(!err.contains("[1/"), "a case ran: {err}");
    assert!(t0.elapsed().as_secs() < 20, "{:?}", t0.elapsed());
    assert!(!out.exists());
    assert!(files_under(&cache).is_empty(), "{:?}", files_under(&cache));
}

#[test]
fn discharge_refuses_a_case_that_cannot_be_built_before_its_frame_directory_is_made() {
    // `discharge --dump-dir` used to make the directory first and then fail in the build.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let frames = dir.path().join("frames");
    let os = std::ffi::OsStr::new;
    for extra in [
        vec![os("--dump-dir"), frames.as_os_str()],
        vec![os("--cache-dir"), cache.as_os_str()],
    ] {
        let mut args = vec![os("discharge")];
        args.extend(OVERFILLED.map(os));
        args.extend(extra);
        let (ok, err) = dem(&args);
        assert!(!ok && err.contains(NAMED) && err.contains(CAUSE), "{err}");
        assert!(!frames.exists(), "the frame directory was made");
        assert!(files_under(&cache).is_empty(), "{:?}", files_under(&cache));
    }
}
