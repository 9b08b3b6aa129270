//! `ema-sim`: the monitoring model `mm-1` of an aerospace electromechanical actuator — a BLDC
//! motor under PID position and PI current control, a gearbox with friction and backlash — with
//! eight injectable progressive faults k1..k8 (`shared/docs/ema-model.md`).
//!
//! ```
//! use ema_sim::{FaultVector, Simulator};
//! let sim = Simulator::nominal();
//! let signal = sim.run(&FaultVector::NOMINAL);
//! assert_eq!(signal.current.len(), 100);
//! ```
//!
//! Besides the pair current, [`Channel`]s read the phase currents, the output angle and the motor
//! speed off the same run (§2.7):
//!
//! ```
//! use ema_sim::{Channel, FaultVector, Simulator};
//! let sim = Simulator::nominal();
//! let channels = [Channel::IA, Channel::IB, Channel::IC];
//! let mut phases = vec![0.0; channels.len() * sim.n_samples()];
//! sim.run_channels_into(&FaultVector::NOMINAL, &channels, &mut phases);
//! let n = sim.n_samples();
//! assert!((0..n).all(|s| phases[s] + phases[n + s] + phases[2 * n + s] == 0.0));
//! ```

mod batch;
pub mod bench;
mod channel;
mod command;
mod fault;
mod model;
mod noise;
mod params;
mod stage;

pub use channel::{Channel, ChannelError};
pub use command::{Command, CommandError, CommandKind, HALL_INTERVALS, Sampling};
pub use fault::{FaultError, FaultVector, K_MEANINGS, K_NAMES, K_NOMINAL, N_FAULTS, fault_index};
pub use model::{FineTrace, Signal, SimError, Simulator};
pub use noise::{add_measurement_noise, rms, standard_normal};
pub use params::{ParamError, Params};

/// Version of the monitoring model's equations; stamped into every dataset and model file.
pub const MODEL_VERSION: &str = "mm-1";
