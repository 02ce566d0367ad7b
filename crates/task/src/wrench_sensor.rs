//! The wrist force/torque sensor as the policy sees it: the physics layer's wrist wrench
//! ([`resdock_physics::Wrench`]) in the tool frame, with Gaussian sensor noise, a first-order
//! low-pass and a scale to the sensor's range — six entries appended to the observation when
//! `[task.observation] wrench = true`.
//!
//! Per control step `t`, with `x_t` the true wrench in the tool frame at the step's last
//! substep, `n_t ~ N(0, σ²)` per axis (σ = `force_noise_n` for the forces, `torque_noise_nm`
//! for the torques) and `a` = `ema`:
//!
//! ```text
//! y_t = a·(x_t + n_t) + (1 − a)·y_{t−1},     y_0 = x_0 + n_0 (the reset's reading),
//! obs = [y_F / force_range_n, y_τ / torque_range_nm]
//! ```
//!
//! `a = 0.25` is FORGE's exponential moving average of its F/T observation; `a = 1` is no
//! filter. The scale is a scale only: a reading beyond the range gives an entry beyond ±1 (no
//! clipping, no saturation model).

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The sensor's parameters (`[task.observation.wrench_sensor]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WrenchSensorConfig {
    /// The force that maps to 1 (N). Default 10 kN, the order of the seating and rim loads
    /// (0.9–15 kN, `docs/ARCHITECTURE.md`), so the entries stay of order one.
    pub force_range_n: f64,
    /// The torque that maps to 1 (N·m). Default 5 kN·m: the force range at half a metre, the
    /// scale of the pins' 0.4 m offset from the axis.
    pub torque_range_nm: f64,
    /// Standard deviation of the force noise per axis (N). Default 0: no source gives this
    /// sensor's noise; set it to study it.
    pub force_noise_n: f64,
    /// Standard deviation of the torque noise per axis (N·m). Default 0, as the force noise.
    pub torque_noise_nm: f64,
    /// The low-pass's weight of the new reading, `a` in (0, 1]. Default 0.25 (FORGE).
    pub ema: f64,
}

impl Default for WrenchSensorConfig {
    fn default() -> Self {
        Self {
            force_range_n: 10_000.0,
            torque_range_nm: 5_000.0,
            force_noise_n: 0.0,
            torque_noise_nm: 0.0,
            ema: 0.25,
        }
    }
}

/// The sensor's state: the filter's last output.
#[derive(Debug, Clone, PartialEq)]
pub struct WrenchSensor {
    cfg: WrenchSensorConfig,
    filtered: Option<[f64; 6]>,
}

impl WrenchSensor {
    /// A sensor with `cfg` (checked by [`DockingConfig::validate`](crate::DockingConfig::validate)).
    pub fn new(cfg: WrenchSensorConfig) -> Self {
        Self {
            cfg,
            filtered: None,
        }
    }

    /// Forgets the filter's state: the next reading starts it (call on reset).
    pub fn reset(&mut self) {
        self.filtered = None;
    }

    /// One reading of the true tool-frame wrench `[F, τ]` (N, N·m): noise (drawn from `rng`
    /// only when a noise level is non-zero), the low-pass, the scale. Returns the six
    /// observation entries.
    pub fn read(&mut self, wrench: &[f64; 6], rng: &mut ChaCha8Rng) -> [f32; 6] {
        let c = &self.cfg;
        let mut x = *wrench;
        for (k, v) in x.iter_mut().enumerate() {
            let sigma = if k < 3 {
                c.force_noise_n
            } else {
                c.torque_noise_nm
            };
            if sigma > 0.0 {
                *v += sigma * resdock_env::standard_normal(rng);
            }
        }
        let y = match self.filtered {
            None => x,
            Some(prev) => std::array::from_fn(|k| c.ema * x[k] + (1.0 - c.ema) * prev[k]),
        };
        self.filtered = Some(y);
        std::array::from_fn(|k| {
            let range = if k < 3 {
                c.force_range_n
            } else {
                c.torque_range_nm
            };
            (y[k] / range) as f32
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(7)
    }

    /// A constant input without noise reads back exactly, scaled; a step from `u` to `v`
    /// follows `v + (u − v)(1 − a)^t`.
    #[test]
    fn the_filter_follows_its_formula() {
        let cfg = WrenchSensorConfig::default();
        let mut s = WrenchSensor::new(cfg.clone());
        let u = [1000.0, -2000.0, 3000.0, 100.0, 200.0, -300.0];
        let v = [-500.0, 0.0, 9000.0, -400.0, 0.0, 1000.0];
        for _ in 0..5 {
            let o = s.read(&u, &mut rng());
            assert_eq!(o[0], (1000.0 / cfg.force_range_n) as f32);
            assert_eq!(o[5], (-300.0 / cfg.torque_range_nm) as f32);
        }
        for t in 1..20 {
            let o = s.read(&v, &mut rng());
            for k in 0..6 {
                let range = if k < 3 {
                    cfg.force_range_n
                } else {
                    cfg.torque_range_nm
                };
                let want = v[k] + (u[k] - v[k]) * (1.0 - cfg.ema).powi(t);
                assert!(
                    ((o[k] as f64) * range - want).abs() < 1e-3 * (1.0 + want.abs()),
                    "t {t} axis {k}: {} vs {want}",
                    o[k] as f64 * range
                );
            }
        }
        s.reset();
        assert_eq!(
            s.read(&v, &mut rng())[2],
            (9000.0 / cfg.force_range_n) as f32
        );
    }

    /// On a constant input with noise σ the filtered reading is unbiased with the stationary
    /// variance of a first-order low-pass, `σ² a / (2 − a)` (to 5 % over 40 000 readings); with
    /// `a = 1` it is σ².
    #[test]
    fn noise_through_the_filter_has_its_variance() {
        for ema in [0.25, 1.0] {
            let cfg = WrenchSensorConfig {
                force_noise_n: 50.0,
                torque_noise_nm: 5.0,
                ema,
                force_range_n: 1.0,
                torque_range_nm: 1.0,
            };
            let mut s = WrenchSensor::new(cfg.clone());
            let mut r = rng();
            let x = [100.0, 0.0, -1470.0, 10.0, 0.0, 0.0];
            for _ in 0..200 {
                s.read(&x, &mut r);
            }
            let n = 40_000;
            let (mut sum, mut sq) = ([0.0f64; 6], [0.0f64; 6]);
            for _ in 0..n {
                let o = s.read(&x, &mut r);
                for k in 0..6 {
                    let d = o[k] as f64 - x[k];
                    sum[k] += d;
                    sq[k] += d * d;
                }
            }
            for k in 0..6 {
                let sigma = if k < 3 { 50.0 } else { 5.0 };
                let var = sq[k] / n as f64 - (sum[k] / n as f64).powi(2);
                let want = sigma * sigma * ema / (2.0 - ema);
                assert!(
                    (var / want - 1.0).abs() < 0.05,
                    "a {ema} axis {k}: var {var} vs {want}"
                );
                // The mean's standard error is ≈ √(want/n·(2−a)/a) ≤ 0.5 N; 4 of them.
                assert!(
                    (sum[k] / n as f64).abs() < 4.0 * (want / n as f64 * (2.0 - ema) / ema).sqrt(),
                    "bias on axis {k}"
                );
            }
        }
    }

    /// Without noise the sensor draws nothing from the stream it is given.
    #[test]
    fn no_noise_draws_nothing() {
        let mut s = WrenchSensor::new(WrenchSensorConfig::default());
        let mut a = rng();
        s.read(&[1.0; 6], &mut a);
        let b = rng();
        assert_eq!(a, b);
    }
}
