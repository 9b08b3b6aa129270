//! Prints the specification's golden-value columns for the nominal and all-ones machines.
use ema_sim::{FaultVector, Simulator};

fn main() {
    let sim = Simulator::nominal();
    for (name, k) in [
        ("nominal", FaultVector::NOMINAL),
        ("all ones", FaultVector::new([1.0; 8]).unwrap()),
    ] {
        let s = sim.run(&k);
        let cols: Vec<String> = [1, 2, 3, 4, 5, 10, 20, 50, 100]
            .iter()
            .map(|&n| format!("{:.4}", s.current[n - 1]))
            .collect();
        println!("{name}: {} theta_u={:.6}", cols.join(" "), s.theta_u_final);
    }
}
