use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = hfguide::cli::Cli::parse();
    match hfguide::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.message);
            ExitCode::from(e.code)
        }
    }
}
