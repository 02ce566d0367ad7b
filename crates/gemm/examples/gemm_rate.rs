//! How close `matmul` comes to the machine: GFLOP/s of the products the project runs, against
//! the core's fused multiply-add peak measured the same minute.
//!
//! ```text
//! cargo run --release -p resdock-gemm --example gemm_rate [rounds]
//! ```
//!
//! - **Peak** ([`resdock_gemm::fma_peak`]): one thread runs 12 independent chains of 8-wide
//!   AVX2 `vfmadd` (enough chains to cover the FMA units' latency on current x86 cores), 2 FLOP
//!   per lane; then every thread of rayon's pool at once. Best of the rounds. Without AVX2 and
//!   FMA the peak is skipped.
//! - **Products**: each shape through `matmul` on one thread (inside a one-thread pool) and on
//!   rayon's whole pool, the two in turn in every round; best of the rounds, 2·m·n·k FLOP each.
//!   The shapes are the PPO update's (a minibatch of 2,048 through a 512-wide layer: the
//!   forward `x·wᵀ`, the input gradient `dz·w` and the weight gradient `dzᵀ·x`), a square
//!   1024³, and one convolution of the default diffusion U-Net's widest level as im2col makes
//!   it (a worker's 32 samples × 8 positions, 128 channels × 5 taps in, 128 out).
//! - The peak of all threads at once is also the best sign of the host's state: where it reads
//!   about one thread's, the cores were shared with something else during the run.
//!
//! The time is the thread's wall clock over repeats of at least 0.2 s; run it with nothing else
//! on the machine.

use std::time::Instant;

use resdock_gemm::{fma_peak, matmul, Op};

/// Seconds one repeat set must last at least.
const MIN_SECONDS: f64 = 0.2;
/// How long each round of the peak runs.
const PEAK_TIME: std::time::Duration = std::time::Duration::from_millis(200);

/// FLOP per second of `f` (which does `flop` FLOP) over one repeat set of at least
/// [`MIN_SECONDS`], after one warm-up call.
fn rate(flop: f64, mut f: impl FnMut()) -> f64 {
    f();
    let t = Instant::now();
    let mut n = 0usize;
    while t.elapsed().as_secs_f64() < MIN_SECONDS {
        f();
        n += 1;
    }
    n as f64 * flop / t.elapsed().as_secs_f64()
}

struct Shape {
    name: &'static str,
    m: usize,
    n: usize,
    k: usize,
    op_a: Op,
    op_b: Op,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rounds: usize = match std::env::args().nth(1) {
        None => 5,
        Some(s) => match s.parse() {
            Ok(r) if r > 0 => r,
            _ => return Err(format!("usage: gemm_rate [rounds ≥ 1]; got {s:?}").into()),
        },
    };
    let threads = rayon::current_num_threads();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    println!("rounds {rounds}, rayon threads {threads}, best of each, GFLOP/s");
    // The best of the rounds, as for the products.
    let peak = |pool: Option<&rayon::ThreadPool>| {
        (0..rounds)
            .map(|_| match pool {
                Some(p) => p.install(|| fma_peak(PEAK_TIME)),
                None => fma_peak(PEAK_TIME),
            })
            .try_fold(0.0f64, |best, r| r.map(|r| best.max(r)))
    };
    let (peak1, peak_all) = (peak(Some(&one)), peak(None));
    match (peak1, peak_all) {
        (Some(p1), Some(pa)) => println!(
            "FMA peak (12 chains of 8-wide vfmadd): 1 thread {:.1}, {threads} threads {:.1}",
            p1 / 1e9,
            pa / 1e9
        ),
        _ => println!("FMA peak: skipped (no AVX2 + FMA on this CPU)"),
    }
    let shapes = [
        Shape {
            name: "PPO forward x·wᵀ [2048,512]·[512,512]ᵀ",
            m: 2048,
            n: 512,
            k: 512,
            op_a: Op::N,
            op_b: Op::T,
        },
        Shape {
            name: "PPO input grad dz·w [2048,512]·[512,512]",
            m: 2048,
            n: 512,
            k: 512,
            op_a: Op::N,
            op_b: Op::N,
        },
        Shape {
            name: "PPO weight grad dzᵀ·x [2048,512]ᵀ·[2048,512]",
            m: 512,
            n: 512,
            k: 2048,
            op_a: Op::T,
            op_b: Op::N,
        },
        Shape {
            name: "square 1024³",
            m: 1024,
            n: 1024,
            k: 1024,
            op_a: Op::N,
            op_b: Op::N,
        },
        Shape {
            name: "U-Net conv [256,640]·[640,128]",
            m: 256,
            n: 128,
            k: 640,
            op_a: Op::N,
            op_b: Op::N,
        },
    ];
    println!(
        "{:<46} {:>9} {:>9} {:>8} {:>8}",
        "product", "1 thread", "pool", "1t/peak", "pool/pk"
    );
    for s in &shapes {
        let a: Vec<f32> = (0..s.m * s.k)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.01)
            .collect();
        let b: Vec<f32> = (0..s.k * s.n)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.01)
            .collect();
        let mut c = vec![0.0f32; s.m * s.n];
        let flop = 2.0 * (s.m * s.n * s.k) as f64;
        let (mut r1, mut rm) = (0.0f64, 0.0f64);
        // The two run in turn within each round, so that the host's drift spoils them alike.
        for _ in 0..rounds {
            r1 = r1.max(one.install(|| {
                rate(flop, || {
                    matmul(&mut c, &a, s.op_a, &b, s.op_b, s.m, s.n, s.k, false)
                })
            }));
            rm = rm.max(rate(flop, || {
                matmul(&mut c, &a, s.op_a, &b, s.op_b, s.m, s.n, s.k, false)
            }));
        }
        let frac = |r: f64, p: Option<f64>| {
            p.map_or("-".to_string(), |p| format!("{:.0} %", 100.0 * r / p))
        };
        println!(
            "{:<46} {:>9.1} {:>9.1} {:>8} {:>8}",
            s.name,
            r1 / 1e9,
            rm / 1e9,
            frac(r1, peak1),
            frac(rm, peak_all)
        );
    }
    Ok(())
}
