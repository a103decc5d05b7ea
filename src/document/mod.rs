//! The input documents as submitted: a plain serde layer, with no computation.
//!
//! [`CaseSpec`] is a whole `crashfit.case/1` document, holding the `evidence` block
//! ([`EvidenceSpec`]) and the `fit` block ([`FitSpec`]). The domain modules consume these
//! documents: [`crate::case`] validates a case into SI form and simulates it,
//! [`crate::evidence`] turns the evidence block into scoring targets, and [`crate::fit`] checks the
//! fit block against its case. This module depends on nothing domain-level but plain value types
//! (the vehicle description, the wheel names, the run-out settings its defaults come from), so the
//! domain modules can depend on it without depending on each other.

pub mod case;
pub mod evidence;
pub mod fit;
pub mod uncertainty;

pub use case::{
    AfterImpactSpec, AtImpactSpec, BrakeFactorsSpec, CaseSpec, CollisionModelName, CollisionSpec, ImpulseRatioSpec,
    IntegratorName, MotionSpec, ObstacleSpec, RoadSpec, SecondarySpec, SimulationSpec, CASE_FORMAT,
    DEFAULT_ADAPTIVE_TOLERANCE_M,
};
pub use evidence::{EdrEvidence, EdrQuantity, EvidenceSpec, IntermediateEvidence, RestEvidence, TireMarkEvidence};
pub use fit::{FitSpec, ParamKind, VarySpec};
pub use uncertainty::{DistributionName, InputParam, UncertainInputSpec, UncertaintySpec};
