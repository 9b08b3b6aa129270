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
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `emaprog export`.
pub fn run(args: Args) -> Result<()> {
    let network = Network::load(&args.model)?;
    let about = About::of(&network, &args.model)?;
    let bytes = export(&network.model, &about, args.format, args.float)?;
    write_atomic(&args.out, &bytes)?;
    let layers = Layers::of(&network.model);
    let scalar = match args.format {
        Format::Onnx => 4,
        _ => args.float.bytes(),
    };
    let cost = layers.cost(scalar);
    if args.json {
        let out = serde_json::json!({
            "format": args.format.as_str(),
            "out": args.out.display().to_string(),
            "bytes": bytes.len(),
            "n_inputs": layers.n_in,
            "n_hidden": layers.n_hidden,
            "n_outputs": layers.n_out,
            "multiply_adds": cost.multiply_adds,
            "tanh": cost.tanh,
            "buffer_bytes": cost.buffer_bytes,
            "weight_bytes": cost.weight_bytes,
        });
        println!("{out}");
    } else {
        let stack = match args.format {
            Format::Onnx => String::new(),
            _ => format!(", {} bytes of stack buffers", cost.buffer_bytes),
        };
        println!(
            "wrote {} ({} bytes): {}, {} multiply-adds and {} tanh per signal{stack}",
            args.out.display(),
            bytes.len(),
            layers.shape_label(),
            cost.multiply_adds,
            cost.tanh,
        );
    }
    Ok(())
}
