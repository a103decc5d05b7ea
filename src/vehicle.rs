//! Vehicle data: mass properties, geometry, steering and tyre model, with named presets.
//!
//! Body frame (ISO 8855): origin at the CG, x forward, y left. The wheels are, in [`Wheel`] order,
//! `front_left` (a, +t_f/2), `front_right` (a, −t_f/2), `rear_left` (−b, +t_r/2) and
//! `rear_right` (−b, −t_r/2), where a is the CG-to-front-axle distance and b = l − a.

use serde::{Deserialize, Serialize};
use strum::{EnumString, IntoStaticStr, VariantArray};

use crate::geom::Vec2;
use crate::tire::TireModel;
use crate::units::G;
use crate::validate::Problems;

/// The four wheels, in the order every per-wheel array uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, IntoStaticStr, EnumString, VariantArray)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Wheel {
    /// Front axle, left side (+y).
    FrontLeft,
    /// Front axle, right side (−y).
    FrontRight,
    /// Rear axle, left side (+y).
    RearLeft,
    /// Rear axle, right side (−y).
    RearRight,
}

impl Wheel {
    /// All wheels in array order.
    pub const ALL: [Wheel; 4] = [Wheel::FrontLeft, Wheel::FrontRight, Wheel::RearLeft, Wheel::RearRight];

    /// The JSON name (`front_left`, ...).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// True for the steered front wheels.
    pub fn is_front(self) -> bool {
        matches!(self, Wheel::FrontLeft | Wheel::FrontRight)
    }

    /// Index into per-wheel arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Which tyre law the vehicle's wheels follow (JSON `{"model": "tmeasy"}` or `{"model": "linear"}`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum TireChoice {
    /// TM-Easy with crashfit's default set (physics.md §4.3): sliding force = road friction × F_z.
    #[default]
    Tmeasy,
    /// PC-Crash-style linear tyre: 0.1·F_z per degree of slip angle, saturating at µ·F_z.
    Linear,
}

impl TireChoice {
    /// The tyre model this choice stands for.
    pub fn model(self) -> TireModel {
        match self {
            TireChoice::Tmeasy => TireModel::tmeasy_default(),
            TireChoice::Linear => TireModel::Linear,
        }
    }
}

fn default_steering_ratio() -> f64 {
    18.0
}
fn default_max_road_wheel_deg() -> f64 {
    35.0
}

/// A vehicle's data, as given in a case (`vehicles[i]`). SI units; the unit is in every key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Identifier used by `motion[].vehicle` and evidence; unique within a case, non-empty.
    pub id: String,
    /// Mass, kg. Required; valid (0, 100 000].
    pub mass_kg: f64,
    /// Yaw moment of inertia about the CG, kg·m². Required; valid (0, 10⁶].
    pub yaw_inertia_kgm2: f64,
    /// Overall length, m. Required; valid (0, 30].
    pub length_m: f64,
    /// Overall width, m. Required; valid (0, 5].
    pub width_m: f64,
    /// Overall height, m. Optional; used for the default CG height (0.39 × height); valid (0, 6].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// Distance from the front bumper to the front axle, m. Required; valid [0, length − wheelbase].
    pub front_overhang_m: f64,
    /// Wheelbase l, m. Required; valid (0, length].
    pub wheelbase_m: f64,
    /// CG to front axle a, m. Required; valid (0, wheelbase): the CG lies between the axles.
    pub cg_to_front_axle_m: f64,
    /// Front track t_f, m. Required; valid (0, 5].
    pub front_track_m: f64,
    /// Rear track t_r, m. Required; valid (0, 5].
    pub rear_track_m: f64,
    /// CG height h above the road, m; 0 disables load transfer. Default 0.39 × `height_m`
    /// (one of the two is required); valid [0, 3].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg_height_m: Option<f64>,
    /// Steering-wheel angle per road-wheel angle i_s, dimensionless. Default 18; valid [1, 100].
    #[serde(default = "default_steering_ratio")]
    pub steering_ratio: f64,
    /// Road-wheel steer lock δ_max, degrees; every steer angle is clamped to ±δ_max.
    /// Default 35; valid (0, 60].
    #[serde(default = "default_max_road_wheel_deg")]
    pub max_road_wheel_deg: f64,
    /// Front axle's share κ_f of the roll stiffness, dimensionless. Default b/l; valid [0, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front_roll_share: Option<f64>,
    /// Tyre model. Default TM-Easy.
    #[serde(default)]
    pub tire: TireChoice,
}

impl VehicleSpec {
    /// A mid-size passenger car: 2018 Toyota Camry LE (manufacturer's published figures, rounded:
    /// curb mass 1495 kg, length 4.885 m, width 1.840 m, height 1.445 m, wheelbase 2.825 m, tracks
    /// 1.585 / 1.595 m). The 58/42 front/rear weight split and the 0.96 m front overhang are
    /// typical front-drive values, assumed. Yaw inertia from the rule
    /// I_z = 0.1357·m·L·l (see [`VehicleSpec::yaw_inertia_rule_kgm2`]).
    pub fn passenger_car() -> Self {
        let (m, length, l) = (1495.0, 4.885, 2.825);
        Self {
            id: "passenger_car".into(),
            mass_kg: m,
            yaw_inertia_kgm2: Self::yaw_inertia_rule_kgm2(m, length, l),
            length_m: length,
            width_m: 1.840,
            height_m: Some(1.445),
            front_overhang_m: 0.960,
            wheelbase_m: l,
            cg_to_front_axle_m: 0.42 * l,
            front_track_m: 1.585,
            rear_track_m: 1.595,
            cg_height_m: None,
            steering_ratio: default_steering_ratio(),
            max_road_wheel_deg: default_max_road_wheel_deg(),
            front_roll_share: None,
            tire: TireChoice::Tmeasy,
        }
    }

    /// A full-size SUV: Ford Expedition (physics.md §10.2, from Ford's published specifications:
    /// 2560 kg, 5.23 × 2.00 × 2.00 m, wheelbase 3.02 m, a = 1.45 m, tracks 1.70 m, CG height
    /// 0.78 m = 39 % of height, I_z 5400 kg·m²).
    pub fn full_size_suv() -> Self {
        Self {
            id: "full_size_suv".into(),
            mass_kg: 2560.0,
            yaw_inertia_kgm2: 5400.0,
            length_m: 5.23,
            width_m: 2.00,
            height_m: Some(2.00),
            front_overhang_m: 0.95,
            wheelbase_m: 3.02,
            cg_to_front_axle_m: 1.45,
            front_track_m: 1.70,
            rear_track_m: 1.70,
            cg_height_m: Some(0.78),
            steering_ratio: 18.0,
            max_road_wheel_deg: default_max_road_wheel_deg(),
            front_roll_share: None,
            tire: TireChoice::Tmeasy,
        }
    }

    /// A full-size van: Ford E250 (physics.md §10.2, from Ford's published specifications:
    /// 2500 kg, 5.40 × 2.01 × 2.08 m, wheelbase 3.51 m, a = 1.60 m, tracks 1.75 / 1.72 m, CG height
    /// 0.81 m = 39 % of height, I_z 6600 kg·m²).
    pub fn full_size_van() -> Self {
        Self {
            id: "full_size_van".into(),
            mass_kg: 2500.0,
            yaw_inertia_kgm2: 6600.0,
            length_m: 5.40,
            width_m: 2.01,
            height_m: Some(2.08),
            front_overhang_m: 0.80,
            wheelbase_m: 3.51,
            cg_to_front_axle_m: 1.60,
            front_track_m: 1.75,
            rear_track_m: 1.72,
            cg_height_m: Some(0.81),
            steering_ratio: 18.0,
            max_road_wheel_deg: default_max_road_wheel_deg(),
            front_roll_share: None,
            tire: TireChoice::Tmeasy,
        }
    }

    /// The yaw-inertia rule crashfit uses where no measured value exists:
    /// I_z = 0.1357·m·L·l (kg·m²; m mass, L overall length, l wheelbase). The coefficient is the
    /// mean of the Expedition and E250 values of physics.md §10.2 (0.1336 and 0.1393).
    pub fn yaw_inertia_rule_kgm2(mass_kg: f64, length_m: f64, wheelbase_m: f64) -> f64 {
        0.1357 * mass_kg * length_m * wheelbase_m
    }

    /// CG-to-rear-axle distance b = l − a, m.
    pub fn cg_to_rear_axle_m(&self) -> f64 {
        self.wheelbase_m - self.cg_to_front_axle_m
    }

    /// CG height used by the model, m: the given value, else 0.39 × height, else 0.
    pub fn effective_cg_height_m(&self) -> f64 {
        self.cg_height_m.or(self.height_m.map(|h| 0.39 * h)).unwrap_or(0.0)
    }

    /// Front share of roll stiffness κ_f: the given value, else b/l.
    pub fn effective_front_roll_share(&self) -> f64 {
        self.front_roll_share.unwrap_or(self.cg_to_rear_axle_m() / self.wheelbase_m)
    }

    /// Wheel contact positions in the body frame, m, in [`Wheel::ALL`] order.
    pub fn wheel_positions_body_m(&self) -> [Vec2; 4] {
        let a = self.cg_to_front_axle_m;
        let b = self.cg_to_rear_axle_m();
        let (tf, tr) = (0.5 * self.front_track_m, 0.5 * self.rear_track_m);
        [Vec2::new(a, tf), Vec2::new(a, -tf), Vec2::new(-b, tr), Vec2::new(-b, -tr)]
    }

    /// Static wheel loads F_z, N, in [`Wheel::ALL`] order: m g b/(2l) per front wheel and
    /// m g a/(2l) per rear wheel.
    pub fn static_wheel_loads_n(&self) -> [f64; 4] {
        let w = self.mass_kg * G;
        let l = self.wheelbase_m;
        let front = w * self.cg_to_rear_axle_m() / (2.0 * l);
        let rear = w * self.cg_to_front_axle_m / (2.0 * l);
        [front, front, rear, rear]
    }

    /// Outline corners in the body frame (front-left, rear-left, rear-right, front-right), m.
    pub fn outline_body_m(&self) -> [Vec2; 4] {
        let front = self.cg_to_front_axle_m + self.front_overhang_m;
        let rear = front - self.length_m;
        let half_w = 0.5 * self.width_m;
        [Vec2::new(front, half_w), Vec2::new(rear, half_w), Vec2::new(rear, -half_w), Vec2::new(front, -half_w)]
    }

    /// Distance, m, by which a body-frame point lies outside the outline rectangle (0 inside).
    pub fn distance_outside_outline_m(&self, p_body: Vec2) -> f64 {
        let front = self.cg_to_front_axle_m + self.front_overhang_m;
        let rear = front - self.length_m;
        let half_w = 0.5 * self.width_m;
        let dx = (p_body.x - front).max(rear - p_body.x).max(0.0);
        let dy = (p_body.y.abs() - half_w).max(0.0);
        dx.hypot(dy)
    }

    /// Largest distance from the CG to a wheel contact, m (used by rest detection).
    pub fn max_wheel_radius_m(&self) -> f64 {
        self.wheel_positions_body_m().iter().map(|p| p.norm()).fold(0.0, f64::max)
    }

    /// Check every field against its documented range; `base` is the JSON pointer of this vehicle.
    pub fn validate(&self, base: &str, problems: &mut Problems) {
        let p = |field: &str| format!("{base}/{field}");
        if self.id.trim().is_empty() {
            problems.push(p("id"), "must be a non-empty string");
        }
        problems.above(&p("mass_kg"), self.mass_kg, 0.0, 100_000.0, "kg");
        problems.above(&p("yaw_inertia_kgm2"), self.yaw_inertia_kgm2, 0.0, 1e6, "kg·m²");
        problems.above(&p("length_m"), self.length_m, 0.0, 30.0, "m");
        problems.above(&p("width_m"), self.width_m, 0.0, 5.0, "m");
        if let Some(h) = self.height_m {
            problems.above(&p("height_m"), h, 0.0, 6.0, "m");
        }
        problems.above(&p("wheelbase_m"), self.wheelbase_m, 0.0, 30.0, "m");
        if self.wheelbase_m.is_finite() && self.length_m.is_finite() && self.wheelbase_m > self.length_m {
            problems.push(p("wheelbase_m"), "the wheelbase cannot exceed the vehicle length");
        }
        let a = self.cg_to_front_axle_m;
        if !a.is_finite() {
            problems.push(p("cg_to_front_axle_m"), "must be a finite number");
        } else if self.wheelbase_m.is_finite() && (a <= 0.0 || a >= self.wheelbase_m) {
            problems.push(
                p("cg_to_front_axle_m"),
                format!("{a} m puts the CG outside the wheelbase: it must lie in (0, {}) m", self.wheelbase_m),
            );
        }
        let overhang_max = (self.length_m - self.wheelbase_m).max(0.0);
        problems.range(&p("front_overhang_m"), self.front_overhang_m, 0.0, overhang_max, "m");
        problems.above(&p("front_track_m"), self.front_track_m, 0.0, 5.0, "m");
        problems.above(&p("rear_track_m"), self.rear_track_m, 0.0, 5.0, "m");
        match (self.cg_height_m, self.height_m) {
            (Some(h), _) => problems.range(&p("cg_height_m"), h, 0.0, 3.0, "m"),
            (None, Some(_)) => {}
            (None, None) => {
                problems.push(p("cg_height_m"), "give cg_height_m, or height_m for the default 0.39 × height")
            }
        }
        problems.range(&p("steering_ratio"), self.steering_ratio, 1.0, 100.0, "");
        problems.above(&p("max_road_wheel_deg"), self.max_road_wheel_deg, 0.0, 60.0, "deg");
        if let Some(k) = self.front_roll_share {
            problems.range(&p("front_roll_share"), k, 0.0, 1.0, "");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_loads_sum_to_weight_and_balance_pitch() {
        for v in [VehicleSpec::passenger_car(), VehicleSpec::full_size_suv(), VehicleSpec::full_size_van()] {
            let fz = v.static_wheel_loads_n();
            let total: f64 = fz.iter().sum();
            // ΣF_z = m g to 1e-12 relative.
            assert!((total - v.mass_kg * G).abs() < 1e-12 * total);
            // Pitch moment about the CG: front loads × a = rear loads × b.
            let pitch = (fz[0] + fz[1]) * v.cg_to_front_axle_m - (fz[2] + fz[3]) * v.cg_to_rear_axle_m();
            assert!(pitch.abs() < 1e-9 * total);
            let mut problems = Problems::default();
            v.validate("/v", &mut problems);
            assert!(problems.is_empty(), "{problems}");
        }
    }

    #[test]
    fn paper_load_split_is_reproduced() {
        // The paper's car: 743.7 lb per front and 756.3 lb per rear tyre of 3000 lb (a = 1.3613 m of 2.70 m).
        let mut v = VehicleSpec::passenger_car();
        v.mass_kg = 1361.0;
        v.wheelbase_m = 2.70;
        v.cg_to_front_axle_m = 1.3613;
        let fz = v.static_wheel_loads_n();
        let lbf = |n: f64| n / crate::units::N_PER_LBF;
        let scale = 3000.0 / lbf(fz.iter().sum());
        assert!((lbf(fz[0]) * scale - 743.7).abs() < 0.1);
        assert!((lbf(fz[2]) * scale - 756.3).abs() < 0.1);
    }

    #[test]
    fn cg_outside_wheelbase_is_named() {
        let mut v = VehicleSpec::passenger_car();
        v.cg_to_front_axle_m = 3.5;
        let mut problems = Problems::default();
        v.validate("/vehicles/0", &mut problems);
        assert_eq!(problems.0.len(), 1);
        assert_eq!(problems.0[0].pointer, "/vehicles/0/cg_to_front_axle_m");
    }

    #[test]
    fn outline_distance() {
        let v = VehicleSpec::full_size_van();
        let front = v.cg_to_front_axle_m + v.front_overhang_m;
        assert_eq!(v.distance_outside_outline_m(Vec2::new(0.0, 0.0)), 0.0);
        assert!((v.distance_outside_outline_m(Vec2::new(front + 0.3, 0.0)) - 0.3).abs() < 1e-12);
        assert!((v.distance_outside_outline_m(Vec2::new(0.0, -v.width_m / 2.0 - 0.2)) - 0.2).abs() < 1e-12);
    }
}
