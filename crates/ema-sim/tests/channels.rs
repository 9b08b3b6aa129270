//! The output channels of ema-model.md §2.7 against an independent reading of the fine trace.

use ema_sim::{
    Channel, Command, FaultVector, FineTrace, HALL_INTERVALS, Params, Sampling, Simulator,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// §2.3's conducting pairs, written out again: (positive, negative) phase per sector.
const SECTOR_PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1)];

fn random_faults(n: usize, seed: u64) -> Vec<FaultVector> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| FaultVector::new(std::array::from_fn(|_| rng.random::<f64>())).unwrap())
        .collect()
}

/// The channel at every step of the fine trace, by the words of §2.7.
fn fine_channel(p: &Params, fine: &FineTrace, channel: Channel) -> Vec<f64> {
    let phase = |s: usize, which: usize| {
        let electrical = p.pole_pairs * fine.theta_m[s] + p.theta_e0 - PI / 6.0;
        let sector = (electrical / (PI / 3.0)).floor().rem_euclid(6.0) as usize;
        let (positive, negative) = SECTOR_PAIRS[sector];
        let i = fine.current[s];
        if which == positive {
            i
        } else if which == negative {
            -i
        } else {
            0.0
        }
    };
    (0..fine.t.len())
        .map(|s| match channel {
            Channel::I => fine.current[s],
            Channel::IA => phase(s, 0),
            Channel::IB => phase(s, 1),
            Channel::IC => phase(s, 2),
            Channel::ThetaU => fine.theta_u[s],
            Channel::OmegaM => fine.omega_m[s],
        })
        .collect()
}

/// Point samples, window means or window RMS of a per-step series, then, for the Hall
/// samplings, its commutation-interval means.
fn resample(p: &Params, fine: &FineTrace, steps: &[f64], sampling: Sampling) -> Vec<f64> {
    let mean = |w: &[f64]| w.iter().sum::<f64>() / w.len() as f64;
    let windows = steps.chunks(p.steps_per_sample());
    let mut out: Vec<f64> = match sampling {
        Sampling::Point => windows.map(|w| w[w.len() - 1]).collect(),
        Sampling::Window | Sampling::WindowHall => windows.map(mean).collect(),
        Sampling::WindowRms => windows
            .map(|w| mean(&w.iter().map(|x| x * x).collect::<Vec<_>>()).sqrt())
            .collect(),
        Sampling::Hall => Vec::new(),
    };
    if sampling.hall_intervals() > 0 {
        out.extend(hall_means(p, fine, steps));
    }
    out
}

/// The means of a per-step series over the first commutation intervals, read off θ_m: interval m
/// ends at the first step at which the rotor stands m + 1 sectors from its start sector; one that
/// a step jumps over, or one after the horizon's cut, takes that step's value.
fn hall_means(p: &Params, fine: &FineTrace, steps: &[f64]) -> Vec<f64> {
    let sector = |theta: f64| ((p.pole_pairs * theta + p.theta_e0 - PI / 6.0) / (PI / 3.0)).floor();
    let start = sector(0.0);
    let mut ends = Vec::new();
    for (s, &theta) in fine.theta_m.iter().enumerate() {
        let away = ((sector(theta) - start).abs() as usize).min(HALL_INTERVALS);
        while ends.len() < away {
            ends.push(s);
        }
    }
    let last = steps.len() - 1;
    let mut from = 0;
    (0..HALL_INTERVALS)
        .map(|m| {
            let end = ends.get(m).copied().unwrap_or(last);
            if end < from {
                return steps[end];
            }
            let value = steps[from..=end].iter().sum::<f64>() / (end + 1 - from) as f64;
            from = end + 1;
            value
        })
        .collect()
}

#[test]
fn channels_agree_with_an_independent_reading_of_the_fine_trace() {
    let cases = Sampling::ALL
        .map(|sampling| (5e-3, sampling))
        .into_iter()
        .chain([(1e-3, Sampling::Window), (1e-3, Sampling::WindowHall)]);
    for (dt_sample, sampling) in cases {
        let params = Params {
            dt_sample,
            ..Params::default()
        };
        let sim = Simulator::new(params.clone(), Command::step(), sampling).unwrap();
        let n = sim.n_samples();
        let windows = (0.5 / dt_sample).round() as usize;
        assert_eq!(n, sampling.samples_per_channel(windows));
        for k in random_faults(6, 11) {
            let mut out = vec![0.0; Channel::ALL.len() * n];
            let theta_u = sim.run_channels_into(&k, &Channel::ALL, &mut out);
            let (_, fine) = sim.run_fine(&k);
            assert_eq!(theta_u, *fine.theta_u.last().unwrap());
            for (c, channel) in Channel::ALL.into_iter().enumerate() {
                let steps = fine_channel(&params, &fine, channel);
                let want = resample(&params, &fine, &steps, sampling);
                assert_eq!(want.len(), n);
                let got = &out[c * n..(c + 1) * n];
                for (s, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                        "{channel} {sampling} dt_s {dt_sample}, k = [{k}], sample {s}: {g} vs {w}"
                    );
                }
            }
        }
    }
}

#[test]
fn the_i_channel_is_the_current_bit_for_bit() {
    for sampling in Sampling::ALL {
        let sim = Simulator::new(Params::default(), Command::step(), sampling).unwrap();
        let ks = random_faults(9, 3);
        let n = sim.n_samples();
        let mut alone = vec![0.0; ks.len() * n];
        sim.run_batch_into(&ks, &mut alone);
        let mut with_others = vec![0.0; ks.len() * 3 * n];
        sim.run_channels_batch_into(
            &ks,
            &[Channel::OmegaM, Channel::I, Channel::IA],
            &mut with_others,
        );
        for (r, k) in ks.iter().enumerate() {
            let single = sim.run(k).current;
            let row = &with_others[r * 3 * n..(r + 1) * 3 * n];
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&single),
                bits(&alone[r * n..(r + 1) * n]),
                "{sampling}"
            );
            assert_eq!(bits(&single), bits(&row[n..2 * n]), "{sampling}");
        }
    }
}

#[test]
fn phase_currents_sum_to_zero_and_each_carries_the_pair_current_or_nothing() {
    let sim = Simulator::new(Params::default(), Command::step(), Sampling::Point).unwrap();
    let n = sim.n_samples();
    let channels = [Channel::I, Channel::IA, Channel::IB, Channel::IC];
    for k in random_faults(20, 5) {
        let mut out = vec![0.0; 4 * n];
        sim.run_channels_into(&k, &channels, &mut out);
        for s in 0..n {
            let [i, a, b, c] = [0, 1, 2, 3].map(|ch| out[ch * n + s]);
            assert_eq!(a + b + c, 0.0, "k = [{k}], sample {s}");
            let mut magnitudes = [a.abs(), b.abs(), c.abs()];
            magnitudes.sort_by(f64::total_cmp);
            assert_eq!(magnitudes, [0.0, i.abs(), i.abs()], "k = [{k}], sample {s}");
        }
    }
    // Window means of the three phases still cancel (up to the summation order).
    let window = Simulator::new(Params::default(), Command::step(), Sampling::Window).unwrap();
    for k in random_faults(5, 6) {
        let mut out = vec![0.0; 3 * n];
        window.run_channels_into(&k, &channels[1..], &mut out);
        for s in 0..n {
            let sum = out[s] + out[n + s] + out[2 * n + s];
            assert!(sum.abs() <= 1e-12, "k = [{k}], sample {s}: {sum}");
        }
    }
}

#[test]
fn batches_of_channels_do_not_depend_on_the_thread_count() {
    let sim = Simulator::new(Params::default(), Command::step(), Sampling::WindowRms).unwrap();
    let ks = random_faults(13, 8);
    let row = 2 * sim.n_samples();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut out = vec![0.0; ks.len() * row];
        pool.install(|| {
            sim.run_channels_batch_into(&ks, &[Channel::IB, Channel::ThetaU], &mut out)
        });
        out.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(3));
    let mut single = vec![0.0; row];
    sim.run_channels_into(&ks[12], &[Channel::IB, Channel::ThetaU], &mut single);
    assert_eq!(
        run(2)[12 * row..],
        single.iter().map(|x| x.to_bits()).collect::<Vec<_>>()[..]
    );
}
