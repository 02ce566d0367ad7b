//! The scripted expert under position control and under the admittance layer at a sweep of
//! translational stiffnesses: docking success and the episodes' contact loads.
//!
//! `cargo run --release -p resdock-task --example admittance_sweep [-- SEEDS]` (default 20
//! seeds from 10 000). Each stiffness `K` (N/m, all three tool axes) runs with the damping
//! `0.1·K` (time constant one control step) and stiff rotations, the defaults' shape.

use resdock_env::Env;
use resdock_task::{expert_geometry, DockingConfig, DockingEnv, ExpertParams, TeleopExpert};

fn main() -> anyhow::Result<()> {
    let seeds: u64 = match std::env::args().nth(1) {
        Some(s) => s
            .parse()
            .map_err(|_| anyhow::anyhow!("SEEDS must be a count, got `{s}`"))?,
        None => 20,
    };
    println!("controller,stiffness_n_per_m,episodes,successes,seated_force_n_median,peak_force_n_median,mean_steps");
    let mut rows: Vec<(String, String)> = vec![(String::new(), String::new())];
    for k in [1e5, 3e5, 1e6, 2e6] {
        rows.push((
            format!(
                "[control]\ncompliance = \"admittance\"\n[control.admittance]\nstiffness_n_per_m = [{k:e}, {k:e}, {k:e}]\ndamping_ns_per_m = [{d:e}, {d:e}, {d:e}]\n",
                d = 0.1 * k
            ),
            format!("{k:e}"),
        ));
    }
    for (overlay, k) in rows {
        let cfg = DockingConfig::with_overrides(&overlay)?;
        let mut env = DockingEnv::new(cfg)?;
        let mut expert = TeleopExpert::new(ExpertParams::default(), expert_geometry(&env));
        let (mut ok, mut steps) = (0usize, 0u64);
        let (mut seated, mut peak) = (Vec::new(), Vec::new());
        for seed in 10_000..10_000 + seeds {
            let (mut obs, _) = env.reset(Some(seed))?;
            resdock_task::teleop::Operator::reset(&mut expert, seed);
            loop {
                let s = env.step(&resdock_task::teleop::Operator::act(&mut expert, &obs))?;
                obs = s.obs;
                if s.terminated || s.truncated {
                    let f = s.info.metrics.forces.expect("the last step has the loads");
                    ok += s.info.success as usize;
                    steps += s.info.episode_step as u64;
                    if f.mean_seated_force_n.is_finite() {
                        seated.push(f.mean_seated_force_n);
                    }
                    peak.push(f.peak_contact_force_n);
                    break;
                }
            }
        }
        let name = if k.is_empty() { "none" } else { "admittance" };
        println!(
            "{name},{k},{seeds},{ok},{:.0},{:.0},{:.1}",
            median(&mut seated),
            median(&mut peak),
            steps as f64 / seeds as f64
        );
    }
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
