//! `resdock bench`: every regime × every residual learner × K training seeds, one table.
//!
//! For each regime ([`REGIMES`], a config overlay on the embedded default fixed before its
//! results) the benchmark collects its demonstrations, trains its DP, evaluates the DP, trains
//! every residual learner on that DP once per training seed, trains PPO from scratch once per
//! scene (the demos regimes share the `default` regime's: scratch uses no demonstrations), and
//! evaluates every final policy on the same held-out Table 1 seeds. Each regime is a run
//! directory of its own, `<run>/bench/<regime>/`, laid out as `reproduce`'s (its
//! `config.toml`, `demos/`, `dp/`, `residual/seed_<j>/`, `eval/<policy>@seed<j>.csv` …), so
//! every stage resumes as `reproduce`'s does and every tool (`eval`, `replay`, `report`) works
//! on it. The tables are drawn from those files only:
//!
//! - `bench/summary.csv`: one row per regime × method × seed slot ([`SUMMARY_HEADER`]);
//! - `bench/summary.md`: mean ± sd over the seeds per regime × method (the DP's row first),
//!   the env steps each learner took to reach 90 % and 95 % on its Fig. 4 points, and each
//!   regime's failure taxonomy;
//! - `bench/fig4_<regime>.svg|png`: each regime's Fig. 4 (mean and min–max band over seeds).
//!
//! A regime's config is `default ← [quick] ← --config ← the regime's overlay ← seed`, then
//! `budget.ppo_seeds = K`, `eval.episodes = N` and no ablation sub-runs (the clean-demos DP and
//! the paper-log-std row are `reproduce`'s). With `--quick` a regime that sets the demo count or
//! the DP's step count has both scaled by the quick budget's ratio to the default's, so the
//! smoke run keeps each regime's kind of change at the quick budget's size.

mod layout;
mod plan;
mod regimes;
mod run;
mod summary;
#[cfg(test)]
mod tests;

pub use layout::{regime_config, regime_run, select_learners, BenchOptions, LEARNERS};
pub use plan::bench_plan;
pub use regimes::{select_regimes, Regime, REGIMES};
pub use run::{bench, write_bench_tables, BenchSummary};
pub use summary::{read_bench_rows, summary_csv, summary_markdown, BenchRow, SUMMARY_HEADER};
