//! The plant the loop drives: what it is for the loop ([`Plant`]: drive each effector one
//! period, then measure it), and the reference plant, one point mass per effector
//! ([`PointMasses`]), integrated with semi-implicit Euler (the same scheme as the model crate's
//! `ds::integrate`, so a reproducer predicting the plant with it matches the simulation step
//! for step). The MuJoCo arms (`skillspring-mujoco`) are the other plant.

use crate::limits::Clamped;
use crate::spin::{Spin, Turn};
use skillspring_proto::shm::MAX_EFFECTORS;

/// One effector as measured after a period (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measured {
    /// m.
    pub position: [f64; 3],
    /// m/s.
    pub velocity: [f64; 3],
    /// The hand's orientation (x, y, z, w) when the plant has one; `None` for a point mass
    /// before its first period, whose wrist is the `--orientation` and `--wrist` script's.
    pub orientation: Option<[f64; 4]>,
    /// rad/s, world frame.
    pub angular_velocity: [f64; 3],
}

/// What one period asks of the plant, per effector (the slices are `effectors` long).
#[derive(Debug, Clone, Copy)]
pub struct PeriodInput<'a> {
    /// The drive: a command's acceleration already within the Cartesian limits, or a hold.
    pub drives: &'a [Drive],
    /// The wrists' drive: a command's angular acceleration already within the rotational
    /// limits, or none (`spin.rs`).
    pub turns: &'a [Turn],
    /// External force on each hand (N, world frame): pushes.
    pub forces: &'a [[f64; 3]],
    /// Each wrist's target orientation (x, y, z, w): the wrist script's at this period.
    pub wrists: &'a [[f64; 4]],
    /// s.
    pub dt: f64,
}

/// The joint side's plant. `step` runs on the real-time loop: it must not allocate, lock,
/// log or wait.
pub trait Plant {
    /// Effector `e` as measured now.
    fn measured(&self, e: usize) -> Measured;
    /// Advances the plant one period; returns the plant's own limits that clamped it (the
    /// Cartesian ones are the loop's, applied before).
    fn step(&mut self, input: PeriodInput<'_>) -> Clamped;
    /// Why the plant cannot be driven any more (a diverged simulation), if so: every
    /// effector is then held, whatever its command. Stays set once set.
    fn fault(&self) -> Option<&'static str> {
        None
    }
    /// The plant's own figures for the statistics (after the loop; may allocate): JSON
    /// object keys added to the report.
    fn report(&self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }
}

/// The reference plant: one [`PointMass`] per effector, pushed by `F / mass`, held by
/// `damping` (the hold's or teach mode's, `Drive::Hold`), and its wrist a rotational point
/// mass ([`Spin`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PointMasses {
    pub masses: [PointMass; MAX_EFFECTORS],
    pub spins: [Spin; MAX_EFFECTORS],
    /// kg, every effector.
    pub mass: f64,
}

impl PointMasses {
    pub fn at_rest(start: &[[f64; 3]; MAX_EFFECTORS], mass: f64) -> Self {
        PointMasses {
            masses: start.map(PointMass::at_rest),
            spins: Default::default(),
            mass,
        }
    }
}

impl Plant for PointMasses {
    fn measured(&self, e: usize) -> Measured {
        Measured {
            position: self.masses[e].position,
            velocity: self.masses[e].velocity,
            orientation: self.spins[e].orientation,
            angular_velocity: self.spins[e].angular_velocity,
        }
    }

    fn step(&mut self, input: PeriodInput<'_>) -> Clamped {
        for ((mass, drive), force) in self.masses.iter_mut().zip(input.drives).zip(input.forces) {
            mass.step(*drive, *force, self.mass, input.dt);
        }
        let turns = input.turns.iter().zip(input.wrists);
        for (spin, (turn, script)) in self.spins.iter_mut().zip(turns) {
            spin.step(*turn, *script, input.dt);
        }
        Clamped::default()
    }
}

/// What drives an effector during one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    /// A fresh, active command: follow its acceleration (m/s^2).
    Commanded([f64; 3]),
    /// No usable command (or teach mode, which uses none): decelerate to rest, `a = -D v`
    /// with D the hold damping, or the teach damping (1/s); pushes add `F / m`.
    Hold { damping: f64 },
}

/// One effector as a point mass.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PointMass {
    pub position: [f64; 3],
    pub velocity: [f64; 3],
}

impl PointMass {
    pub fn at_rest(position: [f64; 3]) -> Self {
        PointMass {
            position,
            velocity: [0.0; 3],
        }
    }

    /// Integrates one step of `dt` seconds: `a = drive + force / mass`, then `v += a dt`,
    /// `x += v dt` (semi-implicit Euler: the new velocity moves the position).
    pub fn step(&mut self, drive: Drive, force: [f64; 3], mass: f64, dt: f64) {
        for r in 0..3 {
            let driven = match drive {
                Drive::Commanded(acceleration) => acceleration[r],
                Drive::Hold { damping } => -damping * self.velocity[r],
            };
            let a = driven + force[r] / mass;
            self.velocity[r] += a * dt;
            self.position[r] += self.velocity[r] * dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    #[test]
    fn a_constant_acceleration_integrates_to_v_equals_a_t() {
        let mut m = PointMass::at_rest([0.0, 1.0, 0.0]);
        let a = [2.0, -1.0, 0.5];
        for _ in 0..1000 {
            m.step(Drive::Commanded(a), [0.0; 3], 1.0, DT);
        }
        for (v, a) in m.velocity.iter().zip(a) {
            assert!((v - a).abs() < 1e-9, "{m:?}");
        }
        // Semi-implicit Euler: x = a dt^2 n (n + 1) / 2, 0.5005 a after one second.
        assert!((m.position[0] - 2.0 * 0.5005).abs() < 1e-9, "{m:?}");
        assert!((m.position[1] - (1.0 - 0.5005)).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn holding_decays_the_velocity_geometrically_and_never_reverses_it() {
        let mut m = PointMass {
            position: [0.0; 3],
            velocity: [1.0, -2.0, 0.0],
        };
        let damping = 20.0;
        let mut previous = m;
        for _ in 0..300 {
            m.step(Drive::Hold { damping }, [0.0; 3], 1.0, DT);
            assert!(m.velocity[0] > 0.0 && m.velocity[0] < previous.velocity[0]);
            assert!(m.velocity[1] < 0.0 && m.velocity[1] > previous.velocity[1]);
            previous = m;
        }
        // (1 - D dt)^300 = 0.98^300 = 0.00233.
        let expected = 0.98f64.powi(300);
        assert!((m.velocity[0] - expected).abs() < 1e-12);
        // The distance it coasts is bounded by v0 / D = 5 cm.
        assert!(m.position[0] > 0.0 && m.position[0] < 1.0 / damping);
    }

    #[test]
    fn a_push_adds_its_impulse_over_the_mass() {
        // 10 N for 50 ms on 2 kg: dv = F T / m = 0.25 m/s.
        let mut m = PointMass::at_rest([0.0; 3]);
        for _ in 0..50 {
            m.step(Drive::Commanded([0.0; 3]), [10.0, 0.0, 0.0], 2.0, DT);
        }
        assert!((m.velocity[0] - 0.25).abs() < 1e-12);
        assert_eq!(m.velocity[1], 0.0);
    }
}
