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
}
