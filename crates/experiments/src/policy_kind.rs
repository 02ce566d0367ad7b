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
    /// The off-policy TD3 residual, per step (resdock-offpolicy, after ResFiT; `td3/` of the
    /// run): a learner beside PPO, not a row of the paper's table (its row appears when it
    /// has been trained and evaluated).
    Td3,
    /// The off-policy chunk-level SAC residual with progressive exploration
    /// (resdock-offpolicy, after Policy Decorator; `sac-chunk/` of the run): a learner beside
    /// PPO, its row appears when it has been trained and evaluated.
    SacChunk,
    /// DSRL: SAC in the DP's noise space, the DP's weights frozen (resdock-offpolicy, after
    /// Wagenmaker et al.; `dsrl/` of the run): a learner beside PPO, its row appears when it
    /// has been trained and evaluated.
    Dsrl,
}

impl PolicyKind {
    /// Every policy, in Table 1 order.
    pub const ALL: [PolicyKind; 10] = [
        Self::Expert,
        Self::Dp,
        Self::DpClean,
        Self::Scratch,
        Self::CResi,
        Self::ResiPaper,
        Self::Resi,
        Self::Td3,
        Self::SacChunk,
        Self::Dsrl,
    ];

    /// The policies trained by an off-policy learner (`train-residual --learner …`).
    pub const OFFPOLICY: [PolicyKind; 3] = [Self::Td3, Self::SacChunk, Self::Dsrl];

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
            Self::Td3 => "td3",
            Self::SacChunk => "sac-chunk",
            Self::Dsrl => "dsrl",
        }
    }

    /// The directory its training wrote for seed slot `slot` (`eval.csv`, the Fig. 4 curve,
    /// and `summary.json` among its files); `None` for a policy that is not trained by RL.
    pub fn train_dir(self, run: &crate::rundir::RunDir, slot: usize) -> Option<std::path::PathBuf> {
        match (self, self.stage()) {
            (Self::Td3 | Self::SacChunk | Self::Dsrl, _) => {
                crate::stages::offpolicy_slot_dir(run, self, slot).ok()
            }
            (_, Some(stage)) => Some(run.ppo_slot_dir(stage, slot)),
            _ => None,
        }
    }

    /// The policy a PPO stage trains (the paper's row of it).
    pub fn of_stage(stage: PpoStage) -> Self {
        match stage {
            PpoStage::Residual => Self::Resi,
            PpoStage::Chunk => Self::CResi,
            PpoStage::Scratch => Self::Scratch,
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
        Self::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| format!("unknown policy `{s}` (expected one of expert, dp, dp-clean, resi, resi-paper, c-resi, scratch, td3, sac-chunk, dsrl)"))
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
