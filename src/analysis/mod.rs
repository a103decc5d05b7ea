//! The paper's analysis equations on user-given segments (physics.md §8): Eq. (1) CRASH effective
//! friction, Eq. (2) segment speeds chained backwards, Eq. (3) the energy balance with per-tyre
//! distances, loads and yaw rates, and Eq. (4)/(5) the drag factor and its two terms.
//!
//! [`equations`] holds the pure SI functions and [`dto`] the request and response documents;
//! [`drag_factor`], [`segment_speeds`] and [`analyze`] (in [`answer`]) validate the JSON requests
//! (`crashfit analyze FILE.json`, `POST /v1/analysis/drag-factor`,
//! `POST /v1/analysis/segment-speeds`) and answer them.
//!
//! ## Example: the paper's spin check
//!
//! ```
//! use crashfit::analysis::{drag_factor, DragFactorRequest, TireInput};
//!
//! let tire = |ft: f64, lb: f64| TireInput { distance_ft: Some(ft), load_lb: Some(lb), ..Default::default() };
//! let req = DragFactorRequest {
//!     weight_lb: Some(3000.0),
//!     yaw_inertia_lbfts2: Some(1500.0),
//!     cg_distance_ft: Some(31.0),
//!     friction: Some(0.75),
//!     tires: vec![tire(46.1, 743.7), tire(45.1, 743.7), tire(40.5, 756.3), tire(40.5, 756.3)],
//!     start_speed_mph: Some(20.0),
//!     start_yaw_rate_dps: Some(500.0),
//!     ..Default::default()
//! };
//! let answer = drag_factor(&req).unwrap();
//! // The paper: 96,879 ft·lb of tyre work against 97,200 ft·lb of kinetic energy.
//! assert!((answer.tire_work_ftlb - 96_879.0).abs() < 0.002 * 96_879.0);
//! // Rotation takes the drag factor well below µ.
//! assert!(answer.drag_factor < 0.5);
//! ```

pub mod answer;
pub mod dto;
pub mod equations;

pub use answer::{analyze, drag_factor, segment_speeds};
pub use dto::{
    AnalysisRequest, AnalysisResponse, DragFactorRequest, DragFactorResponse, DragFactorTermsOut, FrictionMethod,
    FrictionOut, KineticEnergyChangeOut, SegmentInput, SegmentOut, SegmentSpeedsRequest, SegmentSpeedsResponse,
    SpeedSource, TireInput, TireWorkOut, ANALYSIS_FORMAT, ANALYSIS_RESULT_FORMAT,
};

use crate::validate::Problems;

/// Parse and answer a `crashfit.analysis/1` document given as JSON text.
pub fn analyze_json(text: &str) -> Result<AnalysisResponse, Problems> {
    let req: AnalysisRequest = crate::validate::parse_json(text)?;
    analyze(&req)
}
