//! The position of a `ChaCha8Rng` as bytes: its 32-byte seed, its stream (8 bytes) and its
//! word position (16 bytes), little-endian — 56 bytes from which the generator continues with
//! exactly the numbers it would have drawn next. The training state and the sampler's noise
//! stream (carried by PPO checkpoints) are stored this way.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The length of an encoded generator.
pub(crate) const RNG_STATE_LEN: usize = 56;

/// `rng`'s seed, stream and word position.
pub(crate) fn encode(rng: &ChaCha8Rng) -> Vec<u8> {
    let mut out = Vec::with_capacity(RNG_STATE_LEN);
    out.extend_from_slice(&rng.get_seed());
    out.extend_from_slice(&rng.get_stream().to_le_bytes());
    out.extend_from_slice(&rng.get_word_pos().to_le_bytes());
    out
}

/// The generator [`encode`] described; `None` unless `bytes` has the encoded length.
pub(crate) fn decode(bytes: &[u8]) -> Option<ChaCha8Rng> {
    if bytes.len() != RNG_STATE_LEN {
        return None;
    }
    let seed: [u8; 32] = bytes[..32].try_into().ok()?;
    let stream = u64::from_le_bytes(bytes[32..40].try_into().ok()?);
    let pos = u128::from_le_bytes(bytes[40..56].try_into().ok()?);
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(stream);
    rng.set_word_pos(pos);
    Some(rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Law: a generator rebuilt from its bytes at any point (also mid-block, after an odd number
    /// of 32-bit words) draws exactly what the original draws next.
    #[test]
    fn decoded_generator_continues_the_stream() {
        let mut a = ChaCha8Rng::seed_from_u64(7);
        a.set_stream(5);
        for k in [0usize, 1, 3, 17, 64, 1001] {
            for _ in 0..k {
                let _: u32 = a.random();
            }
            let mut b = decode(&encode(&a)).unwrap();
            let x: Vec<u64> = (0..40).map(|_| a.random()).collect();
            let y: Vec<u64> = (0..40).map(|_| b.random()).collect();
            assert_eq!(x, y, "after {k} words");
        }
        assert!(decode(&[0u8; 55]).is_none());
    }
}
