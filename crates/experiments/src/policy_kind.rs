//! The policies of Table 1, by name: what the CLI, the run directory and the report call them.

use crate::config::PpoStage;

/// A policy of Table 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PolicyKind {
    /// The scripted demonstrator (an upper reference, not in the paper's table).
    Expert,
    /// The frozen diffusion policy alone (zero residual).
    Dp,
    /// The same DP recipe trained on the scripted expert's clean demonstrations (`clean/` of
    /// the run): the "DP on clean demos" ablation row.
    DpClean,
    /// The per-step residual (the method).
    Resi,
    /// The per-step residual trained at the paper's log-std −3 instead of the run's
    /// `[residual] log_std_init` (`resi-paper/` of the run): the "Resi at the paper's
    /// log-std" ablation row (`[ablations] resi_paper_log_std`).
    ResiPaper,
    /// The chunk-level residual (ablation).
    CResi,
    /// PPO from scratch.
    Scratch,
}

impl PolicyKind {
    /// Every policy, in Table 1 order.
    pub const ALL: [PolicyKind; 7] = [
        Self::Expert,
        Self::Dp,
        Self::DpClean,
        Self::Scratch,
        Self::CResi,
        Self::ResiPaper,
        Self::Resi,
    ];

    /// The policies trained once per PPO seed slot (`budget.ppo_seeds`), in Table 1 order;
    /// the ablation rows are trained once.
    pub const SEEDED: [PolicyKind; 3] = [Self::Scratch, Self::CResi, Self::Resi];

    /// The CLI / file name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Expert => "expert",
            Self::Dp => "dp",
            Self::DpClean => "dp-clean",
            Self::Resi => "resi",
            Self::ResiPaper => "resi-paper",
            Self::CResi => "c-resi",
            Self::Scratch => "scratch",
        }
    }

    /// The PPO stage that trains it.
    pub fn stage(self) -> Option<PpoStage> {
        match self {
            Self::Resi | Self::ResiPaper => Some(PpoStage::Residual),
            Self::CResi => Some(PpoStage::Chunk),
            Self::Scratch => Some(PpoStage::Scratch),
            _ => None,
        }
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| format!("unknown policy `{s}` (expected one of expert, dp, dp-clean, resi, resi-paper, c-resi, scratch)"))
    }
}

/// The label of a PPO stage in figures and tables.
pub(crate) fn stage_label(s: PpoStage) -> &'static str {
    match s {
        PpoStage::Residual => "Resi (per-step residual)",
        PpoStage::Chunk => "C-Resi (chunk-level residual)",
        PpoStage::Scratch => "PPO from scratch",
    }
}
