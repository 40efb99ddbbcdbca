//! Command-line front end shared by `feedstation analyze` and the crate's own `analyze`
//! binary: arguments, model set-up, and the printed report.

use crate::analysis::{AnalysisOptions, analyze};
use crate::baseline::Model;
use crate::{ValidationError, data, plots, report};
use rates::RateTable;
use rates::stroke::MotionLimits;
use std::path::PathBuf;

/// `analyze FILE [--json] [--plots DIR] [--rates FILE] [servo limits]`.
#[derive(Debug, Clone, clap::Args)]
pub struct AnalyzeArgs {
    /// Bench log CSV: one row per timed feed (class, baffle_mm, open_ms, measured_g, ...).
    pub file: PathBuf,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Write SVG figures (residuals before/after, predicted vs measured) into this directory.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Rate table for the baseline prediction (default: the paper's, config/rates-paper.toml).
    #[arg(long, value_name = "FILE")]
    pub rates: Option<PathBuf>,
    /// Servo cruise speed of the baffle, mm/s.
    #[arg(long, default_value_t = 200.0)]
    pub servo_speed_mm_s: f64,
    /// Servo acceleration of the baffle, mm/s².
    #[arg(long, default_value_t = 4000.0)]
    pub servo_accel_mm_s2: f64,
    /// Hopper slope (degrees from vertical) for rows without a `slope_deg` column.
    #[arg(long, default_value_t = 63.0)]
    pub slope_deg: f64,
}

/// Builds the model from the arguments.
pub fn model_of(args: &AnalyzeArgs) -> Result<Model, ValidationError> {
    if !(args.servo_speed_mm_s > 0.0 && args.servo_accel_mm_s2 > 0.0) {
        return Err(ValidationError::Option(format!(
            "servo limits must be positive (speed {} mm/s, acceleration {} mm/s²)",
            args.servo_speed_mm_s, args.servo_accel_mm_s2
        )));
    }
    let mut m = Model::paper();
    if let Some(p) = &args.rates {
        m.table = RateTable::load(p)?;
    }
    m.limits = MotionLimits {
        speed_mm_per_s: args.servo_speed_mm_s,
        accel_mm_per_s2: args.servo_accel_mm_s2,
    };
    m.slope_deg = args.slope_deg;
    Ok(m)
}

/// Makes `dir` (as [`plots::write_plots`] would) and writes and removes a probe file in it,
/// so a `--plots` directory that cannot be written is refused before the analysis runs, not
/// after it. The error names the directory and the system's reason. The directories the
/// probe made are removed again (`write_plots` makes them once there is something to write):
/// a run that then fails on its log (a mistyped file name) leaves nothing behind.
pub fn check_plot_dir(dir: &std::path::Path) -> Result<(), ValidationError> {
    let refuse = |what: &str, e: std::io::Error| ValidationError::Plot {
        path: dir.display().to_string(),
        problem: format!("{what}: {e}"),
    };
    // The outermost directory of `dir` that does not exist yet (none: `dir` exists).
    let made = dir
        .ancestors()
        .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
        .last()
        .map(std::path::Path::to_path_buf);
    std::fs::create_dir_all(dir).map_err(|e| refuse("the directory cannot be made", e))?;
    let probe = dir.join(format!(".analyze-probe-{}", std::process::id()));
    let written = std::fs::write(&probe, b"");
    let removed = match (&written, &made) {
        (Ok(()), None) => std::fs::remove_file(&probe),
        (_, Some(top)) => std::fs::remove_dir_all(top),
        (Err(_), None) => Ok(()),
    };
    written.map_err(|e| refuse("no file can be written in it", e))?;
    removed.map_err(|e| refuse("its probe cannot be removed", e))
}

/// Runs the analysis and returns the text that `run` prints (JSON or human report).
pub fn render(args: &AnalyzeArgs) -> Result<String, ValidationError> {
    let model = model_of(args)?;
    if let Some(dir) = &args.plots {
        check_plot_dir(dir)?;
    }
    let ds = data::read_csv(&args.file, &model.classes())?;
    let opts = AnalysisOptions {
        model,
        ..AnalysisOptions::default()
    };
    let a = analyze(ds, &opts)?;
    let mut out = if args.json {
        serde_json::to_string_pretty(&report::json_report(&a)).expect("report serialises")
    } else {
        report::text_report(&a)
    };
    if let Some(dir) = &args.plots {
        let files = plots::write_plots(&a, dir)?;
        if !args.json {
            out.push_str("\nFigures:\n");
            for f in files {
                out.push_str(&format!("  {}\n", f.display()));
            }
        }
    }
    Ok(out)
}

/// Prints the report of `analyze` on standard output.
pub fn run(args: AnalyzeArgs) -> Result<(), ValidationError> {
    use std::io::Write;
    let text = render(&args)?;
    let mut out = std::io::stdout().lock();
    // A closed pipe (`analyze ... | head`) comes back as an error too; the binary ends
    // quietly on it (status 141, as SIGPIPE ends a C tool).
    writeln!(out, "{}", text.trim_end()).map_err(ValidationError::Output)
}
