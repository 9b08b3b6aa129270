//! `mapminmax` scaling, initialisation and the forward pass.

mod common;

use ema_nn::{MinMaxScaler, Network, Shape};

#[test]
fn scaler_maps_to_unit_box_and_round_trips() {
    let data = vec![1.0, 5.0, -2.0, 3.0, 5.0, 4.0, 2.0, 5.0, 0.5];
    let s = MinMaxScaler::fit(&data, 3).unwrap();
    let y = s.transform(&data);
    for f in [0, 2] {
        let col: Vec<f64> = y.iter().skip(f).step_by(3).copied().collect();
        let lo = col.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = col.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!((lo, hi), (-1.0, 1.0));
    }
    // Constant column: passed through unchanged, as MATLAB's mapminmax does.
    assert_eq!(s.gain[1], 1.0);
    for r in 0..3 {
        assert_eq!(y[r * 3 + 1], 5.0);
    }
    let back = s.inverse(&y);
    for (a, b) in back.iter().zip(&data) {
        assert!((a - b).abs() <= 1e-14 * (1.0 + b.abs()));
    }
}

#[test]
fn scaler_rejects_bad_input() {
    assert!(MinMaxScaler::fit(&[1.0, f64::NAN], 2).is_err());
    assert!(MinMaxScaler::fit(&[1.0, 2.0, 3.0], 2).is_err());
    assert!(MinMaxScaler::fit(&[], 2).is_err());
}

#[test]
fn only_a_scaling_mapminmax_could_fit_validates() {
    let fitted = MinMaxScaler::fit(&[1.0, 5.0, -2.0, 3.0, 5.0, 4.0], 3).unwrap();
    fitted.validate("input_scaling").unwrap();
    MinMaxScaler::identity(4).validate("input_scaling").unwrap();
    type Edit = fn(&mut MinMaxScaler);
    let cases: [(Edit, &str); 5] = [
        (
            |s| std::mem::swap(&mut s.x_min[0], &mut s.x_max[0]),
            "`input_scaling.x_min[0]`",
        ),
        (|s| s.gain[2] = f64::NAN, "`input_scaling.gain[2]`"),
        (|s| s.gain[0] *= 1.5, "`input_scaling.gain[0]`"),
        (|s| s.x_offset[2] += 0.1, "`input_scaling.x_offset[2]`"),
        (
            |s| {
                s.x_max.pop();
            },
            "`input_scaling.x_max`",
        ),
    ];
    for (edit, needle) in cases {
        let mut bad = fitted.clone();
        edit(&mut bad);
        let message = bad.validate("input_scaling").unwrap_err().to_string();
        assert!(message.contains(needle), "{message}");
    }
}

#[test]
fn nguyen_widrow_is_seeded_and_scaled() {
    let shape = Shape::new(100, 80, 5).unwrap();
    let a = Network::nguyen_widrow(shape, 7).unwrap();
    let b = Network::nguyen_widrow(shape, 7).unwrap();
    let c = Network::nguyen_widrow(shape, 8).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    let w1 = a.w1();
    let mag = 2.0 * 0.7 * 80f64.powf(1.0 / 100.0);
    for j in 0..80 {
        let n: f64 = w1[j * 100..(j + 1) * 100]
            .iter()
            .map(|w| w * w)
            .sum::<f64>()
            .sqrt();
        assert!((n - mag).abs() < 1e-12);
    }
    let b1 = a.b1();
    assert!((b1[0].abs() - mag).abs() < 1e-12 && (b1[79].abs() - mag).abs() < 1e-12);
    assert!(a.w2().iter().chain(&a.b2()).all(|w| w.abs() <= 1.0));
}

#[test]
fn single_and_batched_forward_agree() {
    let shape = Shape::new(100, 80, 5).unwrap();
    let net = Network::nguyen_widrow(shape, 3).unwrap();
    let data = common::random_dataset(1500, 100, 5, 2);
    let batch = net.forward_batch(data.inputs(), 2).unwrap();
    let mut h = vec![0.0; 80];
    let mut y = vec![0.0; 5];
    for i in 0..data.n_samples() {
        net.forward_into(data.input(i), &mut h, &mut y).unwrap();
        for o in 0..5 {
            assert!((y[o] - batch[i * 5 + o]).abs() < 1e-12);
        }
    }
    assert!(net.forward_into(&[0.0; 99], &mut h, &mut y).is_err());
}

#[test]
fn layers_round_trip() {
    let shape = Shape::new(4, 3, 2).unwrap();
    let net = Network::nguyen_widrow(shape, 1).unwrap();
    let back = Network::from_layers(shape, &net.w1(), &net.b1(), &net.w2(), &net.b2()).unwrap();
    assert_eq!(net, back);
}

#[test]
fn split_is_seeded_and_sized() {
    let s = ema_nn::split(100, 0.05, 3).unwrap();
    assert_eq!(s.validation.len(), 5);
    assert_eq!(s.train.len(), 95);
    let mut all: Vec<usize> = s.train.iter().chain(&s.validation).copied().collect();
    all.sort();
    assert_eq!(all, (0..100).collect::<Vec<_>>());
    assert_eq!(s, ema_nn::split(100, 0.05, 3).unwrap());
    assert_ne!(s, ema_nn::split(100, 0.05, 4).unwrap());
    assert!(ema_nn::split(100, 0.7, 3).is_err());
}
