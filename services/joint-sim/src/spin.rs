//! The wrists as rotational point masses (unit rotational inertia, as the hands are point
//! masses): a command that carries an orientation (`COMMAND_ORIENTATION`) turns its wrist by
//! its angular acceleration, within the rotational limits (`limits.rs`), integrated as the
//! position is (semi-implicit Euler on the sphere, docs/method.md item 12):
//! `w += a dt`, then `q <- Exp(w dt / 2) q` (world frame).
//!
//! A wrist no such command has turned yet follows its `--wrist` script (`wrist.rs`), its
//! angular velocity the script's own (from one period's turn), so that a skill without
//! orientation leaves the script in charge and the first orientation command starts from where
//! the script had the wrist, at its speed. Once a command has turned it the script no longer
//! does (its keyframes would jump the hand back): a period without an orientation command
//! (a hold, the watchdog, a skill without orientation, teach mode) brakes it to rest,
//! `a = -D w`, as the hand's position is held.

use skillspring_proto::quat::{angular_error, exp, mul, normalised};
use skillspring_proto::shm::{Command, COMMAND_ORIENTATION};

use crate::limits::{Clamped, Limits};

/// What drives a wrist during one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Turn {
    /// A command's angular acceleration (rad/s^2, world frame), within the rotational limits.
    Commanded([f64; 3]),
    /// No orientation commanded: a wrist never commanded follows its script, one commanded
    /// before is braked at `damping` (1/s).
    Free { damping: f64 },
}

impl Turn {
    /// The turn that `command` asks of effector `e`, turning at `angular_velocity`, clamped
    /// to `limits` (and which of them that took); `Free` at `damping` without
    /// `COMMAND_ORIENTATION`.
    pub fn of(
        command: &Command,
        e: usize,
        angular_velocity: [f64; 3],
        limits: &Limits,
        damping: f64,
        dt: f64,
    ) -> (Turn, Clamped) {
        if command.flags & COMMAND_ORIENTATION == 0 {
            return (Turn::Free { damping }, Clamped::default());
        }
        let asked = command.effectors[e].angular_acceleration;
        let (a, why) = limits.clamp_angular(asked, angular_velocity, dt);
        (Turn::Commanded(a), why)
    }
}

/// One wrist: its orientation and angular velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Spin {
    /// `[x, y, z, w]`, world frame; `None` before the first period (then the script's).
    pub orientation: Option<[f64; 4]>,
    /// rad/s, world frame.
    pub angular_velocity: [f64; 3],
    /// A command has turned it: the script does not any more.
    pub commanded: bool,
}

impl Spin {
    /// One period of `dt` s: driven by `turn`, or following `script` (its orientation this
    /// period) while no command has turned it.
    pub fn step(&mut self, turn: Turn, script: [f64; 4], dt: f64) {
        let alpha = match turn {
            Turn::Commanded(alpha) => {
                self.commanded = true;
                alpha
            }
            Turn::Free { damping } if self.commanded => self.angular_velocity.map(|w| -damping * w),
            Turn::Free { .. } => {
                self.angular_velocity = match self.orientation {
                    Some(before) => angular_error(script, before).map(|e| e / dt),
                    None => [0.0; 3],
                };
                self.orientation = Some(script);
                return;
            }
        };
        let q = self.orientation.unwrap_or(script);
        for (w, a) in self.angular_velocity.iter_mut().zip(alpha) {
            *w += a * dt;
        }
        let half = self.angular_velocity.map(|w| w * dt / 2.0);
        // Renormalised each period: rounding would drift the norm over hours.
        self.orientation = Some(normalised(mul(exp(half), q)).unwrap_or(q));
    }
}

#[cfg(test)]
mod tests;
