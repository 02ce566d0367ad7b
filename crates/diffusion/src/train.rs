//! DDPM training of the denoiser (ε-prediction, MSE), Diffusion Policy's recipe:
//! AdamW, linear warm-up then cosine decay of the learning rate, global-norm gradient clipping,
//! an EMA of the weights (the EMA weights are the ones saved and used for inference), seeded
//! shuffling, a CSV loss log per epoch, periodic snapshots, and a resumable training state
//! after every epoch (`train/state.rs`) from which a killed run continues bit for bit.
//!
//! One step on a batch `(o, a₀)`: `t ~ U{0 … N−1}`, `ε ~ N(0, I)`, `x_t = √ᾱ_t·a₀ + √(1−ᾱ_t)·ε`,
//! `L = mean‖ε − ε_θ(x_t, t, o)‖²`.

use std::path::PathBuf;

use candle_core::{Device, Shape, Tensor, Var};
use candle_nn::VarBuilder;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adamw::FlatAdamW;
use crate::checkpoint::Checkpoint;
use crate::config::PolicyConfig;
use crate::dataset::SequenceDataset;
use crate::dense::DenseUnet;
use crate::ema::Ema;
use crate::error::{DiffusionError, Result};
use crate::param_map::ParamMap;
use crate::schedule::NoiseSchedule;
use crate::unet::ConditionalUnet1d;
use crate::workers::Workers;

mod state;

pub use state::TRAIN_STATE_FORMAT;

/// Optimisation hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Seed of the weight init, the shuffling, the timesteps and the noise.
    pub seed: u64,
    /// Passes over the dataset.
    pub epochs: usize,
    /// Samples per optimisation step.
    pub batch_size: usize,
    /// Peak learning rate of AdamW (Diffusion Policy: 1e-4).
    pub lr: f64,
    /// AdamW decoupled weight decay (1e-6).
    pub weight_decay: f64,
    /// Linear warm-up steps of the learning rate before the cosine decay.
    pub warmup_steps: usize,
    /// Maximum global L2 norm of the gradient (clipped above it).
    pub grad_clip_norm: f64,
    /// EMA warm-up power (0.75).
    pub ema_power: f64,
    /// EMA maximum decay (0.9999).
    pub ema_max_decay: f64,
    /// Keep a snapshot ([`FitOptions::snapshot_dir`]) every this many epochs and after the
    /// last (0: after the last only).
    pub checkpoint_every: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: crate::DEFAULT_EPOCHS,
            batch_size: crate::DEFAULT_BATCH_SIZE,
            lr: 1e-4,
            weight_decay: 1e-6,
            warmup_steps: 500,
            grad_clip_norm: 1.0,
            ema_power: 0.75,
            ema_max_decay: 0.9999,
            checkpoint_every: 0,
        }
    }
}

impl TrainConfig {
    /// Checks the fields.
    pub fn validate(&self) -> Result<()> {
        let bad = |key, reason: String| Err(DiffusionError::InvalidConfig { key, reason });
        if self.batch_size == 0 {
            return bad("train.batch_size", "must be positive".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(
                "train.lr",
                format!("must be finite and positive, got {}", self.lr),
            );
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad(
                "train.weight_decay",
                format!("must be finite and ≥ 0, got {}", self.weight_decay),
            );
        }
        if self.grad_clip_norm.is_nan() || self.grad_clip_norm <= 0.0 {
            return bad(
                "train.grad_clip_norm",
                format!("must be positive, got {}", self.grad_clip_norm),
            );
        }
        if self.ema_power.is_nan()
            || self.ema_power <= 0.0
            || !(0.0..1.0).contains(&self.ema_max_decay)
        {
            return bad(
                "train.ema",
                format!(
                    "need power > 0 and max_decay in [0, 1), got {} and {}",
                    self.ema_power, self.ema_max_decay
                ),
            );
        }
        Ok(())
    }

    /// The learning rate at optimisation step `step` (0-based) of `total`: linear warm-up
    /// `lr·(step+1)/warmup`, then `lr·½(1 + cos(π·p))`, `p = (step − warmup)/(total − warmup)`.
    pub fn lr_at(&self, step: usize, total: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1);
        let p = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        self.lr * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// What a progress callback is told after every optimisation step.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Epoch (0-based) of the step.
    pub epoch: usize,
    /// Optimisation step (1-based, total so far).
    pub step: usize,
    /// Total steps of the run.
    pub total_steps: usize,
    /// This step's loss.
    pub loss: f64,
    /// This step's learning rate.
    pub lr: f64,
}

/// Outputs of [`Trainer::fit`]. Every file is written atomically and durably.
#[derive(Debug, Clone, Default)]
pub struct FitOptions {
    /// Append `epoch,step,mean_loss,lr` per epoch to this CSV (rewritten after every epoch).
    pub loss_csv: Option<PathBuf>,
    /// Write the (EMA) checkpoint here once training is complete, and only then: the file's
    /// existence means a finished training.
    pub checkpoint: Option<PathBuf>,
    /// Keep an (EMA) checkpoint every `checkpoint_every` epochs and after the last as
    /// `<dir>/epoch_XXXX.safetensors` (XXXX = epochs done), e.g. to measure success against
    /// training epochs without retraining.
    pub snapshot_dir: Option<PathBuf>,
    /// Write the resumable training state here after every epoch (weights, EMA, AdamW moments
    /// and step counts, the shuffling RNG and order, the loss log; see
    /// [`Trainer::restore_state`]).
    pub state: Option<PathBuf>,
}

/// One epoch of the loss log.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EpochLog {
    /// Optimisation steps done at the end of the epoch.
    step: usize,
    /// Mean training loss over the epoch's batches.
    mean_loss: f64,
    /// The learning rate of the epoch's last step.
    lr: f64,
}

/// Per-epoch mean losses of a run.
#[derive(Debug, Clone, Default)]
pub struct FitReport {
    /// Mean training loss per epoch.
    pub epoch_losses: Vec<f64>,
    /// Optimisation steps taken.
    pub steps: usize,
}

/// The training state: model, optimiser, EMA, RNG, and how far [`Trainer::fit`] got. The
/// frozen model is what [`Trainer::checkpoint`] hands out.
pub struct Trainer {
    policy: PolicyConfig,
    train: TrainConfig,
    schedule: NoiseSchedule,
    /// The variables' checkpoint keys, in the order of every per-variable list below.
    names: Vec<String>,
    shapes: Vec<Shape>,
    /// The raw weights, one flat buffer per variable in the candle layout.
    theta: Vec<Vec<f32>>,
    /// The dense network the training step runs, its weights written from `theta`.
    net: DenseUnet,
    /// Where each variable lies in `net`.
    map: ParamMap,
    opt: FlatAdamW,
    ema: Ema,
    rng: ChaCha8Rng,
    step: usize,
    /// Epochs [`Trainer::fit`] has completed.
    epochs_done: usize,
    /// The sample order: shuffled in place at the start of every epoch (empty before the first).
    order: Vec<usize>,
    /// One entry per completed epoch.
    log: Vec<EpochLog>,
    device: Device,
    /// The training step's batch is split across these (`workers.rs`).
    workers: Workers,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("policy", &self.policy)
            .field("train", &self.train)
            .field("step", &self.step)
            .finish()
    }
}

impl Trainer {
    /// A fresh model with seeded weights.
    pub fn new(policy: PolicyConfig, train: TrainConfig, device: &Device) -> Result<Self> {
        policy.validate()?;
        train.validate()?;
        let schedule = NoiseSchedule::new(policy.schedule)?;
        let (vb, store) = crate::init::seeded_var_builder(train.seed, device);
        let model = ConditionalUnet1d::new(&policy.unet, vb)?;
        let (names, vars): (Vec<String>, Vec<Var>) = store
            .lock()
            .map_err(|_| DiffusionError::InvalidConfig {
                key: "var store",
                reason: "poisoned".into(),
            })?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .unzip();
        let theta = vars
            .iter()
            .map(|v| v.as_tensor().flatten_all()?.to_vec1())
            .collect::<candle_core::Result<Vec<Vec<f32>>>>()?;
        let lens: Vec<usize> = theta.iter().map(Vec::len).collect();
        let net = model.to_dense()?;
        let map =
            ParamMap::new(&net, &names, &lens).map_err(|reason| DiffusionError::InvalidConfig {
                key: "dense network",
                reason,
            })?;
        let opt = FlatAdamW::new(&lens, train.lr, train.weight_decay);
        let ema = Ema::new(&vars, train.ema_power, train.ema_max_decay)?;
        let rng = ChaCha8Rng::seed_from_u64(train.seed ^ 0x5eed_da7a);
        Ok(Self {
            policy,
            train,
            schedule,
            names,
            shapes: vars.iter().map(|v| v.shape().clone()).collect(),
            theta,
            net,
            map,
            opt,
            ema,
            rng,
            step: 0,
            epochs_done: 0,
            order: Vec::new(),
            log: Vec::new(),
            device: device.clone(),
            workers: Workers::new("dp-train")?,
        })
    }

    /// The policy configuration.
    pub fn policy_config(&self) -> &PolicyConfig {
        &self.policy
    }

    /// The number of trainable parameters.
    pub fn num_parameters(&self) -> usize {
        self.theta.iter().map(Vec::len).sum()
    }

    /// Optimisation steps taken so far.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Epochs of [`fit`](Self::fit) completed so far (also those before a
    /// [`restore_state`](Self::restore_state)).
    pub fn epochs_done(&self) -> usize {
        self.epochs_done
    }

    /// One optimisation step on a normalised batch: `obs` `[B, T_o, D_o]`, `actions`
    /// `[B, T_a, D_a]`, both in `[-1, 1]`; `lr` is the learning rate for this step. Returns the loss.
    ///
    /// The loss `mean (ε_θ(x_t, t, c) − ε)²` and its gradient come from the tensor-free copy of
    /// the U-Net and its hand-written backward pass (`dense_grad.rs`, tested equal to candle's
    /// autograd), the batch split across one-thread workers whose gradients are summed; then
    /// global-norm clipping, AdamW on the flat weights and the EMA update. The weights stay
    /// flat buffers throughout (`param_map.rs` moves them into and out of the dense network).
    pub fn train_step(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        batch: usize,
        lr: f64,
    ) -> Result<f64> {
        let (loss_v, grads) = self.loss_and_grads(obs, actions, batch)?;
        // Global-norm clipping, folded into the update as a gradient scale.
        // Each variable's sum on its own thread, then the sums in variable order.
        let per_var: Vec<f64> = grads
            .par_iter()
            .map(|g| g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>())
            .collect();
        let sq: f64 = per_var.iter().sum();
        let norm = sq.sqrt();
        let scale = if norm > self.train.grad_clip_norm {
            self.train.grad_clip_norm / (norm + 1e-6)
        } else {
            1.0
        };
        self.opt
            .step(&mut self.theta, &grads, scale, lr)
            .map_err(|reason| DiffusionError::InvalidConfig {
                key: "adamw",
                reason,
            })?;
        self.ema.update_flat(&self.theta)?;
        self.step += 1;
        Ok(loss_v)
    }

    /// Draws this step's noise and diffusion steps and returns the batch's loss and the
    /// gradient of every variable (flat, the candle layout, in `self.names` order).
    fn loss_and_grads(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        batch: usize,
    ) -> Result<(f64, Vec<Vec<f32>>)> {
        let p = &self.policy;
        let (ta, da) = (p.action_horizon, p.action_dim);
        crate::error::check_len(
            "train_step obs",
            batch * p.obs_horizon * p.obs_dim,
            obs.len(),
        )?;
        crate::error::check_len("train_step actions", batch * ta * da, actions.len())?;
        if batch == 0 {
            return Err(DiffusionError::InvalidConfig {
                key: "train_step batch",
                reason: "must be positive".into(),
            });
        }
        let per = ta * da;
        let n_t = self.schedule.num_train_timesteps();
        let mut eps = vec![0f32; actions.len()];
        for e in eps.iter_mut() {
            *e = self.rng.sample(StandardNormal);
        }
        let mut x_t = vec![0f32; actions.len()];
        let mut ts = vec![0f32; batch];
        for (b, tb) in ts.iter_mut().enumerate() {
            let t = self.rng.random_range(0..n_t);
            *tb = t as f32;
            let r = b * per..(b + 1) * per;
            self.schedule
                .add_noise(&actions[r.clone()], &eps[r.clone()], t, &mut x_t[r])?;
        }
        self.map.write(&self.theta, &mut self.net);
        let dense = &self.net;
        let cs = p.obs_horizon * p.obs_dim;
        let n = actions.len();
        let parts = self.workers.map_parts(batch, |r| {
            let (xs, xe) = (r.start * per, r.end * per);
            dense.mse_grads(
                &x_t[xs..xe],
                r.len(),
                &ts[r.clone()],
                &obs[r.start * cs..r.end * cs],
                &eps[xs..xe],
                n,
            )
        });
        // Sum the parts' losses and gradients, in part order.
        let mut parts = parts.into_iter();
        let (mut sq, mut g) = parts.next().expect("at least one part");
        for (s, gp) in parts {
            sq += s;
            g.add_assign(gp);
        }
        let loss_v = sq / n as f64;
        if !loss_v.is_finite() {
            return Err(DiffusionError::Diverged {
                step: self.step,
                loss: loss_v,
            });
        }
        Ok((loss_v, self.map.read(&mut g)))
    }

    /// Trains over `data` until `train.epochs` epochs are done (seeded shuffle each epoch, the
    /// last partial batch kept), calling `progress` after every step; after each epoch writes
    /// the loss CSV, a snapshot when one is due and the training state, and at the end the
    /// final checkpoint (see [`FitOptions`]). A trainer restored with
    /// [`restore_state`](Self::restore_state) continues where the state was written, with the
    /// same batches, noise, learning rates and updates as the run that was not interrupted; one
    /// restored after its last epoch only writes the final checkpoint.
    pub fn fit(
        &mut self,
        data: &SequenceDataset,
        opts: &FitOptions,
        mut progress: impl FnMut(&Progress),
    ) -> Result<FitReport> {
        let p = &self.policy;
        if data.obs_dim() != p.obs_dim
            || data.action_dim() != p.action_dim
            || data.obs_horizon() != p.obs_horizon
            || data.action_horizon() != p.action_horizon
        {
            return Err(DiffusionError::ShapeMismatch {
                what: "dataset (T_o, T_a, D_o, D_a) vs policy config",
                expected: vec![p.obs_horizon, p.action_horizon, p.obs_dim, p.action_dim],
                got: vec![
                    data.obs_horizon(),
                    data.action_horizon(),
                    data.obs_dim(),
                    data.action_dim(),
                ],
            });
        }
        let n = data.len();
        if self.order.is_empty() {
            self.order = (0..n).collect();
        } else if self.order.len() != n {
            return Err(DiffusionError::ShapeMismatch {
                what: "dataset samples vs the training run's sample order",
                expected: vec![self.order.len()],
                got: vec![n],
            });
        }
        let bs = self.train.batch_size;
        let per_epoch = n.div_ceil(bs);
        let total = per_epoch * self.train.epochs;
        let (mut ob, mut ab) = (Vec::new(), Vec::new());
        while self.epochs_done < self.train.epochs {
            let epoch = self.epochs_done;
            self.order.shuffle(&mut self.rng);
            let mut sum = 0.0;
            let mut lr = 0.0;
            for lo in (0..n).step_by(bs) {
                let hi = (lo + bs).min(n);
                ob.clear();
                ab.clear();
                for &i in &self.order[lo..hi] {
                    data.push_sample(i, &mut ob, &mut ab)?;
                }
                lr = self.train.lr_at(self.step, total);
                let loss = self.train_step(&ob, &ab, hi - lo, lr)?;
                sum += loss;
                progress(&Progress {
                    epoch,
                    step: self.step,
                    total_steps: total,
                    loss,
                    lr,
                });
            }
            self.log.push(EpochLog {
                step: self.step,
                mean_loss: sum / per_epoch as f64,
                lr,
            });
            self.epochs_done += 1;
            if let Some(path) = &opts.loss_csv {
                crate::checkpoint::write_atomic(path, self.loss_csv().as_bytes())?;
            }
            let last = self.epochs_done == self.train.epochs;
            let periodic = self.train.checkpoint_every > 0
                && self.epochs_done.is_multiple_of(self.train.checkpoint_every);
            if let Some(dir) = opts.snapshot_dir.as_ref().filter(|_| last || periodic) {
                let ck = self.checkpoint(
                    data.obs_normalizer().clone(),
                    data.action_normalizer().clone(),
                    self.epochs_done,
                )?;
                ck.save(&dir.join(format!("epoch_{:04}.safetensors", self.epochs_done)))?;
            }
            // Last: the state marks the epoch done (a run killed before this line redoes it).
            if let Some(path) = &opts.state {
                self.save_state(path, data)?;
            }
        }
        if let Some(path) = &opts.checkpoint {
            self.checkpoint(
                data.obs_normalizer().clone(),
                data.action_normalizer().clone(),
                self.epochs_done,
            )?
            .save(path)?;
        }
        Ok(FitReport {
            epoch_losses: self.log.iter().map(|e| e.mean_loss).collect(),
            steps: self.step,
        })
    }

    /// The loss CSV of the completed epochs: `epoch,step,mean_loss,lr`.
    fn loss_csv(&self) -> String {
        let mut csv = String::from("epoch,step,mean_loss,lr\n");
        for (epoch, e) in self.log.iter().enumerate() {
            csv.push_str(&format!(
                "{epoch},{},{:.6e},{:.6e}\n",
                e.step, e.mean_loss, e.lr
            ));
        }
        csv
    }

    /// The EMA weights as a self-contained checkpoint, with the data's normalisers.
    pub fn checkpoint(
        &self,
        obs_norm: crate::MinMaxNormalizer,
        action_norm: crate::MinMaxNormalizer,
        epochs: usize,
    ) -> Result<Checkpoint> {
        let weights = self
            .names
            .iter()
            .cloned()
            .zip(self.ema.weights()?)
            .collect();
        Checkpoint::new(
            self.policy.clone(),
            obs_norm,
            action_norm,
            weights,
            epochs,
            self.step,
        )
    }

    /// The current raw (non-EMA) weights as a `VarBuilder` (for evaluation of the trained net).
    pub fn raw_var_builder(&self) -> Result<VarBuilder<'static>> {
        let map = self
            .names
            .iter()
            .zip(self.theta.iter().zip(&self.shapes))
            .map(|(k, (w, shape))| Ok((k.clone(), Tensor::from_slice(w, shape, &self.device)?)))
            .collect::<Result<_>>()?;
        Ok(VarBuilder::from_tensors(
            map,
            candle_core::DType::F32,
            &self.device,
        ))
    }
}

/// Mean denoising loss of a set of weights over every sample of `data` (fixed seed for `t`
/// and `ε`, so two checkpoints are compared on the same draws), computed like the training loss:
/// on the dense engine (the production form of the network, its batches split across one-thread
/// workers), not on the candle model. `model`'s weights are read from whatever `device` holds
/// them; the loss is evaluated on the CPU.
pub fn eval_denoising_loss(
    model: &ConditionalUnet1d,
    cfg: &PolicyConfig,
    data: &SequenceDataset,
    batch_size: usize,
    seed: u64,
    _device: &Device,
) -> Result<f64> {
    let schedule = NoiseSchedule::new(cfg.schedule)?;
    let (ta, da) = (cfg.action_horizon, cfg.action_dim);
    let (per, cs) = (ta * da, cfg.obs_horizon * cfg.obs_dim);
    let want = [cfg.obs_horizon, ta, cfg.obs_dim, da];
    let have = [
        data.obs_horizon(),
        data.action_horizon(),
        data.obs_dim(),
        data.action_dim(),
    ];
    if have != want {
        return Err(DiffusionError::ShapeMismatch {
            what: "dataset (T_o, T_a, D_o, D_a) vs policy config",
            expected: want.to_vec(),
            got: have.to_vec(),
        });
    }
    let unet = model.config();
    if unet.input_dim != da
        || unet.global_cond_dim != cs
        || ta == 0
        || ta % unet.horizon_multiple() != 0
    {
        return Err(DiffusionError::ShapeMismatch {
            what: "unet (input_dim, global_cond_dim, horizon multiple) vs policy config (D_a, T_o·D_o, T_a)",
            expected: vec![da, cs, ta],
            got: vec![unet.input_dim, unet.global_cond_dim, unet.horizon_multiple()],
        });
    }
    let dense = model.to_dense()?;
    let workers = Workers::new("dp-eval")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut total, mut count) = (0f64, 0usize);
    let idx: Vec<usize> = (0..data.len()).collect();
    for chunk in idx.chunks(batch_size.max(1)) {
        let (mut ob, mut ab) = (Vec::new(), Vec::new());
        for &i in chunk {
            data.push_sample(i, &mut ob, &mut ab)?;
        }
        let b = chunk.len();
        let eps: Vec<f32> = (0..ab.len()).map(|_| rng.sample(StandardNormal)).collect();
        let mut x_t = vec![0f32; ab.len()];
        let mut ts = vec![0f32; b];
        for (k, tk) in ts.iter_mut().enumerate() {
            let t = rng.random_range(0..schedule.num_train_timesteps());
            *tk = t as f32;
            let r = k * per..(k + 1) * per;
            schedule.add_noise(&ab[r.clone()], &eps[r.clone()], t, &mut x_t[r])?;
        }
        let pred = workers
            .map_parts(b, |r| {
                dense.forward(
                    &x_t[r.start * per..r.end * per],
                    r.len(),
                    &ts[r.clone()],
                    &ob[r.start * cs..r.end * cs],
                )
            })
            .concat();
        total += pred
            .iter()
            .zip(&eps)
            .map(|(&p, &e)| ((p - e) as f64).powi(2))
            .sum::<f64>();
        count += b * per;
    }
    Ok(total / count as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: a training step's loss and gradients do not depend on how its batch is split
    /// across workers, beyond float rounding: a trainer made inside a 3-thread pool (batch 5 in
    /// parts of 1, 2 and 2) and one made inside a 1-thread pool draw the same noise from the
    /// same seed and get the same loss and every variable's gradient to 1e-4 of its largest
    /// entry. (Two channels per norm group at least: with one, the conv bias in front of the
    /// norm has an exactly zero gradient, and only rounding noise is left to compare.)
    #[test]
    fn training_gradients_are_independent_of_the_worker_split() {
        let unet = crate::UnetConfig {
            down_dims: vec![8, 16],
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            ..crate::UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 16, 3, 2, unet, Default::default());
        let tc = TrainConfig {
            seed: 9,
            ..TrainConfig::default()
        };
        let make = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| Trainer::new(cfg.clone(), tc.clone(), &Device::Cpu))
                .unwrap()
        };
        let (mut one, mut three) = (make(1), make(3));
        assert_eq!((one.workers.len(), three.workers.len()), (1, 3));
        let batch = 5;
        let obs: Vec<f32> = (0..batch * 6)
            .map(|i| ((i * 7 % 13) as f32 / 6.5) - 1.0)
            .collect();
        let act: Vec<f32> = (0..batch * 32)
            .map(|i| ((i * 11 % 17) as f32 / 8.5) - 1.0)
            .collect();
        let (la, ga) = one.loss_and_grads(&obs, &act, batch).unwrap();
        let (lb, gb) = three.loss_and_grads(&obs, &act, batch).unwrap();
        assert!((la - lb).abs() <= 1e-6 * la, "losses {la} vs {lb}");
        for ((name, a), b) in one.names.iter().zip(&ga).zip(&gb) {
            let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
            let d = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                scale > 0.0 && d <= 1e-4 * scale,
                "{name}: gradients differ by {d} (scale {scale})"
            );
        }
    }

    /// Law: the evaluation loss (dense engine) equals the same mean squared error through the
    /// candle oracle, on the same draws of `t` and `ε`, to float rounding; a dataset of other
    /// dimensions is a typed error.
    #[test]
    fn eval_loss_equals_the_oracle_loss() {
        let unet = crate::UnetConfig {
            down_dims: vec![8, 16],
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            ..crate::UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 16, 3, 2, unet, Default::default());
        let tr = Trainer::new(
            cfg.clone(),
            TrainConfig {
                seed: 4,
                ..TrainConfig::default()
            },
            &Device::Cpu,
        )
        .unwrap();
        let n = 23;
        let obs: Vec<f32> = (0..n * 3)
            .map(|i| ((i * 7 % 13) as f32 / 6.5) - 1.0)
            .collect();
        let act: Vec<f32> = (0..n * 2)
            .map(|i| ((i * 11 % 17) as f32 / 8.5) - 1.0)
            .collect();
        let data = SequenceDataset::new(&obs, &act, &[10, n], 3, 2, 2, 16, None).unwrap();
        let model = ConditionalUnet1d::new(&cfg.unet, tr.raw_var_builder().unwrap()).unwrap();
        let got = eval_denoising_loss(&model, &cfg, &data, 8, 3, &Device::Cpu).unwrap();
        // The oracle on the same draws (the same RNG sequence, batch by batch).
        let schedule = NoiseSchedule::new(cfg.schedule).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut total, mut count) = (0f64, 0usize);
        let idx: Vec<usize> = (0..data.len()).collect();
        for chunk in idx.chunks(8) {
            let (mut ob, mut ab) = (Vec::new(), Vec::new());
            for &i in chunk {
                data.push_sample(i, &mut ob, &mut ab).unwrap();
            }
            let b = chunk.len();
            let eps: Vec<f32> = (0..ab.len()).map(|_| rng.sample(StandardNormal)).collect();
            let mut x_t = vec![0f32; ab.len()];
            let mut ts = vec![0f32; b];
            for (k, tk) in ts.iter_mut().enumerate() {
                let t = rng.random_range(0..schedule.num_train_timesteps());
                *tk = t as f32;
                schedule
                    .add_noise(
                        &ab[k * 32..(k + 1) * 32],
                        &eps[k * 32..(k + 1) * 32],
                        t,
                        &mut x_t[k * 32..(k + 1) * 32],
                    )
                    .unwrap();
            }
            let dev = Device::Cpu;
            let pred = model
                .forward_channels_last(
                    &candle_core::Tensor::from_vec(x_t, (b, 16, 2), &dev).unwrap(),
                    &candle_core::Tensor::from_vec(ts, b, &dev).unwrap(),
                    &candle_core::Tensor::from_vec(ob, (b, 6), &dev).unwrap(),
                )
                .unwrap();
            let pred: Vec<f32> = pred.flatten_all().unwrap().to_vec1().unwrap();
            total += pred
                .iter()
                .zip(&eps)
                .map(|(&p, &e)| ((p - e) as f64).powi(2))
                .sum::<f64>();
            count += b * 32;
        }
        let want = total / count as f64;
        assert!(
            got.is_finite() && (got - want).abs() <= 1e-5 * want,
            "dense {got} vs oracle {want}"
        );
        let other = SequenceDataset::new(&obs, &act, &[10, n], 3, 2, 2, 8, None).unwrap();
        assert!(matches!(
            eval_denoising_loss(&model, &cfg, &other, 8, 3, &Device::Cpu),
            Err(DiffusionError::ShapeMismatch { .. })
        ));
    }

    /// The learning rate rises linearly to `lr` over the warm-up, then follows a half cosine to 0.
    #[test]
    fn lr_schedule_shape() {
        let c = TrainConfig {
            lr: 1e-3,
            warmup_steps: 10,
            ..Default::default()
        };
        assert!((c.lr_at(0, 110) - 1e-4).abs() < 1e-15);
        assert!((c.lr_at(9, 110) - 1e-3).abs() < 1e-15);
        assert!((c.lr_at(10, 110) - 1e-3).abs() < 1e-15);
        assert!((c.lr_at(60, 110) - 0.5e-3).abs() < 1e-12);
        assert!(c.lr_at(110, 110).abs() < 1e-15);
        for s in 10..110 {
            assert!(c.lr_at(s + 1, 110) <= c.lr_at(s, 110));
        }
    }
}
