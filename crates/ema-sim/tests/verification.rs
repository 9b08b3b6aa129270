//! Verification of the monitoring model against ema-model.md, section 5.

use ema_sim::{Command, FaultVector, FineTrace, K_NOMINAL, Params, Sampling, Simulator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const GOLDEN_SAMPLES: [usize; 9] = [1, 2, 3, 4, 5, 10, 20, 50, 100];

fn k_with(changes: &[(usize, f64)]) -> FaultVector {
    let mut values = K_NOMINAL;
    for &(index, level) in changes {
        values[index - 1] = level;
    }
    FaultVector::new(values).unwrap()
}

fn relative_rms(a: &[f64], b: &[f64]) -> f64 {
    let diff: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| y * y).sum();
    (diff / norm).sqrt()
}

fn fine(k: &FaultVector) -> FineTrace {
    Simulator::nominal().run_fine(k).1
}

fn assert_golden(k: FaultVector, expected: [f64; 9], theta_u: f64) {
    let signal = Simulator::nominal().run(&k);
    for (&n, &want) in GOLDEN_SAMPLES.iter().zip(&expected) {
        let got = signal.current[n - 1];
        assert!(
            (got - want).abs() <= 1e-4,
            "k = [{k}], sample n = {n}: {got} A, golden {want} A"
        );
    }
    assert!(
        (signal.theta_u_final - theta_u).abs() <= 1e-6,
        "θ_U(0.5 s) = {}",
        signal.theta_u_final
    );
}

#[test]
fn golden_values_nominal() {
    let golden = [
        8.0183, 5.5789, 4.0213, 2.9224, 1.9745, -0.2441, -0.2860, 0.4715, 0.4747,
    ];
    assert_golden(FaultVector::NOMINAL, golden, 0.101273);
}

#[test]
fn golden_values_all_ones() {
    let golden = [
        12.1276, 10.5836, 13.1620, 10.3645, 8.5915, 4.9340, 1.6445, 4.0648, 4.9573,
    ];
    assert_golden(FaultVector::new([1.0; 8]).unwrap(), golden, 0.077074);
}

fn overshoot_percent(trace: &FineTrace, target: f64) -> f64 {
    let peak = trace.theta_u.iter().copied().fold(f64::MIN, f64::max);
    (peak - target) / target * 100.0
}

#[test]
fn nominal_step_overshoots_settles_and_is_held_by_friction() {
    let trace = fine(&FaultVector::NOMINAL);
    let overshoot = overshoot_percent(&trace, 0.1);
    assert!((1.0..1.6).contains(&overshoot), "overshoot {overshoot} %");
    let last_outside = trace
        .theta_u
        .iter()
        .rposition(|&th| (th - 0.1).abs() > 0.002)
        .unwrap();
    let settling = trace.t[last_outside];
    assert!(
        (0.15..0.19).contains(&settling),
        "2 % settling time {settling} s"
    );
    let peak_current = trace.current.iter().copied().fold(f64::MIN, f64::max);
    assert!(
        (8.0..9.0).contains(&peak_current),
        "peak current {peak_current} A"
    );
    let final_angle = *trace.theta_u.last().unwrap();
    assert!(
        (final_angle - 0.1013).abs() < 2e-4,
        "final angle {final_angle}"
    );
    // Friction holds the motor: its speed is exactly zero over the last 0.1 s.
    let last_100_ms = trace.omega_m.len() - 10_000;
    assert!(
        trace.omega_m[last_100_ms..].iter().all(|&w| w == 0.0),
        "motor still moving at the end"
    );
}

#[test]
fn high_friction_leaves_the_load_short() {
    let signal = Simulator::nominal().run(&k_with(&[(1, 1.0)]));
    assert!(
        (0.085..0.091).contains(&signal.theta_u_final),
        "θ_U = {}",
        signal.theta_u_final
    );
}

#[test]
fn low_gain_overshoots_about_nine_percent() {
    let overshoot = overshoot_percent(&fine(&k_with(&[(8, 0.0)])), 0.1);
    assert!((8.0..11.0).contains(&overshoot), "overshoot {overshoot} %");
}

#[test]
fn halving_dt_twice_changes_the_trace_by_under_one_percent() {
    let cases = [
        FaultVector::NOMINAL,
        k_with(&[(1, 0.5), (2, 0.5), (3, 0.5), (4, 0.3), (5, 0.6)]),
        FaultVector::new([0.3, 0.7, 0.4, 0.6, 0.25, 0.6, 0.3, 0.7]).unwrap(),
        FaultVector::new([0.75; 8]).unwrap(),
    ];
    for sampling in [Sampling::Point, Sampling::Window] {
        let run = |dt: f64, k: &FaultVector| {
            let params = Params {
                dt,
                ..Params::default()
            };
            Simulator::new(params, Command::step(), sampling)
                .unwrap()
                .run(k)
                .current
        };
        for k in &cases {
            let (coarse, half, quarter) = (run(1e-5, k), run(5e-6, k), run(2.5e-6, k));
            for (name, trace) in [("1e-5", &coarse), ("5e-6", &half)] {
                let change = relative_rms(trace, &quarter);
                assert!(
                    change < 0.01,
                    "k = [{k}], {sampling}: dt {name} vs 2.5e-6 differs by {change}"
                );
            }
        }
    }
}

#[test]
fn a_thousand_random_fault_vectors_give_finite_traces() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let faults: Vec<FaultVector> = (0..1000)
        .map(|_| FaultVector::new(std::array::from_fn(|_| rng.random::<f64>())).unwrap())
        .collect();
    for sampling in [Sampling::Point, Sampling::Window] {
        let sim = Simulator::new(Params::default(), Command::step(), sampling).unwrap();
        for (k, signal) in faults.iter().zip(sim.run_batch(&faults)) {
            assert!(
                signal.current.iter().all(|v| v.is_finite()),
                "k = [{k}] gives a non-finite trace"
            );
            assert!(signal.theta_u_final.is_finite());
        }
    }
    // The corners of the box too.
    let sim = Simulator::nominal();
    for corner in 0..256u32 {
        let values = std::array::from_fn(|j| f64::from((corner >> j) & 1));
        let signal = sim.run(&FaultVector::new(values).unwrap());
        assert!(
            signal.current.iter().all(|v| v.is_finite()),
            "corner {corner:08b}"
        );
    }
}

#[test]
fn every_fault_alone_changes_the_trace() {
    let sim = Simulator::nominal();
    let nominal = sim.run(&FaultVector::NOMINAL).current;
    // k7 (eccentricity phase) acts only through k6, so it is varied on an eccentric machine.
    let eccentric = k_with(&[(6, 0.5)]);
    let eccentric_trace = sim.run(&eccentric).current;
    for index in 1..=8 {
        let (base, base_trace, level) = match index {
            7 => (eccentric, &eccentric_trace, 0.75),
            8 => (FaultVector::NOMINAL, &nominal, 0.75),
            _ => (FaultVector::NOMINAL, &nominal, 0.5),
        };
        let mut values = *base.values();
        values[index - 1] = level;
        let changed = sim.run(&FaultVector::new(values).unwrap()).current;
        let change = relative_rms(&changed, base_trace);
        assert!(
            change > 1e-3,
            "k{index} = {level} changes the trace by only {change}"
        );
    }
    // ... and without eccentricity k7 has no effect at all (ema-model.md, section 3).
    assert_eq!(sim.run(&k_with(&[(7, 0.9)])).current, nominal);
}

#[test]
fn shorts_in_each_phase_are_distinguishable() {
    let sim = Simulator::nominal();
    for level in [0.25, 0.5, 0.75] {
        let traces: Vec<Vec<f64>> = (3..=5)
            .map(|j| sim.run(&k_with(&[(j, level)])).current)
            .collect();
        for a in 0..3 {
            for b in a + 1..3 {
                let difference = relative_rms(&traces[a], &traces[b]);
                assert!(
                    difference > 1e-3,
                    "k{} and k{} at {level} differ by only {difference}",
                    a + 3,
                    b + 3
                );
            }
        }
    }
}

#[test]
fn same_input_gives_bit_identical_output_whatever_the_thread_count() {
    let sim = Simulator::new(Params::default(), Command::sine(), Sampling::Window).unwrap();
    let k = FaultVector::new([0.3, 0.7, 0.4, 0.6, 0.25, 0.6, 0.3, 0.7]).unwrap();
    assert_eq!(sim.run(&k), sim.run(&k));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let faults: Vec<FaultVector> = (0..24)
        .map(|_| FaultVector::new(std::array::from_fn(|_| rng.random::<f64>())).unwrap())
        .collect();
    let batch_in = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut out = vec![0.0; faults.len() * sim.n_samples()];
        pool.install(|| sim.run_batch_into(&faults, &mut out));
        out
    };
    let one = batch_in(1);
    assert_eq!(one, batch_in(2));
    assert_eq!(one, batch_in(3));
    for (row, k) in one.chunks(sim.n_samples()).zip(&faults) {
        assert_eq!(row, sim.run(k).current.as_slice());
    }
}

#[test]
fn window_mean_and_point_samples_differ_but_agree_on_average() {
    let point = Simulator::nominal().run(&FaultVector::NOMINAL).current;
    let window = Simulator::new(Params::default(), Command::step(), Sampling::Window)
        .unwrap()
        .run(&FaultVector::NOMINAL)
        .current;
    assert_ne!(point, window);
    // Late in the run the current is nearly constant, so both samplings agree there.
    assert!((point[99] - window[99]).abs() < 0.05 * point[99].abs());
    // The window mean over the fine trace, computed independently.
    let (_, trace) = Simulator::nominal().run_fine(&FaultVector::NOMINAL);
    let mean_last: f64 = trace.current[49_500..50_000].iter().sum::<f64>() / 500.0;
    assert!((mean_last - window[99]).abs() < 1e-12);
    assert_eq!(trace.current[499], point[0]);
}

#[test]
fn invalid_inputs_are_rejected() {
    assert!(FaultVector::new([0.0, 0.0, 1.01, 0.0, 0.0, 0.0, 0.5, 0.5]).is_err());
    assert!(FaultVector::new([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5]).is_err());
    assert!(FaultVector::from_slice(&[0.5; 5]).is_err());
    assert!(
        Simulator::new(
            Params {
                dt: -1e-5,
                ..Params::default()
            },
            Command::step(),
            Sampling::Point
        )
        .is_err()
    );
    assert!(
        Simulator::new(
            Params::default(),
            Command::Step {
                amplitude: f64::NAN
            },
            Sampling::Point
        )
        .is_err()
    );
}

#[test]
fn sine_and_series_commands_track_the_demand() {
    let sine = Simulator::new(Params::default(), Command::sine(), Sampling::Point).unwrap();
    let (_, trace) = sine.run_fine(&FaultVector::NOMINAL);
    let peak = trace.theta_u[25_000..]
        .iter()
        .copied()
        .fold(f64::MIN, f64::max);
    // The position loop (settling ≈ 0.17 s) attenuates a 4 Hz demand: the load follows it at
    // roughly half its amplitude, but it does follow it.
    assert!((0.015..0.05).contains(&peak), "sine peak {peak} rad");
    // A series equal to the step gives the step's output exactly.
    let series = Command::series(vec![0.0, 1.0], vec![0.1, 0.1]).unwrap();
    let from_series = Simulator::new(Params::default(), series, Sampling::Point).unwrap();
    assert_eq!(
        from_series.run(&FaultVector::NOMINAL),
        Simulator::nominal().run(&FaultVector::NOMINAL)
    );
}
