//! How large the f32 rounding error of JᵀJ really is, against the estimate the adaptive precision
//! rule uses (`JtjWorkspace::f32_rounding_norm`), on a real database and a model's weights.
//!
//! `cargo run --release -p emaprog --example jtj_rounding -- DATA.parquet MODEL_DIR [CHUNK]`
//!
//! Prints one JSON line: the spectral norm of J32 − J64's hidden block (power iteration), the
//! estimate, and their ratio.

use ema_nn::{JtjForm, JtjWorkspace, Model};
use std::path::Path;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (data, model, chunk) = match args.as_slice() {
        [data, model] => (data, model, 1024),
        [data, model, chunk] => (data, model, chunk.parse()?),
        _ => anyhow::bail!("usage: jtj_rounding DATA.parquet MODEL_DIR [CHUNK]"),
    };
    let dataset = emaprog::dataset::Dataset::open(Path::new(data))?;
    let model = Model::load(Path::new(model))?;
    let faults = dataset.chosen_faults().len();
    let inputs = model.input_scaler.transform(dataset.signals());
    let targets = model.target_scaler.transform(&dataset.k_chosen());
    let data = ema_nn::Dataset::new(inputs, targets, dataset.n_samples(), faults)?;
    let shape = model.network.shape();
    let par = ema_nn::kernels::par(0);
    let mut exact = JtjWorkspace::new(shape, JtjForm::Structured, chunk);
    let mut rounded = JtjWorkspace::new(shape, JtjForm::StructuredMixed, chunk);
    let stats = exact.build(JtjForm::Structured, model.network.params(), &data, par);
    rounded.build(JtjForm::StructuredMixed, model.network.params(), &data, par);
    let (p, ph) = (shape.n_params(), shape.n_hidden_params());
    // Symmetric difference of the hidden blocks, from their lower triangles.
    let diff = |r: usize, c: usize| {
        let (r, c) = if r >= c { (r, c) } else { (c, r) };
        rounded.jtj[c * p + r] - exact.jtj[c * p + r]
    };
    let mut v: Vec<f64> = (0..ph).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
    let mut norm = 0.0;
    for _ in 0..30 {
        let len = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= len);
        let w: Vec<f64> = (0..ph)
            .map(|r| (0..ph).map(|c| diff(r, c) * v[c]).sum())
            .collect();
        norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        v = w;
    }
    let estimate = stats.f32_rounding;
    println!(
        "{}",
        serde_json::json!({
            "rows": data.n_samples(),
            "chunk": chunk,
            "error_norm": norm,
            "estimate": estimate,
            "estimate_over_error": estimate / norm,
        })
    );
    Ok(())
}
