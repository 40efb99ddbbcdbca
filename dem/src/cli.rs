//! Command line of the engine: `rates` (the PLC's rate table), `bench` (the LIGGGHTS wedge
//! case), and `discharge` / `repose` for single cases. `feedstation dem ...` and the crate's
//! own `dem` binary both call [`run`].

use crate::DemError;
use crate::rate_run::{self, RatesRequest};
use crate::scenario::hopper::{self, HopperCase};
use crate::scenario::repose::{self, HeapCase};
use crate::scenario::wedge::WedgeCase;
use clap::{Args, Subcommand};
use std::path::PathBuf;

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
        /// Baffle opening heights in mm, comma separated.
        #[arg(long = "baffle-mm", value_delimiter = ',', required = true)]
        baffle_mm: Vec<f64>,
        /// Bin slope θ from the vertical, degrees.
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
        /// Pellet mass per case, g (case size; default: the representative case's).
        #[arg(long = "fill-g")]
        fill_g: Option<f64>,
        /// Periodic slice thickness, mm (default: the representative case's).
        #[arg(long = "slice-mm")]
        slice_mm: Option<f64>,
        /// Result cache (default $XDG_CACHE_HOME/feedstation-dem or <target>/dem-cache).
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
        #[arg(long = "cache-dir")]
        cache_dir: Option<PathBuf>,
        /// Also write the LIGGGHTS data file and STL walls of the case into this directory.
        #[arg(long = "export-liggghts")]
        export_liggghts: Option<PathBuf>,
    },
    /// Run one hopper discharge and print its figures as JSON.
    Discharge {
        #[arg(long = "class")]
        class: String,
        #[arg(long = "baffle-mm")]
        baffle_mm: f64,
        #[arg(long = "slope-deg", default_value_t = 63.0)]
        slope_deg: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Pellet mass, bin width next to the gate, slice thickness and shear-modulus scale
        /// (defaults: the representative case's, `HopperCase::representative`).
        #[arg(long = "fill-g")]
        fill_g: Option<f64>,
        #[arg(long = "slice-mm")]
        slice_mm: Option<f64>,
        #[arg(long = "width-mm")]
        width_mm: Option<f64>,
        #[arg(long = "stiffness-scale")]
        stiffness_scale: Option<f64>,
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Form a heap and print its angle of repose; with --target-deg, calibrate γ.
    Repose {
        #[arg(long = "class")]
        class: String,
        #[arg(long = "surface-energy", default_value_t = 0.15)]
        surface_energy: f64,
        /// Pellets in the column (default: `HeapCase::standard`).
        #[arg(long)]
        pellets: Option<usize>,
        #[arg(long = "target-deg")]
        target_deg: Option<f64>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Shear moduli × this (1 = the paper's; default: `HeapCase::standard`).
        #[arg(long = "stiffness-scale")]
        stiffness_scale: Option<f64>,
        /// γ × stiffness_scale^this (default: `HeapCase::standard`).
        #[arg(long = "cohesion-exponent")]
        cohesion_exponent: Option<f64>,
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
}

fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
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
            fill_g,
            slice_mm,
            cache_dir,
            no_cache,
        } => {
            if replicates == 0 {
                return Err(DemError::Config("--replicates must be at least 1".into()));
            }
            let mut template = HopperCase::representative("A", slope_deg, 28.0, seed);
            let fill_g = fill_g.unwrap_or(template.fill_kg * 1e3);
            let slice_mm = slice_mm.unwrap_or(template.slice * 1e3);
            template.fill_kg = fill_g * 1e-3;
            template.slice = slice_mm * 1e-3;
            let command = format!(
                "feedstation dem rates --class {} --baffle-mm {} --slope-deg {} --replicates {} --seed {} --fill-g {} --slice-mm {} --out {}",
                class.join(","),
                baffle_mm
                    .iter()
                    .map(|b| b.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                slope_deg,
                replicates,
                seed,
                fill_g,
                slice_mm,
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
            let cache = (!no_cache).then(|| cache_dir.unwrap_or_else(rate_run::default_cache_dir));
            let (table, cases, was_cached) = rate_run::compute(&req, cache.as_deref(), true)?;
            if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(d).map_err(|source| DemError::Io {
                    path: d.display().to_string(),
                    source,
                })?;
            }
            std::fs::write(&out, table.to_toml_string()).map_err(|source| DemError::Io {
                path: out.display().to_string(),
                source,
            })?;
            let wall: f64 = cases.iter().map(|c| c.wall_seconds).sum();
            eprintln!(
                "wrote {} ({} entries{}; {:.0} s of case compute)",
                out.display(),
                table.entries.len(),
                if was_cached { ", from cache" } else { "" },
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
            let cache = cache_dir.unwrap_or_else(rate_run::default_cache_dir);
            let (r, w) = wc.bench(threads, steps, Some(&cache))?;
            if json {
                println!("{}", serde_json::to_string(&r).unwrap_or_default());
            } else {
                println!(
                    "wedge: {} spheres, {} steps, {} thread(s): {:.3e} sphere-steps/s, discharge {:.4} kg/s",
                    r.spheres, r.steps, r.threads, r.sphere_steps_per_s, r.discharge_rate_kg_s
                );
                let (builds, blocks) = w.neighbour_stats();
                println!(
                    "  neighbour builds {builds}, force blocks {blocks}, contacts {} + {} wall",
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
            fill_g,
            slice_mm,
            width_mm,
            stiffness_scale,
            threads,
        } => {
            let mut c = HopperCase::representative(&class, slope_deg, baffle_mm, seed);
            if let Some(g) = fill_g {
                c.fill_kg = g * 1e-3;
            }
            if let Some(mm) = slice_mm {
                c.slice = mm * 1e-3;
            }
            if let Some(mm) = width_mm {
                c.trunc_width = mm * 1e-3;
            }
            if let Some(s) = stiffness_scale {
                c.stiffness_scale = s;
            }
            let d = hopper::run(&c, threads)?;
            println!("{}", to_json(&d));
            Ok(())
        }
        DemCommand::Repose {
            class,
            surface_energy,
            pellets,
            target_deg,
            seed,
            stiffness_scale,
            cohesion_exponent,
            threads,
        } => {
            let mut base = HeapCase::standard(&class, surface_energy, seed);
            base.pellets = pellets.unwrap_or(base.pellets);
            base.stiffness_scale = stiffness_scale.unwrap_or(base.stiffness_scale);
            base.cohesion_exponent = cohesion_exponent.unwrap_or(base.cohesion_exponent);
            match target_deg {
                None => println!("{}", to_json(&repose::run(&base, threads)?)),
                Some(t) => println!(
                    "{}",
                    to_json(&repose::calibrate(&base, t, 0.0, 0.5, 6, threads)?)
                ),
            }
            Ok(())
        }
    }
}
