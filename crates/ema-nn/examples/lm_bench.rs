//! Times one LM epoch on the simple case's shape (6,125 × 100 → 5, N = 80), structured vs
//! textbook JᵀJ, and prints the report as JSON.
//!
//! `cargo run --release -p ema-nn --example lm_bench [-- --no-textbook --hidden=N --samples=N
//! --threads=N --chunk=N]`

fn main() {
    let mut config = ema_nn::bench::BenchConfig::default();
    for arg in std::env::args().skip(1) {
        if arg == "--no-textbook" {
            config.textbook = false;
            continue;
        }
        let (key, value) = arg.split_once('=').unwrap_or((arg.as_str(), ""));
        let slot = match key {
            "--hidden" => &mut config.hidden,
            "--samples" => &mut config.n_samples,
            "--threads" => &mut config.threads,
            "--chunk" => &mut config.chunk_size,
            _ => {
                eprintln!("unknown argument {arg}");
                std::process::exit(2);
            }
        };
        match value.parse() {
            Ok(v) => *slot = v,
            Err(_) => {
                eprintln!("{key} needs a non-negative integer, got {value:?}");
                std::process::exit(2);
            }
        }
    }
    match ema_nn::bench::lm_epoch_bench(&config) {
        Ok(report) => println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
