//! 64-bit FNV-1a: the one stable, dependency-free hash of the workspace (config fingerprints in
//! dataset metadata, dataset fingerprints in training state, per-key seeds of initialisers).
//! Not for hash tables facing untrusted keys: FNV-1a is not collision-resistant.

/// FNV-1a's 64-bit offset basis.
pub const FNV1A_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
/// FNV-1a's 64-bit prime.
pub const FNV1A_PRIME: u64 = 0x0000_0100_0000_01b3;

/// A streaming FNV-1a hasher: feed bytes with [`Fnv1a::write`], read with [`Fnv1a::finish`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv1a {
    /// The hasher at FNV-1a's offset basis.
    pub const fn new() -> Self {
        Self(FNV1A_OFFSET)
    }

    /// The hasher from an arbitrary state (a basis mixed with a seed, say).
    pub const fn with_state(state: u64) -> Self {
        Self(state)
    }

    /// Feeds `bytes`, in order.
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(FNV1A_PRIME);
        }
    }

    /// The hash of everything fed so far.
    pub const fn finish(&self) -> u64 {
        self.0
    }
}

/// 64-bit FNV-1a of `bytes`.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = Fnv1a::new();
    h.write(bytes);
    h.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn matches_the_published_test_vectors() {
        // From the FNV reference (Fowler, Noll, Vo): FNV-1a 64 of "", "a" and "foobar".
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    proptest! {
        /// Streaming in any two pieces hashes as the whole.
        #[test]
        fn streaming_equals_one_shot(bytes in proptest::collection::vec(any::<u8>(), 0..64), cut in 0usize..64) {
            let cut = cut.min(bytes.len());
            let mut h = Fnv1a::new();
            h.write(&bytes[..cut]);
            h.write(&bytes[cut..]);
            prop_assert_eq!(h.finish(), fnv1a(&bytes));
        }
    }
}
