//! The paper's reference numbers: its Table 1, row by row, beside which ours are reported.

use crate::policy_kind::PolicyKind;

/// A Table 1 row: the policy, its label, and the paper's (success rate %, avg. steps) if any.
pub type PaperRow = (PolicyKind, &'static str, Option<(f64, f64)>);

/// The paper's Table 1 (numbers from the paper's text), in table order.
pub const PAPER_TABLE1: [PaperRow; 10] = [
    (
        PolicyKind::Expert,
        "Demonstrator (the demos' operator)",
        None,
    ),
    (PolicyKind::Dp, "DP (IL-only)", Some((42.1, 153.3))),
    (
        PolicyKind::DpClean,
        "DP on clean demos (scripted expert)",
        None,
    ),
    (PolicyKind::Scratch, "PPO from Scratch", Some((13.6, 214.5))),
    (
        PolicyKind::CResi,
        "Residual-Chunk (C-Resi)",
        Some((91.1, 125.7)),
    ),
    (
        PolicyKind::ResiPaper,
        "Residual RL at the paper's log-std −3",
        Some((98.4, 93.2)),
    ),
    (PolicyKind::Resi, "Residual RL (Ours)", Some((98.4, 93.2))),
    (PolicyKind::Td3, "TD3 residual (off-policy, ResFiT)", None),
    (
        PolicyKind::SacChunk,
        "Chunk-SAC residual (off-policy, Policy Decorator)",
        None,
    ),
    (PolicyKind::Dsrl, "DSRL (SAC on the DP's noise)", None),
];
