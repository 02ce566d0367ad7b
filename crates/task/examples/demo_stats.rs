//! Collects demonstrations with an operator and prints their statistics (`demo_stats.json`'s
//! content), without training anything.
//!
//! ```text
//! cargo run --release -p resdock-task --example demo_stats -- [human|scripted] [N] [SEED] [TERM-OFF ...]
//! ```
//! `TERM-OFF` names human-model terms to switch off (`delay`, `pauses`, …).

use resdock_task::teleop::HumanConfig;
use resdock_task::{collect_demos, make_operator, DockingConfig, DockingEnv, OperatorKind};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let kind = match args.first().map(String::as_str) {
        None | Some("human") => OperatorKind::Human,
        Some("scripted") => OperatorKind::Scripted,
        Some(o) => anyhow::bail!("unknown operator `{o}` (expected human or scripted)"),
    };
    let n: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(80);
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut human = HumanConfig::default();
    for t in args.iter().skip(3) {
        human.terms.switch_off(t)?;
    }
    let cfg = DockingConfig::default();
    let mut op = make_operator(kind, &human, &DockingEnv::new(cfg.clone())?)?;
    let t0 = std::time::Instant::now();
    let (_, report) = collect_demos(&cfg, op.as_mut(), n, seed, |s, a| {
        eprint!("\r{s}/{n} demos, {a} attempts")
    })?;
    eprintln!(" in {:.1} s", t0.elapsed().as_secs_f64());
    println!("{}", serde_json::to_string_pretty(&report.stats)?);
    Ok(())
}
