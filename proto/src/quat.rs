//! Unit quaternions `[x, y, z, w]` (ROS's order) and rotation matrices (row-major): the pure
//! maths every side of a pose shares (the recorder, the reproducer's frames, joint-sim's
//! wrists). Allocates nothing.

/// How far from unit norm a quaternion may be (1 %) before it is refused rather than normalised.
pub const QUATERNION_TOLERANCE: f64 = 0.01;

/// The identity rotation.
pub const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// A quaternion `[x, y, z, w]` normalised, or `None` when it is not finite or more than
/// [`QUATERNION_TOLERANCE`] from unit norm. The zero quaternion means "not filled in" (as the C
/// header allows) and reads as the identity. Allocates nothing: the reproducer's loop calls it.
pub fn normalised(q: [f64; 4]) -> Option<[f64; 4]> {
    let norm = quaternion_norm(q);
    if norm == 0.0 {
        Some(IDENTITY)
    } else if norm.is_finite() && (norm - 1.0).abs() <= QUATERNION_TOLERANCE {
        Some(q.map(|v| v / norm))
    } else {
        None
    }
}

/// The Euclidean norm of `[x, y, z, w]`.
pub fn quaternion_norm(q: [f64; 4]) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// [`normalised`], with the reason for a refusal.
pub fn unit_quaternion(q: [f64; 4]) -> Result<[f64; 4], String> {
    normalised(q).ok_or_else(|| {
        format!(
            "the quaternion {q:?} has norm {:.4}, not 1 within {QUATERNION_TOLERANCE}",
            quaternion_norm(q)
        )
    })
}

/// Why a start orientation a user gives is refused; the message follows the field's name
/// (`--q0 has 3 numbers: ...`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GivenQuaternionError {
    #[error("has {0} numbers: a quaternion is x,y,z,w")]
    Length(usize),
    #[error("{q:?} has norm {norm:.4}: not a unit quaternion within {} %", QUATERNION_TOLERANCE * 100.0)]
    NotUnit { q: [f64; 4], norm: f64 },
}

/// A quaternion a user gives (`skill reproduce --q0`, a reproduce request's `q0`), as given:
/// four numbers within [`QUATERNION_TOLERANCE`] of unit norm. Unlike [`normalised`] the zero
/// quaternion is refused: from a user it is a mistake, not "not filled in".
pub fn given_quaternion(q: &[f64]) -> Result<[f64; 4], GivenQuaternionError> {
    let q = <[f64; 4]>::try_from(q).map_err(|_| GivenQuaternionError::Length(q.len()))?;
    let norm = quaternion_norm(q);
    if !(norm.is_finite() && (norm - 1.0).abs() <= QUATERNION_TOLERANCE) {
        return Err(GivenQuaternionError::NotUnit { q, norm });
    }
    Ok(q)
}

/// The rotation matrix (row-major) of a unit quaternion `[x, y, z, w]`.
pub fn rotation_matrix(q: [f64; 4]) -> [f64; 9] {
    let [x, y, z, w] = q;
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// The unit quaternion `[x, y, z, w]` of a rotation matrix (row-major), with `w >= 0`
/// (Shepperd's method: the largest of the four candidates is divided by, for accuracy).
pub fn quaternion_of(m: &[f64; 9]) -> [f64; 4] {
    let (m00, m01, m02, m10, m11, m12, m20, m21, m22) =
        (m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
    let trace = m00 + m11 + m22;
    let q = if trace > 0.0 {
        let s = 2.0 * (1.0 + trace).sqrt();
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4.0]
    } else if m00 > m11 && m00 > m22 {
        let s = 2.0 * (1.0 + m00 - m11 - m22).sqrt();
        [s / 4.0, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 > m22 {
        let s = 2.0 * (1.0 + m11 - m00 - m22).sqrt();
        [(m01 + m10) / s, s / 4.0, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = 2.0 * (1.0 + m22 - m00 - m11).sqrt();
        [(m02 + m20) / s, (m12 + m21) / s, s / 4.0, (m10 - m01) / s]
    };
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v / norm)
}

/// Spherical linear interpolation between unit quaternions, `s` in [0, 1], along the shorter arc.
pub fn slerp(a: [f64; 4], b: [f64; 4], s: f64) -> [f64; 4] {
    let mut dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    // q and -q are one rotation: go the short way.
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|v| -v)
    } else {
        b
    };
    let (wa, wb) = if dot > 1.0 - 1e-9 {
        // Nearly equal: the chord is the arc (and sin(theta) would vanish).
        (1.0 - s, s)
    } else {
        let theta = dot.acos();
        let sin = theta.sin();
        (((1.0 - s) * theta).sin() / sin, (s * theta).sin() / sin)
    };
    let q = [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i]);
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / norm)
}

/// The Hamilton product `a ⊗ b` of quaternions `[x, y, z, w]`.
pub fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// The conjugate, which is the inverse of a unit quaternion.
pub fn conjugate(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

/// `Exp(u) = (sin|u| u/|u|, cos|u|)` for u in R³ (docs/method.md, item 12): |u| is half the rotation
/// angle.
pub fn exp(u: [f64; 3]) -> [f64; 4] {
    let norm = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    if norm < 1e-300 {
        return IDENTITY;
    }
    let s = norm.sin() / norm;
    [s * u[0], s * u[1], s * u[2], norm.cos()]
}

/// The inverse of [`exp`], with `log(q) = log(-q)`: q is flipped first when w < 0, so the
/// result has |u| <= pi/2, the shorter way round.
pub fn log(q: [f64; 4]) -> [f64; 3] {
    let q = if q[3] < 0.0 { q.map(|v| -v) } else { q };
    let v = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    if v < 1e-300 {
        return [0.0; 3];
    }
    // atan2 keeps full precision near the identity, where acos(w) does not.
    let s = v.atan2(q[3]) / v;
    [s * q[0], s * q[1], s * q[2]]
}

/// `expmap(u, mu) = mu ⊗ Exp(u)`: a tangent vector at mu (body coordinates) to the sphere.
pub fn expmap(u: [f64; 3], mu: [f64; 4]) -> [f64; 4] {
    mul(mu, exp(u))
}

/// `logmap(x, mu) = Log(mu⁻¹ ⊗ x)`: x in the tangent space at mu (body coordinates).
pub fn logmap(x: [f64; 4], mu: [f64; 4]) -> [f64; 3] {
    log(mul(conjugate(mu), x))
}

/// `v` rotated by the unit quaternion `q`.
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let m = rotation_matrix(q);
    [0, 1, 2].map(|r| m[3 * r] * v[0] + m[3 * r + 1] * v[1] + m[3 * r + 2] * v[2])
}

/// `2 Log(target ⊗ q⁻¹)`: the rotation vector (world frame, radians) that turns q onto target
/// the shorter way; the orientation spring's error (docs/method.md, item 12).
pub fn angular_error(target: [f64; 4], q: [f64; 4]) -> [f64; 3] {
    log(mul(target, conjugate(q))).map(|v| 2.0 * v)
}

/// The parallel transport of tangent vectors from g to h (row-major 3 x 3, docs/method.md, item 12):
/// h is replaced by −h when g·h < 0, then `R(Exp(−v/2))` with `v = logmap(h, g)`. The closed
/// form of pbdlib's `transp`.
pub fn transport(g: [f64; 4], h: [f64; 4]) -> [f64; 9] {
    let dot: f64 = g.iter().zip(&h).map(|(a, b)| a * b).sum();
    let h = if dot < 0.0 { h.map(|v| -v) } else { h };
    let v = logmap(h, g);
    rotation_matrix(exp(v.map(|c| -0.5 * c)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_and_matrices_round_trip() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        for q in [
            IDENTITY,
            [h, 0.0, 0.0, h],
            [0.0, h, 0.0, h],
            [0.0, 0.0, h, h],
            [0.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.5, 0.5, 0.5, 0.5],
            [0.1, -0.3, 0.2, 0.927],
        ] {
            let q = unit_quaternion(q).unwrap();
            let back = quaternion_of(&rotation_matrix(q));
            let sign = if q[3] < 0.0 || (q[3] == 0.0 && back[0] * q[0] < 0.0) {
                -1.0
            } else {
                1.0
            };
            for i in 0..4 {
                assert!((back[i] - sign * q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
        // A quarter turn about z takes x to y.
        let m = rotation_matrix([0.0, 0.0, h, h]);
        assert!((m[3] - 1.0).abs() < 1e-12 && m[0].abs() < 1e-12);
    }

    #[test]
    fn slerp_halves_the_angle_and_takes_the_short_way() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let quarter_z = [0.0, 0.0, h, h];
        let mid = slerp(IDENTITY, quarter_z, 0.5);
        let eighth = (std::f64::consts::PI / 8.0).sin();
        assert!((mid[2] - eighth).abs() < 1e-12, "{mid:?}");
        // -q is the same rotation: the midpoint is the same.
        let mid2 = slerp(IDENTITY, quarter_z.map(|v| -v), 0.5);
        for i in 0..4 {
            assert!((mid[i] - mid2[i]).abs() < 1e-12);
        }
        assert_eq!(slerp(quarter_z, quarter_z, 0.3), quarter_z);
    }

    /// pbdlib's `transp(g, h)` as it is written, with quaternions `[w, x, y, z]`:
    /// `Eᵀ L(h)ᵀ R_par L(g) E`, `R_par = I − sin(m) g uᵀ − (1 − cos m) u uᵀ`.
    fn pbdlib_transp(g: [f64; 4], h: [f64; 4]) -> [f64; 9] {
        let wxyz = |q: [f64; 4]| [q[3], q[0], q[1], q[2]];
        let (gw, hw) = (wxyz(g), wxyz(h));
        let left = |q: [f64; 4]| {
            let [w, x, y, z] = q;
            [[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]]
        };
        let (lg, lh) = (left(gw), left(hw));
        let l = logmap(h, g);
        let lv = [0.0, l[0], l[1], l[2]];
        let vm: [f64; 4] = [0, 1, 2, 3].map(|r| (0..4).map(|c| lg[r][c] * lv[c]).sum());
        let m = vm.iter().map(|v| v * v).sum::<f64>().sqrt();
        if m < 1e-10 {
            return rotation_matrix(IDENTITY);
        }
        let u = vm.map(|v| v / m);
        let mut rpar = [[0.0; 4]; 4];
        for r in 0..4 {
            for c in 0..4 {
                let id = if r == c { 1.0 } else { 0.0 };
                rpar[r][c] = id - m.sin() * gw[r] * u[c] - (1.0 - m.cos()) * u[r] * u[c];
            }
        }
        let mut out = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                // (L(h)ᵀ R_par L(g))[r+1][c+1]
                let mut acc = 0.0;
                for a in 0..4 {
                    for b in 0..4 {
                        acc += lh[a][r + 1] * rpar[a][b] * lg[b][c + 1];
                    }
                }
                out[3 * r + c] = acc;
            }
        }
        out
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    fn some_quaternions() -> Vec<[f64; 4]> {
        let mut rng = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        (0..40)
            .map(|_| {
                let q = [next(), next(), next(), next()];
                let n = quaternion_norm(q);
                q.map(|v| v / n)
            })
            .collect()
    }

    #[test]
    fn exp_and_log_are_inverse_and_log_ignores_the_sign() {
        for q in some_quaternions() {
            let u = log(q);
            assert!(
                u.iter().map(|v| v * v).sum::<f64>().sqrt() <= std::f64::consts::FRAC_PI_2 + 1e-15
            );
            let back = exp(u);
            let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
            assert!(
                close(&back, &q.map(|v| sign * v), 1e-14),
                "{q:?} -> {back:?}"
            );
            assert!(close(&log(q.map(|v| -v)), &u, 1e-15));
        }
        // Exp's |u| is half the angle: u = (pi/4) z is a quarter turn about z.
        let quarter = exp([0.0, 0.0, std::f64::consts::FRAC_PI_4]);
        assert!(close(
            &rotate(quarter, [1.0, 0.0, 0.0]),
            &[0.0, 1.0, 0.0],
            1e-15
        ));
        assert_eq!(log(IDENTITY), [0.0; 3]);
    }

    #[test]
    fn expmap_and_logmap_are_inverse_in_body_coordinates() {
        let qs = some_quaternions();
        for w in qs.windows(2) {
            let (x, mu) = (w[0], w[1]);
            let u = logmap(x, mu);
            let back = expmap(u, mu);
            let dot: f64 = back.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-14, "{x:?} {mu:?}");
            // Body coordinates: mu ⊗ Exp(u) = x, so Exp(u) = mu⁻¹ ⊗ x.
            assert!(close(&u, &log(mul(conjugate(mu), x)), 1e-15));
            // The world-frame error turns q onto the target.
            let e = angular_error(x, mu);
            let turned = mul(exp(e.map(|v| 0.5 * v)), mu);
            let dot: f64 = turned.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn transport_is_pbdlibs_transp_in_closed_form() {
        let qs = some_quaternions();
        let mut compared = 0;
        for w in qs.windows(2) {
            let (g, mut h) = (w[0], w[1]);
            // pbdlib's formula assumes g·h >= 0 (it has no flip of its own).
            if g.iter().zip(&h).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                h = h.map(|v| -v);
            }
            let ours = transport(g, h);
            assert!(close(&ours, &pbdlib_transp(g, h), 1e-13), "{g:?} {h:?}");
            // −h is the same point: the same transport.
            assert!(close(&transport(g, h.map(|v| -v)), &ours, 1e-15));
            compared += 1;
        }
        assert!(compared > 30);
        assert_eq!(transport(IDENTITY, IDENTITY), rotation_matrix(IDENTITY));
    }
}
