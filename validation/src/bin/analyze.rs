//! Stand-alone `analyze` binary of the validation crate (the same code as
//! `feedstation analyze`), for end-to-end tests and use without the station binary.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "analyze",
    about = "Validate the feed model against a bench log"
)]
struct Cli {
    #[command(flatten)]
    args: validation::cli::AnalyzeArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match validation::cli::run(cli.args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // The reader went away (`| head`): quietly, as SIGPIPE ends a C tool.
        Err(validation::ValidationError::Output(e))
            if e.kind() == std::io::ErrorKind::BrokenPipe =>
        {
            std::process::ExitCode::from(141)
        }
        Err(e) => {
            eprintln!("analyze: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
