//! The joint side's limits, the last line before the motors: per effector a maximum
//! acceleration and velocity (Euclidean norms) and a workspace box. A commanded acceleration
//! that would break one is clamped here, once per period, before the plant integrates it;
//! the loop counts the clamps and flags the state (`STATE_LIMITED`).
//!
//! The clamp, for an effector at `x`, `v` commanded `a` over one period `dt`:
//! 1. acceleration: `|a| <= a_max` (scaled down, the direction kept);
//! 2. velocity: the velocity it would reach, `v + a dt`, projected onto `|v| <= v_max`;
//! 3. workspace: per axis, the speed towards a wall at distance `d` is at most the speed `u`
//!    from which braking at `b = a_max / sqrt(3)` per period (so a corner stays within
//!    `a_max`) stops before the wall in this discrete scheme: `u^2 + b dt u = 2 b (d - b dt^2/8)`
//!    (on that profile the speed drops by exactly `b dt` a period; the `b dt^2 / 8` covers the
//!    last, partial period); none at all towards a wall already crossed;
//! 4. the acceleration that reaches that velocity, clipped to `a_max` again: an effector
//!    already beyond a limit (pushed, or started there) is brought back at most that hard.
//!
//! The wrists' rotation (a command with `COMMAND_ORIENTATION`, `spin.rs`) has limits of its
//! own, on the angular acceleration and velocity (norms), clamped by steps 1, 2 and 4 alike
//! ([`Limits::clamp_angular`]; no workspace: any orientation is allowed).
//!
//! Projections 2 and 3 only shorten the velocity step from inside the limits, so a command
//! within them is applied bit for bit and one beyond them stays within `a_max`. Holding (no
//! command) is the joint side's own deceleration and is not clamped. Pushes are the world's
//! forces, added by the plant after the clamp.

/// Checked by `config` (positive, finite, `workspace_min < workspace_max` per axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// m/s^2, norm per effector.
    pub max_acceleration: f64,
    /// m/s, norm per effector.
    pub max_velocity: f64,
    /// The workspace box's corners (m, world frame).
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// rad/s^2 and rad/s, norms per wrist.
    pub max_angular_acceleration: f64,
    pub max_angular_velocity: f64,
}

/// Which limits a command broke in one period (any effector): the Cartesian ones here, and a
/// jointed plant's own (`Plant::step`; a point mass has none).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Clamped {
    pub acceleration: bool,
    pub velocity: bool,
    pub workspace: bool,
    /// The wrist's angular acceleration and velocity.
    pub angular_acceleration: bool,
    pub angular_velocity: bool,
    /// A joint torque at its motor's limit.
    pub torque: bool,
    /// A joint torque's change per second at its limit.
    pub torque_rate: bool,
    /// A joint braked before its position limit.
    pub joint_position: bool,
    /// A joint at its velocity limit.
    pub joint_velocity: bool,
}

impl Clamped {
    pub fn any(&self) -> bool {
        self.acceleration
            || self.velocity
            || self.workspace
            || self.angular_acceleration
            || self.angular_velocity
            || self.torque
            || self.torque_rate
            || self.joint_position
            || self.joint_velocity
    }
}

impl std::ops::BitOrAssign for Clamped {
    fn bitor_assign(&mut self, other: Clamped) {
        self.acceleration |= other.acceleration;
        self.velocity |= other.velocity;
        self.workspace |= other.workspace;
        self.angular_acceleration |= other.angular_acceleration;
        self.angular_velocity |= other.angular_velocity;
        self.torque |= other.torque;
        self.torque_rate |= other.torque_rate;
        self.joint_position |= other.joint_position;
        self.joint_velocity |= other.joint_velocity;
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn scaled(v: [f64; 3], s: f64) -> [f64; 3] {
    [v[0] * s, v[1] * s, v[2] * s]
}

impl Limits {
    /// The acceleration to apply instead of `commanded` for an effector at `position` moving
    /// at `velocity`, and which limits that took (steps 1-4 of the module doc).
    pub fn clamp(
        &self,
        commanded: [f64; 3],
        position: [f64; 3],
        velocity: [f64; 3],
        dt: f64,
    ) -> ([f64; 3], Clamped) {
        let mut why = Clamped::default();
        let mut a = commanded;
        let magnitude = norm(a);
        if magnitude > self.max_acceleration {
            a = scaled(a, self.max_acceleration / magnitude);
            why.acceleration = true;
        }
        let mut reached = [0.0; 3];
        for r in 0..3 {
            reached[r] = velocity[r] + a[r] * dt;
        }
        let speed = norm(reached);
        if speed > self.max_velocity {
            reached = scaled(reached, self.max_velocity / speed);
            why.velocity = true;
        }
        let braking = self.max_acceleration / 3f64.sqrt();
        let mut walled = [false; 3];
        for r in 0..3 {
            let up = approach_speed(self.workspace_max[r] - position[r], braking, dt);
            let down = approach_speed(position[r] - self.workspace_min[r], braking, dt);
            if reached[r] > up {
                reached[r] = up;
                walled[r] = true;
            } else if reached[r] < -down {
                reached[r] = -down;
                walled[r] = true;
            }
        }
        why.workspace = walled.iter().any(|&w| w);
        if !why.any() {
            return (commanded, why);
        }
        for r in 0..3 {
            a[r] = (reached[r] - velocity[r]) / dt;
        }
        let magnitude = norm(a);
        if magnitude > self.max_acceleration {
            a = scaled(a, self.max_acceleration / magnitude);
            why.acceleration = true;
        }
        (a, why)
    }
}

impl Limits {
    /// The angular acceleration to apply instead of `commanded` for a wrist turning at
    /// `angular_velocity` (rad/s^2 and rad/s, world frame), and which limits that took: steps
    /// 1, 2 and 4 of the module doc on the rotational limits.
    pub fn clamp_angular(
        &self,
        commanded: [f64; 3],
        angular_velocity: [f64; 3],
        dt: f64,
    ) -> ([f64; 3], Clamped) {
        let mut why = Clamped::default();
        let (a_max, w_max) = (self.max_angular_acceleration, self.max_angular_velocity);
        let mut a = commanded;
        let magnitude = norm(a);
        if magnitude > a_max {
            a = scaled(a, a_max / magnitude);
            why.angular_acceleration = true;
        }
        let mut reached = [0.0; 3];
        for r in 0..3 {
            reached[r] = angular_velocity[r] + a[r] * dt;
        }
        let speed = norm(reached);
        if speed <= w_max {
            return (a, why);
        }
        reached = scaled(reached, w_max / speed);
        why.angular_velocity = true;
        for r in 0..3 {
            a[r] = (reached[r] - angular_velocity[r]) / dt;
        }
        let magnitude = norm(a);
        if magnitude > a_max {
            a = scaled(a, a_max / magnitude);
            why.angular_acceleration = true;
        }
        (a, why)
    }
}

/// The largest speed towards a wall `distance` away from which braking by `braking * dt` a
/// period stops before the wall (step 3 of the module doc); 0 once the wall is near or crossed.
fn approach_speed(distance: f64, braking: f64, dt: f64) -> f64 {
    let usable = distance - braking * dt * dt / 8.0;
    if usable <= 0.0 {
        return 0.0;
    }
    let bdt = braking * dt;
    0.5 * (-bdt + (bdt * bdt + 8.0 * braking * usable).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Drive, PointMass};

    const DT: f64 = 1e-3;
    const SMALL_ARM: Limits = Limits {
        max_acceleration: 20.0,
        max_velocity: 2.0,
        workspace_min: [-2.0; 3],
        workspace_max: [2.0; 3],
        max_angular_acceleration: 25.0,
        max_angular_velocity: 2.5,
    };

    #[test]
    fn a_command_within_the_limits_is_applied_unchanged() {
        let a = [3.0, -4.0, 12.0];
        let (applied, why) = SMALL_ARM.clamp(a, [0.5, 0.0, -1.0], [1.0, 0.5, 0.0], DT);
        assert_eq!(applied, a);
        assert!(!why.any());
    }

    #[test]
    fn an_acceleration_beyond_the_maximum_is_scaled_to_it_in_the_same_direction() {
        // |(300, 400, 0)| = 500 m/s^2 (an attractor 5 m away at K^P = 100): 20 along (0.6, 0.8).
        let (applied, why) = SMALL_ARM.clamp([300.0, 400.0, 0.0], [0.0; 3], [0.0; 3], DT);
        assert!((applied[0] - 12.0).abs() < 1e-12 && (applied[1] - 16.0).abs() < 1e-12);
        assert_eq!(applied[2], 0.0);
        assert_eq!(
            why,
            Clamped {
                acceleration: true,
                ..Default::default()
            }
        );
    }

    #[test]
    fn a_command_that_would_pass_the_maximum_velocity_reaches_it_exactly() {
        // 1.99 m/s + 20 m/s^2 * 1 ms = 2.01 m/s: only 10 m/s^2 of it is applied.
        let (applied, why) = SMALL_ARM.clamp([20.0, 0.0, 0.0], [0.0; 3], [1.99, 0.0, 0.0], DT);
        assert!((applied[0] - 10.0).abs() < 1e-9, "{applied:?}");
        assert!((1.99 + applied[0] * DT - 2.0).abs() < 1e-12);
        assert_eq!(
            why,
            Clamped {
                velocity: true,
                ..Default::default()
            }
        );
    }

    #[test]
    fn driving_at_a_wall_brakes_in_time_and_stops_at_it() {
        // Full acceleration along +x from 1.5 m, for 2 s, the clamp applied every period.
        let mut m = PointMass::at_rest([1.5, 0.0, 0.0]);
        let (mut walled, mut worst) = (0, 0.0f64);
        for _ in 0..2000 {
            let (a, why) = SMALL_ARM.clamp([1000.0, 0.0, 0.0], m.position, m.velocity, DT);
            walled += why.workspace as u32;
            worst = worst.max(norm(a));
            m.step(Drive::Commanded(a), [0.0; 3], 1.0, DT);
            assert!(m.position[0] <= 2.0 + 1e-12, "{m:?}");
            assert!(norm(m.velocity) <= 2.0 + 1e-12, "{m:?}");
        }
        assert!(worst <= 20.0 + 1e-9, "{worst} m/s^2");
        assert!(walled > 100, "the workspace clamped {walled} periods");
        // At rest at the wall (within 1 mm), not bounced off it.
        assert!(m.position[0] > 1.999, "{m:?}");
        assert!(m.velocity[0].abs() < 1e-3, "{m:?}");
        // Away from the wall is allowed again, unclamped.
        let (a, why) = SMALL_ARM.clamp([-5.0, 0.0, 0.0], m.position, m.velocity, DT);
        assert_eq!((a, why.any()), ([-5.0, 0.0, 0.0], false));
    }

    #[test]
    fn driving_into_a_corner_stays_in_the_box_and_within_the_maximum_acceleration() {
        // x and y brake at their walls while z, far from its wall, is still accelerating.
        let mut m = PointMass::at_rest([1.7, -1.7, -1.9]);
        let mut worst = 0.0f64;
        for _ in 0..4000 {
            let (a, _) = SMALL_ARM.clamp([700.0, -700.0, 1000.0], m.position, m.velocity, DT);
            worst = worst.max(norm(a));
            m.step(Drive::Commanded(a), [0.0; 3], 1.0, DT);
            for r in 0..3 {
                assert!(m.position[r].abs() <= 2.0 + 1e-12, "{m:?}");
            }
        }
        assert!(worst <= 20.0 + 1e-9, "{worst} m/s^2");
        assert!(m.position[0] > 1.999 && m.position[1] < -1.999 && m.position[2] > 1.999);
    }

    #[test]
    fn beyond_a_limit_the_command_may_only_bring_the_effector_back() {
        // Pushed out past x = 2 m at 3 m/s: outward velocity is removed at most at a_max, never
        // increased, and the command cannot push it further out.
        let (a, why) = SMALL_ARM.clamp([50.0, 0.0, 0.0], [2.1, 0.0, 0.0], [3.0, 0.0, 0.0], DT);
        assert!((a[0] + 20.0).abs() < 1e-9, "{a:?}");
        assert!(why.velocity && why.workspace && why.acceleration, "{why:?}");
        // Back towards the box is fine.
        let (a, why) = SMALL_ARM.clamp([-5.0, 0.0, 0.0], [2.1, 0.0, 0.0], [0.0; 3], DT);
        assert_eq!(a, [-5.0, 0.0, 0.0]);
        assert!(!why.any());
    }

    #[test]
    fn an_angular_command_within_the_limits_is_applied_unchanged_and_one_beyond_is_clamped() {
        let a = [3.0, -4.0, 12.0];
        let (applied, why) = SMALL_ARM.clamp_angular(a, [1.0, 0.5, 0.0], DT);
        assert_eq!((applied, why.any()), (a, false));
        // |(30, 40, 0)| = 50 rad/s^2: 25 along (0.6, 0.8).
        let (applied, why) = SMALL_ARM.clamp_angular([30.0, 40.0, 0.0], [0.0; 3], DT);
        assert!((applied[0] - 15.0).abs() < 1e-12 && (applied[1] - 20.0).abs() < 1e-12);
        assert!(why.angular_acceleration && !why.angular_velocity && !why.acceleration);
        // 2.49 rad/s + 25 rad/s^2 * 1 ms = 2.515 rad/s: only 10 rad/s^2 of it.
        let (applied, why) = SMALL_ARM.clamp_angular([0.0, 0.0, 25.0], [0.0, 0.0, 2.49], DT);
        assert!((applied[2] - 10.0).abs() < 1e-9, "{applied:?}");
        assert!(why.angular_velocity && !why.angular_acceleration, "{why:?}");
        // Faster than the limit already (pushed): brought back at most at the maximum.
        let (applied, why) = SMALL_ARM.clamp_angular([5.0, 0.0, 0.0], [4.0, 0.0, 0.0], DT);
        assert!((applied[0] + 25.0).abs() < 1e-9, "{applied:?}");
        assert!(why.angular_velocity && why.angular_acceleration, "{why:?}");
    }
}
