//! Planar geometry helpers shared by the collision and the run-out.
//!
//! Vectors are [`Vec2`] (nalgebra), in world axes unless a name says `_body`.

/// A planar vector (m, m/s, N or N·s depending on the name it is bound to).
pub type Vec2 = nalgebra::Vector2<f64>;

/// `ẑ × r = (−r_y, r_x)`: the velocity direction of a body point at offset `r` under CCW yaw.
#[inline]
pub fn perp(r: Vec2) -> Vec2 {
    Vec2::new(-r.y, r.x)
}

/// The scalar (z) cross product `a × b = a_x b_y − a_y b_x`; the moment of force `b` applied at `a`.
#[inline]
pub fn cross(a: Vec2, b: Vec2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Unit vector at angle `angle_rad`, CCW from +X.
#[inline]
pub fn unit(angle_rad: f64) -> Vec2 {
    Vec2::new(angle_rad.cos(), angle_rad.sin())
}

/// Rotate a body-frame vector into world axes by heading `heading_rad` (CCW positive).
#[inline]
pub fn body_to_world(v_body: Vec2, heading_rad: f64) -> Vec2 {
    let (s, c) = heading_rad.sin_cos();
    rotate(v_body, s, c)
}

/// Rotate `v` CCW by the angle whose sine and cosine are given (for rotating several vectors by
/// one heading with one `sin_cos`).
#[inline]
pub fn rotate(v: Vec2, sin: f64, cos: f64) -> Vec2 {
    Vec2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y)
}

/// Rotate a world-axes vector into the body frame of a vehicle with heading `heading_rad`.
#[inline]
pub fn world_to_body(v_world: Vec2, heading_rad: f64) -> Vec2 {
    let (s, c) = heading_rad.sin_cos();
    Vec2::new(c * v_world.x + s * v_world.y, -s * v_world.x + c * v_world.y)
}

/// Wrap an angle to (−π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = a % two_pi;
    if w <= -std::f64::consts::PI {
        w += two_pi;
    } else if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}
