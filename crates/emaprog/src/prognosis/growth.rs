//! Bayesian regression of one fault's track on a growth law, and the cycle at which it crosses a
//! threshold.
//!
//! A track is the fault's estimate at every cycle of a history, each with the estimator's
//! standard deviation. The law is a polynomial in the cycle (a straight line, or a line with
//! curvature, which also follows exponential and power-law growth over the stretch that matters
//! for a prediction). Both are fitted with a Gaussian prior and weighed by their Bayesian
//! evidence, so a straight track is not given the curvature's extra variance and a bending one is
//! not forced straight. The curvature's prior is weak unless one learnt from runs to failure is
//! given ([`CurvaturePrior`]). The crossing cycle's distribution comes from draws of the
//! coefficients' posterior: a seeded stream, so the same history always gives the same answer.

use crate::stats::quantile;
use ema_sim::standard_normal;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Why a track cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GrowthError {
    /// Fewer cycles than the straight line needs.
    #[error("a track needs at least {needed} cycles to fit a growth law (got {got})")]
    TooShort {
        /// Cycles required.
        needed: usize,
        /// Cycles given.
        got: usize,
    },
    /// Cycles and estimates of different lengths.
    #[error("{cycles} cycles but {estimates} estimates")]
    Lengths {
        /// Cycles given.
        cycles: usize,
        /// Estimates given.
        estimates: usize,
    },
    /// A cycle or an estimate that is not finite, or cycles not strictly increasing.
    #[error("cycle {cycle}: {what}")]
    BadPoint {
        /// The offending cycle (as given).
        cycle: f64,
        /// What is wrong with it.
        what: &'static str,
    },
    /// A standard deviation that is not finite and positive.
    #[error("the estimates' standard deviation must be finite and > 0 (got {0})")]
    BadSigma(f64),
    /// A curvature prior whose standard deviation is not finite and positive.
    #[error("the curvature prior's standard deviation must be finite and > 0 (got {0:?})")]
    BadCurvaturePrior(CurvaturePrior),
}

/// The polynomial growth laws a track is fitted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    /// k = a + b·c.
    Linear,
    /// k = a + b·c + q·c².
    Quadratic,
}

impl Law {
    fn terms(self) -> usize {
        match self {
            Law::Linear => 2,
            Law::Quadratic => 3,
        }
    }
}

/// Prior standard deviation of every coefficient, in the fit's units: k (a fraction of the fault's
/// range) against the cycle measured in history spans. One span can move k across its whole range
/// at most, so 1 is weak without being flat (a flat prior would make the evidence meaningless).
const PRIOR_STD: f64 = 1.0;

/// The prior of a track's curvature q (k = a + b·c + q·c²).
///
/// The weak prior is stated in history spans, so it does not know how fast faults bend: over half
/// a life an exponential track bends by about one estimator standard deviation, which its Occam
/// factor outweighs, and the straight law predicts late. A prior per cycle² says how much curvature
/// runs to failure like the calibration's have, whatever the history's length.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurvaturePrior {
    /// Standard deviation 1 in the fit's units, as weak as the line's coefficients'.
    #[default]
    Weak,
    /// This standard deviation of q, in k per cycle².
    PerCycleSquared(f64),
}

impl std::fmt::Display for CurvaturePrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CurvaturePrior::Weak => write!(f, "weak curvature prior"),
            CurvaturePrior::PerCycleSquared(std) => {
                write!(f, "curvature prior of std {std:.2e} k per cycle²")
            }
        }
    }
}

impl CurvaturePrior {
    /// The prior standard deviation of q in the fit's units, for a history of `span` cycles.
    fn std_in_spans(self, span: f64) -> f64 {
        match self {
            CurvaturePrior::Weak => PRIOR_STD,
            CurvaturePrior::PerCycleSquared(std) => std * span * span,
        }
    }

    /// Whether it is a usable prior (a per-cycle² standard deviation finite and > 0).
    pub fn is_valid(self) -> bool {
        match self {
            CurvaturePrior::Weak => true,
            CurvaturePrior::PerCycleSquared(std) => std.is_finite() && std > 0.0,
        }
    }
}

/// The largest lag-1 autocorrelation of the residuals taken into account (its inflation of the
/// standard deviation, √((1 + ρ)/(1 − ρ)), is then 4.4).
const MAX_AUTOCORRELATION: f64 = 0.9;

/// Coefficient draws behind each crossing distribution.
const DRAWS: usize = 4000;

/// Seed of the draws: fixed, so that a history's answer is a pure function of the history.
const DRAW_SEED: u64 = 0x7275_6c5f_6472_6177;

/// One law fitted to a track: the Gaussian posterior of its coefficients.
#[derive(Debug, Clone)]
struct Posterior {
    law: Law,
    mean: [f64; 3],
    /// Lower Cholesky factor of the posterior covariance (unused terms zero).
    cov_factor: [[f64; 3]; 3],
    /// Natural log of the evidence p(track | law).
    log_evidence: f64,
}

/// A fault's track fitted on the growth laws, weighed by their evidence.
#[derive(Debug, Clone)]
pub struct GrowthFit {
    fits: Vec<Posterior>,
    /// Posterior probability of each of `fits`.
    weights: Vec<f64>,
    /// The last cycle of the history (t = 0 in the fit's units).
    last_cycle: f64,
    /// Cycles per unit of t (the history's span).
    span: f64,
    /// The standard deviation the fit used: the larger of the declared one and the residuals'.
    sigma: f64,
}

/// A predicted number of cycles: median and interval. `None` stands for "not within the horizon".
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RulPrediction {
    /// Median cycles after the last cycle until the threshold is crossed.
    pub median: Option<f64>,
    /// Lower end of the interval.
    pub lo: Option<f64>,
    /// Upper end of the interval.
    pub hi: Option<f64>,
}

impl RulPrediction {
    /// The median and central interval at `level` of crossing draws (∞ for "not crossing").
    pub fn of(mut draws: Vec<f64>, level: f64) -> Self {
        draws.sort_by(f64::total_cmp);
        let finite = |v: f64| v.is_finite().then_some(v);
        Self {
            median: finite(quantile(&draws, 0.5)),
            lo: finite(quantile(&draws, (1.0 - level) / 2.0)),
            hi: finite(quantile(&draws, (1.0 + level) / 2.0)),
        }
    }

    /// The interval widened about the median, after a history of `span` cycles: each side's
    /// half-width h becomes `scale`·√(h² + s²), s the `spread` at this median, its lower end not
    /// below 0 cycles; an open end stays open. With [`RelativeSpread::NONE`] it stretches the
    /// tracker's own interval by `scale`.
    pub fn stretched(self, scale: f64, spread: RelativeSpread, span: f64) -> Self {
        let Some(median) = self.median else {
            return self;
        };
        let s = spread.cycles(median, span);
        let half = |h: f64| scale * h.hypot(s);
        Self {
            median: Some(median),
            lo: self.lo.map(|lo| (median - half(median - lo)).max(0.0)),
            hi: self.hi.map(|hi| median + half(hi - median)),
        }
    }
}

/// The spread added in quadrature to each side of a RUL interval before its stretch: the error
/// of extrapolating a track whose true law the history cannot show, which grows with how far
/// beyond the history the crossing lies. In cycles, `fraction`·median·(median / span)^
/// `horizon_exponent` for a median RUL after a history of `span` cycles.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct RelativeSpread {
    /// The spread as a fraction of the median RUL, where the crossing lies one history span ahead.
    pub fraction: f64,
    /// How much faster than the RUL it grows with the RUL over the history's span (0: in
    /// proportion to the RUL).
    pub horizon_exponent: f64,
}

impl RelativeSpread {
    /// No spread: the tracker's interval alone.
    pub const NONE: Self = Self {
        fraction: 0.0,
        horizon_exponent: 0.0,
    };

    /// The spread in cycles for the median RUL `median` after a history of `span` cycles (at
    /// least 1; 0 for [`RelativeSpread::NONE`]).
    pub fn cycles(self, median: f64, span: f64) -> f64 {
        self.fraction * median * (median / span.max(1.0)).powf(self.horizon_exponent)
    }

    /// What it does to an interval, in words for the terminal and the report.
    pub fn widening(self) -> String {
        format!("half-widths h widened to √(h² + s²), s = {self}")
    }

    /// Whether both parameters are finite and ≥ 0.
    pub fn is_valid(self) -> bool {
        [self.fraction, self.horizon_exponent]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    }
}

impl std::fmt::Display for RelativeSpread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.horizon_exponent == 0.0 {
            write!(f, "{}·median", self.fraction)
        } else {
            write!(
                f,
                "{}·median·(median/history)^{}",
                self.fraction, self.horizon_exponent
            )
        }
    }
}

impl GrowthFit {
    /// Fits the track `estimates` (one per cycle of `cycles`, strictly increasing) whose
    /// estimates have standard deviation `sigma`. If the residuals scatter more than `sigma`
    /// says (an estimator's bias varies with k, for one), their spread is used instead, so the
    /// bands are never narrower than the track shows.
    pub fn fit(
        cycles: &[f64],
        estimates: &[f64],
        sigma: f64,
        curvature: CurvaturePrior,
    ) -> Result<Self, GrowthError> {
        check_track(cycles, estimates, sigma)?;
        if !curvature.is_valid() {
            return Err(GrowthError::BadCurvaturePrior(curvature));
        }
        let last_cycle = cycles[cycles.len() - 1];
        let span = (last_cycle - cycles[0]).max(1.0);
        let t: Vec<f64> = cycles.iter().map(|c| (c - last_cycle) / span).collect();
        let laws: &[Law] = if cycles.len() > Law::Quadratic.terms() {
            &[Law::Linear, Law::Quadratic]
        } else {
            &[Law::Linear]
        };
        let prior_std = [PRIOR_STD, PRIOR_STD, curvature.std_in_spans(span)];
        let sigma = effective_sigma(&t, estimates, sigma, laws, &prior_std);
        let fits: Vec<Posterior> = laws
            .iter()
            .map(|&law| posterior(law, &t, estimates, sigma, &prior_std))
            .collect();
        let best = fits.iter().map(|f| f.log_evidence).fold(f64::MIN, f64::max);
        let raw: Vec<f64> = fits.iter().map(|f| (f.log_evidence - best).exp()).collect();
        let total: f64 = raw.iter().sum();
        Ok(Self {
            weights: raw.iter().map(|w| w / total).collect(),
            fits,
            last_cycle,
            span,
            sigma,
        })
    }

    /// The standard deviation of the estimates the fit used.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Posterior probability of the curved law (0 when the track was too short for it).
    pub fn curvature_probability(&self) -> f64 {
        self.fits
            .iter()
            .zip(&self.weights)
            .filter(|(f, _)| f.law == Law::Quadratic)
            .map(|(_, w)| w)
            .sum()
    }

    /// The fitted level of the fault at `cycle` (the evidence-weighted posterior mean).
    pub fn level_at(&self, cycle: f64) -> f64 {
        let t = (cycle - self.last_cycle) / self.span;
        self.weighted(|f| polynomial(&f.mean, t))
    }

    /// The fitted growth rate at `cycle`, in k per cycle.
    pub fn rate_at(&self, cycle: f64) -> f64 {
        let t = (cycle - self.last_cycle) / self.span;
        self.weighted(|f| f.mean[1] + 2.0 * f.mean[2] * t) / self.span
    }

    fn weighted(&self, value: impl Fn(&Posterior) -> f64) -> f64 {
        self.fits
            .iter()
            .zip(&self.weights)
            .map(|(f, w)| w * value(f))
            .sum()
    }

    /// Cycles after the last one until the fault's level reaches `threshold`, with the central
    /// interval at `level` (e.g. 0.9), looking at most `horizon` cycles ahead. 0 if the level
    /// has already reached it.
    pub fn cycles_to(&self, threshold: f64, level: f64, horizon: f64) -> RulPrediction {
        RulPrediction::of(self.crossing_draws(threshold, 0.0, horizon, 0), level)
    }

    /// Draws of the cycles after the last one until the level reaches `threshold` (∞: not within
    /// `horizon` cycles), from the posterior, each with the threshold shifted by `threshold_std`
    /// times a standard normal (the estimator's systematic error at the crossing); `stream`
    /// keeps the draws of different faults independent. Draw i of every call with the same
    /// stream uses the same random numbers.
    pub fn crossing_draws(
        &self,
        threshold: f64,
        threshold_std: f64,
        horizon: f64,
        stream: u64,
    ) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(DRAW_SEED);
        rng.set_stream(stream);
        let horizon_t = horizon / self.span;
        (0..DRAWS)
            .map(|_| {
                let fit = self.pick(rng.random::<f64>());
                let coefficients = fit.draw(&mut rng);
                // No draw without a shift, so that the other draws stay as they were.
                let shift = if threshold_std > 0.0 {
                    threshold_std * standard_normal(&mut rng)
                } else {
                    0.0
                };
                first_crossing(&coefficients, threshold + shift, horizon_t)
                    .map_or(f64::INFINITY, |t| t * self.span)
            })
            .collect()
    }

    fn pick(&self, u: f64) -> &Posterior {
        let mut acc = 0.0;
        for (fit, w) in self.fits.iter().zip(&self.weights) {
            acc += w;
            if u < acc {
                return fit;
            }
        }
        &self.fits[self.fits.len() - 1]
    }
}

impl Posterior {
    fn draw(&self, rng: &mut ChaCha8Rng) -> [f64; 3] {
        let n = self.law.terms();
        let z: Vec<f64> = (0..n).map(|_| standard_normal(rng)).collect();
        let mut c = [0.0; 3];
        for (i, ci) in c.iter_mut().enumerate().take(n) {
            *ci = self.mean[i] + (0..=i).map(|j| self.cov_factor[i][j] * z[j]).sum::<f64>();
        }
        c
    }
}

fn check_track(cycles: &[f64], estimates: &[f64], sigma: f64) -> Result<(), GrowthError> {
    if cycles.len() != estimates.len() {
        return Err(GrowthError::Lengths {
            cycles: cycles.len(),
            estimates: estimates.len(),
        });
    }
    let needed = Law::Linear.terms() + 1;
    if cycles.len() < needed {
        return Err(GrowthError::TooShort {
            needed,
            got: cycles.len(),
        });
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(GrowthError::BadSigma(sigma));
    }
    for (i, (&c, &k)) in cycles.iter().zip(estimates).enumerate() {
        let what = if !c.is_finite() {
            Some("the cycle is not finite")
        } else if !k.is_finite() {
            Some("the estimate is not finite")
        } else if i > 0 && c <= cycles[i - 1] {
            Some("cycles must be strictly increasing")
        } else {
            None
        };
        if let Some(what) = what {
            return Err(GrowthError::BadPoint { cycle: c, what });
        }
    }
    Ok(())
}

/// The standard deviation the fit uses: the larger of the declared one and the residuals' about
/// the most flexible law the track allows (unbiased: divided by n − terms), inflated for the
/// residuals' lag-1 autocorrelation ρ by √((1 + ρ)/(1 − ρ)). An estimator's error is not white
/// from cycle to cycle — its bias moves with k — and correlated errors carry less information
/// than as many independent ones; the factor is the AR(1) variance inflation of a mean.
fn effective_sigma(t: &[f64], y: &[f64], sigma: f64, laws: &[Law], prior_std: &[f64; 3]) -> f64 {
    let law = laws[laws.len() - 1];
    let fit = posterior(law, t, y, sigma, prior_std);
    let residuals: Vec<f64> = t
        .iter()
        .zip(y)
        .map(|(&ti, &yi)| yi - polynomial(&fit.mean, ti))
        .collect();
    let rss: f64 = residuals.iter().map(|r| r * r).sum();
    let spread = (rss / (t.len() - law.terms()) as f64).sqrt();
    let lagged: f64 = residuals.windows(2).map(|w| w[0] * w[1]).sum();
    let rho = if rss > 0.0 {
        (lagged / rss).clamp(0.0, MAX_AUTOCORRELATION)
    } else {
        0.0
    };
    sigma.max(spread) * ((1.0 + rho) / (1.0 - rho)).sqrt()
}

/// Gaussian posterior and evidence of `law` for y = Φβ + ε, ε ~ N(0, σ²), β_i ~ N(0, τ_i²) with
/// τ = `prior_std`.
fn posterior(law: Law, t: &[f64], y: &[f64], sigma: f64, prior_std: &[f64; 3]) -> Posterior {
    let n = law.terms();
    let s2 = sigma * sigma;
    // A = ΦᵀΦ/σ² + diag(1/τ²) (the posterior precision), b = Φᵀy/σ².
    let mut a = [[0.0; 3]; 3];
    let mut b = [0.0; 3];
    for (&ti, &yi) in t.iter().zip(y) {
        let phi = [1.0, ti, ti * ti];
        for i in 0..n {
            b[i] += phi[i] * yi / s2;
            for j in 0..n {
                a[i][j] += phi[i] * phi[j] / s2;
            }
        }
    }
    for (i, row) in a.iter_mut().enumerate().take(n) {
        row[i] += 1.0 / (prior_std[i] * prior_std[i]);
    }
    let l = cholesky(&a, n);
    let mean = solve(&l, &b, n);
    let log_det_a: f64 = (0..n).map(|i| 2.0 * l[i][i].ln()).sum();
    let yty: f64 = y.iter().map(|v| v * v).sum::<f64>() / s2;
    let bt_mean: f64 = (0..n).map(|i| b[i] * mean[i]).sum();
    let m = t.len() as f64;
    let log_det_prior: f64 = prior_std[..n].iter().map(|t| (t * t).ln()).sum();
    // log N(y; 0, σ²I + Φ diag(τ²) Φᵀ) through Woodbury: the data term and the determinant's.
    let log_evidence = -0.5
        * (yty - bt_mean
            + m * s2.ln()
            + log_det_prior
            + log_det_a
            + m * (2.0 * std::f64::consts::PI).ln());
    Posterior {
        law,
        mean,
        cov_factor: inverse_factor(&l, n),
        log_evidence,
    }
}

fn polynomial(c: &[f64; 3], t: f64) -> f64 {
    c[0] + t * (c[1] + t * c[2])
}

/// The smallest t in [0, horizon] at which the polynomial reaches `threshold` (0 if it already
/// has), or `None`.
fn first_crossing(c: &[f64; 3], threshold: f64, horizon: f64) -> Option<f64> {
    if c[0] >= threshold {
        return Some(0.0);
    }
    // Roots of q·t² + b·t + (a − threshold) = 0 with t > 0; f(0) < threshold, so the first
    // positive root is an upward crossing.
    let (a, b, q) = (c[0] - threshold, c[1], c[2]);
    let root = if q.abs() < 1e-12 * b.abs().max(1e-300) {
        (b > 0.0).then(|| -a / b)
    } else {
        let disc = b * b - 4.0 * q * a;
        if disc < 0.0 {
            None
        } else {
            let sq = disc.sqrt();
            let roots = [(-b - sq) / (2.0 * q), (-b + sq) / (2.0 * q)];
            roots.into_iter().filter(|r| *r > 0.0).reduce(f64::min)
        }
    };
    root.filter(|t| *t <= horizon)
}

/// Lower Cholesky factor of the leading n×n block of a symmetric positive definite matrix.
fn cholesky(a: &[[f64; 3]; 3], n: usize) -> [[f64; 3]; 3] {
    let mut l = [[0.0; 3]; 3];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            // The prior keeps A positive definite, so the pivot is positive.
            l[i][j] = if i == j { s.sqrt() } else { s / l[j][j] };
        }
    }
    l
}

/// Solves L Lᵀ x = b.
fn solve(l: &[[f64; 3]; 3], b: &[f64; 3], n: usize) -> [f64; 3] {
    let mut y = [0.0; 3];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = [0.0; 3];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

/// A lower factor F with F Fᵀ = A⁻¹ = (L Lᵀ)⁻¹: the Cholesky factor of the inverse, computed from
/// the explicit inverse (3×3 at most, so its conditioning is not a concern).
fn inverse_factor(l: &[[f64; 3]; 3], n: usize) -> [[f64; 3]; 3] {
    let mut inverse = [[0.0; 3]; 3];
    for j in 0..n {
        let mut e = [0.0; 3];
        e[j] = 1.0;
        let column = solve(l, &e, n);
        for i in 0..n {
            inverse[i][j] = column[i];
        }
    }
    cholesky(&inverse, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noisy_track(
        n: usize,
        f: impl Fn(f64) -> f64,
        sigma: f64,
        seed: u64,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cycles: Vec<f64> = (0..n).map(|c| c as f64).collect();
        let k = cycles
            .iter()
            .map(|&c| f(c) + sigma * standard_normal(&mut rng))
            .collect();
        (cycles, k)
    }

    #[test]
    fn a_known_linear_growth_rate_is_recovered() {
        let (cycles, k) = noisy_track(200, |c| 0.3 + 0.002 * c, 0.01, 1);
        let fit = GrowthFit::fit(&cycles, &k, 0.01, CurvaturePrior::Weak).unwrap();
        // The slope's standard error is σ / (√n · std(c)) ≈ 0.01 / (14.1 · 57.7) ≈ 1.2e-5.
        assert!(
            (fit.rate_at(199.0) - 0.002).abs() < 5e-5,
            "{}",
            fit.rate_at(199.0)
        );
        assert!((fit.level_at(199.0) - 0.698).abs() < 0.005);
        assert!(
            fit.curvature_probability() < 0.5,
            "{}",
            fit.curvature_probability()
        );
        // The truth crosses 0.7 at cycle 200, one cycle after the last.
        let rul = fit.cycles_to(0.7, 0.9, 10_000.0);
        let median = rul.median.unwrap();
        assert!((median - 1.0).abs() < 4.0, "{median}");
        assert!(rul.lo.unwrap() <= median && median <= rul.hi.unwrap());
    }

    #[test]
    fn a_bending_track_is_fitted_with_curvature() {
        let law = |c: f64| 0.3 * (c * (0.7f64 / 0.3).ln() / 300.0).exp();
        let (cycles, k) = noisy_track(150, law, 0.005, 2);
        let fit = GrowthFit::fit(&cycles, &k, 0.005, CurvaturePrior::Weak).unwrap();
        assert!(
            fit.curvature_probability() > 0.5,
            "{}",
            fit.curvature_probability()
        );
        let median = fit.cycles_to(0.7, 0.9, 10_000.0).median.unwrap();
        // The truth crosses at cycle 300: 151 cycles after the last.
        assert!((median - 151.0).abs() < 0.2 * 151.0, "{median}");
    }

    #[test]
    fn a_curvature_prior_per_cycle_squared_finds_a_mild_bend_the_weak_one_misses() {
        // Exponential growth from 0.3 to 0.7 over 200 cycles (q = k''/2 ≈ 3e-6 per cycle² over
        // the history), seen for its first 100 cycles with the scatter of a coil-short estimate.
        let law = |c: f64| 0.3 * (0.7f64 / 0.3).powf(c / 200.0);
        let truth = 101.0;
        let mean_error = |prior: CurvaturePrior| {
            let errors: Vec<f64> = (0..40)
                .map(|seed| {
                    let (cycles, k) = noisy_track(100, law, 0.012, 200 + seed);
                    let fit = GrowthFit::fit(&cycles, &k, 0.012, prior).unwrap();
                    let median = fit.cycles_to(0.7, 0.9, 1e4).median.unwrap_or(1e4);
                    (median - truth).abs() / truth
                })
                .collect();
            errors.iter().sum::<f64>() / errors.len() as f64
        };
        let weak = mean_error(CurvaturePrior::Weak);
        let informed = mean_error(CurvaturePrior::PerCycleSquared(3e-6));
        // Measured: a mean relative error of 0.45 with the weak prior, 0.28 with this one (the
        // rest is the scatter: half a life shows the bend by about one standard deviation).
        assert!(
            informed < 0.35 && informed < 0.7 * weak,
            "{weak} -> {informed}"
        );
        let (cycles, k) = noisy_track(20, law, 0.012, 1);
        for bad in [0.0, -1e-5, f64::NAN] {
            let err = GrowthFit::fit(&cycles, &k, 0.012, CurvaturePrior::PerCycleSquared(bad))
                .unwrap_err()
                .to_string();
            assert!(err.contains("curvature prior"), "{err}");
        }
    }

    #[test]
    fn the_interval_covers_a_linear_truth_at_about_its_level() {
        let trials = 300;
        let covered = (0..trials)
            .filter(|&seed| {
                let (cycles, k) = noisy_track(100, |c| 0.3 + 0.002 * c, 0.02, 100 + seed);
                let rul = GrowthFit::fit(&cycles, &k, 0.02, CurvaturePrior::Weak)
                    .unwrap()
                    .cycles_to(0.7, 0.9, 1e5);
                // Truth: 0.3 + 0.002 c = 0.7 at c = 200, 101 cycles after cycle 99.
                rul.lo.unwrap() <= 101.0 && 101.0 <= rul.hi.unwrap_or(f64::INFINITY)
            })
            .count();
        let coverage = covered as f64 / trials as f64;
        assert!((0.84..=0.96).contains(&coverage), "coverage {coverage}");
    }

    #[test]
    fn a_systematic_error_widens_the_crossing_by_itself_over_the_rate() {
        // k = 0.3 + 0.002·c with little scatter: crossing 0.7 at cycle 200, 100 cycles after
        // the last. A systematic error of 0.02 in k is ±10 cycles at that rate, so the 90 %
        // interval's half-width grows to about 1.645 · 10 ≈ 16 cycles.
        let (cycles, k) = noisy_track(100, |c| 0.3 + 0.002 * c, 0.001, 3);
        let fit = GrowthFit::fit(&cycles, &k, 0.001, CurvaturePrior::Weak).unwrap();
        let width = |shift: f64| {
            let rul = RulPrediction::of(fit.crossing_draws(0.7, shift, 1000.0, 0), 0.9);
            (rul.median.unwrap(), rul.hi.unwrap() - rul.lo.unwrap())
        };
        let (median0, width0) = width(0.0);
        let (median, widened) = width(0.02);
        assert!((median - median0).abs() < 2.0, "{median} vs {median0}");
        assert!((median0 - 101.0).abs() < 3.0, "{median0}");
        assert!(
            width0 < 10.0 && (28.0..40.0).contains(&widened),
            "{width0} -> {widened}"
        );
    }

    #[test]
    fn a_stretched_interval_keeps_its_median_and_its_open_ends() {
        let rul = RulPrediction {
            median: Some(100.0),
            lo: Some(80.0),
            hi: Some(130.0),
        };
        let none = RelativeSpread::NONE;
        let wide = rul.stretched(2.0, none, 100.0);
        assert_eq!(
            (wide.median, wide.lo, wide.hi),
            (Some(100.0), Some(60.0), Some(160.0))
        );
        assert_eq!(
            rul.stretched(6.0, none, 100.0).lo,
            Some(0.0),
            "not below 0 cycles"
        );
        let open = RulPrediction { hi: None, ..rul }.stretched(2.0, none, 100.0);
        assert_eq!((open.lo, open.hi), (Some(60.0), None));
        let never = RulPrediction {
            median: None,
            lo: None,
            hi: None,
        };
        let spread = RelativeSpread {
            fraction: 0.5,
            horizon_exponent: 0.0,
        };
        assert_eq!(never.stretched(2.0, spread, 100.0), never);
    }

    #[test]
    fn a_relative_spread_adds_in_quadrature_to_each_side() {
        let rul = RulPrediction {
            median: Some(100.0),
            lo: Some(70.0),
            hi: Some(140.0),
        };
        let fraction = |fraction| RelativeSpread {
            fraction,
            horizon_exponent: 0.0,
        };
        // Sides 30 and 40 with a spread of 0.4 × 100 = 40: √(30² + 40²) = 50, √(40² + 40²).
        let wide = rul.stretched(1.0, fraction(0.4), 50.0);
        assert_eq!(wide.lo, Some(50.0));
        let hi = wide.hi.unwrap();
        assert!((hi - (100.0 + 40.0 * 2f64.sqrt())).abs() < 1e-12, "{hi}");
        // Then stretched: each widened side times the scale.
        let doubled = rul.stretched(2.0, fraction(0.4), 50.0);
        assert_eq!(doubled.lo, Some(0.0), "100 − 2 × 50, not below 0 cycles");
        let halved = rul.stretched(0.5, fraction(0.4), 50.0);
        assert_eq!(halved.lo, Some(75.0));
        // A tight tracker interval takes the relative spread's width.
        let tight = RulPrediction {
            lo: Some(100.0),
            hi: Some(100.0),
            ..rul
        };
        let at = |spread, span| {
            let r = tight.stretched(1.0, spread, span);
            (r.hi.unwrap() - 100.0, 100.0 - r.lo.unwrap())
        };
        assert_eq!(at(fraction(0.2), 50.0), (20.0, 20.0));
        // With a horizon exponent the spread grows with the RUL over the history: 0.1 × 100 ×
        // (100 / 25)^0.5 = 20 after 25 cycles, 10 after 100; the span counts as 1 at least.
        let growing = RelativeSpread {
            fraction: 0.1,
            horizon_exponent: 0.5,
        };
        let (hi, lo) = at(growing, 25.0);
        assert!(
            (hi - 20.0).abs() < 1e-12 && (lo - 20.0).abs() < 1e-12,
            "{hi} {lo}"
        );
        assert!((at(growing, 100.0).0 - 10.0).abs() < 1e-12);
        assert_eq!(at(growing, 0.0), at(growing, 1.0));
        assert_eq!(RelativeSpread::NONE.cycles(100.0, 25.0), 0.0);
    }

    #[test]
    fn a_flat_track_is_not_predicted_to_cross_and_a_crossed_one_is_at_zero() {
        let (cycles, k) = noisy_track(100, |_| 0.3, 0.01, 3);
        let rul = GrowthFit::fit(&cycles, &k, 0.01, CurvaturePrior::Weak)
            .unwrap()
            .cycles_to(0.7, 0.9, 500.0);
        assert_eq!(rul.median, None);
        let (cycles, k) = noisy_track(100, |c| 0.5 + 0.004 * c, 0.001, 4);
        let rul = GrowthFit::fit(&cycles, &k, 0.001, CurvaturePrior::Weak)
            .unwrap()
            .cycles_to(0.7, 0.9, 500.0);
        assert_eq!(rul.median, Some(0.0));
    }

    #[test]
    fn bad_tracks_are_refused_by_what_is_wrong() {
        let err = |c: &[f64], k: &[f64], s: f64| {
            GrowthFit::fit(c, k, s, CurvaturePrior::Weak)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&[0.0, 1.0], &[0.1, 0.2], 0.01).contains("at least 3 cycles"));
        assert!(err(&[0.0, 1.0, 2.0], &[0.1, 0.2], 0.01).contains("3 cycles but 2 estimates"));
        assert!(err(&[0.0, 1.0, 1.0], &[0.1, 0.2, 0.3], 0.01).contains("strictly increasing"));
        assert!(err(&[0.0, 1.0, 2.0], &[0.1, f64::NAN, 0.3], 0.01).contains("not finite"));
        assert!(err(&[0.0, 1.0, 2.0], &[0.1, 0.2, 0.3], 0.0).contains("standard deviation"));
    }
}
