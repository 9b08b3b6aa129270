//! A `no_std` static library holding ema-infer's forward pass at the embedded study's shapes
//! (100 → 80 → 5 and 100 → 90 → 8, f64 and f32, on arrays and on slices). `tests/no_std.rs`
//! builds it: it links only if neither std (whose panic handler would clash with this one) nor
//! alloc (which would want a global allocator) is in the dependency graph, and its object code
//! must call no panic function.
#![no_std]

use ema_infer::{Error, Network};

#[panic_handler]
fn halt(_: &core::panic::PanicInfo) -> ! {
    loop {}
}

fn simple_f64(net: &Network<f64, 100, 80, 5>, s: &[f64; 100]) -> Result<[f64; 5], Error> {
    net.predict(s)
}

fn complete_f64(net: &Network<f64, 100, 90, 8>, s: &[f64; 100]) -> Result<[f64; 8], Error> {
    net.predict(s)
}

fn simple_f32(net: &Network<f32, 100, 80, 5>, s: &[f32; 100]) -> Result<[f32; 5], Error> {
    net.predict(s)
}

fn complete_f32(net: &Network<f32, 100, 90, 8>, s: &[f32; 100]) -> Result<[f32; 8], Error> {
    net.predict(s)
}

fn slices_f64(net: &Network<f64, 100, 90, 8>, s: &[f64], k: &mut [f64]) -> Result<(), Error> {
    net.predict_slice(s, k)
}

fn slices_f32(net: &Network<f32, 100, 80, 5>, s: &[f32], k: &mut [f32]) -> Result<(), Error> {
    net.predict_slice(s, k)
}

fn dot_f64(a: &[f64], b: &[f64]) -> f64 {
    ema_infer::dot(a, b)
}

/// Keeps every instantiation in the object (nothing else calls them).
#[used]
static PROBES: (
    fn(&Network<f64, 100, 80, 5>, &[f64; 100]) -> Result<[f64; 5], Error>,
    fn(&Network<f64, 100, 90, 8>, &[f64; 100]) -> Result<[f64; 8], Error>,
    fn(&Network<f32, 100, 80, 5>, &[f32; 100]) -> Result<[f32; 5], Error>,
    fn(&Network<f32, 100, 90, 8>, &[f32; 100]) -> Result<[f32; 8], Error>,
    fn(&Network<f64, 100, 90, 8>, &[f64], &mut [f64]) -> Result<(), Error>,
    fn(&Network<f32, 100, 80, 5>, &[f32], &mut [f32]) -> Result<(), Error>,
    fn(&[f64], &[f64]) -> f64,
) = (
    simple_f64,
    complete_f64,
    simple_f32,
    complete_f32,
    slices_f64,
    slices_f32,
    dot_f64,
);
