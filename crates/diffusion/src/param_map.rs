//! Where each of the candle model's variables lives in the dense network's weight buffers, so
//! that training can keep its weights as flat buffers in the candle layout (the layout of the
//! checkpoints, the AdamW moments and the EMA) and move them into and out of the dense network
//! without tensors.
//!
//! The two layouts differ in two ways. A convolution's weight is `[C_out, C_in, K]` in candle
//! and tap-major `[C_out, K, C_in]` in the dense network; a block's convolution bias, norm `γ`
//! and norm `β` are three variables in candle and the three rows of one `[3, C]` buffer in the
//! dense network. Everything else is the same buffer in both.

use rayon::prelude::*;

use crate::dense::{DenseBlock, DenseConv, DenseLinear, DenseRes, DenseUnet};

/// One variable's part of a dense weight buffer.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Piece {
    /// The variable's checkpoint key.
    pub name: String,
    /// Its first element in the buffer.
    pub offset: usize,
    /// Its element count.
    pub len: usize,
    /// `Some((C_in, K))` for a convolution weight (tap-major in the buffer).
    pub conv: Option<(usize, usize)>,
}

impl Piece {
    /// Copies the piece out of `buf` in the candle layout, into `out` (`len` long).
    fn read(&self, buf: &[f32], out: &mut [f32]) {
        let src = &buf[self.offset..self.offset + self.len];
        match self.conv {
            None => out.copy_from_slice(src),
            Some((ci, k)) => {
                for (dst, row) in out.chunks_exact_mut(ci * k).zip(src.chunks_exact(ci * k)) {
                    for ch in 0..ci {
                        for j in 0..k {
                            dst[ch * k + j] = row[j * ci + ch];
                        }
                    }
                }
            }
        }
    }

    /// Writes `values` (the candle layout, `len` long) into the piece of `buf`.
    fn write(&self, values: &[f32], buf: &mut [f32]) {
        let dst = &mut buf[self.offset..self.offset + self.len];
        match self.conv {
            None => dst.copy_from_slice(values),
            Some((ci, k)) => {
                for (row, src) in dst
                    .chunks_exact_mut(ci * k)
                    .zip(values.chunks_exact(ci * k))
                {
                    for ch in 0..ci {
                        for j in 0..k {
                            row[j * ci + ch] = src[ch * k + j];
                        }
                    }
                }
            }
        }
    }
}

/// One weight buffer of a dense network and the variables it holds.
pub(crate) struct WeightBuffer<'a> {
    pub data: &'a mut Vec<f32>,
    pub pieces: Vec<Piece>,
}

impl DenseUnet {
    /// Every weight buffer, in a fixed order, with the variables each holds. Each
    /// convolution's transposed sampling copy (`wt`) is dropped, since a buffer written
    /// through here would leave it stale.
    pub(crate) fn weight_buffers_mut(&mut self) -> Vec<WeightBuffer<'_>> {
        fn whole(name: String, len: usize) -> Vec<Piece> {
            vec![Piece {
                name,
                offset: 0,
                len,
                conv: None,
            }]
        }
        /// Pushes the weight and hands back the bias buffer.
        fn conv_weight<'a>(
            out: &mut Vec<WeightBuffer<'a>>,
            key: &str,
            c: &'a mut DenseConv,
        ) -> &'a mut Vec<f32> {
            let DenseConv {
                w,
                wt,
                b,
                c_in,
                kernel,
                ..
            } = c;
            *wt = Vec::new();
            let len = w.len();
            out.push(WeightBuffer {
                data: w,
                pieces: vec![Piece {
                    name: format!("{key}.weight"),
                    offset: 0,
                    len,
                    conv: Some((*c_in, *kernel)),
                }],
            });
            b
        }
        fn conv<'a>(out: &mut Vec<WeightBuffer<'a>>, key: &str, c: &'a mut DenseConv) {
            let b = conv_weight(out, key, c);
            let n = b.len();
            out.push(WeightBuffer {
                data: b,
                pieces: whole(format!("{key}.bias"), n),
            });
        }
        fn block<'a>(out: &mut Vec<WeightBuffer<'a>>, key: &str, bl: &'a mut DenseBlock) {
            let c = bl.conv.c_out;
            // The block's convolution has no bias of its own: it is row 0 of `params`.
            let _none = conv_weight(out, &format!("{key}.conv"), &mut bl.conv);
            let rows = ["conv.bias", "norm.weight", "norm.bias"];
            out.push(WeightBuffer {
                data: &mut bl.params,
                pieces: rows
                    .iter()
                    .enumerate()
                    .map(|(r, row)| Piece {
                        name: format!("{key}.{row}"),
                        offset: r * c,
                        len: c,
                        conv: None,
                    })
                    .collect(),
            });
        }
        fn linear<'a>(out: &mut Vec<WeightBuffer<'a>>, key: &str, l: &'a mut DenseLinear) {
            let (nw, nb) = (l.w.len(), l.b.len());
            out.push(WeightBuffer {
                data: &mut l.w,
                pieces: whole(format!("{key}.weight"), nw),
            });
            out.push(WeightBuffer {
                data: &mut l.b,
                pieces: whole(format!("{key}.bias"), nb),
            });
        }
        fn res<'a>(out: &mut Vec<WeightBuffer<'a>>, key: &str, r: &'a mut DenseRes) {
            block(out, &format!("{key}.block0"), &mut r.block0);
            block(out, &format!("{key}.block1"), &mut r.block1);
            linear(out, &format!("{key}.cond_encoder"), &mut r.cond);
            if let Some(c) = &mut r.residual {
                conv(out, &format!("{key}.residual_conv"), c);
            }
        }
        let mut out = Vec::new();
        linear(&mut out, "step_encoder.lin1", &mut self.step1);
        linear(&mut out, "step_encoder.lin2", &mut self.step2);
        for (i, l) in self.down.iter_mut().enumerate() {
            res(&mut out, &format!("down.{i}.res1"), &mut l.res1);
            res(&mut out, &format!("down.{i}.res2"), &mut l.res2);
            if let Some(c) = &mut l.resample {
                conv(&mut out, &format!("down.{i}.downsample"), c);
            }
        }
        for (i, r) in self.mid.iter_mut().enumerate() {
            res(&mut out, &format!("mid.{i}"), r);
        }
        for (j, l) in self.up.iter_mut().enumerate() {
            res(&mut out, &format!("up.{j}.res1"), &mut l.res1);
            res(&mut out, &format!("up.{j}.res2"), &mut l.res2);
            if let Some(c) = &mut l.resample {
                conv(&mut out, &format!("up.{j}.upsample"), c);
            }
        }
        block(&mut out, "final_block", &mut self.final_block);
        conv(&mut out, "final_conv", &mut self.final_conv);
        out
    }

    /// Every weight by its checkpoint key, in the candle model's layout (convolution weights
    /// `[C_out, C_in, K]`, a block's `[3, C]` rows as `conv.bias`, `norm.weight`, `norm.bias`).
    #[cfg(test)]
    pub(crate) fn named_params(&self) -> Vec<(String, Vec<f32>)> {
        let mut copy = self.clone();
        let mut out = Vec::new();
        for b in copy.weight_buffers_mut() {
            for p in b.pieces {
                let mut v = vec![0f32; p.len];
                p.read(b.data, &mut v);
                out.push((p.name, v));
            }
        }
        out
    }
}

/// Variable `i`'s place: buffer `buf` (in [`DenseUnet::weight_buffers_mut`] order), its piece.
#[derive(Debug, Clone)]
struct Slot {
    buf: usize,
    piece: Piece,
}

/// The map from a list of variables (names and element counts, in the trainer's order) to
/// one dense network's weight buffers.
#[derive(Debug, Clone)]
pub(crate) struct ParamMap {
    /// One per variable, in variable order.
    slots: Vec<Slot>,
    /// For each weight buffer of the network, the variables in it.
    by_buffer: Vec<Vec<usize>>,
}

impl ParamMap {
    /// Finds each variable of `names` (element counts `lens`) in `net`. Every variable must be
    /// there with its element count; a buffer part that is no variable (a linear layer's zero
    /// bias where it has none) is left alone by [`ParamMap::write`].
    pub(crate) fn new(net: &DenseUnet, names: &[String], lens: &[usize]) -> Result<Self, String> {
        if names.len() != lens.len() {
            return Err(format!("{} names for {} lengths", names.len(), lens.len()));
        }
        let mut copy = net.clone();
        let buffers = copy.weight_buffers_mut();
        let mut by_name: std::collections::HashMap<String, Slot> = std::collections::HashMap::new();
        for (buf, b) in buffers.iter().enumerate() {
            for p in &b.pieces {
                by_name.insert(
                    p.name.clone(),
                    Slot {
                        buf,
                        piece: p.clone(),
                    },
                );
            }
        }
        let slots = names
            .iter()
            .zip(lens)
            .map(|(name, &len)| {
                let slot = by_name
                    .remove(name)
                    .ok_or_else(|| format!("variable `{name}` is not in the dense network"))?;
                if slot.piece.len != len {
                    return Err(format!(
                        "variable `{name}` has {len} elements, the dense network {}",
                        slot.piece.len
                    ));
                }
                Ok(slot)
            })
            .collect::<Result<Vec<_>, String>>()?;
        let mut by_buffer = vec![Vec::new(); buffers.len()];
        for (i, s) in slots.iter().enumerate() {
            by_buffer[s.buf].push(i);
        }
        Ok(Self { slots, by_buffer })
    }

    /// Writes every variable's values (`theta[i]`, flat, the candle layout) into `net`, the
    /// buffers in parallel.
    pub(crate) fn write(&self, theta: &[Vec<f32>], net: &mut DenseUnet) {
        assert_eq!(theta.len(), self.slots.len(), "param map: variable count");
        let buffers = net.weight_buffers_mut();
        assert_eq!(
            buffers.len(),
            self.by_buffer.len(),
            "param map: another network"
        );
        buffers
            .into_par_iter()
            .zip(self.by_buffer.par_iter())
            .for_each(|(b, vars)| {
                for &i in vars {
                    let p = &self.slots[i].piece;
                    assert_eq!(theta[i].len(), p.len, "param map: `{}`", p.name);
                    p.write(&theta[i], b.data);
                }
            });
    }

    /// Every variable's values read out of `net` (flat, the candle layout, in variable order),
    /// the variables in parallel.
    pub(crate) fn read(&self, net: &mut DenseUnet) -> Vec<Vec<f32>> {
        let buffers = net.weight_buffers_mut();
        assert_eq!(
            buffers.len(),
            self.by_buffer.len(),
            "param map: another network"
        );
        let bufs: Vec<&[f32]> = buffers.iter().map(|b| b.data.as_slice()).collect();
        self.slots
            .par_iter()
            .map(|s| {
                let mut v = vec![0f32; s.piece.len];
                s.piece.read(bufs[s.buf], &mut v);
                v
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::unet::ConditionalUnet1d;
    use crate::UnetConfig;

    fn small() -> UnetConfig {
        UnetConfig {
            down_dims: vec![8, 16],
            kernel_size: 3,
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            ..UnetConfig::default()
        }
    }

    /// Laws, against the candle model's own conversion (`to_dense`, which reads the tensors):
    /// writing the variables' values through the map gives `to_dense`'s network bit for bit;
    /// reading them back gives the values; a name or a length that is not the network's is an
    /// error.
    #[test]
    fn the_map_round_trips_the_candle_variables() {
        let dev = Device::Cpu;
        for (seed, cfg) in [(3u64, small()), (4, UnetConfig::default())] {
            let (vb, store) = crate::init::seeded_var_builder(seed, &dev);
            let model = ConditionalUnet1d::new(&cfg, vb).unwrap();
            let mut want = model.to_dense().unwrap();
            let (names, theta): (Vec<String>, Vec<Vec<f32>>) = store
                .lock()
                .unwrap()
                .iter()
                .map(|(k, v)| (k.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
                .unzip();
            let lens: Vec<usize> = theta.iter().map(Vec::len).collect();
            let map = ParamMap::new(&want, &names, &lens).unwrap();
            let mut got = want.zeros_like();
            map.write(&theta, &mut got);
            let bits = |n: &mut DenseUnet| -> Vec<Vec<u32>> {
                n.weight_buffers_mut()
                    .into_iter()
                    .map(|b| b.data.iter().map(|x| x.to_bits()).collect())
                    .collect()
            };
            assert_eq!(bits(&mut got), bits(&mut want), "cfg {seed}: written net");
            assert_eq!(map.read(&mut got), theta, "cfg {seed}: read back");

            let mut bad = names.clone();
            bad[1] = "no.such.weight".into();
            assert!(ParamMap::new(&want, &bad, &lens).is_err());
            let mut short = lens.clone();
            short[2] -= 1;
            assert!(ParamMap::new(&want, &names, &short).is_err());
        }
    }
}
