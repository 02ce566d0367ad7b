//! The resumable training state: one safetensors file, written by [`Trainer::fit`] after every
//! epoch ([`FitOptions::state`](crate::FitOptions::state)), from which
//! [`Trainer::restore_state`] continues a killed run bit for bit.
//!
//! Tensors: `model.<key>` (the raw weights), `ema.<key>` (the EMA weights), `adam.m.<key>` and
//! `adam.v.<key>` (the AdamW moments), all F32 under the U-Net's checkpoint keys; `order` (U64,
//! the sample order the next epoch's shuffle starts from), `log.step` (U64), `log.mean_loss`
//! and `log.lr` (F64, one entry per completed epoch); `rng` (U8, the shuffling / noise
//! generator's seed, stream and word position). Metadata: `format`, the policy and train
//! configs as JSON, the dataset's sample count and fingerprint, and the counters `epochs`,
//! `steps`, `adam_steps`, `ema_updates`. The learning-rate schedule is a function of the step
//! count and the configs, so it resumes with them.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::Tensor;
use resdock_env::serialize_safetensors;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use super::{EpochLog, Trainer};
use crate::dataset::SequenceDataset;
use crate::error::{DiffusionError, Result};

/// The format tag of a training-state file (metadata key `format`).
pub const TRAIN_STATE_FORMAT: &str = "resdock-diffusion-train-state/1";

fn json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| DiffusionError::Checkpoint {
        path: "<memory>".into(),
        reason: format!("json: {e}"),
    })
}

/// FNV-1a over every training sample (normalised windows, in index order) and the count: two
/// datasets with the same fingerprint give the same batches.
fn fingerprint(data: &SequenceDataset) -> Result<u64> {
    let mut h = resdock_env::Fnv1a::new();
    h.write(&(data.len() as u64).to_le_bytes());
    let (mut o, mut a) = (Vec::new(), Vec::new());
    for i in 0..data.len() {
        o.clear();
        a.clear();
        data.push_sample(i, &mut o, &mut a)?;
        o.iter().chain(&a).for_each(|v| h.write(&v.to_le_bytes()));
    }
    Ok(h.finish())
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

impl Trainer {
    /// Writes the training state (see the module docs) to `path`, atomically and durably.
    pub(super) fn save_state(&self, path: &Path, data: &SequenceDataset) -> Result<()> {
        let ser = |e: safetensors::SafeTensorError| DiffusionError::Checkpoint {
            path: path.display().to_string(),
            reason: format!("serialisation failed: {e}"),
        };
        let (adam_steps, moments) = self.opt.state();
        let mut bufs: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for ((((name, shape), w), ema), (m, v)) in self
            .names
            .iter()
            .zip(&self.shapes)
            .zip(&self.theta)
            .zip(self.ema.flat())
            .zip(moments)
        {
            let dims = shape.dims().to_vec();
            bufs.push((
                format!("model.{name}"),
                Dtype::F32,
                dims.clone(),
                le_bytes(w, f32::to_le_bytes),
            ));
            bufs.push((
                format!("ema.{name}"),
                Dtype::F32,
                dims.clone(),
                le_bytes(ema, f32::to_le_bytes),
            ));
            bufs.push((
                format!("adam.m.{name}"),
                Dtype::F32,
                dims.clone(),
                le_bytes(m, f32::to_le_bytes),
            ));
            bufs.push((
                format!("adam.v.{name}"),
                Dtype::F32,
                dims,
                le_bytes(v, f32::to_le_bytes),
            ));
        }
        let order: Vec<u64> = self.order.iter().map(|&i| i as u64).collect();
        bufs.push((
            "order".into(),
            Dtype::U64,
            vec![order.len()],
            le_bytes(&order, u64::to_le_bytes),
        ));
        let steps: Vec<u64> = self.log.iter().map(|e| e.step as u64).collect();
        let losses: Vec<f64> = self.log.iter().map(|e| e.mean_loss).collect();
        let lrs: Vec<f64> = self.log.iter().map(|e| e.lr).collect();
        bufs.push((
            "log.step".into(),
            Dtype::U64,
            vec![steps.len()],
            le_bytes(&steps, u64::to_le_bytes),
        ));
        bufs.push((
            "log.mean_loss".into(),
            Dtype::F64,
            vec![losses.len()],
            le_bytes(&losses, f64::to_le_bytes),
        ));
        bufs.push((
            "log.lr".into(),
            Dtype::F64,
            vec![lrs.len()],
            le_bytes(&lrs, f64::to_le_bytes),
        ));
        let rng = crate::rng_state::encode(&self.rng);
        bufs.push(("rng".into(), Dtype::U8, vec![rng.len()], rng));
        let meta = BTreeMap::from([
            ("format".to_string(), TRAIN_STATE_FORMAT.to_string()),
            ("policy".to_string(), json(&self.policy)?),
            ("train".to_string(), json(&self.train)?),
            ("samples".to_string(), data.len().to_string()),
            (
                "fingerprint".to_string(),
                format!("{:016x}", fingerprint(data)?),
            ),
            ("epochs".to_string(), self.epochs_done.to_string()),
            ("steps".to_string(), self.step.to_string()),
            ("adam_steps".to_string(), adam_steps.to_string()),
            ("ema_updates".to_string(), self.ema.updates().to_string()),
        ]);
        let views = bufs
            .iter()
            .map(|(k, dt, shape, b)| {
                Ok((
                    k.as_str(),
                    TensorView::new(*dt, shape.clone(), b).map_err(ser)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let bytes = serialize_safetensors(views, &meta).map_err(ser)?;
        crate::checkpoint::write_atomic(path, &bytes)
    }

    /// Puts this freshly built trainer where the training run that wrote the state file
    /// `path` ([`FitOptions::state`](crate::FitOptions::state)) stopped: raw and EMA weights,
    /// AdamW moments and step count, the shuffling / noise generator and the sample order, the
    /// loss log. [`fit`](Self::fit) then continues with exactly the batches, noise, learning
    /// rates and updates of the run that was not interrupted. Returns the epochs done.
    ///
    /// The state must come from the same policy and train configs (compared as their JSON) and
    /// the same training data (sample count and fingerprint); anything else — another run's
    /// file, a corrupt or truncated one — is a [`DiffusionError::Checkpoint`] naming the file.
    pub fn restore_state(&mut self, path: &Path, data: &SequenceDataset) -> Result<usize> {
        let origin = path.display().to_string();
        let err = |reason: String| DiffusionError::Checkpoint {
            path: origin.clone(),
            reason,
        };
        let bytes = std::fs::read(path).map_err(|source| DiffusionError::Io {
            path: origin.clone(),
            source,
        })?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| err(format!("not a safetensors file: {e}")))?;
        let (_, header) =
            SafeTensors::read_metadata(&bytes).map_err(|e| err(format!("bad header: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| err(format!("metadata key `{k}` missing")))
        };
        let format = get("format")?;
        if format != TRAIN_STATE_FORMAT {
            return Err(err(format!(
                "format `{format}`, expected `{TRAIN_STATE_FORMAT}` (not a DP training state)"
            )));
        }
        let count =
            |k: &str| -> Result<usize> { get(k)?.parse().map_err(|e| err(format!("{k}: {e}"))) };
        for (k, mine) in [
            ("policy", json(&self.policy)?),
            ("train", json(&self.train)?),
        ] {
            if *get(k)? != mine {
                return Err(err(format!(
                    "it was written by a training run with another {k} config"
                )));
            }
        }
        let (samples, fp) = (count("samples")?, format!("{:016x}", fingerprint(data)?));
        if samples != data.len() || *get("fingerprint")? != fp {
            return Err(err(format!("it was written for other training data ({samples} samples, fingerprint {}; these are {} samples, {fp})", get("fingerprint")?, data.len())));
        }
        let (epochs, steps, adam_steps, ema_updates) = (
            count("epochs")?,
            count("steps")?,
            count("adam_steps")?,
            count("ema_updates")?,
        );
        if epochs > self.train.epochs {
            return Err(err(format!(
                "{epochs} epochs done, the run has {}",
                self.train.epochs
            )));
        }
        let raw = |name: &str, dtype: Dtype, len: usize| -> Result<Vec<u8>> {
            let t = st
                .tensor(name)
                .map_err(|_| err(format!("tensor `{name}` missing")))?;
            let n: usize = t.shape().iter().product();
            if t.dtype() != dtype || n != len {
                return Err(err(format!(
                    "tensor `{name}`: {:?} {:?}, expected {dtype:?} of {len} elements",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok(t.data().to_vec())
        };
        let f32s = |name: &str, len: usize| -> Result<Vec<f32>> {
            let v: Vec<f32> = raw(name, Dtype::F32, len)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(err(format!(
                    "tensor `{name}` element {i} is not finite ({})",
                    v[i]
                ))),
                None => Ok(v),
            }
        };
        let u64s = |name: &str, len: usize| -> Result<Vec<u64>> {
            Ok(raw(name, Dtype::U64, len)?
                .chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect())
        };
        let f64s = |name: &str, len: usize| -> Result<Vec<f64>> {
            Ok(raw(name, Dtype::F64, len)?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect())
        };
        let (mut weights, mut emas, mut moments) = (Vec::new(), Vec::new(), Vec::new());
        for (name, shape) in self.names.iter().zip(&self.shapes) {
            let n = shape.elem_count();
            weights.push(f32s(&format!("model.{name}"), n)?);
            emas.push(Tensor::from_vec(
                f32s(&format!("ema.{name}"), n)?,
                shape,
                &self.device,
            )?);
            moments.push((
                f32s(&format!("adam.m.{name}"), n)?,
                f32s(&format!("adam.v.{name}"), n)?,
            ));
        }
        let order: Vec<usize> = u64s("order", data.len())?
            .into_iter()
            .map(|i| i as usize)
            .collect();
        let mut seen = vec![false; order.len()];
        for &i in &order {
            if i >= seen.len() || std::mem::replace(&mut seen[i], true) {
                return Err(err(format!(
                    "`order` is not a permutation of the {} samples",
                    order.len()
                )));
            }
        }
        let log_steps = u64s("log.step", epochs)?;
        let (losses, lrs) = (f64s("log.mean_loss", epochs)?, f64s("log.lr", epochs)?);
        if log_steps.last().map_or(0, |&s| s as usize) != steps {
            return Err(err(format!(
                "the loss log ends at step {:?}, the state is at step {steps}",
                log_steps.last()
            )));
        }
        let rng =
            crate::rng_state::decode(&raw("rng", Dtype::U8, crate::rng_state::RNG_STATE_LEN)?)
                .ok_or_else(|| err("tensor `rng`: not a generator state".into()))?;
        // Everything checked: only now is the trainer changed.
        self.theta = weights;
        self.ema.set_state(emas, ema_updates)?;
        self.opt.set_state(adam_steps, moments).map_err(err)?;
        self.rng = rng;
        self.order = order;
        self.log = log_steps
            .iter()
            .zip(losses)
            .zip(lrs)
            .map(|((&s, mean_loss), lr)| EpochLog {
                step: s as usize,
                mean_loss,
                lr,
            })
            .collect();
        self.step = steps;
        self.epochs_done = epochs;
        Ok(epochs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Device, FitOptions, PolicyConfig, TrainConfig, UnetConfig};

    fn dataset() -> SequenceDataset {
        let (mut o, mut a, mut ends) = (vec![], vec![], vec![]);
        for e in 0..4 {
            for t in 0..10 {
                o.extend([e as f32, t as f32 / 10.0]);
                a.push(((e * 10 + t) as f32 * 0.37).sin());
            }
            ends.push((e + 1) * 10);
        }
        SequenceDataset::new(&o, &a, &ends, 2, 1, 2, 8, None).unwrap()
    }

    fn trainer() -> Trainer {
        let unet = UnetConfig {
            down_dims: vec![8, 16],
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let cfg = PolicyConfig::new(2, 8, 2, 1, unet, Default::default());
        // 40 samples in batches of 16 (a partial last batch), 5 epochs, warm-up into the cosine.
        let tc = TrainConfig {
            seed: 4,
            epochs: 5,
            batch_size: 16,
            lr: 1e-3,
            warmup_steps: 4,
            checkpoint_every: 2,
            ..TrainConfig::default()
        };
        Trainer::new(cfg, tc, &Device::Cpu).unwrap()
    }

    fn tmpdir(tag: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("resdock-dp-state-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn weights(path: &Path) -> Vec<(String, Vec<f32>)> {
        let ck = crate::Checkpoint::load(path).unwrap();
        ck.weights()
            .iter()
            .map(|(k, t)| (k.clone(), t.flatten_all().unwrap().to_vec1().unwrap()))
            .collect()
    }

    /// Law (resume is invisible): a training killed after any epoch `k` — simulated by copying
    /// its state file as it was when epoch `k + 1` began — and continued from that state by a
    /// fresh trainer gives the uninterrupted run's final checkpoint, snapshots and loss CSV bit
    /// for bit; resuming a finished state trains nothing and writes the same final checkpoint;
    /// and the final checkpoint appears only once training is complete.
    #[test]
    fn resumed_training_is_bit_identical() {
        let data = dataset();
        let opts = |d: &Path| FitOptions {
            loss_csv: Some(d.join("loss.csv")),
            checkpoint: Some(d.join("policy.safetensors")),
            snapshot_dir: Some(d.join("snapshots")),
            state: Some(d.join("state.safetensors")),
        };
        let full = tmpdir("full");
        let saved = |k: usize| full.join(format!("state_after_{k}.safetensors"));
        let mut a = trainer();
        let mut last_epoch = 0;
        let ra = a
            .fit(&data, &opts(&full), |p| {
                assert!(
                    !full.join("policy.safetensors").exists(),
                    "a final checkpoint before the end"
                );
                if p.epoch != last_epoch {
                    last_epoch = p.epoch;
                    std::fs::copy(full.join("state.safetensors"), saved(p.epoch)).unwrap();
                }
            })
            .unwrap();
        std::fs::copy(full.join("state.safetensors"), saved(5)).unwrap();
        assert_eq!((ra.steps, ra.epoch_losses.len()), (15, 5));
        for k in [1usize, 3, 5] {
            let d = tmpdir(&format!("killed{k}"));
            let mut c = trainer();
            assert_eq!(c.restore_state(&saved(k), &data).unwrap(), k);
            assert_eq!((c.epochs_done(), c.steps()), (k, 3 * k));
            let mut steps = 0;
            let rc = c.fit(&data, &opts(&d), |_| steps += 1).unwrap();
            assert_eq!(
                steps,
                3 * (5 - k),
                "k = {k}: steps trained after the resume"
            );
            assert_eq!(rc.epoch_losses, ra.epoch_losses, "k = {k}");
            assert_eq!(rc.steps, ra.steps);
            assert_eq!(
                weights(&d.join("policy.safetensors")),
                weights(&full.join("policy.safetensors")),
                "k = {k}"
            );
            for e in [2, 4, 5].into_iter().filter(|&e| e > k) {
                let name = format!("snapshots/epoch_{e:04}.safetensors");
                assert_eq!(
                    weights(&d.join(&name)),
                    weights(&full.join(&name)),
                    "k = {k}, {name}"
                );
            }
            if k < 5 {
                assert_eq!(
                    std::fs::read_to_string(d.join("loss.csv")).unwrap(),
                    std::fs::read_to_string(full.join("loss.csv")).unwrap()
                );
            }
            std::fs::remove_dir_all(&d).unwrap();
        }
        std::fs::remove_dir_all(&full).unwrap();
    }

    /// A state of another run's config or data, and a damaged one, are refused by name and
    /// leave the trainer untouched.
    #[test]
    fn foreign_or_damaged_state_is_refused() {
        let data = dataset();
        let d = tmpdir("foreign");
        let path = d.join("state.safetensors");
        let mut a = trainer();
        a.train.epochs = 1;
        a.fit(&data, &FitOptions::default(), |_| {}).unwrap();
        a.train.epochs = 5;
        a.save_state(&path, &data).unwrap();
        let refused = |t: &mut Trainer, data: &SequenceDataset, needle: &str| {
            let e = t.restore_state(&path, data).unwrap_err();
            assert!(
                matches!(e, DiffusionError::Checkpoint { .. })
                    && e.to_string().contains(needle)
                    && e.to_string().contains("state.safetensors"),
                "{e}"
            );
            assert_eq!((t.epochs_done(), t.steps()), (0, 0));
        };
        let mut other = trainer();
        other.train.lr = 2e-3;
        refused(&mut other, &data, "another train config");
        let (mut o, mut a2, ends) = (vec![0.5f32; 80], vec![0.25f32; 40], vec![40]);
        o[3] = 1.0;
        a2[7] = -1.0;
        let other_data = SequenceDataset::new(&o, &a2, &ends, 2, 1, 2, 8, None).unwrap();
        refused(&mut trainer(), &other_data, "other training data");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        refused(&mut trainer(), &data, "not a safetensors file");
        crate::Checkpoint::load(&path).unwrap_err();
        std::fs::remove_dir_all(&d).unwrap();
    }
}
