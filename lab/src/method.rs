//! The methods of Table 1 and of the Figure 2 ablation, and what trains each.

use offdyn_agents::offline::{Algo, Mode};
use offdyn_models::ContextSet;
use offdyn_models::diffuser::DiffuserMode;
use serde::{Deserialize, Serialize};

/// A method of Table 1 or of the Figure 2 ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Method {
    /// The paper's method: Algorithm 1 with contexts r+ds+id.
    #[serde(rename = "ours", alias = "r+ds+id")]
    Ours,
    /// Ablation: return context only.
    #[serde(rename = "r")]
    R,
    /// Ablation: return + one-hot source/target label.
    #[serde(rename = "r+oh")]
    ROh,
    /// Ablation: return + dynamics score.
    #[serde(rename = "r+ds")]
    RDs,
    /// Ablation: return + dynamics score, inverse action applied after sampling.
    #[serde(rename = "r+ds+ia")]
    RDsIa,
    /// CQL, source pre-training then target fine-tuning.
    #[serde(rename = "cql-ft")]
    CqlFt,
    /// BCQ, source pre-training then target fine-tuning.
    #[serde(rename = "bcq-ft")]
    BcqFt,
    /// CQL on source ∪ target with DARA's reward correction.
    #[serde(rename = "cql-dara")]
    CqlDara,
    /// BCQ on source ∪ target with DARA's reward correction.
    #[serde(rename = "bcq-dara")]
    BcqDara,
    /// Value-guided Diffuser on source only.
    #[serde(rename = "diffuser-source")]
    DiffuserSource,
    /// Value-guided Diffuser on target only.
    #[serde(rename = "diffuser-target")]
    DiffuserTarget,
    /// Value-guided Diffuser, source pre-training then target fine-tuning.
    #[serde(rename = "diffuser-ft")]
    DiffuserFt,
    /// Behaviour cloning on the target data (a reference row: it imitates the policy that
    /// collected the target data).
    #[serde(rename = "bc-target")]
    BcTarget,
    /// Behaviour cloning on source ∪ target (batches half target, as the planner's).
    #[serde(rename = "bc-all")]
    BcAll,
}

/// What trains a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trainer {
    /// Algorithm 1 with this context set.
    Diffusion(ContextSet),
    /// An offline baseline.
    Offline(Algo, Mode),
    /// The value-guided Diffuser baseline.
    Diffuser(DiffuserMode),
}

impl Method {
    /// The name used in grids, run directories and reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Ours => "ours",
            Method::R => "r",
            Method::ROh => "r+oh",
            Method::RDs => "r+ds",
            Method::RDsIa => "r+ds+ia",
            Method::CqlFt => "cql-ft",
            Method::BcqFt => "bcq-ft",
            Method::CqlDara => "cql-dara",
            Method::BcqDara => "bcq-dara",
            Method::DiffuserSource => "diffuser-source",
            Method::DiffuserTarget => "diffuser-target",
            Method::DiffuserFt => "diffuser-ft",
            Method::BcTarget => "bc-target",
            Method::BcAll => "bc-all",
        }
    }

    /// How the method is trained.
    pub fn trainer(self) -> Trainer {
        match self {
            Method::Ours => Trainer::Diffusion(ContextSet::RDsId),
            Method::R => Trainer::Diffusion(ContextSet::R),
            Method::ROh => Trainer::Diffusion(ContextSet::ROh),
            Method::RDs => Trainer::Diffusion(ContextSet::RDs),
            Method::RDsIa => Trainer::Diffusion(ContextSet::RDsIa),
            Method::CqlFt => Trainer::Offline(Algo::Cql, Mode::Finetune),
            Method::BcqFt => Trainer::Offline(Algo::Bcq, Mode::Finetune),
            Method::CqlDara => Trainer::Offline(Algo::Cql, Mode::Joint),
            Method::BcqDara => Trainer::Offline(Algo::Bcq, Mode::Joint),
            Method::DiffuserSource => Trainer::Diffuser(DiffuserMode::Source),
            Method::DiffuserTarget => Trainer::Diffuser(DiffuserMode::Target),
            Method::DiffuserFt => Trainer::Diffuser(DiffuserMode::Finetune),
            Method::BcTarget => Trainer::Offline(Algo::Bc, Mode::Target),
            Method::BcAll => Trainer::Offline(Algo::Bc, Mode::Union),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
