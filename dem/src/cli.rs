//! Command line of the engine: `rates` (the PLC's rate table), `bench` (the LIGGGHTS wedge
//! case), and `discharge` / `repose` / `drum` for single cases. `feedstation dem ...` and the crate's
//! own `dem` binary both call [`run`].

use crate::DemError;
use crate::rate_run::{self, RatesRequest};
use crate::scenario::PelletModel;
use crate::scenario::drum::{self, DrumCase};
use crate::scenario::hopper::{self, BinStl, HopperCase};
use crate::scenario::repose::{self, HeapCase};
use crate::scenario::wedge::WedgeCase;
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// A reader that stops reading (`feedstation report feeds | head`, `dem discharge | head`)
/// makes `println!` panic with "failed printing to stdout: Broken pipe" and a backtrace.
/// Rust ignores SIGPIPE, and resetting it needs `unsafe` (forbidden here), so this panic
/// hook ends the process as SIGPIPE would for a C tool, quietly with status 141 (128 + 13). Only that panic: every
/// other one goes to the default hook. Installed by `feedstation`'s main and the `dem`
/// binary's. In `feedstation` only `println!` on the main thread writes to stdout (the scan
/// and the I/O tasks log to stderr), so this cannot end a running station's scan.
pub fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        // (`payload_as_str` is newer than the MSRV, 1.90.)
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied());
        let broken = msg.is_some_and(|m| {
            m.starts_with("failed printing to stdout") && m.contains("Broken pipe")
        });
        if broken {
            std::process::exit(141);
        }
        default(info);
    }));
}

/// `dem` arguments.
#[derive(Debug, Args)]
pub struct DemArgs {
    #[command(subcommand)]
    pub command: DemCommand,
}

fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum DemCommand {
    /// Compute the feed-rate table (class x baffle height) and write it as TOML.
    Rates {
        /// Pellet classes, comma separated.
        #[arg(long = "class", value_delimiter = ',', required = true)]
        class: Vec<String>,
        /// Baffle opening heights in mm, comma separated, each above 0 and at most the bin's
        /// long wall `250 mm · cot θ + 200 mm` (327.38 mm at 63°; `hopper::baffle_range_mm`).
        #[arg(long = "baffle-mm", value_delimiter = ',', required = true)]
        baffle_mm: Vec<f64>,
        /// Bin slope θ from the vertical, degrees, in the open range the stock bin supports
        /// (3.31° to 90°, `hopper::slope_range_deg`).
        #[arg(long = "slope-deg", default_value_t = 63.0)]
        slope_deg: f64,
        #[arg(long, default_value_t = 1)]
        replicates: u32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Cases run in parallel (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Case choices of every case (default: the representative case's).
        #[command(flatten)]
        case: CaseArgs,
        /// Result cache (default $XDG_CACHE_HOME/feedstation-dem, else
        /// $HOME/.cache/feedstation-dem; with neither set, give this).
        /// Keyed by the case, the material tables and the crate's version, not the build: after
        /// an engine change within one version, use a fresh directory or --no-cache.
        #[arg(long = "cache-dir")]
        cache_dir: Option<PathBuf>,
        #[arg(long = "no-cache")]
        no_cache: bool,
    },
    /// Time the LIGGGHTS comparison case.
    Bench {
        #[arg(long, default_value = "wedge")]
        case: String,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Discharge steps timed.
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
        /// Print the figures as one JSON object.
        #[arg(long)]
        json: bool,
        /// Settling steps before the slot opens (set-up, cached).
        #[arg(long = "settle-steps", default_value_t = 5000)]
        settle_steps: u64,
        /// Settled-bed cache (default as for `rates`).
        #[arg(long = "cache-dir")]
        cache_dir: Option<PathBuf>,
        /// Also write the LIGGGHTS data file and STL walls of the case into this directory.
        #[arg(long = "export-liggghts")]
        export_liggghts: Option<PathBuf>,
    },
    /// Run one hopper discharge and print its figures as JSON, with the case that produced
    /// them under `case`.
    Discharge {
        #[arg(long = "class")]
        class: String,
        /// Baffle opening height, mm (as for `rates`: above 0, at most the long wall).
        #[arg(long = "baffle-mm")]
        baffle_mm: f64,
        /// Bin slope θ from the vertical, degrees (as for `rates`).
        #[arg(long = "slope-deg", default_value_t = 63.0)]
        slope_deg: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        case: CaseArgs,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Print a progress line to stderr when the baffle opens (after the fill and
        /// settle) and then every this many seconds of simulated flow (0: none). The JSON
        /// on stdout is the same either way.
        #[arg(long = "progress-s", default_value_t = 1.0)]
        progress_s: f64,
        /// Case cache shared with `rates` (default as for `rates`); a case computed once is
        /// served from it (its `wall_seconds` are the original run's). Keyed by the case, the
        /// material tables and the crate's version, not the build (see `rates --cache-dir`).
        #[arg(long = "cache-dir")]
        cache_dir: Option<PathBuf>,
        /// Always compute, and do not store the result.
        #[arg(long = "no-cache")]
        no_cache: bool,
        /// Write the case's LIGGGHTS inputs (case.in, rod.txt, bin.stl, baffle.stl) for
        /// bench/liggghts/in.hopper into this directory and exit without running it (needs
        /// --surface-energy 0: LIGGGHTS-PUBLIC has no JKR; see bench/liggghts/hopper.sh).
        #[arg(long = "export-liggghts")]
        export_liggghts: Option<PathBuf>,
        /// Write particle frames into this directory (created if missing) as LIGGGHTS
        /// `dump custom` text, one file per frame, `flow_<ms>ms.dump` from the opening on
        /// (OVITO and ParaView read them; columns in `dem::dump::COLUMNS`). The case is
        /// computed, not served from the cache, and not stored; the JSON is the same. A
        /// directory that already holds frames is refused.
        #[arg(long = "dump-dir")]
        dump_dir: Option<PathBuf>,
        /// Flow time between two frames of --dump-dir, s.
        #[arg(long = "dump-every-s", default_value_t = 0.1, requires = "dump_dir")]
        dump_every_s: f64,
    },
    /// Form a heap and print its angle of repose; with --target-deg, calibrate γ.
    Repose {
        #[arg(long = "class")]
        class: String,
        #[arg(long = "surface-energy", default_value_t = 0.15)]
        surface_energy: f64,
        /// Pellets in the column (default: `HeapCase::standard`).
        #[arg(long, value_parser = heap_pellets)]
        pellets: Option<usize>,
        /// Calibrate γ in [0, 0.5] J/m² to this angle (within 5 %) instead.
        #[arg(long = "target-deg", value_parser = repose_angle)]
        target_deg: Option<f64>,
        #[command(flatten)]
        stop: StopArgs,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        model: ModelArgs,
        /// The heap's size: `standard` (the documented 40 mm slice, 120 mm base, shear
        /// moduli × 0.1) or `large` (scaled to the class's pellet length L: base 15 L, slice
        /// 5 L, column 8 L, the paper's stiffness; `HeapCase::large`). The options below
        /// override single fields of either.
        #[arg(long = "heap", value_enum, default_value_t = HeapSize::Standard)]
        heap: HeapSize,
        /// How the heap is formed: `lifted` (the column's walls are lifted) or `poured`
        /// (layers released over a stream two pellet cells wide, `HeapCase::poured`;
        /// `--column-mm` then sets the stream's width).
        #[arg(long = "method", value_enum, default_value_t = repose::HeapMethod::Lifted)]
        method: repose::HeapMethod,
        /// Periodic slice length along the base's edge, mm.
        #[arg(long = "slice-mm")]
        slice_mm: Option<f64>,
        /// Width of the base plate, mm (the heap's toes sit on its rims).
        #[arg(long = "base-mm")]
        base_mm: Option<f64>,
        /// Width of the central column between the two lifted walls, mm.
        #[arg(long = "column-mm")]
        column_mm: Option<f64>,
        /// Height of the rims at both base edges, mm (0: a bare plate, whose edges alone
        /// fix the heap's toes).
        #[arg(long = "rim-mm")]
        rim_mm: Option<f64>,
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Turn a drum of pellets and print its bed's dynamic angle of repose; with
    /// --target-deg, calibrate γ to an angle
    /// (`DrumCase::standard`: radius 6 pellet lengths, slice 4, 35 % full, 10 rpm, 16 ribs,
    /// the paper's stiffness; the options below override single fields).
    Drum {
        #[arg(long = "class")]
        class: String,
        #[arg(long = "surface-energy", default_value_t = 0.15)]
        surface_energy: f64,
        /// Calibrate γ in [0, 0.5] J/m² to this angle (within 5 %) instead.
        #[arg(long = "target-deg", value_parser = repose_angle)]
        target_deg: Option<f64>,
        #[command(flatten)]
        stop: StopArgs,
        /// Which reading --target-deg matches: `mean` (the dynamic angle) or `upper` (the
        /// samples' 90th percentile, the angle before an avalanche).
        #[arg(long = "reading", value_enum, default_value_t = drum::DrumReading::Mean)]
        reading: drum::DrumReading,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Inner radius of the drum, mm.
        #[arg(long = "radius-mm")]
        radius_mm: Option<f64>,
        /// Periodic slice along the drum's axis, mm.
        #[arg(long = "slice-mm")]
        slice_mm: Option<f64>,
        /// Fraction of the drum's volume the bed fills at bulk density (below 0.5).
        #[arg(long)]
        fill: Option<f64>,
        /// Turns per minute.
        #[arg(long)]
        rpm: Option<f64>,
        /// Radial ribs on the drum's inside (0: a smooth steel drum).
        #[arg(long)]
        lifters: Option<usize>,
        /// Height of the ribs, mm.
        #[arg(long = "lifter-mm")]
        lifter_mm: Option<f64>,
        /// Turns before the surface is sampled.
        #[arg(long = "spin-up-turns")]
        spin_up_turns: Option<f64>,
        /// Turns over which the surface is sampled (every 20 ms; default three).
        #[arg(long = "measure-turns")]
        measure_turns: Option<f64>,
        #[command(flatten)]
        model: ModelArgs,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Case cache shared with `rates` and `discharge` (default as for `rates`): a drum
        /// computed once, here, in a calibration or in the slow test, is served from it
        /// (its `wall_s` is the original run's).
        #[arg(long = "cache-dir")]
        cache_dir: Option<PathBuf>,
        /// Always compute, and do not store the result.
        #[arg(long = "no-cache")]
        no_cache: bool,
    },
}

/// When a calibration (`repose` or `drum` with --target-deg) stops ([`repose::Stop`]).
#[derive(Debug, Clone, clap::Args)]
pub struct StopArgs {
    /// Go on until a reading is within this many degrees of the target (e.g. the reading's
    /// own standard error) instead of stopping at the first one within 5 % (the seed's
    /// rule, the default), and return the closest one within 5 % if none gets that close.
    #[arg(long = "converge-deg", requires = "target_deg")]
    pub converge_deg: Option<f64>,
    /// Readings to evaluate beyond the bracket's two ends, at most.
    #[arg(long = "max-iter", default_value_t = 6, requires = "target_deg")]
    pub max_iter: usize,
}

impl StopArgs {
    pub fn stop(&self) -> repose::Stop {
        repose::Stop {
            converge_deg: self.converge_deg,
            max_iter: self.max_iter,
        }
    }
}

/// The pellet-model options of `repose` and `drum`: each given one overrides that field of
/// the case's [`PelletModel`] (default: the case's, i.e. the hopper's rolling form and
/// pellet contacts, the paper's sliding friction, γ kept when softened).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ModelArgs {
    /// Shear moduli × this (1 = the paper's).
    #[arg(long = "stiffness-scale")]
    pub stiffness_scale: Option<f64>,
    /// γ × stiffness_scale^this.
    #[arg(long = "cohesion-exponent")]
    pub cohesion_exponent: Option<f64>,
    /// Rolling friction form.
    #[arg(long = "rolling", value_enum)]
    pub rolling: Option<crate::contact::RollingModel>,
    /// How the sphere contacts between two pellets add up (as for `discharge`).
    #[arg(long = "clump-contacts", value_enum)]
    pub clump_contacts: Option<crate::contact::ClumpContacts>,
    /// Sliding friction × K, or PP,STEEL separately (as for `discharge`).
    #[arg(long = "sliding-scale", value_delimiter = ',', num_args = 1)]
    pub sliding_scale: Option<Vec<f64>>,
}

impl ModelArgs {
    /// Overrides the fields of `model` that were given, refusing a bad value by its flag.
    fn apply(&self, model: &mut PelletModel) -> Result<(), DemError> {
        if let Some(k) = positive("stiffness-scale", self.stiffness_scale)? {
            model.stiffness_scale = k;
        }
        if let Some(e) = self.cohesion_exponent {
            model.cohesion_exponent = e;
        }
        if let Some(v) = &self.sliding_scale {
            model.sliding_scale = sliding_pair(v)?;
        }
        model.rolling = self.rolling.unwrap_or(model.rolling);
        model.clump_contacts = self.clump_contacts.unwrap_or(model.clump_contacts);
        Ok(())
    }
}

/// Case choices of a single discharge; every default is the representative case's
/// (`HopperCase::representative`).
#[derive(Debug, Clone, Args)]
pub struct CaseArgs {
    /// Pellet mass in the slice, g.
    #[arg(long = "fill-g")]
    pub fill_g: Option<f64>,
    /// Periodic slice thickness along the trough, mm.
    #[arg(long = "slice-mm")]
    pub slice_mm: Option<f64>,
    /// Width of the bin kept next to the gate, mm.
    #[arg(long = "width-mm")]
    pub width_mm: Option<f64>,
    /// Multiplier of both shear moduli (1 = the paper's).
    #[arg(long = "stiffness-scale")]
    pub stiffness_scale: Option<f64>,
    /// The surface energy is scaled by stiffness-scale^this (0.4 Washino, 0 keeps pull-off).
    #[arg(long = "cohesion-exponent")]
    pub cohesion_exponent: Option<f64>,
    /// Pellet JKR surface energy γ, J/m² (default: pellets.csv).
    #[arg(long = "surface-energy")]
    pub surface_energy: Option<f64>,
    /// JKR surface energy γ of the pellet–steel pair, J/m², on every wall (default 0: the
    /// paper gives none for that pair; a diagnostic reading).
    #[arg(long = "wall-surface-energy")]
    pub wall_surface_energy: Option<f64>,
    /// Spheres per pellet rod for every class (the seed's model: 6).
    #[arg(long = "spheres-per-pellet", conflicts_with = "max_groove")]
    pub spheres_per_pellet: Option<usize>,
    /// Per class, the fewest spheres (at least 6) whose grooves are no deeper than this
    /// fraction of the sphere radius (0.1: A gets 11, B and C 6).
    #[arg(long = "max-groove")]
    pub max_groove: Option<f64>,
    /// Normal force of the Coulomb limit of cohesive contacts.
    #[arg(long = "cohesive-friction", value_enum)]
    pub cohesive_friction: Option<crate::contact::CohesiveFriction>,
    /// Normal force of the rolling torque of cohesive contacts.
    #[arg(long = "rolling-load", value_enum)]
    pub rolling_load: Option<crate::contact::RollingLoad>,
    /// Longest simulated flow after opening, s. `rates` needs at least 0.21 s: the steady
    /// rate is fitted to 3 or more samples 0.02 s apart from 0.1 s after the 0.05 s stroke
    /// (`hopper::min_flow_time`).
    #[arg(long = "max-flow-s")]
    pub max_flow_s: Option<f64>,
    /// Pellet orientations of the lattice fill.
    #[arg(long = "fill-orientation", value_enum)]
    pub fill_orientation: Option<hopper::FillOrientation>,
    /// Rolling friction model (default cdt: relative angular velocity).
    #[arg(long = "rolling", value_enum)]
    pub rolling: Option<crate::contact::RollingModel>,
    /// Lever arm of the directional rolling torque: the sphere's radius (default) or the
    /// contact point's distance from the pellet's centre of mass (the paper's package's
    /// manual); only with --rolling directional.
    #[arg(long = "rolling-arm", value_enum)]
    pub rolling_arm: Option<crate::contact::RollingArm>,
    /// How the sphere-pair contacts between two pellets add up: each a full contact
    /// (default, the seed's), or shared so that two pellets press and cohere like one
    /// sphere pair (a diagnostic of multi-sphere over-stiffness and multiplied cohesion).
    #[arg(long = "clump-contacts", value_enum)]
    pub clump_contacts: Option<crate::contact::ClumpContacts>,
    /// Multiplier of the paper's rolling friction coefficients (both pairs; 1 = the paper's).
    #[arg(long = "rolling-scale")]
    pub rolling_scale: Option<f64>,
    /// Multiplier of the paper's sliding friction coefficients: K for both pairs, or
    /// PP,STEEL for pellet–pellet (0.41) and pellet–steel (0.30) apart; 1 = the paper's.
    #[arg(long = "sliding-scale", value_delimiter = ',', num_args = 1)]
    pub sliding_scale: Option<Vec<f64>>,
    /// Multiplier of the pellet–steel sliding friction on the baffle plate alone (after
    /// --sliding-scale; 0 = a frictionless gate face): a diagnostic, 1 = the paper's.
    #[arg(long = "baffle-sliding-scale")]
    pub baffle_sliding_scale: Option<f64>,
    /// A user's own bin: STL walls (ASCII or binary) replacing the stock bin's floor and
    /// back wall (x along the trough, y across towards the gate at y = 250 mm, z up, gate
    /// floor at z = 0; see docs/dem.md).
    #[arg(long = "bin-stl")]
    pub bin_stl: Option<PathBuf>,
    /// Metres per STL unit (default 0.001: the file is in millimetres).
    #[arg(long = "stl-scale", default_value_t = hopper::STL_SCALE_MM)]
    pub stl_scale: f64,
    /// Close the slice with flat steel end walls instead of the periodic boundary (with
    /// --slice-mm 500 and the fill scaled to it: the paper's whole 500 mm bin).
    #[arg(long = "end-walls")]
    pub end_walls: bool,
    /// A horizontal steel apron continuing the gate floor this far past the gate before
    /// the pellets fall off, mm (default 0: no floor past the gate, the paper's outlet);
    /// a diagnostic of the outlet's surroundings. Stock bin only.
    #[arg(long = "apron-mm")]
    pub apron_mm: Option<f64>,
    /// Length of the gate's opening along the trough, centred in the slice, mm (default:
    /// the whole slice, the reading of the paper's bin); beside it the gate plane is fixed
    /// steel wall. With --end-walls --slice-mm 500, a gate of that length in the paper's
    /// trough.
    #[arg(long = "gate-mm")]
    pub gate_mm: Option<f64>,
    /// Pellet sizes: drawn from pellets.csv (default) or all of the class's mean size (as
    /// LIGGGHTS's template; a diagnostic of the size spread).
    #[arg(long = "pellet-sizes", value_enum)]
    pub pellet_sizes: Option<hopper::PelletSizes>,
    /// Start from a settled bed instead of filling: the one-frame LIGGGHTS dump (id, x, y,
    /// z, radius) that bench/liggghts/in.hopper writes at the baffle's opening
    /// (settled.dump), for the same case. Stock periodic bin only.
    #[arg(long = "start-bed")]
    pub start_bed: Option<PathBuf>,
    /// What the Coulomb limit holds: the whole tangential force (default, as LAMMPS) or the
    /// spring alone, the damping added only while it holds (LIGGGHTS-PUBLIC 3.8's rule; a
    /// diagnostic for the comparison with it).
    #[arg(long = "coulomb-limit", value_enum)]
    pub coulomb_limit: Option<crate::contact::CoulombLimit>,
    /// Which mass sets the contacts' damping: the body masses (default, the shipped
    /// table's model), or the effective mass along the normal at the contact point,
    /// shared among the contacts of a body pair (or a body and a wall), so that a rod's
    /// impact rebounds with the input restitution.
    #[arg(long = "contact-damping", value_enum)]
    pub contact_damping: Option<crate::contact::ContactDamping>,
    /// Whether a contact without cohesion may pull at its end, where the damping outweighs
    /// the elastic force (default, the shipped table's model), or its normal force is
    /// clamped at 0.
    #[arg(long = "damping-tension", value_enum)]
    pub damping_tension: Option<crate::contact::DampingTension>,
}

/// `v` itself, or an error naming `--name` when it is not a positive number.
fn positive(name: &str, v: Option<f64>) -> Result<Option<f64>, DemError> {
    match v {
        Some(x) if !(x > 0.0 && x.is_finite()) => Err(DemError::Config(format!(
            "--{name} must be a positive number, got {x}"
        ))),
        _ => Ok(v),
    }
}

/// `v` itself, or an error naming `--name` when it is negative or not a number.
fn non_negative(name: &str, v: Option<f64>) -> Result<Option<f64>, DemError> {
    match v {
        Some(x) if !(x >= 0.0 && x.is_finite()) => Err(DemError::Config(format!(
            "--{name} must be at least 0, got {x}"
        ))),
        _ => Ok(v),
    }
}

/// `--sliding-scale K` or `PP,STEEL` as the two multipliers `[pellet–pellet, pellet–steel]`.
fn sliding_pair(v: &[f64]) -> Result<[f64; 2], DemError> {
    for &k in v {
        non_negative("sliding-scale", Some(k))?;
    }
    match *v {
        [k] => Ok([k, k]),
        [pp, steel] => Ok([pp, steel]),
        _ => Err(DemError::Config(format!(
            "--sliding-scale takes K or PP,STEEL (one or two numbers), got {} numbers",
            v.len()
        ))),
    }
}

/// The heap sizes of `dem repose --heap`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HeapSize {
    /// `HeapCase::standard`.
    Standard,
    /// `HeapCase::large`.
    Large,
}

/// The command-line spelling of a value of a clap value enum.
fn enum_name<T: clap::ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

impl CaseArgs {
    /// The given choices other than `--fill-g`, `--slice-mm` and `--rolling` (which the
    /// provenance always spells out), as command-line flags (each with a leading space), for
    /// a table's provenance.
    pub fn other_flags(&self) -> String {
        let mut f = String::new();
        let mut add = |name: &str, v: Option<String>| {
            if let Some(v) = v {
                f += &format!(" --{name} {v}");
            }
        };
        add("width-mm", self.width_mm.map(|v| v.to_string()));
        add(
            "stiffness-scale",
            self.stiffness_scale.map(|v| v.to_string()),
        );
        add(
            "cohesion-exponent",
            self.cohesion_exponent.map(|v| v.to_string()),
        );
        add("surface-energy", self.surface_energy.map(|v| v.to_string()));
        add(
            "wall-surface-energy",
            self.wall_surface_energy.map(|v| v.to_string()),
        );
        add(
            "spheres-per-pellet",
            self.spheres_per_pellet.map(|v| v.to_string()),
        );
        add("max-groove", self.max_groove.map(|v| v.to_string()));
        add(
            "cohesive-friction",
            self.cohesive_friction.as_ref().map(enum_name),
        );
        add("rolling-load", self.rolling_load.as_ref().map(enum_name));
        add("rolling-arm", self.rolling_arm.as_ref().map(enum_name));
        add("max-flow-s", self.max_flow_s.map(|v| v.to_string()));
        add("rolling-scale", self.rolling_scale.map(|v| v.to_string()));
        add(
            "sliding-scale",
            self.sliding_scale.as_ref().map(|v| {
                v.iter()
                    .map(|k| k.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            }),
        );
        add(
            "baffle-sliding-scale",
            self.baffle_sliding_scale.map(|v| v.to_string()),
        );
        add(
            "clump-contacts",
            self.clump_contacts.as_ref().map(enum_name),
        );
        add(
            "fill-orientation",
            self.fill_orientation.as_ref().map(enum_name),
        );
        if let Some(p) = &self.bin_stl {
            add("bin-stl", Some(p.display().to_string()));
            add("stl-scale", Some(self.stl_scale.to_string()));
        }
        add("apron-mm", self.apron_mm.map(|v| v.to_string()));
        add("gate-mm", self.gate_mm.map(|v| v.to_string()));
        add("pellet-sizes", self.pellet_sizes.as_ref().map(enum_name));
        add(
            "start-bed",
            self.start_bed.as_ref().map(|p| p.display().to_string()),
        );
        add("coulomb-limit", self.coulomb_limit.as_ref().map(enum_name));
        add(
            "contact-damping",
            self.contact_damping.as_ref().map(enum_name),
        );
        add(
            "damping-tension",
            self.damping_tension.as_ref().map(enum_name),
        );
        if self.end_walls {
            f += " --end-walls";
        }
        f
    }

    /// Overrides the given fields of `c` (and reads the user's STL bin); rejects values no
    /// case can run with.
    pub fn apply(&self, c: &mut HopperCase) -> Result<(), DemError> {
        if self.bin_stl.is_some() && self.width_mm.is_some() {
            return Err(DemError::Config(
                "--width-mm cannot be used with --bin-stl: the mesh sets the back of the bin"
                    .into(),
            ));
        }
        if let Some(g) = positive("fill-g", self.fill_g)? {
            c.fill_kg = g * 1e-3;
        }
        if let Some(mm) = positive("slice-mm", self.slice_mm)? {
            c.slice = mm * 1e-3;
        }
        if let Some(mm) = positive("width-mm", self.width_mm)? {
            c.trunc_width = mm * 1e-3;
        }
        if let Some(s) = positive("stiffness-scale", self.stiffness_scale)? {
            c.stiffness_scale = s;
        }
        if let Some(t) = positive("max-flow-s", self.max_flow_s)? {
            c.max_flow_time = t;
        }
        if let Some(e) = self.cohesion_exponent {
            c.cohesion_exponent = e;
        }
        if let Some(g) = non_negative("surface-energy", self.surface_energy)? {
            c.surface_energy = Some(g);
        }
        if let Some(g) = non_negative("wall-surface-energy", self.wall_surface_energy)? {
            c.wall_surface_energy = g;
        }
        if let Some(n) = self.spheres_per_pellet {
            if n < 2 {
                return Err(DemError::Config(format!(
                    "--spheres-per-pellet must be at least 2, got {n}"
                )));
            }
            c.rod = hopper::RodSpheres::Fixed(n);
        }
        if let Some(g) = positive("max-groove", self.max_groove)? {
            c.rod = hopper::RodSpheres::MaxGroove(g);
        }
        if let Some(r) = self.rolling {
            c.rolling = r;
        }
        if let Some(a) = self.rolling_arm {
            c.rolling_arm = a;
        }
        if let Some(m) = self.clump_contacts {
            c.clump_contacts = m;
        }
        if let Some(k) = non_negative("rolling-scale", self.rolling_scale)? {
            c.rolling_scale = k;
        }
        if let Some(v) = &self.sliding_scale {
            c.sliding_scale = sliding_pair(v)?;
        }
        if let Some(k) = non_negative("baffle-sliding-scale", self.baffle_sliding_scale)? {
            c.baffle_sliding_scale = k;
        }
        if let Some(f) = self.fill_orientation {
            c.fill = f;
        }
        if let Some(f) = self.cohesive_friction {
            c.cohesive_friction = f;
        }
        if let Some(f) = self.rolling_load {
            c.rolling_load = f;
        }
        if let Some(f) = &self.bin_stl {
            c.bin_stl = Some(BinStl::from_file(f, self.stl_scale)?);
        }
        c.end_walls |= self.end_walls;
        if let Some(mm) = non_negative("apron-mm", self.apron_mm)? {
            c.apron = mm * 1e-3;
        }
        if let Some(mm) = non_negative("gate-mm", self.gate_mm)? {
            c.gate = mm * 1e-3;
        }
        if let Some(s) = self.pellet_sizes {
            c.sizes = s;
        }
        if let Some(f) = &self.start_bed {
            c.start_bed = Some(crate::scenario::liggghts::StartBed::from_file(f)?);
        }
        if let Some(r) = self.coulomb_limit {
            c.coulomb_limit = r;
        }
        if let Some(d) = self.contact_damping {
            c.contact_damping = d;
        }
        if let Some(d) = self.damping_tension {
            c.damping_tension = d;
        }
        Ok(())
    }
}

/// One progress line of `discharge`.
pub fn progress_line(p: &hopper::FlowProgress) -> String {
    if p.t == 0.0 {
        return format!(
            "t 0.00 s: the baffle opens on a settled bed of {:.0} g, wall {:.0} s (fill and settle)",
            p.total_kg * 1e3,
            p.wall_s
        );
    }
    format!(
        "t {:.2} s: {:.0} of {:.0} g through ({:.1} %), {:.3} kg/s since the last line (trough), wall {:.0} s",
        p.t,
        p.passed_kg * 1e3,
        p.total_kg * 1e3,
        100.0 * p.passed_kg / p.total_kg.max(1e-12),
        p.recent_rate_kg_s,
        p.wall_s
    )
}

fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}

/// What `dem discharge` prints: the result, then under `case` the case that produced it
/// (serialized the way the case cache's keys are: lengths in m, options at their defaults
/// left out), so a run's JSON says what was run without its file name.
#[derive(serde::Serialize)]
struct DischargeReport<'a> {
    #[serde(flatten)]
    result: &'a hopper::Discharge,
    /// What `rate_kg_s` is: `"steady"`, the steady window's slope, or `"mean_over_flow"`, the
    /// mean over the whole flow, opening stroke included, of a bed that drained before the
    /// window ([`hopper::rate_is_steady`]; a rate table refuses such a case).
    rate_basis: &'static str,
    case: &'a HopperCase,
}

/// The `rate_basis` of a discharge of `case`: see [`DischargeReport`].
fn rate_basis(case: &HopperCase, d: &hopper::Discharge) -> &'static str {
    if d.clogged || hopper::rate_is_steady(&d.samples, case.lift_time, d.mass_total_kg) {
        "steady"
    } else {
        "mean_over_flow"
    }
}

/// Refuses a `--baffle-mm` opening outside the range the case's bin can have
/// ([`hopper::baffle_range_mm`]: above 0 and at most the gate plane's height, the long wall
/// `L = 250 mm · cot θ + 200 mm` of the stock bin, 327.4 mm at 63°), naming the flag and the
/// value, before any case runs. A slot higher than L is not a wider opening (the plate's lower
/// edge is past the wall's top at L: the gate is wide open), and 0 or less never opens. An
/// opening lower than a pellet is accepted: it is a gate that clogs.
fn check_baffles(case: &HopperCase, baffles_mm: &[f64]) -> Result<(), DemError> {
    let (lo, hi) = hopper::baffle_range_mm(case)?;
    // (Written so that NaN fails.)
    if let Some(&b) = baffles_mm.iter().find(|&&b| !(b > lo && b <= hi)) {
        // Shown rounded down: a value printed as allowed is allowed (433.1288 mm at 47° is
        // "at most 433.12", not 433.13, which is refused).
        let hi = (hi * 100.0).floor() / 100.0;
        let bin = if case.bin_stl.is_some() {
            "the gate plane's height, the higher of the stock long wall and the STL bin's top"
        } else {
            "the bin's long wall, 250 mm · cot θ + 200 mm"
        };
        return Err(DemError::Config(format!(
            "the baffle opening (--baffle-mm) must be above {lo} mm and at most {hi:.2} mm at \
             --slope-deg {}, got {b}: the baffle is the gate in the long wall, lifted by the \
             opening from the gate floor, so 0 or less never opens it, and at {hi:.2} mm ({bin}) \
             it clears the wall's top and the gate is wide open (a higher slot is not a wider \
             opening); an opening lower than a pellet is allowed (it clogs)",
            case.slope_deg
        )));
    }
    Ok(())
}

/// `--target-deg`: an angle of repose, strictly between 0° and 90° (a heap at 95° calibrated
/// toward the impossible).
fn repose_angle(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if x > 0.0 && x < 90.0 {
        Ok(x)
    } else {
        Err(format!(
            "an angle of repose lies strictly between 0 and 90 degrees, got {x}"
        ))
    }
}

/// `--pellets`: at least two (zero gave a heap of angle 0 and height 0, reported as found).
fn heap_pellets(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("{e}"))?;
    if n >= 2 {
        Ok(n)
    } else {
        Err(format!("a heap needs at least 2 pellets, got {n}"))
    }
}

/// Runs a `dem` subcommand.
pub fn run(args: DemArgs) -> Result<(), DemError> {
    match args.command {
        DemCommand::Rates {
            class,
            baffle_mm,
            slope_deg,
            replicates,
            seed,
            out,
            threads,
            case,
            cache_dir,
            no_cache,
        } => {
            let mut template = HopperCase::representative("A", slope_deg, 28.0, seed);
            case.apply(&mut template)?;
            check_baffles(&template, &baffle_mm)?;
            // Case size and rolling model always explicit (defaults that have changed
            // before), then every other choice that was given.
            let command = format!(
                "feedstation dem rates --class {} --baffle-mm {} --slope-deg {} --replicates {} --seed {} --fill-g {} --slice-mm {} --rolling {}{} --out {}",
                class.join(","),
                baffle_mm
                    .iter()
                    .map(|b| b.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                slope_deg,
                replicates,
                seed,
                template.fill_kg * 1e3,
                template.slice * 1e3,
                enum_name(&template.rolling),
                case.other_flags(),
                out.display()
            );
            let req = RatesRequest {
                classes: class,
                baffles_mm: baffle_mm,
                slope_deg,
                replicates,
                seed,
                template,
                threads: threads.unwrap_or_else(default_threads),
                command,
            };
            // Everything that can be refused is refused before a case runs: the request
            // (classes, openings, replicates, every case's own check and the build of its
            // world), the output file, and (in `compute_checked`) the cache directories.
            req.check()?;
            rate_run::check_output(&out)?;
            let cache = if no_cache {
                None
            } else {
                Some(rate_run::cache_dir_or_default(cache_dir)?)
            };
            let (table, cases, used) = rate_run::compute_checked(&req, cache.as_deref(), true)?;
            if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(d).map_err(|source| DemError::Write {
                    path: d.display().to_string(),
                    source,
                })?;
            }
            // Whole or not at all: a write that fails part-way (a full disk) or is
            // interrupted leaves the previous table at `out` as it was.
            rate_run::write_atomic(&out, table.to_toml_string().as_bytes())?;
            let wall: f64 = cases.iter().map(|c| c.wall_seconds).sum();
            let from = if used.table {
                ", from the table cache".to_string()
            } else if used.cases > 0 {
                format!(
                    ", {} of {} cases from the case cache",
                    used.cases,
                    cases.len()
                )
            } else {
                String::new()
            };
            eprintln!(
                "wrote {} ({} entries{}; {:.0} s of case compute)",
                out.display(),
                table.entries.len(),
                from,
                wall
            );
            Ok(())
        }
        DemCommand::Bench {
            case,
            threads,
            steps,
            json,
            settle_steps,
            cache_dir,
            export_liggghts,
        } => {
            if case != "wedge" {
                return Err(DemError::Config(format!(
                    "unknown bench case `{case}` (known: wedge)"
                )));
            }
            let wc = WedgeCase {
                settle_steps,
                ..Default::default()
            };
            if let Some(d) = &export_liggghts {
                wc.export_liggghts(d)?;
            }
            let cache = rate_run::cache_dir_or_default(cache_dir)?;
            let (r, w) = wc.bench(threads, steps, Some(&cache))?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string(&r).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
                );
            } else {
                println!(
                    "wedge: {} spheres, {} steps, {} thread(s): {:.3e} sphere-steps/s, discharge {:.4} kg/s, state {}",
                    r.spheres,
                    r.steps,
                    r.threads,
                    r.sphere_steps_per_s,
                    r.discharge_rate_kg_s,
                    r.state_digest
                );
                let (builds, blocks) = w.neighbour_stats();
                let (ps, ws) = w.slot_counts();
                println!(
                    "  neighbour builds {builds}, force blocks {blocks}, contacts {} + {} wall, \
                     candidate slots {ps} + {ws} wall",
                    w.n_contacts(),
                    w.wall_contacts().len()
                );
                for c in &w.counters {
                    println!(
                        "  {:<22} {:>9.3} s  {:>12} items",
                        c.name, c.seconds, c.items
                    );
                }
            }
            Ok(())
        }
        DemCommand::Discharge {
            class,
            baffle_mm,
            slope_deg,
            seed,
            case,
            threads,
            progress_s,
            cache_dir,
            no_cache,
            export_liggghts,
            dump_dir,
            dump_every_s,
        } => {
            if !progress_s.is_finite() || progress_s < 0.0 {
                return Err(DemError::Config(format!(
                    "--progress-s must be a finite number of seconds, at least 0 (got {progress_s})"
                )));
            }
            let mut c = HopperCase::representative(&class, slope_deg, baffle_mm, seed);
            case.apply(&mut c)?;
            check_baffles(&c, &[baffle_mm])?;
            // Before the case cache is asked: a case no run can make is refused, not served.
            crate::material::MaterialDb::paper().class(&c.class)?;
            hopper::check(&c)?;
            if let Some(dir) = export_liggghts {
                let e = crate::scenario::liggghts::export_hopper(&c, &dir)?;
                println!(
                    "{}",
                    serde_json::json!({
                        "dir": dir.display().to_string(),
                        "files": e.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
                        "pellets": e.pellets,
                        "spheres_per_pellet": e.spheres_per_pellet,
                        "dt": e.dt,
                        "insert_seed": e.insert_seed,
                    })
                );
                return Ok(());
            }
            // The case's world built as its run builds it, without a step (the fill placed or
            // counted, a user's STL placed, a settled bed matched), as `rates` does for every
            // case: a case that cannot be built is refused before a frame directory is made
            // or the case cache is asked. (The export above builds no world: the deck fills
            // its own.)
            hopper::preflight(std::slice::from_ref(&c))?;
            let mut report = |p: &hopper::FlowProgress| eprintln!("{}", progress_line(p));
            let d = if let Some(dir) = dump_dir {
                let mut frames = crate::dump::Frames::new(&dir, dump_every_s)?;
                let d = hopper::run_with_frames(
                    &c,
                    threads,
                    progress_s,
                    &mut report,
                    Some(&mut frames),
                )?;
                eprintln!("{} frames in {}", frames.written.len(), dir.display());
                d
            } else if no_cache {
                hopper::run_observed(&c, threads, progress_s, &mut report)?
            } else {
                let cc = rate_run::CaseCache::new(&rate_run::cache_dir_or_default(cache_dir)?);
                let (d, cached) = cc.load_or_run_observed(&c, threads, progress_s, &mut report)?;
                if cached {
                    eprintln!("served from the case cache");
                }
                d
            };
            let basis = rate_basis(&c, &d);
            if basis != "steady" {
                eprintln!(
                    "note: rate_kg_s is the mean over the whole flow, opening stroke included, \
                     not a steady rate: the bed drained (or the window ended) before the steady \
                     window from {} s held {} samples (`dem rates` refuses such a case; a larger \
                     --fill-g, or a --max-flow-s of at least {} s, gives one)",
                    rate_run::secs(c.lift_time + hopper::STEADY_DELAY_S),
                    hopper::STEADY_MIN_SAMPLES,
                    rate_run::secs(hopper::min_flow_time(c.lift_time))
                );
            }
            println!(
                "{}",
                to_json(&DischargeReport {
                    result: &d,
                    rate_basis: basis,
                    case: &c
                })
            );
            Ok(())
        }
        DemCommand::Repose {
            class,
            surface_energy,
            pellets,
            target_deg,
            stop,
            seed,
            model,
            heap,
            method,
            slice_mm,
            base_mm,
            column_mm,
            rim_mm,
            threads,
        } => {
            let mut base = match heap {
                HeapSize::Standard => HeapCase::standard(&class, surface_energy, seed),
                HeapSize::Large => HeapCase::large(&class, surface_energy, seed)?,
            };
            if method == repose::HeapMethod::Poured {
                base = base.poured()?;
            }
            for (flag, v, field, per_mm) in [
                ("slice-mm", slice_mm, &mut base.slice, 1e-3),
                ("base-mm", base_mm, &mut base.base_half_width, 0.5e-3),
                ("column-mm", column_mm, &mut base.column_width, 1e-3),
            ] {
                if let Some(mm) = positive(flag, v)? {
                    *field = mm * per_mm;
                }
            }
            if let Some(mm) = non_negative("rim-mm", rim_mm)? {
                base.rim_height = mm * 1e-3;
            }
            model.apply(&mut base.model)?;
            base.pellets = pellets.unwrap_or(base.pellets);
            match target_deg {
                None => println!(
                    "{}",
                    to_json(&repose::HeapRun {
                        heap: repose::run(&base, threads)?,
                        case: base,
                    })
                ),
                Some(t) => println!(
                    "{}",
                    to_json(&repose::calibrate(
                        &base,
                        t,
                        0.0,
                        0.5,
                        stop.stop(),
                        threads
                    )?)
                ),
            }
            Ok(())
        }
        DemCommand::Drum {
            class,
            surface_energy,
            target_deg,
            stop,
            reading,
            seed,
            radius_mm,
            slice_mm,
            fill,
            rpm,
            lifters,
            lifter_mm,
            spin_up_turns,
            measure_turns,
            model,
            threads,
            cache_dir,
            no_cache,
        } => {
            let mut case = DrumCase::standard(&class, surface_energy, seed)?;
            for (flag, v, field, scale) in [
                ("radius-mm", radius_mm, &mut case.radius, 1e-3),
                ("slice-mm", slice_mm, &mut case.slice, 1e-3),
                ("fill", fill, &mut case.fill, 1.0),
                ("rpm", rpm, &mut case.rpm, 1.0),
                ("measure-turns", measure_turns, &mut case.measure_turns, 1.0),
            ] {
                if let Some(x) = positive(flag, v)? {
                    *field = x * scale;
                }
            }
            for (flag, v, field, scale) in [
                ("lifter-mm", lifter_mm, &mut case.lifter_height, 1e-3),
                ("spin-up-turns", spin_up_turns, &mut case.spin_up_turns, 1.0),
            ] {
                if let Some(x) = non_negative(flag, v)? {
                    *field = x * scale;
                }
            }
            model.apply(&mut case.model)?;
            case.lifters = lifters.unwrap_or(case.lifters);
            if case.lifters == 0 {
                case.lifter_height = 0.0;
            }
            let cache = if no_cache {
                None
            } else {
                Some(rate_run::CaseCache::new(&rate_run::cache_dir_or_default(
                    cache_dir,
                )?))
            };
            match target_deg {
                None => {
                    let (d, cached) = drum::run_cached(&case, threads, cache.as_ref())?;
                    if cached {
                        eprintln!("served from the case cache");
                    }
                    println!("{}", to_json(&drum::DrumRun { drum: d, case }))
                }
                Some(t) => println!(
                    "{}",
                    to_json(&drum::calibrate(
                        &case,
                        reading,
                        t,
                        0.0,
                        0.5,
                        stop.stop(),
                        threads,
                        cache.as_ref()
                    )?)
                ),
            }
            Ok(())
        }
    }
}
