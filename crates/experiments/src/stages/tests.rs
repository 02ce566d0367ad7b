//! Tests of the stages that need no trained run.

use super::ablations::{paper_std_ablation, paper_std_config};
use crate::config::ExperimentConfig;

/// The paper-log-std ablation changes Resi's exploration and nothing else (its seeds, its
/// budget, every other section are the run's), runs only when Resi explores otherwise, and
/// does not nest itself or the clean-demos DP.
#[test]
fn the_paper_log_std_ablation_changes_one_setting() {
    let cfg = ExperimentConfig::embedded_default().unwrap();
    assert!(paper_std_ablation(&cfg));
    let p = paper_std_config(&cfg);
    assert_eq!(
        p.residual.log_std_init,
        resdock_ppo::PpoConfig::default().log_std_init
    );
    assert_ne!(p.residual.log_std_init, cfg.residual.log_std_init);
    let mut back = p.clone();
    back.residual.log_std_init = cfg.residual.log_std_init;
    back.ablations = cfg.ablations.clone();
    back.demos.clean_ablation = cfg.demos.clean_ablation;
    assert_eq!(back, cfg);
    assert!(!paper_std_ablation(&p));
    let mut at_paper = cfg.clone();
    at_paper.residual.log_std_init = -3.0;
    assert!(!paper_std_ablation(&at_paper));
    at_paper.residual.log_std_init = -1.0;
    at_paper.ablations.resi_paper_log_std = false;
    assert!(!paper_std_ablation(&at_paper));
    p.validate().unwrap();
}
