//! Small vector, rotation and angle helpers of the environment (gymnasium-robotics'
//! conventions: row-major matrices, (w, x, y, z) quaternions).

pub(crate) fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// (3 × nv, row-major) Jacobian times qvel.
pub(crate) fn mat_vec(jac: &[f64], qvel: &[f64]) -> [f64; 3] {
    let nv = qvel.len();
    std::array::from_fn(|r| {
        jac[r * nv..(r + 1) * nv]
            .iter()
            .zip(qvel)
            .map(|(j, v)| j * v)
            .sum()
    })
}

/// gymnasium-robotics' `rotations.mat2euler` for one row-major 3 × 3 matrix.
pub fn mat2euler(m: &[f64; 9]) -> [f64; 3] {
    let eps4 = f64::EPSILON * 4.0;
    let at = |r: usize, c: usize| m[r * 3 + c];
    let cy = (at(2, 2) * at(2, 2) + at(1, 2) * at(1, 2)).sqrt();
    if cy > eps4 {
        [
            -at(1, 2).atan2(at(2, 2)),
            -(-at(0, 2)).atan2(cy),
            -at(0, 1).atan2(at(0, 0)),
        ]
    } else {
        [0.0, -(-at(0, 2)).atan2(cy), -(-at(1, 0)).atan2(at(1, 1))]
    }
}

/// Reduces an angle by a rotational symmetry of `period` into (−period/2, period/2]: the
/// smallest turn that aligns the gripper with an equivalent face of the block.
pub fn fold_yaw(a: f64, period: f64) -> f64 {
    let r = a.rem_euclid(period);
    if r > period / 2.0 { r - period } else { r }
}

/// Rotation by `yaw` about the world z axis, as a (w, x, y, z) quaternion.
pub(crate) fn yaw_quat(yaw: f64) -> [f64; 4] {
    [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

/// Hamilton product a ⊗ b of (w, x, y, z) quaternions.
pub(crate) fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mat2euler_of_a_pure_yaw_is_the_yaw() {
        let y: f64 = 0.7;
        let m = [y.cos(), -y.sin(), 0.0, y.sin(), y.cos(), 0.0, 0.0, 0.0, 1.0];
        let e = mat2euler(&m);
        assert!(
            (e[2] - y).abs() < 1e-12 && e[0].abs() < 1e-12 && e[1].abs() < 1e-12,
            "{e:?}"
        );
    }

    #[test]
    fn yaw_quat_composes_like_rotation_about_z() {
        let q = quat_mul(&yaw_quat(0.3), &yaw_quat(0.4));
        let r = yaw_quat(0.7);
        for k in 0..4 {
            assert!((q[k] - r[k]).abs() < 1e-12);
        }
    }
}
