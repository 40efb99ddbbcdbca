//! Stand-alone entry point of the DEM engine (`cargo run -p dem --release --bin dem -- ...`),
//! calling the same [`dem::cli::run`] as `feedstation dem`.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "dem", about = "Discrete element engine of the feeding trough")]
struct Cli {
    #[command(flatten)]
    args: dem::cli::DemArgs,
}

fn main() {
    // `dem discharge ... | head`: quietly with 141, as `feedstation dem` does.
    dem::cli::quiet_broken_pipe();
    let cli = Cli::parse();
    if let Err(e) = dem::cli::run(cli.args) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
