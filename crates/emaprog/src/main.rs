//! The `emaprog` command line.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use emaprog::errors::error_chain;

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
    /// Calibrate the intervals of `identify` on fresh simulations at declared noise levels.
    Calibrate(cli::calibrate::Args),
    /// A trained network as code for the actuator's computer: C99, Rust (ema-infer) or ONNX.
    Export(cli::export::Args),
    /// The Cramér–Rao bound of each k: how precisely the signal can determine it at a noise.
    Identifiability(cli::identifiability::Args),
    /// Degradation scenarios with known truth: one simulated signal per flight cycle.
    #[command(subcommand)]
    Scenario(cli::scenario::Scenario),
    /// Track each fault over a history of flights and predict its remaining useful life.
    Prognose(cli::prognose::Args),
    /// Benchmark programs (JSON output with --json).
    #[command(subcommand)]
    Bench(cli::bench::Bench),
}

fn main() -> std::process::ExitCode {
    // `emaprog simulate | head` ends quietly, as a Unix filter does, instead of panicking in
    // `println!` once the reader has gone.
    sigpipe::reset();
    let cli = parse_arguments();
    let result = match cli.command {
        Command::Simulate(args) => cli::simulate::run(args),
        Command::Dataset(dataset) => cli::dataset::run(dataset),
        Command::Train(args) => cli::train::run(args),
        Command::Reproduce(args) => cli::reproduce::run(args),
        Command::Evaluate(args) => cli::evaluate::run(args),
        Command::Identify(args) => cli::identify::run(args),
        Command::Calibrate(args) => cli::calibrate::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Identifiability(args) => cli::identifiability::run(args),
        Command::Scenario(scenario) => cli::scenario::run(scenario),
        Command::Prognose(args) => cli::prognose::run(args),
        Command::Bench(bench) => cli::bench::run(bench),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {}", error_chain(error.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The command line, with negative numbers taken as values everywhere: `--noise -1` then reaches
/// the command's own check, which says what is allowed, instead of being refused as an unknown
/// flag `-1`.
fn parse_arguments() -> Cli {
    fn allow_negatives(command: clap::Command) -> clap::Command {
        command
            .allow_negative_numbers(true)
            .mut_subcommands(allow_negatives)
    }
    let matches = allow_negatives(Cli::command()).get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|error| error.exit())
}
