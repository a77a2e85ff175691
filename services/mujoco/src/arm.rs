//! The control law of one arm for one period, from its `Drive`, on fixed-size matrices (no
//! allocation). The arm's dynamics come from the controller's own (nominal) model: the joint
//! space inertia `M`, the Coriolis, centrifugal and gravity torques and the joints' own
//! damping, `bias` (MuJoCo's `qfrc_bias - qfrc_passive`), the hand site's Jacobian `J` (rows:
//! linear, then angular).
//!
//! - **Commanded** (an acceleration `a`, m/s^2, already within the Cartesian limits):
//!   `tau = Jp^T F + (Jr N)^T m + N6^T tau_posture + bias`, with `F = Lambda (a - dJp dq)`: the
//!   operational-space inertia of the hand's position `Lambda = (Jp M^-1 Jp^T)^-1` (Khatib,
//!   damped near singularities: [`operational_inertia`]) realises the commanded acceleration
//!   through the arm's own inertia. In that task's dynamically consistent nullspace
//!   `N = I - M^-1 Jp^T Lambda Jp` (four joints' worth of freedom) act the wrist's
//!   rotational spring, the moment `m = Lambda_r (k_r e - d_r w)` on the wrist's Jacobian in
//!   that nullspace, `Jr N` (`Lambda_r = (Jr N M^-1 N^T Jr^T)^-1` the rotational inertia the
//!   wrist has there; `k_r` [`ROT_STIFFNESS`], `d_r` [`ROT_DAMPING`]; `e` the rotation vector
//!   to the wrist target, `w` the hand's angular velocity), which never disturbs the hand's
//!   position, and a joint spring to the start posture, itself in the nullspace of the whole
//!   hand's task (position and rotation, with its 6 x 6 operational inertia), so that it
//!   disturbs neither, `tau_posture = M (k_n (q0 - q) - d_n dq)`. `dJp dq` is `Jp`'s change over the last
//!   period times `dq`.
//!   Last, each joint faster than [`VELOCITY_DAMPING_ONSET`] of its velocity limit is
//!   damped, on the joint torques themselves (its own inertia `M_ii` times
//!   [`VELOCITY_DAMPING`] per rad/s beyond it): a soft velocity limit that the task cannot
//!   override.
//! - **Commanded with an orientation** (the command's angular acceleration `alpha`, rad/s^2,
//!   world frame, already within the rotational limits: `Turn::Commanded`): the 6-D version,
//!   the hand's position and rotation one task, `tau = J^T F6 + N6^T tau_posture + bias` with
//!   `F6 = Lambda6 ([a; alpha] - dJ dq)` and `Lambda6 = (J M^-1 J^T)^-1` (damped as
//!   `Lambda`), so that the rotational part of the operational-space inertia realises the
//!   commanded angular acceleration; no wrist spring (the command is the orientation's
//!   spring), the posture and the joint-limit avoidance in the whole hand's nullspace. Once
//!   an orientation was commanded, the wrist spring of a command without one holds the
//!   orientation the hand had at the last such period instead of the wrist target (as
//!   joint-sim's wrists stay where a skill turned them, `skillspring_joint_sim::spin`).
//! - **Apparent mass** (`--apparent-mass KG`, off by default): the force also shapes the
//!   hand's response to external forces, `F = Lambda (a - dJp dq) + (Lambda / m_d - I) F_ext`,
//!   so that a push moves the hand as it would a point mass `m_d` (joint-sim's) rather than
//!   the arm's own `Lambda`. `F_ext` is estimated, as Franka's FCI does from its joint torque
//!   sensors, from the joint torque residual of the controller's own model,
//!   `tau_ext = M ddq + bias - tau` (`ddq` over the last period, `tau` the torque applied
//!   then), taken to the hand with the dynamically consistent inverse, `Jbar^T tau_ext`, and
//!   low-passed ([`EXTERNAL_FILTER`]); it never reads the simulation's applied forces.
//! - **Hold** (watchdog, `COMMAND_HOLD`, start-up, a faulted plant): gravity compensation and
//!   a critically damped joint spring to where the hold began,
//!   `tau = bias + M (D^2 (q_h - q) - 2 D dq)`, `D` the hold damping (1/s) as the spring's
//!   natural frequency: each joint comes to rest within about `1/D` s (as a point mass held by
//!   joint-sim would), and the spring keeps a hand whose load the model does not know (a
//!   payload) from sagging: `M D^2` is 400 kg m^2/s^2 times the joint's inertia at the default
//!   D = 20/s, about Franka's joint impedance examples' stiffness.
//! - **Teach** (`--teach`, also a `Hold`): gravity compensation and light damping only,
//!   `tau = bias - c M dq`, so pushes move the arm.
//!
//! - **Switching** between the two (the first command after a hold, a hold after commands):
//!   bumpless. The torque the arm got last period minus the new law's is added to the new
//!   law and faded out linearly over [`SWITCH_TIME`], or longer if that difference is large
//!   (at most [`SWITCH_RATE`]), so that the motors' torque changes within the rate limit
//!   instead of stepping by the laws' difference: a few Nm at the clap's first command and at
//!   its end, over the 1 Nm a period the rate limit allows; tens of Nm when the loop holds
//!   the periods it overslept (`skillspring_joint_sim::control::integrate`) with the arm at
//!   speed, where the hold's damping differs most from the command.
//!
//! Then the limits, each counted when it clamps: joint velocity limits and braking before the
//! joint position limits (a joint's speed towards its stop at most `sqrt(2 b d)`, `d` the
//! distance left before a margin), as a window on each joint's acceleration that brings its
//! speed back within them over [`LIMIT_TIME`] (the torque recomputed through all of `M`, so
//! the other joints keep their accelerations); then the torque limits, and last the torque
//! rate (1000 Nm/s per joint, libfranka's `kMaxTorqueRate`).

use nalgebra::{SMatrix, SVector, Vector3};

use crate::scene::{JOINTS, JOINT_RANGES, TORQUE_LIMITS, VELOCITY_LIMITS};
use skillspring_joint_sim::limits::Clamped;
use skillspring_joint_sim::plant::Drive;
use skillspring_joint_sim::spin::Turn;
use skillspring_proto::quat::angular_error;

pub type Mat7 = SMatrix<f64, JOINTS, JOINTS>;
pub type Vec7 = SVector<f64, JOINTS>;
pub type Jac = SMatrix<f64, 6, JOINTS>;
pub type Vec6 = SVector<f64, 6>;

/// The wrist's rotational spring as an angular acceleration per radian (1/s^2) and its
/// damping (1/s): critically damped at 10 rad/s. Through the wrist's rotational inertia in
/// the position task's nullspace (0.1-0.6 kg m^2 at the clap's postures) that is 10-60 Nm/rad,
/// Franka's Cartesian impedance example's 10 Nm/rad at the least: softer, the measured
/// orientations drift from the wrist script, and the clap's other-hand frames with them.
pub const ROT_STIFFNESS: f64 = 100.0;
pub const ROT_DAMPING: f64 = 20.0;
/// The posture spring in the nullspace (1/s^2) and its damping (1/s).
pub const POSTURE_STIFFNESS: f64 = 25.0;
pub const POSTURE_DAMPING: f64 = 10.0;
/// The damping of `Jp M^-1 Jp^T`'s inverse near singularities (its eigenvalues' unit: 1/kg):
/// [`operational_inertia`].
pub const LAMBDA_DAMPING: f64 = 0.02;
/// The same for the posture's nullspace ([`operational_inertia6`]).
pub const NULLSPACE_DAMPING: f64 = 1e-3;
/// libfranka's kMaxTorqueRate (Nm/s).
pub const MAX_TORQUE_RATE: f64 = 1000.0;
/// Braking before a joint's position limit: deceleration (rad/s^2) and the margin kept (rad).
pub const JOINT_BRAKING: f64 = 5.0;
pub const JOINT_MARGIN: f64 = 0.05;
/// The joint ranges the controller keeps to: the model's, but for the elbow (joint 4), which
/// it never straightens beyond 20 degrees: at full stretch the hand cannot be drawn back
/// towards the shoulder (the arm's radial singularity), and an arm stretched at a target near
/// its base stays stuck there.
pub const CONTROL_RANGES: [[f64; 2]; JOINTS] = {
    let mut r = JOINT_RANGES;
    r[3][1] = -0.35;
    r
};
/// Joint-limit avoidance in the position task's nullspace: within this of a limit of
/// [`CONTROL_RANGES`] (rad), a joint is pushed back at this acceleration per radian inside
/// (1/s^2), damped (1/s).
pub const AVOID_ZONE: f64 = 0.3;
pub const AVOID_STIFFNESS: f64 = 400.0;
pub const AVOID_DAMPING: f64 = 20.0;
/// Commanded joints faster than this fraction of their velocity limit are damped, this much
/// per rad/s beyond it (1/s): the velocity window alone let the tracking's fast switches spin
/// joints 1 and 3 (about one axis where joint 2 is near 0, so that their opposite turns do
/// not move the hand) to 4-8 times their limit, past their torque limits, and the arm thrashed
/// for seconds. Franka's own reflex stops an arm at the limit; this keeps it below.
pub const VELOCITY_DAMPING_ONSET: f64 = 0.7;
pub const VELOCITY_DAMPING: f64 = 50.0;
/// The fade from one law's torque to the other's when the drive switches between commanded
/// and held (s).
pub const SWITCH_TIME: f64 = 0.02;
/// The fastest a switch's fade changes a joint's torque (Nm/s): half the rate limit, the
/// other half left to the new law's own change.
pub const SWITCH_RATE: f64 = MAX_TORQUE_RATE / 2.0;
/// The time constant of the external force estimate's low-pass (s).
pub const EXTERNAL_FILTER: f64 = 0.01;
/// How fast a joint beyond its velocity window is brought back into it (s).
pub const LIMIT_TIME: f64 = 0.01;

/// One arm's dynamics and state this period, from the nominal model.
#[derive(Debug, Clone, Copy)]
pub struct ArmModel {
    pub q: Vec7,
    pub dq: Vec7,
    pub mass: Mat7,
    pub bias: Vec7,
    pub jac: Jac,
    /// The hand's orientation (x, y, z, w).
    pub orientation: [f64; 4],
}

/// What one arm's controller keeps between periods, and its figures.
#[derive(Debug, Clone, Copy)]
pub struct ArmControl {
    /// The nullspace posture (the start posture).
    pub posture: Vec7,
    /// Teach mode: holds are gravity compensation and light damping only.
    pub teach: bool,
    /// The hand's apparent mass to external forces (kg); `None`: `Lambda`'s own.
    pub apparent_mass: Option<f64>,
    /// The external force at the hand, estimated (N), and last period's joint velocities.
    external: Vector3<f64>,
    previous_dq: Option<Vec7>,
    /// The torque applied last period (the rate limit's reference).
    pub previous: Vec7,
    /// Where the current hold began; `None` while commanded.
    anchor: Option<Vec7>,
    /// Last period's Jacobian (for `dJ dq`).
    previous_jac: Option<Jac>,
    /// Whether last period was commanded (a switch fades, [`SWITCH_TIME`]).
    was_commanded: bool,
    /// The hand's orientation at the last period that commanded one: the wrist spring's
    /// target from then on.
    turned: Option<[f64; 4]>,
    /// The torque to fade out since the last switch, the fade's duration and the time left
    /// of it (s).
    switch_offset: Vec7,
    switch_time: f64,
    switch_left: f64,
    pub figures: ArmFigures,
}

/// The figures the statistics report per arm.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ArmFigures {
    /// The largest |tau| / tau_max over joints and periods.
    pub max_torque_ratio: f64,
    /// Nm/s.
    pub max_torque_rate: f64,
    /// The smallest distance of any joint from its range's ends (rad).
    pub min_joint_limit_margin_rad: f64,
    pub limited_torque: u64,
    pub limited_torque_rate: u64,
    pub limited_joint_position: u64,
    pub limited_joint_velocity: u64,
    /// Commanded periods with a joint damped for its speed ([`VELOCITY_DAMPING_ONSET`]): part
    /// of the law, as the joint-limit avoidance is, not a clamp.
    pub velocity_damped: u64,
}

impl ArmControl {
    /// An arm at rest at `posture` whose motors give `tau` now (gravity compensation: so that
    /// the rate limit does not let it sag at start-up).
    pub fn new(posture: Vec7, tau: Vec7, teach: bool) -> Self {
        ArmControl {
            posture,
            teach,
            apparent_mass: None,
            external: Vector3::zeros(),
            previous_dq: None,
            previous: tau,
            anchor: None,
            previous_jac: None,
            was_commanded: false,
            turned: None,
            switch_offset: Vec7::zeros(),
            switch_time: SWITCH_TIME,
            switch_left: 0.0,
            figures: ArmFigures {
                min_joint_limit_margin_rad: f64::INFINITY,
                ..Default::default()
            },
        }
    }

    /// The joint torques for this period and the limits that clamped them: `drive` for the
    /// hand's position, `turn` for its rotation (read while commanded), `wrist` the wrist
    /// spring's target when no rotation is commanded.
    pub fn torque(
        &mut self,
        arm: &ArmModel,
        drive: Drive,
        turn: Turn,
        wrist: [f64; 4],
        dt: f64,
    ) -> (Vec7, Clamped) {
        let m_inv = arm
            .mass
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(Mat7::identity);
        let dj = match self.previous_jac {
            Some(previous) => (arm.jac - previous) / dt,
            None => Jac::zeros(),
        };
        self.previous_jac = Some(arm.jac);
        if self.apparent_mass.is_some() {
            self.estimate_external(arm, &m_inv, dt);
        }
        let law = match drive {
            Drive::Commanded(a) => {
                self.anchor = None;
                let fast = (0..JOINTS)
                    .any(|i| arm.dq[i].abs() > VELOCITY_DAMPING_ONSET * VELOCITY_LIMITS[i]);
                self.figures.velocity_damped += fast as u64;
                match turn {
                    Turn::Commanded(alpha) => {
                        self.turned = Some(arm.orientation);
                        let wanted = Vec6::new(a[0], a[1], a[2], alpha[0], alpha[1], alpha[2]);
                        self.commanded6(arm, &m_inv, &dj, wanted)
                    }
                    Turn::Free { .. } => {
                        let wrist = self.turned.unwrap_or(wrist);
                        self.commanded(arm, &m_inv, &dj, a, wrist)
                    }
                }
            }
            Drive::Hold { damping } if self.teach => {
                self.anchor = None;
                arm.bias - arm.mass * arm.dq * damping
            }
            Drive::Hold { damping } => {
                let anchor = *self.anchor.get_or_insert(arm.q);
                // Critically damped at the natural frequency D.
                let (k, c) = (damping * damping, 2.0 * damping);
                arm.bias + arm.mass * ((anchor - arm.q) * k - arm.dq * c)
            }
        };
        let commanded = matches!(drive, Drive::Commanded(_));
        if commanded != self.was_commanded {
            self.was_commanded = commanded;
            self.switch_offset = self.previous - law;
            self.switch_time = SWITCH_TIME.max(self.switch_offset.amax() / SWITCH_RATE);
            self.switch_left = self.switch_time;
        }
        let tau = if self.switch_left > 0.0 {
            let tau = law + self.switch_offset * (self.switch_left / self.switch_time);
            self.switch_left -= dt;
            tau
        } else {
            law
        };
        self.limit(arm, &m_inv, tau, dt)
    }

    fn commanded(
        &self,
        arm: &ArmModel,
        m_inv: &Mat7,
        dj: &Jac,
        a: [f64; 3],
        wrist: [f64; 4],
    ) -> Vec7 {
        let jp = arm.jac.fixed_rows::<3>(0).into_owned();
        let jr = arm.jac.fixed_rows::<3>(3).into_owned();
        let lambda = operational_inertia(&(jp * m_inv * jp.transpose()));
        let djdq = dj.fixed_rows::<3>(0) * arm.dq;
        let mut force = lambda * (Vector3::from(a) - djdq);
        if let Some(m_d) = self.apparent_mass {
            force += (lambda / m_d - SMatrix::<f64, 3, 3>::identity()) * self.external;
        }
        // The position task's dynamically consistent nullspace, N = I - Jbar Jp with
        // Jbar = M^-1 Jp^T Lambda, and the wrist's Jacobian within it.
        let jbar = m_inv * jp.transpose() * lambda;
        let n = Mat7::identity() - jbar * jp;
        let jr_n = jr * n;
        // The wrist's spring through the rotational inertia the wrist has there: critically
        // damped as it is moved.
        let e = Vector3::from(angular_error(wrist, arm.orientation));
        let turn = e * ROT_STIFFNESS - jr * arm.dq * ROT_DAMPING;
        let moment = operational_inertia(&(jr_n * m_inv * jr_n.transpose())) * turn;
        // The posture in the nullspace of the whole hand (position and wrist): it never
        // turns the wrist away from its target either.
        let posture = in_hand_nullspace(arm, m_inv, self.posture_torque(arm));
        // Away from the joints' limits, with the wrist's freedom (the position first).
        let avoid = arm.mass * limit_repulsion(&arm.q, &arm.dq);
        let avoid = avoid - jp.transpose() * (jbar.transpose() * avoid);
        jp.transpose() * force + jr_n.transpose() * moment + avoid + posture + brake(arm) + arm.bias
    }

    /// The 6-D law (the module's doc): the hand's acceleration and angular acceleration
    /// (`wanted`, linear then angular) through the whole hand's operational-space inertia.
    fn commanded6(&self, arm: &ArmModel, m_inv: &Mat7, dj: &Jac, wanted: Vec6) -> Vec7 {
        let j = &arm.jac;
        let lambda = damped_inverse6(&(j * m_inv * j.transpose()), LAMBDA_DAMPING);
        let mut force = lambda * (wanted - dj * arm.dq);
        if let Some(m_d) = self.apparent_mass {
            let jp = j.fixed_rows::<3>(0).into_owned();
            let lambda_p = operational_inertia(&(jp * m_inv * jp.transpose()));
            let shaped = (lambda_p / m_d - SMatrix::<f64, 3, 3>::identity()) * self.external;
            let mut linear = force.fixed_rows_mut::<3>(0);
            linear += shaped;
        }
        // The posture and the joint-limit avoidance in the whole hand's nullspace.
        let avoid = arm.mass * limit_repulsion(&arm.q, &arm.dq);
        let free = in_hand_nullspace(arm, m_inv, self.posture_torque(arm) + avoid);
        j.transpose() * force + free + brake(arm) + arm.bias
    }

    /// The joint spring to the start posture.
    fn posture_torque(&self, arm: &ArmModel) -> Vec7 {
        arm.mass * ((self.posture - arm.q) * POSTURE_STIFFNESS - arm.dq * POSTURE_DAMPING)
    }

    /// The external force at the hand from the joint torque residual over the last period
    /// (the module's doc), low-passed.
    fn estimate_external(&mut self, arm: &ArmModel, m_inv: &Mat7, dt: f64) {
        let Some(previous_dq) = self.previous_dq.replace(arm.dq) else {
            return;
        };
        let residual = arm.mass * (arm.dq - previous_dq) / dt + arm.bias - self.previous;
        let jp = arm.jac.fixed_rows::<3>(0).into_owned();
        let lambda = operational_inertia(&(jp * m_inv * jp.transpose()));
        let at_hand = lambda * jp * m_inv * residual;
        if at_hand.iter().all(|f| f.is_finite()) {
            self.external += (at_hand - self.external) * (dt / (EXTERNAL_FILTER + dt));
        }
    }

    /// The joint limits, the torque limits and the torque rate, in that order (the rate last:
    /// it is what the motors can do from last period's torque).
    fn limit(&mut self, arm: &ArmModel, m_inv: &Mat7, mut tau: Vec7, dt: f64) -> (Vec7, Clamped) {
        let mut why = Clamped::default();
        // In joint accelerations: each joint's window, then the torque that gives the clipped
        // accelerations (through all of M: the joints within their windows keep theirs).
        let accel = m_inv * (tau - arm.bias);
        let mut clipped = accel;
        for i in 0..JOINTS {
            let [lo, hi] = CONTROL_RANGES[i];
            let (q, dq) = (arm.q[i], arm.dq[i]);
            let braking = |d: f64| (2.0 * JOINT_BRAKING * (d - JOINT_MARGIN).max(0.0)).sqrt();
            let v = VELOCITY_LIMITS[i];
            let (up, down) = (braking(hi - q).min(v), braking(q - lo).min(v));
            // Back within the window over LIMIT_TIME, not in one period: smooth torques.
            let (most, least) = ((up - dq) / LIMIT_TIME, (-down - dq) / LIMIT_TIME);
            let mut hit = |bound: f64| {
                if bound < v {
                    why.joint_position = true;
                } else {
                    why.joint_velocity = true;
                }
            };
            if accel[i] > most && dq + accel[i] * dt > up {
                clipped[i] = most;
                hit(up);
            } else if accel[i] < least && dq + accel[i] * dt < -down {
                clipped[i] = least;
                hit(down);
            }
        }
        if clipped != accel {
            tau = arm.bias + arm.mass * clipped;
        }
        let step = MAX_TORQUE_RATE * dt;
        for i in 0..JOINTS {
            let limit = TORQUE_LIMITS[i];
            if tau[i].abs() > limit {
                tau[i] = tau[i].clamp(-limit, limit);
                why.torque = true;
            }
            let change = tau[i] - self.previous[i];
            if change.abs() > step {
                tau[i] = self.previous[i] + change.clamp(-step, step);
                why.torque_rate = true;
            }
        }
        self.record(arm, &tau, dt, why);
        self.previous = tau;
        (tau, why)
    }

    fn record(&mut self, arm: &ArmModel, tau: &Vec7, dt: f64, why: Clamped) {
        let f = &mut self.figures;
        for i in 0..JOINTS {
            f.max_torque_ratio = f.max_torque_ratio.max(tau[i].abs() / TORQUE_LIMITS[i]);
            f.max_torque_rate = f
                .max_torque_rate
                .max((tau[i] - self.previous[i]).abs() / dt);
            let [lo, hi] = JOINT_RANGES[i];
            f.min_joint_limit_margin_rad = f
                .min_joint_limit_margin_rad
                .min(arm.q[i] - lo)
                .min(hi - arm.q[i]);
        }
        f.limited_torque += why.torque as u64;
        f.limited_torque_rate += why.torque_rate as u64;
        f.limited_joint_position += why.joint_position as u64;
        f.limited_joint_velocity += why.joint_velocity as u64;
    }
}

/// `Lambda = (Jp M^-1 Jp^T)^-1`, damped near singularities: each eigenvalue `s` of
/// `Jp M^-1 Jp^T` inverted as `s / (s^2 + LAMBDA_DAMPING^2)` (at most `1 / (2 LAMBDA_DAMPING)`).
pub fn operational_inertia(lambda_inv: &SMatrix<f64, 3, 3>) -> SMatrix<f64, 3, 3> {
    let eigen = nalgebra::SymmetricEigen::new(*lambda_inv);
    let d2 = LAMBDA_DAMPING * LAMBDA_DAMPING;
    let inverted = eigen.eigenvalues.map(|s| s.max(0.0) / (s * s + d2));
    eigen.eigenvectors
        * SMatrix::<f64, 3, 3>::from_diagonal(&inverted)
        * eigen.eigenvectors.transpose()
}

/// `tau` projected into the dynamically consistent nullspace of the whole hand's task
/// (position and rotation), `tau - J^T Jbar6^T tau`.
fn in_hand_nullspace(arm: &ArmModel, m_inv: &Mat7, tau: Vec7) -> Vec7 {
    let j = &arm.jac;
    let jbar6 = m_inv * j.transpose() * operational_inertia6(&(j * m_inv * j.transpose()));
    tau - j.transpose() * (jbar6.transpose() * tau)
}

/// Joints near their speed limit damped, on the joint torques themselves (not in the
/// nullspace): that overrides the task where it, or its nullspace, spins a joint. Each joint
/// by its own inertia, as a damper at the joint would (through all of M, keeping the other
/// joints' accelerations, it took their torques to their limits 10 times as often in the
/// tracking).
fn brake(arm: &ArmModel) -> Vec7 {
    Vec7::from_fn(|i, _| arm.mass[(i, i)]).component_mul(&velocity_damping(&arm.dq))
}

/// Each joint's acceleration away from a limit it is within [`AVOID_ZONE`] of: a spring from
/// the zone's edge ([`AVOID_STIFFNESS`]), damped while moving towards the limit.
fn limit_repulsion(q: &Vec7, dq: &Vec7) -> Vec7 {
    Vec7::from_fn(|i, _| {
        let [lo, hi] = CONTROL_RANGES[i];
        let (below, above) = (q[i] - lo, hi - q[i]);
        if below < AVOID_ZONE {
            AVOID_STIFFNESS * (AVOID_ZONE - below) - AVOID_DAMPING * dq[i].min(0.0)
        } else if above < AVOID_ZONE {
            -AVOID_STIFFNESS * (AVOID_ZONE - above) - AVOID_DAMPING * dq[i].max(0.0)
        } else {
            0.0
        }
    })
}

/// Each joint's deceleration when it moves faster than [`VELOCITY_DAMPING_ONSET`] of its
/// velocity limit: [`VELOCITY_DAMPING`] times the excess, against the motion.
fn velocity_damping(dq: &Vec7) -> Vec7 {
    Vec7::from_fn(|i, _| {
        let excess = dq[i].abs() - VELOCITY_DAMPING_ONSET * VELOCITY_LIMITS[i];
        if excess > 0.0 {
            -VELOCITY_DAMPING * excess * dq[i].signum()
        } else {
            0.0
        }
    })
}

/// [`operational_inertia`] of the whole hand (position and rotation, 6 x 6), for the
/// posture's nullspace only: damped less ([`NULLSPACE_DAMPING`]), so that the posture leaks
/// into neither the hand's position nor its wrist.
pub fn operational_inertia6(lambda_inv: &SMatrix<f64, 6, 6>) -> SMatrix<f64, 6, 6> {
    damped_inverse6(lambda_inv, NULLSPACE_DAMPING)
}

/// `lambda_inv`'s inverse, each eigenvalue `s` inverted as `s / (s^2 + damping^2)`.
fn damped_inverse6(lambda_inv: &SMatrix<f64, 6, 6>, damping: f64) -> SMatrix<f64, 6, 6> {
    let eigen = nalgebra::SymmetricEigen::new(*lambda_inv);
    let d2 = damping * damping;
    let inverted = eigen.eigenvalues.map(|s| s.max(0.0) / (s * s + d2));
    eigen.eigenvectors
        * SMatrix::<f64, 6, 6>::from_diagonal(&inverted)
        * eigen.eigenvectors.transpose()
}
