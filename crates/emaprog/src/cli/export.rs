//! `emaprog export`: a trained network as C99, Rust (ema-infer) or ONNX for the actuator's
//! computer.

use anyhow::Result;
use emaprog::export::{About, Float, Format, Layers, export};
use emaprog::network::Network;
use emaprog::report::write_atomic;
use std::path::PathBuf;

/// Arguments of `emaprog export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The trained network (folder written by `emaprog train` or `reproduce`).
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// What to write: a header-only C99 file, a Rust source file over the ema-infer crate, or
    /// an ONNX model (float32, opset 13).
    #[arg(long, value_enum)]
    format: Format,
    /// The file to write.
    #[arg(long, value_name = "PATH")]
    out: PathBuf,
    /// Scalar type of the Rust export (C is double, ONNX float32).
    #[arg(long, value_enum, default_value = "f64")]
    float: Float,
    /// For a network trained with --noise-level-input: the measurement noise (% of each
    /// channel's RMS) the exported network answers at, folded into its first layer.
    #[arg(long, value_name = "P")]
    noise_percent: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `emaprog export`.
pub fn run(args: Args) -> Result<()> {
    let loaded = Network::load(&args.model)?;
    let network = loaded.at_declared_noise(args.noise_percent)?;
    let model = network.answering_model()?;
    let about = About::of(&network, &args.model)?;
    let bytes = export(model, &about, args.format, args.float)?;
    write_atomic(&args.out, &bytes)?;
    let layers = Layers::of(model);
    let cost = layers.cost(args.float.bytes());
    // ONNX folds the scalings into the layers and holds its own buffers.
    let (multiply_adds, buffer_bytes) = match args.format {
        Format::Onnx => (layers.folded_multiply_adds(), None),
        _ => (cost.multiply_adds, Some(cost.buffer_bytes)),
    };
    if args.json {
        let out = serde_json::json!({
            "format": args.format.as_str(),
            "out": args.out.display().to_string(),
            "bytes": bytes.len(),
            "n_inputs": layers.n_in,
            "n_hidden": layers.n_hidden,
            "n_outputs": layers.n_out,
            "multiply_adds": multiply_adds,
            "tanh": cost.tanh,
            "buffer_bytes": buffer_bytes,
        });
        println!("{out}");
    } else {
        let stack = buffer_bytes.map_or(String::new(), |b| format!(", {b} bytes of stack buffers"));
        println!(
            "wrote {} ({} bytes): {}, {} multiply-adds and {} tanh per signal{stack}",
            args.out.display(),
            bytes.len(),
            layers.shape_label(),
            multiply_adds,
            cost.tanh,
        );
    }
    Ok(())
}
