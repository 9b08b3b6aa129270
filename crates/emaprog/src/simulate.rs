//! One fault vector through the monitoring model, as `emaprog simulate` and the Python binding's
//! `simulate` run it: the sampled channels, with measurement noise on the current channels.

use ema_sim::{Channel, Command, FaultVector, Params, Sampling, SimError, Simulator};

/// What to simulate: the settings of `emaprog simulate`.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The fault levels k1..k8.
    pub k: FaultVector,
    /// The position command.
    pub command: Command,
    /// How the fine trace becomes the output samples.
    pub sampling: Sampling,
    /// The output channels, in order (each once, at least one).
    pub channels: Vec<Channel>,
    /// Sample period, s [default: the parameters' 5 ms].
    pub dt_sample: Option<f64>,
    /// Gaussian measurement noise on every current channel (unit A), standard deviation, A.
    pub noise: f64,
    /// Seed of the noise (channel c draws from stream c).
    pub seed: u64,
}

impl Request {
    /// The paper's signal of `k`: the pair current under the step command, point samples every
    /// 5 ms, no noise.
    pub fn new(k: FaultVector) -> Self {
        Self {
            k,
            command: Command::step(),
            sampling: Sampling::Point,
            channels: vec![Channel::I],
            dt_sample: None,
            noise: 0.0,
            seed: 0,
        }
    }
}

/// Why a simulation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// A noise level that is not a standard deviation.
    #[error("noise {0} must be a finite standard deviation >= 0 A")]
    Noise(f64),
    /// No channel, or one named twice.
    #[error("channels {0:?}: give one or more of i, i_a, i_b, i_c, theta_u, omega_m, each once")]
    Channels(String),
    /// Parameters (the sample period) the simulator refuses.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// A simulated signal.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The simulator that ran (parameters, command, sampling).
    pub sim: Simulator,
    /// The channels, in the order of [`Self::samples`].
    pub channels: Vec<Channel>,
    /// Every channel's samples, channel after channel (channels × [`Simulator::n_samples`]).
    pub samples: Vec<f64>,
    /// The output angle θ_U at the end of the run, rad.
    pub theta_u_final: f64,
}

impl Simulation {
    /// The samples of channel number `c` (in [`Self::channels`] order).
    pub fn channel(&self, c: usize) -> &[f64] {
        let n = self.sim.n_samples();
        &self.samples[c * n..(c + 1) * n]
    }
}

/// Simulates `request.k` and samples its channels, adding the noise to the current channels.
pub fn simulate(request: &Request) -> Result<Simulation, SimulateError> {
    if !(request.noise.is_finite() && request.noise >= 0.0) {
        return Err(SimulateError::Noise(request.noise));
    }
    let channels = &request.channels;
    if channels.is_empty() || (1..channels.len()).any(|c| channels[..c].contains(&channels[c])) {
        return Err(SimulateError::Channels(Channel::join(channels)));
    }
    let params = Params {
        dt_sample: request.dt_sample.unwrap_or(Params::default().dt_sample),
        ..Params::default()
    };
    let sim = Simulator::new(params, request.command.clone(), request.sampling)?;
    let n = sim.n_samples();
    let mut samples = vec![0.0; channels.len() * n];
    let theta_u_final = sim.run_channels_into(&request.k, channels, &mut samples);
    for (c, channel) in channels.iter().enumerate() {
        if channel.unit() == "A" {
            let values = &mut samples[c * n..(c + 1) * n];
            ema_sim::add_measurement_noise(values, request.noise, request.seed, c as u64);
        }
    }
    Ok(Simulation {
        sim,
        channels: channels.clone(),
        samples,
        theta_u_final,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pair_current_is_the_simulators_and_bad_settings_are_refused() {
        let k = FaultVector::with_levels(&[0, 2], &[0.3, 0.6]).unwrap();
        let out = simulate(&Request::new(k)).unwrap();
        assert_eq!(out.samples, Simulator::nominal().run(&k).current);
        let refused = |edit: fn(&mut Request)| {
            let mut request = Request::new(k);
            edit(&mut request);
            simulate(&request).unwrap_err().to_string()
        };
        assert!(refused(|r| r.noise = -1.0).contains("noise -1"));
        assert!(refused(|r| r.channels.clear()).contains("one or more"));
        assert!(refused(|r| r.channels = vec![Channel::IA, Channel::IA]).contains("each once"));
        assert!(refused(|r| r.dt_sample = Some(0.003)).contains("dt_sample"));
    }
}
