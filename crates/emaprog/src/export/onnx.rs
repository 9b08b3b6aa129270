//! The ONNX export: `k = Gemm(tanh(Gemm(signal, W1', b1')), W2', b2')` in float32, opset 13, with
//! both `mapminmax` scalings folded into the layers, written as protobuf by a small encoder of
//! the few ONNX messages it needs.

use super::{About, Layers, header_lines};
use crate::provenance::CODE_VERSION;

/// The ONNX operator set the graph uses.
pub const OPSET: i64 = 13;
/// The IR version of opset 13 (ONNX 1.8).
const IR_VERSION: i64 = 7;
/// `TensorProto.DataType.FLOAT`.
const FLOAT: i64 = 1;
/// `AttributeProto.AttributeType.INT`.
const ATTRIBUTE_INT: i64 = 2;
/// Name of the graph's input, `[N, I]` raw signals.
pub const INPUT: &str = "signal";
/// Name of the graph's output, `[N, O]` fault levels.
pub const OUTPUT: &str = "k";

/// The two affine layers with the scalings folded in, in f64 (before rounding to f32):
/// `x = g·v + (Y_MIN − g·offset)` (a pass-through feature has `g = 1`, `offset = Y_MIN`, and
/// folds to the identity like any other), so `W1' = W1·diag(g)`, `b1' = b1 + W1·(Y_MIN − g·offset)`;
/// `k = (y − Y_MIN)/g_out + offset_out`, so `W2' = diag(1/g_out)·W2`,
/// `b2' = (b2 − Y_MIN)/g_out + offset_out`.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Folded {
    pub w1: Vec<f64>,
    pub b1: Vec<f64>,
    pub w2: Vec<f64>,
    pub b2: Vec<f64>,
}

pub(super) fn fold(layers: &Layers) -> Folded {
    let y_min = ema_nn::scaler::Y_MIN;
    let (n_in, n_hidden) = (layers.n_in, layers.n_hidden);
    let shift: Vec<f64> = layers
        .input_offset
        .iter()
        .zip(&layers.input_gain)
        .map(|(&offset, &gain)| y_min - gain * offset)
        .collect();
    let mut w1 = layers.w1.clone();
    let mut b1 = layers.b1.clone();
    for (row, b) in w1.chunks_exact_mut(n_in).zip(&mut b1) {
        *b += ema_infer::dot(row, &shift);
        for (w, &gain) in row.iter_mut().zip(&layers.input_gain) {
            *w *= gain;
        }
    }
    let mut w2 = layers.w2.clone();
    let mut b2 = layers.b2.clone();
    let outputs = w2
        .chunks_exact_mut(n_hidden)
        .zip(&mut b2)
        .zip(&layers.output_gain)
        .zip(&layers.output_offset);
    for (((row, b), &gain), &offset) in outputs {
        for w in row.iter_mut() {
            *w /= gain;
        }
        *b = (*b - y_min) / gain + offset;
    }
    Folded { w1, b1, w2, b2 }
}

/// A protobuf message being written: fields appended in order.
#[derive(Default)]
struct Message(Vec<u8>);

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

impl Message {
    fn key(&mut self, field: u32, wire: u8) {
        varint(&mut self.0, (u64::from(field) << 3) | u64::from(wire));
    }

    /// An int64 / int32 / enum field (non-negative here).
    fn int(mut self, field: u32, v: i64) -> Self {
        self.key(field, 0);
        varint(&mut self.0, v as u64);
        self
    }

    fn bytes(mut self, field: u32, b: &[u8]) -> Self {
        self.key(field, 2);
        varint(&mut self.0, b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }

    fn string(self, field: u32, s: &str) -> Self {
        self.bytes(field, s.as_bytes())
    }

    fn message(self, field: u32, m: Message) -> Self {
        self.bytes(field, &m.0)
    }
}

/// `TensorProto`: a float32 initializer of `dims`.
fn tensor(name: &str, dims: &[usize], values: &[f64]) -> Message {
    let raw: Vec<u8> = values
        .iter()
        .flat_map(|&v| (v as f32).to_le_bytes())
        .collect();
    dims.iter()
        .fold(Message::default(), |m, &d| m.int(1, d as i64))
        .int(2, FLOAT)
        .string(8, name)
        .bytes(9, &raw)
}

/// `ValueInfoProto` of a float32 `[N, width]` tensor (N symbolic: any batch).
fn batch_value(name: &str, width: usize) -> Message {
    let shape = Message::default()
        .message(1, Message::default().string(2, "N"))
        .message(1, Message::default().int(1, width as i64));
    let tensor_type = Message::default().int(1, FLOAT).message(2, shape);
    Message::default()
        .string(1, name)
        .message(2, Message::default().message(1, tensor_type))
}

/// `NodeProto` of `op` from `inputs` to `output`, with integer attributes.
fn node(op: &str, inputs: &[&str], output: &str, ints: &[(&str, i64)]) -> Message {
    let mut m = inputs
        .iter()
        .fold(Message::default(), |m, i| m.string(1, i))
        .string(2, output)
        .string(3, &format!("{}_{output}", op.to_lowercase()))
        .string(4, op);
    for &(name, value) in ints {
        let attribute = Message::default()
            .string(1, name)
            .int(3, value)
            .int(20, ATTRIBUTE_INT);
        m = m.message(5, attribute);
    }
    m
}

/// The model file.
pub(super) fn render(layers: &Layers, about: &About) -> Vec<u8> {
    let f = fold(layers);
    let (i, h, o) = (layers.n_in, layers.n_hidden, layers.n_out);
    let graph = Message::default()
        .message(1, node("Gemm", &[INPUT, "w1", "b1"], "z", &[("transB", 1)]))
        .message(1, node("Tanh", &["z"], "h", &[]))
        .message(
            1,
            node("Gemm", &["h", "w2", "b2"], OUTPUT, &[("transB", 1)]),
        )
        .string(2, "emaprog")
        .message(5, tensor("w1", &[h, i], &f.w1))
        .message(5, tensor("b1", &[h], &f.b1))
        .message(5, tensor("w2", &[o, h], &f.w2))
        .message(5, tensor("b2", &[o], &f.b2))
        .string(
            10,
            "k = Gemm(tanh(Gemm(signal, w1, b1, transB=1)), w2, b2, transB=1): the mapminmax \
             scalings of the signal and of k are folded into the layers",
        )
        .message(11, batch_value(INPUT, i))
        .message(12, batch_value(OUTPUT, o));
    let mut doc = header_lines(layers, about, "onnx", None);
    doc.push(format!(
        "Per signal: {} multiply-adds, {} tanh, in float32; the scalings are folded into the layers.",
        layers.folded_multiply_adds(),
        layers.n_hidden
    ));
    let doc = doc.join("\n");
    let metadata = [
        ("output_names", layers.output_names.join(",")),
        ("about", about.lines.join("\n")),
    ];
    metadata
        .iter()
        .fold(
            Message::default()
                .int(1, IR_VERSION)
                .string(2, "emaprog")
                .string(3, CODE_VERSION)
                .string(6, &doc)
                .message(7, graph)
                .message(8, Message::default().string(1, "").int(2, OPSET)),
            |m, (key, value)| m.message(14, Message::default().string(1, key).string(2, value)),
        )
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests::small_model;

    #[test]
    fn varints_are_base_128() {
        let mut out = Vec::new();
        for v in [0, 1, 127, 128, 300, u64::MAX] {
            varint(&mut out, v);
        }
        let mut want = vec![0x00, 0x01, 0x7f, 0x80, 0x01, 0xac, 0x02];
        want.extend([0xff; 9]);
        want.push(0x01);
        assert_eq!(out, want);
    }

    /// The folded layers compute what the model does, a constant (passed-through) feature
    /// included, to f64 rounding.
    #[test]
    fn folding_keeps_the_function() {
        let model = small_model();
        let layers = Layers::of(&model);
        let f = fold(&layers);
        for r in 0..20 {
            let signal: Vec<f64> = (0..7)
                .map(|i| ((r * 13 + i) as f64 * 0.71).cos() * 4.0 + 2.0)
                .collect();
            let want = model.predict(&signal).unwrap();
            let hidden: Vec<f64> =
                f.w1.chunks_exact(7)
                    .zip(&f.b1)
                    .map(|(row, b)| (ema_infer::dot(row, &signal) + b).tanh())
                    .collect();
            for (o, (row, b)) in f.w2.chunks_exact(3).zip(&f.b2).enumerate() {
                let got = ema_infer::dot(row, &hidden) + b;
                assert!((got - want[o]).abs() < 1e-12, "{got} vs {}", want[o]);
            }
        }
    }

    #[test]
    fn the_model_declares_opset_13_and_its_graph() {
        let bytes = render(&Layers::of(&small_model()), &About::default());
        // opset_import { domain: "", version: 13 } as field 8 of ModelProto.
        let opset = [0x42, 0x04, 0x0a, 0x00, 0x10, 13];
        assert!(bytes.windows(opset.len()).any(|w| w == opset));
        assert_eq!(&bytes[..2], &[0x08, IR_VERSION as u8]);
        for name in ["Gemm", "Tanh", "transB", INPUT, OUTPUT] {
            assert!(bytes.windows(name.len()).any(|w| w == name.as_bytes()));
        }
    }
}
