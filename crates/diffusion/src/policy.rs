//! The frozen diffusion policy: `ChunkPolicy` over a trained checkpoint.
//!
//! `predict_chunk`: normalise the history `[B, T_o, D_o]` with the stored statistics, flatten
//! it to the conditioning `[B, T_o·D_o]`, draw `x_T ~ N(0, I)` `[B, T_a, D_a]` from the policy's
//! seeded RNG, run the sampler (DDIM or DDPM, each step clipping `x̂₀` to `[-1, 1]`), and
//! de-normalise. The weights are constants (no `Var`s) and the normalisers are never refitted.
//! The denoiser runs as a tensor-free copy of the checkpoint's U-Net (`dense.rs`, tested equal
//! to the candle model), which at the small batches of a rollout costs a fraction of candle's
//! per-operator overhead. Each denoiser call splits its batch across one-thread workers, one
//! per core (`workers.rs`).

use candle_core::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use resdock_env::{ChunkPolicy, ChunkSpec, EnvError};

use crate::checkpoint::Checkpoint;
use crate::config::PolicyConfig;
use crate::dense::DenseUnet;
use crate::error::{check_finite, check_len, Result};
use crate::normalizer::MinMaxNormalizer;
use crate::schedule::{NoiseSchedule, Sampler};
use crate::workers::Workers;

/// A trained, frozen diffusion action-chunking policy.
#[derive(Debug)]
pub struct DiffusionPolicy {
    config: PolicyConfig,
    /// The checkpoint's U-Net, flat, for the tensor-free forward passes of sampling (the
    /// candle model it came from is not kept: sampling never runs it).
    dense: DenseUnet,
    schedule: NoiseSchedule,
    obs_norm: MinMaxNormalizer,
    action_norm: MinMaxNormalizer,
    sampler: Sampler,
    timesteps: Vec<usize>,
    rng: ChaCha8Rng,
    /// Each denoiser call's batch is split across these (`workers.rs`), down to one sample
    /// per worker: on this 2-core machine two workers beat one from batch 2 up (`chunk_cost`).
    workers: Workers,
}

impl DiffusionPolicy {
    /// The policy of a checkpoint, with the given sampler and noise seed.
    pub fn from_checkpoint(
        ck: &Checkpoint,
        sampler: Sampler,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let config = ck.config().clone();
        let schedule = NoiseSchedule::new(config.schedule)?;
        let timesteps = match sampler {
            Sampler::Ddim { steps } => schedule.ddim_timesteps(steps)?,
            Sampler::Ddpm => (0..schedule.num_train_timesteps()).rev().collect(),
        };
        let dense = ck.build_model(device)?.to_dense()?.with_sampling_layout();
        Ok(Self {
            dense,
            schedule,
            obs_norm: ck.obs_normalizer().clone(),
            action_norm: ck.action_normalizer().clone(),
            sampler,
            timesteps,
            rng: ChaCha8Rng::seed_from_u64(seed),
            workers: Workers::new("dp")?,
            config,
        })
    }

    /// Loads a checkpoint file; with `expected = Some(spec)` a different shape contract is an error.
    pub fn load(
        path: &std::path::Path,
        sampler: Sampler,
        seed: u64,
        expected: Option<&ChunkSpec>,
        device: &Device,
    ) -> Result<Self> {
        let ck = Checkpoint::load(path)?;
        if let Some(spec) = expected {
            ck.check_spec(spec)?;
        }
        Self::from_checkpoint(&ck, sampler, seed, device)
    }

    /// The resolved configuration.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The sampler in use.
    pub fn sampler(&self) -> Sampler {
        self.sampler
    }

    /// Restarts the noise stream: after `reseed(s)` the predictions are those of a fresh policy
    /// loaded with seed `s`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Samples normalised chunks `[B, T_a, D_a]` in `[-1, 1]` for normalised conditioning
    /// `[B, T_o·D_o]`.
    pub fn sample_normalized(&mut self, cond: &[f32], batch: usize) -> Result<Vec<f32>> {
        let c = &self.config;
        check_len(
            "conditioning",
            batch * c.obs_horizon * c.obs_dim,
            cond.len(),
        )?;
        let n = batch * c.action_horizon * c.action_dim;
        let x: Vec<f32> = (0..n).map(|_| self.rng.sample(StandardNormal)).collect();
        self.denoise_from(x, cond, batch)
    }

    /// Runs the sampler from the initial noise `x` (`[B, T_a, D_a]`, the `x_T` it would
    /// otherwise draw) for normalised conditioning `cond`.
    fn denoise_from(&mut self, mut x: Vec<f32>, cond: &[f32], batch: usize) -> Result<Vec<f32>> {
        let n = x.len();
        let mut next = vec![0f32; n];
        for (k, &t) in self.timesteps.iter().enumerate() {
            let eps = self.denoise(&x, batch, t as f32, cond);
            match self.sampler {
                Sampler::Ddim { .. } => self.schedule.ddim_step(
                    &x,
                    &eps,
                    t,
                    self.timesteps.get(k + 1).copied(),
                    &mut next,
                )?,
                Sampler::Ddpm => {
                    let z: Vec<f32> = if t > 0 {
                        (0..n).map(|_| self.rng.sample(StandardNormal)).collect()
                    } else {
                        vec![0.0; n]
                    };
                    self.schedule.ddpm_step(&x, &eps, t, &z, &mut next)?
                }
            }
            std::mem::swap(&mut x, &mut next);
        }
        Ok(x)
    }

    /// `ε̂` `[B, T_a, D_a]` of the frozen denoiser at diffusion step `t`, the batch split into
    /// contiguous parts that the workers run concurrently, each on one thread.
    fn denoise(&self, x: &[f32], batch: usize, t: f32, cond: &[f32]) -> Vec<f32> {
        let (xs, cs) = (x.len() / batch, cond.len() / batch);
        let dense = &self.dense;
        self.workers
            .map_parts(batch, |r| {
                dense.forward(
                    &x[r.start * xs..r.end * xs],
                    r.len(),
                    &vec![t; r.len()],
                    &cond[r.start * cs..r.end * cs],
                )
            })
            .concat()
    }

    /// Predicts chunks from the given initial noise `x_T` (`noise`, `[B, T_a, D_a]`, in the
    /// sampler's normalised action space) instead of a draw from the policy's own stream,
    /// which it leaves where it was: what a policy in the DP's noise space (DSRL) steers.
    /// Given the noise the policy would have drawn, the chunks are bit for bit its own.
    ///
    /// Errors: the DDPM sampler (it draws fresh noise at every step, so the initial noise
    /// does not determine the chunk; DSRL needs DDIM), wrong lengths, non-finite input.
    pub fn predict_from_noise(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        noise: &[f32],
        chunk: &mut [f32],
    ) -> Result<()> {
        let c = &self.config;
        if !matches!(self.sampler, Sampler::Ddim { .. }) {
            return Err(crate::DiffusionError::InvalidConfig {
                key: "sampler",
                reason: "steering the initial noise needs the deterministic DDIM sampler".into(),
            });
        }
        check_len(
            "obs_history",
            batch * c.obs_horizon * c.obs_dim,
            obs_history.len(),
        )?;
        let n = batch * c.action_horizon * c.action_dim;
        check_len("initial noise", n, noise.len())?;
        check_len("chunk", n, chunk.len())?;
        check_finite("obs_history", obs_history)?;
        check_finite("initial noise", noise)?;
        if batch == 0 {
            return Ok(());
        }
        let mut cond = obs_history.to_vec();
        self.obs_norm.normalize(&mut cond)?;
        let mut a = self.denoise_from(noise.to_vec(), &cond, batch)?;
        self.action_norm.denormalize(&mut a)?;
        chunk.copy_from_slice(&a);
        Ok(())
    }

    /// `predict_chunk` with this crate's error type.
    pub fn predict(&mut self, obs_history: &[f32], batch: usize, chunk: &mut [f32]) -> Result<()> {
        let c = &self.config;
        check_len(
            "obs_history",
            batch * c.obs_horizon * c.obs_dim,
            obs_history.len(),
        )?;
        check_len(
            "chunk",
            batch * c.action_horizon * c.action_dim,
            chunk.len(),
        )?;
        check_finite("obs_history", obs_history)?;
        if batch == 0 {
            return Ok(());
        }
        let mut cond = obs_history.to_vec();
        self.obs_norm.normalize(&mut cond)?;
        let mut a = self.sample_normalized(&cond, batch)?;
        self.action_norm.denormalize(&mut a)?;
        chunk.copy_from_slice(&a);
        Ok(())
    }
}

impl resdock_env::NoiseSteerable for DiffusionPolicy {
    fn predict_from_noise(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        noise: &[f32],
        chunk: &mut [f32],
    ) -> resdock_env::Result<()> {
        DiffusionPolicy::predict_from_noise(self, obs_history, batch, noise, chunk)
            .map_err(EnvError::policy)
    }
}

impl ChunkPolicy for DiffusionPolicy {
    fn chunk_spec(&self) -> ChunkSpec {
        self.config.chunk_spec()
    }

    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> resdock_env::Result<()> {
        self.predict(obs_history, batch, chunk)
            .map_err(EnvError::policy)
    }

    /// The sampler's noise stream (56 bytes: ChaCha8 seed, stream, word position).
    fn rng_state(&self) -> Option<Vec<u8>> {
        Some(crate::rng_state::encode(&self.rng))
    }

    fn set_rng_state(&mut self, state: &[u8]) -> resdock_env::Result<()> {
        self.rng = crate::rng_state::decode(state).ok_or_else(|| EnvError::InvalidConfig {
            key: "rng_state",
            reason: format!(
                "a diffusion policy's noise stream is {} bytes, got {}",
                crate::rng_state::RNG_STATE_LEN,
                state.len()
            ),
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::ScheduleConfig;
    use crate::train::{FitOptions, TrainConfig, Trainer};
    use crate::unet_config::UnetConfig;
    use crate::SequenceDataset;

    const EP_LEN: usize = 16;

    /// Two modes chosen by the first observation: mode +1 follows a circle arc, mode −1 a ramp.
    fn synthetic() -> (Vec<f32>, Vec<f32>, Vec<usize>) {
        let (mut o, mut a, mut ends) = (vec![], vec![], vec![]);
        for e in 0..8 {
            let mode = if e % 2 == 0 { 1.0f32 } else { -1.0 };
            for t in 0..EP_LEN {
                o.extend([mode * 3.0, t as f32 / EP_LEN as f32]);
                a.extend(target_action(mode, t));
            }
            ends.push((e + 1) * EP_LEN);
        }
        (o, a, ends)
    }

    fn target_action(mode: f32, t: usize) -> [f32; 2] {
        let s = t.min(EP_LEN - 1) as f32 / EP_LEN as f32;
        if mode > 0.0 {
            [
                0.05 * (std::f32::consts::PI * s).cos(),
                0.05 * (std::f32::consts::PI * s).sin(),
            ]
        } else {
            [-0.05 + 0.1 * s, -0.03]
        }
    }

    fn tiny_config() -> PolicyConfig {
        let unet = UnetConfig {
            down_dims: vec![16, 32],
            kernel_size: 3,
            n_groups: 8,
            diffusion_step_embed_dim: 16,
            ..UnetConfig::default()
        };
        PolicyConfig::new(2, 8, 2, 2, unet, ScheduleConfig::default())
    }

    fn train_tiny(
        dir: Option<&std::path::Path>,
    ) -> (Trainer, SequenceDataset, crate::train::FitReport) {
        let (o, a, ends) = synthetic();
        let ds = SequenceDataset::new(&o, &a, &ends, 2, 2, 2, 8, None).unwrap();
        let tc = TrainConfig {
            seed: 3,
            epochs: 100,
            batch_size: 32,
            lr: 1e-2,
            warmup_steps: 20,
            checkpoint_every: 50,
            ..TrainConfig::default()
        };
        let mut tr = Trainer::new(tiny_config(), tc, &Device::Cpu).unwrap();
        let opts = FitOptions {
            loss_csv: dir.map(|d| d.join("loss.csv")),
            checkpoint: dir.map(|d| d.join("policy.safetensors")),
            snapshot_dir: dir.map(|d| d.join("snapshots")),
            state: None,
        };
        let mut calls = 0;
        let rep = tr.fit(&ds, &opts, |_| calls += 1).unwrap();
        assert_eq!(calls, rep.steps);
        (tr, ds, rep)
    }

    /// Law: splitting the batch across workers is exactly running each part alone and
    /// concatenating: a policy loaded inside a 3-thread pool (3 workers: parts of 2, 2 and 3
    /// samples for a batch of 7) denoises bit for bit what a 1-worker policy gives for the three
    /// parts one by one, and within float rounding (the GEMM's blocking depends on the row
    /// count) what it gives for the whole batch at once.
    #[test]
    fn batch_split_across_workers_is_per_part_sampling() {
        let unet = UnetConfig {
            down_dims: vec![8, 16],
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 16, 3, 2, unet, ScheduleConfig::default());
        let tr = Trainer::new(cfg, TrainConfig::default(), &Device::Cpu).unwrap();
        let norm = |d| MinMaxNormalizer::from_min_max(vec![-1.0; d], vec![1.0; d]).unwrap();
        let ck = tr.checkpoint(norm(3), norm(2), 0).unwrap();
        let load = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddim { steps: 4 }, 11, &Device::Cpu)
            })
            .unwrap()
        };
        let (one, three) = (load(1), load(3));
        assert_eq!((one.workers.len(), three.workers.len()), (1, 3));
        let (batch, xs, cs) = (7, 16 * 2, 2 * 3);
        let cond: Vec<f32> = (0..batch * cs)
            .map(|i| ((i * 37 % 11) as f32 / 5.5) - 1.0)
            .collect();
        let x: Vec<f32> = (0..batch * xs)
            .map(|i| ((i * 53 % 17) as f32 / 8.5) - 1.0)
            .collect();
        for t in [0.0f32, 40.0, 99.0] {
            let split = three.denoise(&x, batch, t, &cond);
            let parts: Vec<f32> = [(0, 2), (2, 4), (4, 7)]
                .iter()
                .flat_map(|&(lo, hi)| {
                    one.denoise(&x[lo * xs..hi * xs], hi - lo, t, &cond[lo * cs..hi * cs])
                })
                .collect();
            assert_eq!(split, parts, "t = {t}");
            let whole = one.denoise(&x, batch, t, &cond);
            let diff = split
                .iter()
                .zip(&whole)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                diff < 1e-5,
                "t = {t}: split vs whole batch differ by {diff}"
            );
        }
    }

    /// Learning law: on a two-mode dataset the denoising loss drops ≥ 10× within 400 steps, and
    /// DDIM sampling reproduces each mode's trajectory for its observation; the checkpoint
    /// round trip (file → policy) gives bit-identical predictions for the same seed; the file
    /// holds the EMA weights (not the raw ones).
    #[test]
    fn learns_two_modes_and_round_trips() {
        let dir =
            std::env::temp_dir().join(format!("resdock-diffusion-test-{}", std::process::id()));
        let (tr, ds, rep) = train_tiny(Some(&dir));
        assert_eq!(rep.steps, 400);
        let first = rep.epoch_losses[0];
        let last = *rep.epoch_losses.last().unwrap();
        assert!(
            last * 10.0 <= first,
            "loss {first} → {last}: less than 10× drop"
        );
        let csv = std::fs::read_to_string(dir.join("loss.csv")).unwrap();
        assert_eq!(csv.lines().count(), 101);
        // Snapshots at every periodic checkpoint; the last one is the final checkpoint.
        let snap = |e: usize| {
            dir.join("snapshots")
                .join(format!("epoch_{e:04}.safetensors"))
        };
        assert!(snap(50).exists() && !snap(49).exists());
        let (a, b) = (
            Checkpoint::load(&snap(100)).unwrap(),
            Checkpoint::load(&dir.join("policy.safetensors")).unwrap(),
        );
        assert_eq!(
            (a.epochs(), Checkpoint::load(&snap(50)).unwrap().epochs()),
            (100, 50)
        );
        for ((ka, ta), (kb, tb)) in a.weights().iter().zip(b.weights()) {
            assert_eq!(ka, kb);
            let (va, vb): (Vec<f32>, Vec<f32>) = (
                ta.flatten_all().unwrap().to_vec1().unwrap(),
                tb.flatten_all().unwrap().to_vec1().unwrap(),
            );
            assert_eq!(va, vb, "{ka}");
        }

        let ck = tr
            .checkpoint(
                ds.obs_normalizer().clone(),
                ds.action_normalizer().clone(),
                100,
            )
            .unwrap();
        // Two histories per mode at t = 4: [o3, o4].
        let mut hist = vec![];
        for mode in [1.0f32, -1.0] {
            for t in [3usize, 4] {
                hist.extend([mode * 3.0, t as f32 / EP_LEN as f32]);
            }
        }
        // Mean |error| of each sampled chunk against the trajectory of mode `m`.
        let err = |chunk: &[f32], b: usize, m: f32| -> f32 {
            let mut e = 0.0;
            for k in 0..8 {
                let want = target_action(m, 4 + k);
                for d in 0..2 {
                    e += (chunk[(b * 8 + k) * 2 + d] - want[d]).abs();
                }
            }
            e / 16.0
        };
        let mut chunk = vec![0f32; 2 * 8 * 2];
        // Full DDPM sampling: within 0.02 (modes are ≈ 0.07 apart) of the right trajectory.
        let mut pol =
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddpm, 11, &Device::Cpu).unwrap();
        pol.predict_chunk(&hist, 2, &mut chunk).unwrap();
        for (b, mode) in [1.0f32, -1.0].into_iter().enumerate() {
            for k in 0..8 {
                let want = target_action(mode, 4 + k);
                for d in 0..2 {
                    let got = chunk[(b * 8 + k) * 2 + d];
                    assert!(
                        (got - want[d]).abs() < 0.02,
                        "DDPM mode {mode} k {k} dim {d}: got {got}, want {}",
                        want[d]
                    );
                }
            }
        }
        // 10-step DDIM: each chunk is at least 2× closer to its own mode than to the other.
        let mut pol =
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddim { steps: 10 }, 11, &Device::Cpu)
                .unwrap();
        pol.predict_chunk(&hist, 2, &mut chunk).unwrap();
        assert!(
            2.0 * err(&chunk, 0, 1.0) < err(&chunk, 0, -1.0),
            "DDIM mode +1 chunk {chunk:?}"
        );
        assert!(
            2.0 * err(&chunk, 1, -1.0) < err(&chunk, 1, 1.0),
            "DDIM mode -1 chunk {chunk:?}"
        );

        // Round trip through the file written by `fit`.
        let path = dir.join("policy.safetensors");
        let mut pol_a = DiffusionPolicy::load(
            &path,
            Sampler::Ddim { steps: 5 },
            9,
            Some(&ck.config().chunk_spec()),
            &Device::Cpu,
        )
        .unwrap();
        let mut pol_b =
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddim { steps: 5 }, 9, &Device::Cpu)
                .unwrap();
        let (mut ca, mut cb) = (vec![0f32; 32], vec![0f32; 32]);
        pol_a.predict_chunk(&hist, 2, &mut ca).unwrap();
        pol_b.predict_chunk(&hist, 2, &mut cb).unwrap();
        assert_eq!(ca, cb);
        // Same seed → same numbers after reseed; the stored weights are the EMA ones.
        pol_a.reseed(9);
        pol_a.predict_chunk(&hist, 2, &mut cb).unwrap();
        assert_eq!(ca, cb);
        let loaded = Checkpoint::load(&path).unwrap();
        let raw = tr.raw_var_builder().unwrap();
        let key = "final_conv.weight";
        let raw_w = raw.get((2, 16, 1), key).unwrap();
        let diff = (loaded.weights()[key].clone() - raw_w)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff > 0.0, "checkpoint holds the raw weights, not the EMA");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Mismatching checkpoints (spec, shapes, extra/missing keys, garbage) are typed errors.
    /// Round trip: data tags written with a checkpoint come back; a config stored without the
    /// field (checkpoints older than the tags) still parses, with no tags.
    #[test]
    fn data_tags_round_trip_and_are_optional() {
        let mut cfg = tiny_config();
        cfg.data_tags
            .insert("observation.frame".into(), "world".into());
        let tr = Trainer::new(cfg, TrainConfig::default(), &Device::Cpu).unwrap();
        let on = MinMaxNormalizer::from_min_max(vec![-1.0; 2], vec![1.0; 2]).unwrap();
        let ck = tr.checkpoint(on.clone(), on, 0).unwrap();
        let back = Checkpoint::from_bytes(&ck.to_bytes().unwrap(), "mem").unwrap();
        assert_eq!(
            back.config()
                .data_tags
                .get("observation.frame")
                .map(String::as_str),
            Some("world")
        );
        let json = serde_json::to_string(&tiny_config()).unwrap();
        assert!(
            !json.contains("data_tags"),
            "empty tags are not written: {json}"
        );
        let old: PolicyConfig = serde_json::from_str(&json).unwrap();
        assert!(old.data_tags.is_empty());
    }

    #[test]
    fn checkpoint_mismatches_are_typed_errors() {
        let cfg = tiny_config();
        let tr = Trainer::new(cfg.clone(), TrainConfig::default(), &Device::Cpu).unwrap();
        let on = MinMaxNormalizer::from_min_max(vec![-1.0; 2], vec![1.0; 2]).unwrap();
        let ck = tr.checkpoint(on.clone(), on.clone(), 0).unwrap();
        let spec = ChunkSpec {
            obs_horizon: 2,
            action_horizon: 16,
            obs_dim: 2,
            action_dim: 2,
        };
        assert!(matches!(
            ck.check_spec(&spec),
            Err(crate::DiffusionError::ShapeMismatch { .. })
        ));
        let mut w = ck.weights().clone();
        w.insert(
            "final_conv.weight".into(),
            candle_core::Tensor::zeros((2, 8, 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
        assert!(matches!(
            Checkpoint::new(cfg.clone(), on.clone(), on.clone(), w.clone(), 0, 0),
            Err(crate::DiffusionError::CheckpointShape { .. })
        ));
        w.remove("final_conv.weight");
        assert!(matches!(
            Checkpoint::new(cfg.clone(), on.clone(), on.clone(), w, 0, 0),
            Err(crate::DiffusionError::Checkpoint { .. })
        ));
        // A config with other widths does not accept these weights.
        let bytes = ck.to_bytes().unwrap();
        assert!(Checkpoint::from_bytes(&bytes, "mem").is_ok());
        let other = PolicyConfig::new(
            2,
            8,
            2,
            2,
            UnetConfig {
                down_dims: vec![16, 24],
                n_groups: 8,
                ..cfg.unet.clone()
            },
            cfg.schedule,
        );
        assert!(
            Checkpoint::new(other, on.clone(), on.clone(), ck.weights().clone(), 0, 0).is_err()
        );
        assert!(matches!(
            Checkpoint::from_bytes(b"not a checkpoint", "mem"),
            Err(crate::DiffusionError::Checkpoint { .. })
        ));
        // Bad input to the policy is an error, not a panic.
        let mut pol =
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddpm, 0, &Device::Cpu).unwrap();
        let mut chunk = vec![0f32; 16];
        assert!(pol.predict_chunk(&[0.0; 3], 1, &mut chunk).is_err());
        assert!(pol
            .predict_chunk(&[f32::NAN, 0.0, 0.0, 0.0], 1, &mut chunk)
            .is_err());
        // Full DDPM sampling runs and stays inside the action range (x̂₀ clipped to [-1, 1]).
        pol.predict_chunk(&[0.0; 4], 1, &mut chunk).unwrap();
        assert!(chunk.iter().all(|v| v.abs() <= 1.0 + 1e-6));
        assert!(
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddim { steps: 0 }, 0, &Device::Cpu)
                .is_err()
        );
    }

    /// Law (noise stream carried over): a policy given another policy's `rng_state` — here
    /// one loaded with a different seed — predicts exactly the chunks the other predicts next;
    /// a state of the wrong length is refused.
    #[test]
    fn rng_state_moves_the_noise_stream() {
        let unet = UnetConfig {
            down_dims: vec![8, 16],
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 8, 3, 2, unet, ScheduleConfig::default());
        let tr = Trainer::new(cfg, TrainConfig::default(), &Device::Cpu).unwrap();
        let norm = |d| MinMaxNormalizer::from_min_max(vec![-1.0; d], vec![1.0; d]).unwrap();
        let ck = tr.checkpoint(norm(3), norm(2), 0).unwrap();
        let sampler = Sampler::Ddim { steps: 3 };
        let mut a = DiffusionPolicy::from_checkpoint(&ck, sampler, 5, &Device::Cpu).unwrap();
        let mut b = DiffusionPolicy::from_checkpoint(&ck, sampler, 6, &Device::Cpu).unwrap();
        let hist = vec![0.1f32; 2 * 2 * 3];
        let (mut ca, mut cb) = (vec![0f32; 2 * 8 * 2], vec![0f32; 2 * 8 * 2]);
        a.predict_chunk(&hist, 2, &mut ca).unwrap();
        b.set_rng_state(&a.rng_state().unwrap()).unwrap();
        for _ in 0..3 {
            a.predict_chunk(&hist, 2, &mut ca).unwrap();
            b.predict_chunk(&hist, 2, &mut cb).unwrap();
            assert_eq!(ca, cb);
        }
        assert!(b.set_rng_state(&[0u8; 12]).is_err());
    }

    /// Law (steered noise, DSRL): given the initial noise the policy would draw from its own
    /// stream, `predict_from_noise` gives its chunks bit for bit and leaves the stream where
    /// it was; another noise gives other chunks; the DDPM sampler and a wrong length are
    /// refused.
    #[test]
    fn given_noise_reproduces_the_policys_own_draw() {
        let unet = UnetConfig {
            down_dims: vec![8, 16],
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 8, 3, 2, unet, ScheduleConfig::default());
        let tr = Trainer::new(cfg, TrainConfig::default(), &Device::Cpu).unwrap();
        let norm = |d| MinMaxNormalizer::from_min_max(vec![-1.0; d], vec![1.0; d]).unwrap();
        let ck = tr.checkpoint(norm(3), norm(2), 0).unwrap();
        let sampler = Sampler::Ddim { steps: 3 };
        let mut own = DiffusionPolicy::from_checkpoint(&ck, sampler, 9, &Device::Cpu).unwrap();
        let mut steered = DiffusionPolicy::from_checkpoint(&ck, sampler, 1, &Device::Cpu).unwrap();
        let hist: Vec<f32> = (0..2 * 2 * 3).map(|k| (k as f32 * 0.3).sin()).collect();
        let before = steered.rng_state().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut want = vec![0f32; 2 * 8 * 2];
        for _ in 0..2 {
            let noise: Vec<f32> = (0..2 * 8 * 2).map(|_| rng.sample(StandardNormal)).collect();
            own.predict_chunk(&hist, 2, &mut want).unwrap();
            let mut got = vec![0f32; 2 * 8 * 2];
            steered
                .predict_from_noise(&hist, 2, &noise, &mut got)
                .unwrap();
            assert_eq!(got, want);
            let other: Vec<f32> = noise.iter().map(|x| -x).collect();
            steered
                .predict_from_noise(&hist, 2, &other, &mut got)
                .unwrap();
            assert_ne!(got, want);
        }
        assert_eq!(steered.rng_state().unwrap(), before);
        assert!(steered
            .predict_from_noise(&hist, 2, &[0.0; 3], &mut want)
            .is_err());
        let mut ddpm =
            DiffusionPolicy::from_checkpoint(&ck, Sampler::Ddpm, 1, &Device::Cpu).unwrap();
        assert!(matches!(
            ddpm.predict_from_noise(&hist, 2, &[0.0; 32], &mut want),
            Err(crate::DiffusionError::InvalidConfig { key: "sampler", .. })
        ));
    }
}
