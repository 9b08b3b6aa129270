use ema_sim::{FaultVector, Simulator};
use std::time::Instant;
fn main() {
    let sim = Simulator::nominal();
    let ks = [
        FaultVector::NOMINAL,
        FaultVector::new([0.5; 8]).unwrap(),
        FaultVector::new([0.3, 0.6, 0.4, 0.5, 0.7, 0.0, 0.5, 0.5]).unwrap(),
    ];
    for k in ks {
        let mut out = vec![0.0; 100];
        let t = Instant::now();
        let n = 200;
        for _ in 0..n {
            std::hint::black_box(sim.run_into(&k, &mut out));
        }
        println!(
            "{:.2} ns/step",
            t.elapsed().as_secs_f64() / (n as f64 * 50_000.0) * 1e9
        );
    }
}
