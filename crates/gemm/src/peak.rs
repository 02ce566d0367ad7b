//! The cores' fused multiply-add peak, measured: how fast this host is at this moment.
//!
//! Hosts of one kind differ, and one host's speed swings with what shares it (this project's
//! 2-core machine has run the same work 1.6–1.7× slower from one hour to the next, and once gave
//! both threads together one thread's rate). A product's or a stage's time means little without
//! the rate the cores could reach at that moment; [`fma_peak`] measures it in a fraction of a
//! second, on every thread of rayon's current pool at once.

use std::time::{Duration, Instant};

/// FLOP of one call of the chains' inner block: 12 chains × 8 lanes × 2 FLOP × [`BLOCK`].
const BLOCK: usize = 1 << 12;
const FLOP_PER_BLOCK: f64 = (12 * 8 * 2 * BLOCK) as f64;

/// The FMA rate (FLOP/s) of every thread of rayon's current pool at once, each thread running
/// 12 independent chains of 8-wide AVX2 `vfmadd` for about `time` (at least one block of 4,096
/// rounds): the sum of the threads' rates. `None` where the CPU has no AVX2 and FMA (or is not
/// x86-64): the figure is then not measured rather than guessed.
pub fn fma_peak(time: Duration) -> Option<f64> {
    if !has_fma() {
        return None;
    }
    let rates: Vec<f64> = rayon::broadcast(|_| one_thread(time));
    Some(rates.iter().sum())
}

/// The FMA rate of the calling thread alone over about `time`.
fn one_thread(time: Duration) -> f64 {
    let start = Instant::now();
    let mut blocks = 0usize;
    let mut sink = 0.0f32;
    loop {
        sink += chains(std::hint::black_box(BLOCK));
        blocks += 1;
        if start.elapsed() >= time {
            break;
        }
    }
    std::hint::black_box(sink);
    blocks as f64 * FLOP_PER_BLOCK / start.elapsed().as_secs_f64()
}

fn has_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `iters` rounds of the 12 chains `x ← x·a + b` from `x = 1`, and the sum of their lanes.
/// Only called where [`has_fma`] holds.
fn chains(iters: usize) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        assert!(has_fma(), "the FMA chains need AVX2 and FMA");
        // SAFETY: AVX2 and FMA are present (asserted above).
        unsafe { chains_avx2(iters) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = iters;
        unreachable!("the FMA chains are only run on x86-64 with AVX2 and FMA")
    }
}

/// The chains' multiplier and addend: `x` falls from 1 towards `B / (1 − A)` = 0.33, far from
/// overflow and denormals, and a multiply then an add (two roundings) leaves the fused result
/// within 5 rounds.
const A: f32 = 0.9999;
const B: f32 = 3.3e-5;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(A);
    let b = _mm256_set1_ps(B);
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut out = [0.0f32; 8];
    let mut total = 0.0f32;
    for x in acc {
        // SAFETY: `out` holds 8 f32, the width of one `__m256`.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), x) };
        total += out.iter().sum::<f32>();
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: the vector chains compute exactly the scalar fused multiply-adds (each is rounded
    /// once, so they agree to the bit): the measured work is the work that is counted.
    #[test]
    fn the_chains_are_the_fused_multiply_adds_they_count() {
        if !has_fma() {
            assert_eq!(fma_peak(Duration::from_millis(1)), None);
            return;
        }
        for iters in [0usize, 1, 7, 1000] {
            let mut x = 1.0f32;
            for _ in 0..iters {
                x = x.mul_add(A, B);
            }
            let mut want = 0.0f32;
            for _ in 0..12 {
                want += [x; 8].iter().sum::<f32>();
            }
            assert_eq!(chains(iters).to_bits(), want.to_bits(), "{iters} rounds");
        }
        // The check can tell: unfused, the same rounds give another number.
        let (mut fused, mut unfused) = (1.0f32, 1.0f32);
        for _ in 0..1000 {
            fused = fused.mul_add(A, B);
            unfused = unfused * A + B;
        }
        assert_ne!(fused.to_bits(), unfused.to_bits());
    }

    #[test]
    fn the_peak_is_a_rate_of_every_thread() {
        if !has_fma() {
            return;
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = pool
            .install(|| fma_peak(Duration::from_millis(20)))
            .expect("a rate where AVX2 and FMA are present");
        // Any x86-64 core with AVX2 runs at least one 8-wide FMA per 10 cycles at 1 GHz.
        assert!(r.is_finite() && r > 1.6e9, "{r} FLOP/s");
    }
}
