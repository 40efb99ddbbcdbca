//! Particle frames of a run as LIGGGHTS/LAMMPS `dump custom` text files, one file per frame,
//! so that a discharge can be looked at in OVITO or ParaView (or read back by a script): every
//! active sphere's id, body (`mol`), material (`type`), position, velocity, spin and radius.
//!
//! Writing a frame only reads the world: a run computes the same bits with or without frames.
//! Each frame is in the form [`crate::scenario::liggghts::parse_dump`] reads (the tests read
//! them back with it).

use crate::{DemError, World};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The columns of `ITEM: ATOMS`, in order.
pub const COLUMNS: &str = "id mol type x y z vx vy vz omegax omegay omegaz radius";

/// A frame's file name, `flow_<ms>ms.dump`, and the test for one: the two halves around the
/// zero-padded flow time in milliseconds.
const NAME_PREFIX: &str = "flow_";
const NAME_SUFFIX: &str = "ms.dump";

/// One frame of `w` in `dump custom` form, with `t` (the run's own clock, s) as `ITEM: TIME`.
/// Ids are sphere index + 1, `mol` body index + 1, `type` material index + 1; removed spheres
/// are left out. The box is the world's, `pp` along x in a periodic slice.
pub fn frame(w: &World, t: f64) -> String {
    let live: Vec<usize> = (0..w.n_spheres()).filter(|&i| w.sactive[i]).collect();
    let mut s = String::with_capacity(120 * live.len() + 256);
    let x_kind = if w.cfg.periodic_x.is_some() {
        "pp"
    } else {
        "ff"
    };
    let (lo, hi) = (w.cfg.lo, w.cfg.hi);
    // Writing to a String cannot fail.
    let _ = write!(
        s,
        "ITEM: TIMESTEP\n{}\nITEM: TIME\n{t}\nITEM: NUMBER OF ATOMS\n{}\n\
         ITEM: BOX BOUNDS {x_kind} ff ff\n{} {}\n{} {}\n{} {}\nITEM: ATOMS {COLUMNS}\n",
        w.steps,
        live.len(),
        lo.x,
        hi.x,
        lo.y,
        hi.y,
        lo.z,
        hi.z
    );
    for i in live {
        let d = &w.sph[i];
        let _ = writeln!(
            s,
            "{} {} {} {} {} {} {} {} {} {} {} {} {}",
            i + 1,
            w.sbody[i] + 1,
            w.smat[i] + 1,
            d.pos.x,
            d.pos.y,
            d.pos.z,
            d.vel.x,
            d.vel.y,
            d.vel.z,
            d.omega.x,
            d.omega.y,
            d.omega.z,
            w.radius[i]
        );
    }
    s
}

/// Frames every `every_s` of a run's flow time into a directory: `flow_<ms>ms.dump`, the
/// number being the flow time in milliseconds (zero-padded, so that names sort in time order
/// and OVITO's `flow_*ms.dump` pattern loads them as one sequence).
#[derive(Debug)]
pub struct Frames {
    dir: PathBuf,
    every_s: f64,
    next_t: f64,
    /// The files written so far, in time order.
    pub written: Vec<PathBuf>,
}

impl Frames {
    /// Frames into `dir` (created if missing) every `every_s` > 0 seconds, the first at t = 0.
    /// A directory that already holds frames is refused: a second run would overwrite some
    /// of them and leave the rest, mixing two runs in one sequence.
    pub fn new(dir: &Path, every_s: f64) -> Result<Frames, DemError> {
        if !(every_s.is_finite() && every_s > 0.0) {
            return Err(DemError::Config(format!(
                "--dump-every-s must be a positive number of seconds (got {every_s})"
            )));
        }
        std::fs::create_dir_all(dir).map_err(|source| DemError::Write {
            path: dir.display().to_string(),
            source,
        })?;
        let listing = std::fs::read_dir(dir).map_err(|source| DemError::Io {
            path: dir.display().to_string(),
            source,
        })?;
        let mut old: Vec<String> = listing
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(NAME_PREFIX) && n.ends_with(NAME_SUFFIX))
            .collect();
        old.sort();
        if let Some(first) = old.first() {
            return Err(DemError::Config(format!(
                "--dump-dir {}: it already holds another run's frames ({first}, {} in all); \
                 give an empty or new directory",
                dir.display(),
                old.len()
            )));
        }
        Ok(Frames {
            dir: dir.to_path_buf(),
            every_s,
            next_t: 0.0,
            written: Vec::new(),
        })
    }

    /// Writes a frame of `w` if flow time `t` is within `slack` of the next frame's time or
    /// past it. A run offers every sample and passes half its sample period, so each frame
    /// comes at the sample nearest its time (or the first after, on a tie).
    pub fn offer(&mut self, w: &World, t: f64, slack: f64) -> Result<(), DemError> {
        if t < self.next_t - slack {
            return Ok(());
        }
        let path = self.dir.join(format!(
            "{NAME_PREFIX}{:05}{NAME_SUFFIX}",
            (t * 1e3).round() as u64
        ));
        // Whole or not at all: a run stopped mid-frame (Ctrl-C) leaves no cut frame that a
        // viewer reads as the bed.
        crate::rate_run::write_atomic(&path, frame(w, t).as_bytes())?;
        self.written.push(path);
        while self.next_t <= t + slack {
            self.next_t += self.every_s;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::MaterialDb;
    use crate::scenario::hopper::{HopperCase, build};
    use crate::scenario::liggghts::parse_dump;

    #[test]
    fn a_frame_reads_back_exactly_with_its_bodies_and_box() {
        let case = HopperCase::dozen_pellets(2);
        let (mut w, _, _) = build(&case, &MaterialDb::paper()).unwrap();
        w.run(50).unwrap();
        // A removed sphere is left out: take the last body's away.
        let last = w.bodies.len() - 1;
        let first = w.bodies[last].first_sphere as usize;
        let n = w.bodies[last].n_spheres as usize;
        for i in first..first + n {
            w.sactive[i] = false;
        }
        let text = frame(&w, 0.25);
        let back = parse_dump(&text).unwrap();
        assert_eq!(back.len(), w.n_spheres() - n);
        for s in &back {
            let i = s.id as usize - 1;
            // Rust prints the shortest decimal that parses back to the same f64.
            assert_eq!((s.pos, s.radius), (w.sph[i].pos, w.radius[i]));
        }
        // The columns the parser does not read: body, material, velocity, spin.
        let lines: Vec<&str> = text.lines().collect();
        let h = lines
            .iter()
            .position(|l| l.starts_with("ITEM: ATOMS"))
            .unwrap();
        assert_eq!(lines[h], format!("ITEM: ATOMS {COLUMNS}"));
        let f: Vec<f64> = lines[h + 1]
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        let i = f[0] as usize - 1;
        assert_eq!(f[1] as u32, w.sbody[i] + 1);
        assert_eq!(f[2] as u8, w.smat[i] + 1);
        assert_eq!(
            [f[6], f[7], f[8]],
            [w.sph[i].vel.x, w.sph[i].vel.y, w.sph[i].vel.z]
        );
        assert_eq!(
            [f[9], f[10], f[11]],
            [w.sph[i].omega.x, w.sph[i].omega.y, w.sph[i].omega.z]
        );
        assert_eq!(&lines[..4], ["ITEM: TIMESTEP", "50", "ITEM: TIME", "0.25"]);
        let bounds = lines
            .iter()
            .position(|l| l.starts_with("ITEM: BOX"))
            .unwrap();
        // The dozen pellets sit in a periodic slice.
        assert_eq!(lines[bounds], "ITEM: BOX BOUNDS pp ff ff");
        assert_eq!(lines[bounds + 1], format!("{} {}", w.cfg.lo.x, w.cfg.hi.x));
    }

    #[test]
    fn frames_refuse_a_bad_interval_and_a_directory_they_cannot_make() {
        let dir = tempfile::tempdir().unwrap();
        for bad in [0.0, -0.1, f64::NAN, f64::INFINITY] {
            let e = Frames::new(dir.path(), bad).unwrap_err().to_string();
            assert!(e.contains("--dump-every-s"), "{e}");
        }
        let file = dir.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = Frames::new(&file.join("frames"), 0.1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a-file") && e.contains("cannot write"), "{e}");
        // A directory with another run's frames is refused and its frames kept.
        let used = dir.path().join("used");
        std::fs::create_dir(&used).unwrap();
        std::fs::write(used.join("flow_00100ms.dump"), "earlier").unwrap();
        std::fs::write(used.join("notes.txt"), "").unwrap();
        let e = Frames::new(&used, 0.1).unwrap_err().to_string();
        assert!(
            e.contains("--dump-dir") && e.contains("(flow_00100ms.dump, 1 in all)"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_to_string(used.join("flow_00100ms.dump")).unwrap(),
            "earlier"
        );
        // Other files do not count.
        std::fs::remove_file(used.join("flow_00100ms.dump")).unwrap();
        assert!(Frames::new(&used, 0.1).is_ok());
    }
}
