//! One-thread worker pools that split a batch: each worker runs the whole network (a forward
//! pass, or a forward and a backward pass) on one contiguous part of the batch, on one thread.
//!
//! Against one multi-threaded call per layer this pays one hand-off per call instead of one
//! per layer, and the parts that do not parallelise inside a layer (im2col, the block tails,
//! small GEMMs) run in parallel across the parts. The split is exactly per-part computation:
//! a sample's result depends on its part's size (the GEMM's blocking depends on the row
//! count), so on a given machine the same seed gives the same numbers, and on a machine with
//! another thread count they agree to float rounding.

use std::ops::Range;

use rayon::prelude::*;

use crate::error::Result;

/// One one-thread rayon pool per thread of the pool it was made in.
#[derive(Debug)]
pub(crate) struct Workers {
    pools: Vec<rayon::ThreadPool>,
}

impl Workers {
    /// As many workers as the current rayon pool has threads (the global pool's size is
    /// `RAYON_NUM_THREADS`, see `init_cpu_threads`).
    pub(crate) fn new(name: &'static str) -> Result<Self> {
        let pools = (0..rayon::current_num_threads().max(1))
            .map(|i| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(move |_| format!("resdock-{name}-{i}"))
                    .build()
            })
            .collect::<std::result::Result<_, _>>()?;
        Ok(Self { pools })
    }

    /// The number of workers.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.pools.len()
    }

    /// `f` on each part of `0..batch` (`min(workers, batch)` contiguous parts whose sizes
    /// differ by at most one), each on its own worker, concurrently; the results in part order.
    pub(crate) fn map_parts<R: Send>(
        &self,
        batch: usize,
        f: impl Fn(Range<usize>) -> R + Sync,
    ) -> Vec<R> {
        let parts = self.pools.len().min(batch).max(1);
        let run =
            |i: usize| self.pools[i].install(|| f(i * batch / parts..(i + 1) * batch / parts));
        if parts == 1 {
            return vec![run(0)];
        }
        (0..parts).into_par_iter().map(run).collect()
    }
}
