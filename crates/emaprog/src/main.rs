//! The `emaprog` command line.

use clap::{Parser, Subcommand};

mod cli;

/// Machine-learning prognostics of electromechanical actuators.
#[derive(Parser)]
#[command(name = "emaprog", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the actuator for one fault vector.
    Simulate(cli::simulate::Args),
    /// Training databases: generate, merge, inspect and verify.
    #[command(subcommand)]
    Dataset(cli::dataset::Dataset),
    /// Train a network on a database.
    Train(cli::train::Args),
    /// The paper's study end to end: database, training, evaluation, report.
    Reproduce(cli::reproduce::Args),
    /// Test a trained network the paper's way (tables, re-simulation, robustness, cost).
    Evaluate(cli::evaluate::Args),
    /// Estimate k and the health zones from a measured current signal.
    Identify(cli::identify::Args),
    /// The Cramér–Rao bound of each k: how precisely the signal can determine it at a noise.
    Identifiability(cli::identifiability::Args),
    /// Benchmark programs (JSON output with --json).
    #[command(subcommand)]
    Bench(cli::bench::Bench),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => cli::simulate::run(args),
        Command::Dataset(dataset) => cli::dataset::run(dataset),
        Command::Train(args) => cli::train::run(args),
        Command::Reproduce(args) => cli::reproduce::run(args),
        Command::Evaluate(args) => cli::evaluate::run(args),
        Command::Identify(args) => cli::identify::run(args),
        Command::Identifiability(args) => cli::identifiability::run(args),
        Command::Bench(bench) => cli::bench::run(bench),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
