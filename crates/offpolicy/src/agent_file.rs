//! A trained off-policy residual on disk: one safetensors file with the actor's weights, the
//! frozen observation normaliser and the config that made it.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use resdock_env::{serialize_safetensors, write_atomic};
use resdock_residual::dense::{DenseLayer, DenseMlp};
use resdock_residual::ObsNormalizer;

use crate::dsrl::{DsrlAgent, DsrlConfig};
use crate::error::{OffPolicyError, Result};
use crate::sac_chunk::{SacChunkAgent, SacChunkConfig};
use crate::td3::{Td3Agent, Td3Config};

/// The `format` metadata value of a TD3 agent file.
pub const TD3_AGENT_FORMAT: &str = "resdock-td3-agent-v1";

fn le_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn le_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The `format` metadata value of a chunk-SAC agent file.
pub const SAC_CHUNK_AGENT_FORMAT: &str = "resdock-sac-chunk-agent-v1";

/// The `format` metadata value of a DSRL agent file (its `action_dim` is the noise's width,
/// `T_a·D_a`).
pub const DSRL_AGENT_FORMAT: &str = "resdock-dsrl-agent-v1";

/// Writes an actor, its observation normaliser and the JSON of the config that trained it to
/// `path` as one safetensors file tagged `format` (atomically: a temp file, then a rename).
/// The same inputs give the same bytes.
fn save_actor(
    path: &Path,
    format: &str,
    actor: &DenseMlp,
    nz: &ObsNormalizer,
    config: String,
    obs_dim: usize,
    action_dim: usize,
) -> Result<()> {
    let mut bufs: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (l, layer) in actor.layers.iter().enumerate() {
        bufs.push((
            format!("actor.{l}.weight"),
            Dtype::F32,
            vec![layer.out_dim, layer.in_dim],
            le_f32(&layer.w),
        ));
        bufs.push((
            format!("actor.{l}.bias"),
            Dtype::F32,
            vec![layer.out_dim],
            le_f32(&layer.b),
        ));
    }
    let d = nz.dim();
    bufs.push((
        "obs_norm.mean".into(),
        Dtype::F64,
        vec![d],
        le_f64(nz.mean()),
    ));
    bufs.push(("obs_norm.var".into(), Dtype::F64, vec![d], le_f64(nz.var())));
    bufs.push((
        "obs_norm.count".into(),
        Dtype::F64,
        vec![1],
        le_f64(&[nz.count()]),
    ));
    let ser = |e: safetensors::SafeTensorError| OffPolicyError::AgentFile {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let views = bufs
        .iter()
        .map(|(k, dt, s, b)| Ok((k.as_str(), TensorView::new(*dt, s.clone(), b).map_err(ser)?)))
        .collect::<Result<Vec<_>>>()?;
    let meta = BTreeMap::from([
        ("format".to_string(), format.to_string()),
        ("config".to_string(), config),
        ("obs_dim".to_string(), obs_dim.to_string()),
        ("action_dim".to_string(), action_dim.to_string()),
    ]);
    let bytes = serialize_safetensors(views, &meta).map_err(ser)?;
    Ok(write_atomic(path, &bytes)?)
}

/// What an actor file holds: its config, its dimensions, and a reader of its tensors.
struct ActorFile {
    path: std::path::PathBuf,
    bytes: Vec<u8>,
    config: String,
    obs_dim: usize,
    action_dim: usize,
}

impl ActorFile {
    /// Reads the file at `path` and checks its `format`.
    fn read(path: &Path, format: &str) -> Result<Self> {
        let err = |reason: String| OffPolicyError::AgentFile {
            path: path.to_path_buf(),
            reason,
        };
        let bytes = std::fs::read(path).map_err(|source| OffPolicyError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        SafeTensors::deserialize(&bytes)
            .map_err(|e| err(format!("not a safetensors file: {e}")))?;
        let (_, header) =
            SafeTensors::read_metadata(&bytes).map_err(|e| err(format!("bad header: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| err(format!("metadata key `{k}` missing")))
        };
        if get("format")? != format {
            return Err(err(format!(
                "format `{}`, expected `{format}`",
                get("format")?
            )));
        }
        let dim =
            |k: &str| -> Result<usize> { get(k)?.parse().map_err(|e| err(format!("{k}: {e}"))) };
        Ok(Self {
            path: path.to_path_buf(),
            config: get("config")?,
            obs_dim: dim("obs_dim")?,
            action_dim: dim("action_dim")?,
            bytes,
        })
    }

    fn err(&self, reason: String) -> OffPolicyError {
        OffPolicyError::AgentFile {
            path: self.path.clone(),
            reason,
        }
    }

    /// The config, parsed.
    fn config<C: serde::de::DeserializeOwned>(&self) -> Result<C> {
        serde_json::from_str(&self.config).map_err(|e| self.err(format!("config: {e}")))
    }

    fn tensor(&self, name: &str, dt: Dtype, shape: &[usize]) -> Result<Vec<u8>> {
        let st = SafeTensors::deserialize(&self.bytes)
            .map_err(|e| self.err(format!("not a safetensors file: {e}")))?;
        let t = st
            .tensor(name)
            .map_err(|_| self.err(format!("tensor `{name}` missing")))?;
        if t.dtype() != dt || t.shape() != shape {
            return Err(self.err(format!(
                "tensor `{name}`: {:?} {:?}, expected {dt:?} {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data().to_vec())
    }

    /// The actor of widths `dims` (input first) and its normaliser of config `norm`.
    fn actor(
        &self,
        dims: &[usize],
        layer_norm: bool,
        norm: &resdock_residual::ObsNormConfig,
    ) -> Result<(DenseMlp, ObsNormalizer)> {
        let f32s = |b: Vec<u8>| {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect::<Vec<f32>>()
        };
        let f64s = |b: Vec<u8>| {
            b.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect::<Vec<f64>>()
        };
        let mut layers = Vec::new();
        for l in 0..dims.len() - 1 {
            let (i, o) = (dims[l], dims[l + 1]);
            layers.push(DenseLayer {
                w: f32s(self.tensor(&format!("actor.{l}.weight"), Dtype::F32, &[o, i])?),
                b: f32s(self.tensor(&format!("actor.{l}.bias"), Dtype::F32, &[o])?),
                in_dim: i,
                out_dim: o,
            });
        }
        let d_o = self.obs_dim;
        let mut nz = ObsNormalizer::new(norm, d_o).map_err(|e| self.err(e.to_string()))?;
        let mean = f64s(self.tensor("obs_norm.mean", Dtype::F64, &[d_o])?);
        let var = f64s(self.tensor("obs_norm.var", Dtype::F64, &[d_o])?);
        let count = f64s(self.tensor("obs_norm.count", Dtype::F64, &[1])?);
        nz.set_stats(mean, var, count[0])
            .map_err(|e| self.err(e.to_string()))?;
        Ok((DenseMlp { layers, layer_norm }, nz))
    }
}

fn config_json<C: serde::Serialize>(cfg: &C, path: &Path) -> Result<String> {
    serde_json::to_string(cfg).map_err(|e| OffPolicyError::AgentFile {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

impl Td3Agent {
    /// Writes the agent and the config that trained it to `path` (atomically: a temp file,
    /// then a rename). The same agent gives the same bytes.
    pub fn save(&self, cfg: &Td3Config, path: &Path) -> Result<()> {
        save_actor(
            path,
            TD3_AGENT_FORMAT,
            self.actor(),
            self.normalizer_ref(),
            config_json(cfg, path)?,
            self.obs_dim(),
            self.action_dim_of(),
        )
    }

    /// Reads an agent written by [`save`](Self::save), with its config.
    ///
    /// Errors: a missing or unreadable file ([`OffPolicyError::Io`]); another format, a
    /// missing tensor, a wrong shape or a corrupt header ([`OffPolicyError::AgentFile`]).
    pub fn load(path: &Path) -> Result<(Self, Td3Config)> {
        let f = ActorFile::read(path, TD3_AGENT_FORMAT)?;
        let cfg: Td3Config = f.config()?;
        let (d_o, d_a) = (f.obs_dim, f.action_dim);
        let mut dims = vec![d_o + d_a];
        dims.extend_from_slice(&cfg.actor_hidden);
        dims.push(d_a);
        let (actor, nz) = f.actor(&dims, cfg.layer_norm, &cfg.obs_norm)?;
        Ok((Td3Agent::from_parts(d_o, d_a, actor, nz), cfg))
    }
}

impl DsrlAgent {
    /// Writes the agent and the config that trained it to `path` (atomically). The same
    /// agent gives the same bytes.
    pub fn save(&self, cfg: &DsrlConfig, path: &Path) -> Result<()> {
        save_actor(
            path,
            DSRL_AGENT_FORMAT,
            self.inner().actor(),
            self.inner().normalizer_ref(),
            config_json(cfg, path)?,
            self.inner().obs_dim(),
            self.inner().chunk_width(),
        )
    }

    /// Reads an agent written by [`save`](Self::save) for a base whose actions are `action_dim`
    /// wide, with its config.
    ///
    /// Errors: as [`Td3Agent::load`]; a noise width that is not a whole number of actions.
    pub fn load(path: &Path, action_dim: usize) -> Result<(Self, DsrlConfig)> {
        let f = ActorFile::read(path, DSRL_AGENT_FORMAT)?;
        let cfg: DsrlConfig = f.config()?;
        let (d_o, w) = (f.obs_dim, f.action_dim);
        if action_dim == 0 || w % action_dim != 0 {
            return Err(f.err(format!(
                "its noise is {w} wide, not a whole number of {action_dim}-D actions"
            )));
        }
        let scfg = cfg.sac(w / action_dim);
        let mut dims = vec![d_o];
        dims.extend_from_slice(&cfg.actor_hidden);
        dims.push(2 * w);
        let (actor, nz) = f.actor(&dims, cfg.layer_norm, &cfg.obs_norm)?;
        let inner = SacChunkAgent::from_parts(&scfg, d_o, action_dim, actor, nz);
        Ok((DsrlAgent::from_inner(inner, cfg.noise_bound), cfg))
    }
}

impl SacChunkAgent {
    /// Writes the agent and the config that trained it to `path` (atomically). The same
    /// agent gives the same bytes.
    pub fn save(&self, cfg: &SacChunkConfig, path: &Path) -> Result<()> {
        save_actor(
            path,
            SAC_CHUNK_AGENT_FORMAT,
            self.actor(),
            self.normalizer_ref(),
            config_json(cfg, path)?,
            self.obs_dim(),
            resdock_residual::ResidualActor::action_dim(self),
        )
    }

    /// Reads an agent written by [`save`](Self::save), with its config.
    ///
    /// Errors: as [`Td3Agent::load`].
    pub fn load(path: &Path) -> Result<(Self, SacChunkConfig)> {
        let f = ActorFile::read(path, SAC_CHUNK_AGENT_FORMAT)?;
        let cfg: SacChunkConfig = f.config()?;
        let (d_o, d_a) = (f.obs_dim, f.action_dim);
        let mut dims = vec![d_o];
        dims.extend_from_slice(&cfg.actor_hidden);
        dims.push(2 * cfg.exec_horizon * d_a);
        let (actor, nz) = f.actor(&dims, cfg.layer_norm, &cfg.obs_norm)?;
        Ok((SacChunkAgent::from_parts(&cfg, d_o, d_a, actor, nz), cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use resdock_residual::ResidualActor;

    /// Law (round trip): a saved and loaded agent acts bit for bit as the original, the same
    /// agent gives the same bytes, and a corrupt or foreign file is a typed error.
    #[test]
    fn save_load_round_trip() {
        let dir = std::env::temp_dir().join(format!("resdock-td3-agent-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = Td3Config {
            actor_hidden: vec![8, 8],
            ..Td3Config::default()
        };
        let mut a = Td3Agent::new(&cfg, 3, 2, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        // Give it a non-zero output layer and some normaliser statistics.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        *a.actor_mut() = DenseMlp::new(5, &[8, 8], 2, 1.0, 1.0, true, &mut rng);
        a.normalizer_mut()
            .update(&[1.0, 2.0, 3.0, -1.0, 0.5, 7.0])
            .unwrap();
        let (p, q) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
        a.save(&cfg, &p).unwrap();
        a.save(&cfg, &q).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&q).unwrap());
        let (b, cfg2) = Td3Agent::load(&p).unwrap();
        assert_eq!(cfg2, cfg);
        assert_eq!(b, a);
        let (obs, base) = ([0.3f32, -0.2, 1.0], [0.1f32, -0.4]);
        assert_eq!(
            a.residual_mean(&obs, &base, 1).unwrap(),
            b.residual_mean(&obs, &base, 1).unwrap()
        );
        let mut bytes = std::fs::read(&p).unwrap();
        bytes.truncate(bytes.len() / 2);
        std::fs::write(&q, &bytes).unwrap();
        assert!(matches!(
            Td3Agent::load(&q),
            Err(OffPolicyError::AgentFile { .. })
        ));
        assert!(matches!(
            Td3Agent::load(&dir.join("missing")),
            Err(OffPolicyError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Law (round trip): a saved and loaded DSRL agent is the original.
    #[test]
    fn dsrl_save_load_round_trip() {
        let dir = std::env::temp_dir().join(format!("resdock-dsrl-agent-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = DsrlConfig {
            actor_hidden: vec![8, 8],
            ..DsrlConfig::default()
        };
        let spec = resdock_env::ChunkSpec {
            obs_horizon: 2,
            action_horizon: 4,
            obs_dim: 3,
            action_dim: 2,
        };
        let mut a = DsrlAgent::new(&cfg, spec, 3, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        a.inner_mut()
            .normalizer_mut()
            .update(&[1.0, 2.0, 3.0, -1.0, 0.5, 7.0])
            .unwrap();
        let p = dir.join("dsrl.safetensors");
        a.save(&cfg, &p).unwrap();
        let (b, cfg2) = DsrlAgent::load(&p, 2).unwrap();
        assert_eq!((&b, &cfg2), (&a, &cfg));
        assert!(matches!(
            DsrlAgent::load(&p, 3),
            Err(OffPolicyError::AgentFile { .. })
        ));
        assert!(matches!(
            SacChunkAgent::load(&p),
            Err(OffPolicyError::AgentFile { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Law (round trip): a saved and loaded chunk-SAC agent acts bit for bit as the original;
    /// a TD3 file is not read as one.
    #[test]
    fn sac_chunk_save_load_round_trip() {
        let dir = std::env::temp_dir().join(format!("resdock-sac-agent-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = SacChunkConfig {
            exec_horizon: 3,
            actor_hidden: vec![8, 8],
            ..SacChunkConfig::default()
        };
        let mut a = SacChunkAgent::new(&cfg, 3, 2, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        a.normalizer_mut()
            .update(&[1.0, 2.0, 3.0, -1.0, 0.5, 7.0])
            .unwrap();
        let p = dir.join("sac.safetensors");
        a.save(&cfg, &p).unwrap();
        let (b, cfg2) = SacChunkAgent::load(&p).unwrap();
        assert_eq!((&b, &cfg2), (&a, &cfg));
        let (obs, base) = ([0.3f32, -0.2, 1.0], [0.1f32; 6]);
        let u = a.residual_mean(&obs, &base, 1).unwrap();
        assert_eq!(u.len(), 6);
        assert_eq!(u, b.residual_mean(&obs, &base, 1).unwrap());
        assert!(matches!(
            Td3Agent::load(&p),
            Err(OffPolicyError::AgentFile { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
