//! PiPER forward kinematics and the Cartesian workspace limit.
//!
//! The arm's kinematics are those of AgileX's `piper_sdk` 0.6.2 (`piper_sdk/kinematics/piper_fk.py`,
//! `C_PiperForwardKinematics`): modified (Craig) Denavit-Hartenberg parameters, link `i` transformed
//! by `T_i = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i + offset_i) TransZ(d_i)`:
//!
//! | joint | alpha (rad) | a (mm) | d (mm) | theta offset (deg), default / [`DhVariant::Legacy`] |
//! |---|---|---|---|---|
//! | J1 | 0 | 0 | 123 | 0 |
//! | J2 | -pi/2 | 0 | 0 | -172.22 / -174.22 |
//! | J3 | 0 | 285.03 | 0 | -102.78 / -100.78 |
//! | J4 | pi/2 | -21.98 | 250.75 | 0 |
//! | J5 | -pi/2 | 0 | 0 | 0 |
//! | J6 | pi/2 | 0 | 91 | 0 |
//!
//! The default is the SDK's default (`dh_is_offset = 0x01`, "J2 and J3 offset by 2 degrees", the
//! firmware since V1.5-2); [`DhVariant::Legacy`] is `dh_is_offset = 0x00`. At zero joint angles the
//! flange (link 6) is at (56.128, 0, 213.266) mm with RPY (0, 85, 0) degrees. The end pose is the
//! flange in the base frame, position in mm and the SDK's Euler angles in degrees
//! ([`EndPoseF64::rpy_deg`]: `R = Rz(rz) Ry(ry) Rx(rx)`, with its handling of `|ry| = 90`), the
//! convention of the arm's own end-pose feedback 0x2A2-0x2A4. `tests/kinematics.rs` checks every
//! link of 400+ configurations against `piper_sdk`'s own `CalFK` to 1e-6 (mm and degrees).
//!
//! # Which linear algebra crate, and why
//!
//! * **nalgebra** (used here): fixed-size `Matrix4<f64>` / `Isometry3<f64>` on the stack (no
//!   allocation, so the check can run inside the executor's tick), `f64` throughout (the cross-check
//!   against the SDK's double-precision Python is to 1e-6 mm; `f32` would leave about 1e-4 mm at a
//!   600 mm reach), and the rigid-body types ([`Isometry3`], [`Translation3`], rotation matrices) a
//!   robot's frames are. It also builds `no_std`, should the check move to firmware.
//! * **glam** is left out: its strength is SIMD `f32` vectors and matrices for graphics; its `f64`
//!   types (`DMat4`) are scalar code, so it would buy nothing over nalgebra for five 4x4 products per
//!   tick (well under a microsecond either way; `benches` are not needed to see that), and a second
//!   math crate for the same 4x4 matrices would only add a dependency.
//! * **faer** is left out: it is for large, dynamically sized dense linear algebra (the core uses it
//!   as a matrix backend for the corrector MLP); its matrices live on the heap and its fixed
//!   overheads dwarf a 4x4 product. Nothing here is large.

use core::f64::consts::PI;
use core::fmt;

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion};

/// Which of `piper_sdk`'s two DH tables (its `dh_is_offset` argument).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum DhVariant {
    /// `dh_is_offset = 0x01` (the SDK's default): J2 offset -172.22, J3 -102.78 degrees.
    #[default]
    Offset2Deg,
    /// `dh_is_offset = 0x00` (firmware before V1.5-2): J2 offset -174.22, J3 -100.78 degrees.
    Legacy,
}

/// One row of the modified DH table: `T = RotX(alpha) TransX(a) RotZ(theta + offset) TransZ(d)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    /// Link twist `alpha_{i-1}`, radians.
    pub alpha: f64,
    /// Link length `a_{i-1}`, millimetres.
    pub a: f64,
    /// Link offset `d_i`, millimetres.
    pub d: f64,
    /// Joint angle offset added to the joint reading, radians.
    pub theta_offset: f64,
}

impl DhRow {
    /// The link transform at joint angle `theta` (radians, before the offset).
    #[must_use]
    pub fn transform(&self, theta: f64) -> Matrix4<f64> {
        let (st, ct) = (theta + self.theta_offset).sin_cos();
        let (sa, ca) = self.alpha.sin_cos();
        #[rustfmt::skip]
        let m = Matrix4::new(
            ct,      -st,      0.0, self.a,
            st * ca, ct * ca,  -sa, -sa * self.d,
            st * sa, ct * sa,   ca,  ca * self.d,
            0.0,     0.0,      0.0, 1.0,
        );
        m
    }
}

/// The PiPER's kinematic model: six [`DhRow`]s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PiperKinematics {
    /// J1..J6.
    pub rows: [DhRow; 6],
}

impl Default for PiperKinematics {
    fn default() -> Self {
        Self::new(DhVariant::default())
    }
}

/// A pose as the PiPER reports it: position in mm, Euler angles in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndPoseF64 {
    /// X, Y, Z in the base frame, millimetres.
    pub position_mm: [f64; 3],
    /// RX, RY, RZ in degrees: `R = Rz(rz) Ry(ry) Rx(rx)` (roll about X, pitch about Y, yaw about Z,
    /// fixed axes), pitch in `[-90, 90]`; at `|pitch| = 90` (within `1e-4` of the matrix entry) yaw is
    /// 0 and roll takes the whole rotation about the vertical, as `piper_sdk` does.
    pub rpy_deg: [f64; 3],
}

impl PiperKinematics {
    /// The model of `variant` (the numbers of the table in the module docs, computed the way
    /// `piper_sdk` computes them).
    #[must_use]
    pub fn new(variant: DhVariant) -> Self {
        let (t2, t3) = match variant {
            DhVariant::Offset2Deg => (-PI * 172.22 / 180.0, -102.78 / 180.0 * PI),
            DhVariant::Legacy => (-PI * 174.22 / 180.0, -100.78 / 180.0 * PI),
        };
        let row = |alpha, a, d, theta_offset| DhRow { alpha, a, d, theta_offset };
        Self {
            rows: [
                row(0.0, 0.0, 123.0, 0.0),
                row(-PI / 2.0, 0.0, 0.0, t2),
                row(0.0, 285.03, 0.0, t3),
                row(PI / 2.0, -21.98, 250.75, 0.0),
                row(-PI / 2.0, 0.0, 0.0, 0.0),
                row(PI / 2.0, 0.0, 91.0, 0.0),
            ],
        }
    }

    /// The base-frame transforms of links 1..6 at `joints_rad` (J1..J6, radians): `T_01`, `T_02`, ...,
    /// `T_06` (the flange). No allocation.
    #[must_use]
    pub fn links(&self, joints_rad: &[f64; 6]) -> [Matrix4<f64>; 6] {
        let mut out = [Matrix4::identity(); 6];
        let mut acc = Matrix4::identity();
        for (i, (row, q)) in self.rows.iter().zip(joints_rad).enumerate() {
            acc *= row.transform(*q);
            out[i] = acc;
        }
        out
    }

    /// The flange (link 6) transform in the base frame at `joints_rad`.
    #[must_use]
    pub fn flange(&self, joints_rad: &[f64; 6]) -> Matrix4<f64> {
        self.rows.iter().zip(joints_rad).fold(Matrix4::identity(), |acc, (row, q)| acc * row.transform(*q))
    }

    /// The flange as a rigid transform (rotation re-orthonormalised through a quaternion).
    #[must_use]
    pub fn flange_isometry(&self, joints_rad: &[f64; 6]) -> Isometry3<f64> {
        let m = self.flange(joints_rad);
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rotation)
    }

    /// The flange position in the base frame, mm, at joints in **degrees** (the executor's unit).
    #[must_use]
    pub fn flange_position_deg(&self, joints_deg: &[f64; 6]) -> Point3<f64> {
        let m = self.flange(&joints_deg.map(f64::to_radians));
        Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])
    }

    /// The end pose (flange) at joints in degrees, as the arm reports it.
    #[must_use]
    pub fn end_pose_deg(&self, joints_deg: &[f64; 6]) -> EndPoseF64 {
        pose_of(&self.flange(&joints_deg.map(f64::to_radians)))
    }

    /// The poses of links 1..6 at joints in radians (what `piper_sdk`'s `CalFK` returns).
    #[must_use]
    pub fn link_poses(&self, joints_rad: &[f64; 6]) -> [EndPoseF64; 6] {
        self.links(joints_rad).map(|m| pose_of(&m))
    }
}

/// Position and `piper_sdk`'s Euler angles of a homogeneous transform.
#[must_use]
pub fn pose_of(t: &Matrix4<f64>) -> EndPoseF64 {
    let position_mm = [t[(0, 3)], t[(1, 3)], t[(2, 3)]];
    let deg = f64::to_degrees;
    let r31 = t[(2, 0)];
    let rpy_deg = if r31 < -1.0 + 0.0001 {
        [deg(t[(0, 1)].atan2(t[(1, 1)])), 90.0, 0.0]
    } else if r31 > 1.0 - 0.0001 {
        [-deg(t[(0, 1)].atan2(t[(1, 1)])), -90.0, 0.0]
    } else {
        let pitch = (-r31).atan2(t[(0, 0)].hypot(t[(1, 0)]));
        let c = pitch.cos();
        let yaw = (t[(1, 0)] / c).atan2(t[(0, 0)] / c);
        let roll = (t[(2, 1)] / c).atan2(t[(2, 2)] / c);
        [deg(roll), deg(pitch), deg(yaw)]
    };
    EndPoseF64 { position_mm, rpy_deg }
}

/// A region of the base frame the flange must stay in (millimetres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Workspace {
    /// An axis-aligned box `min <= p <= max` (each coordinate).
    Box {
        /// The lower corner, mm.
        min_mm: [f64; 3],
        /// The upper corner, mm.
        max_mm: [f64; 3],
    },
    /// A vertical cylinder about the base's Z axis: `hypot(x, y) <= radius`, `z_min <= z <= z_max`.
    Cylinder {
        /// The radius, mm.
        radius_mm: f64,
        /// The lowest Z, mm.
        z_min_mm: f64,
        /// The highest Z, mm.
        z_max_mm: f64,
    },
}

/// Why a [`Workspace`] is unusable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WorkspaceError(pub &'static str);

impl fmt::Display for WorkspaceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "workspace: {}", self.0)
    }
}

impl std::error::Error for WorkspaceError {}

impl Workspace {
    /// The executor's default: a cylinder of radius 700 mm (beyond the PiPER's reach of about 630 mm
    /// at the flange) from Z = 0 (the mounting plane: the flange never goes below the surface the
    /// arm stands on) to Z = 800 mm.
    pub const DEFAULT: Self = Self::Cylinder { radius_mm: 700.0, z_min_mm: 0.0, z_max_mm: 800.0 };

    /// `true` when `p` (mm, base frame) is inside (boundary included).
    #[must_use]
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match *self {
            Self::Box { min_mm, max_mm } => (0..3).all(|i| p[i] >= min_mm[i] && p[i] <= max_mm[i]),
            Self::Cylinder { radius_mm, z_min_mm, z_max_mm } => {
                p.x.hypot(p.y) <= radius_mm && p.z >= z_min_mm && p.z <= z_max_mm
            }
        }
    }

    /// Checks the numbers: finite, `min <= max`, radius > 0.
    ///
    /// # Errors
    /// What is wrong.
    pub fn validate(&self) -> Result<(), WorkspaceError> {
        match *self {
            Self::Box { min_mm, max_mm } => {
                if !min_mm.iter().chain(&max_mm).all(|v| v.is_finite()) {
                    return Err(WorkspaceError("box corners must be finite"));
                }
                if (0..3).any(|i| min_mm[i] > max_mm[i]) {
                    return Err(WorkspaceError("box min must be <= max on every axis"));
                }
            }
            Self::Cylinder { radius_mm, z_min_mm, z_max_mm } => {
                if !(radius_mm.is_finite() && radius_mm > 0.0) {
                    return Err(WorkspaceError("cylinder radius must be finite and > 0"));
                }
                if !(z_min_mm.is_finite() && z_max_mm.is_finite() && z_min_mm <= z_max_mm) {
                    return Err(WorkspaceError("cylinder z_min must be <= z_max, both finite"));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_pose_is_the_sdks_init_pos() {
        let k = PiperKinematics::default();
        let p = k.end_pose_deg(&[0.0; 6]);
        // piper_fk.py: init_pos = [56.128, 0.0, 213.266, 0.0, 85.0, 0.0] (rounded there).
        assert!((p.position_mm[0] - 56.128).abs() < 1e-3, "{p:?}");
        assert!(p.position_mm[1].abs() < 1e-9, "{p:?}");
        assert!((p.position_mm[2] - 213.266).abs() < 1e-3, "{p:?}");
        assert!((p.rpy_deg[1] - 85.0).abs() < 1e-9, "{p:?}");
        let legacy = PiperKinematics::new(DhVariant::Legacy).end_pose_deg(&[0.0; 6]);
        // Its legacy init_pos [55, 0, 205] is rounded further: CalFK gives (54.953, 0, 203.387).
        assert!((legacy.position_mm[0] - 54.953).abs() < 1e-3 && (legacy.position_mm[2] - 203.387).abs() < 1e-3);
        let iso = k.flange_isometry(&[0.0; 6]);
        assert!((iso.translation.vector.x - p.position_mm[0]).abs() < 1e-12);
    }

    #[test]
    fn workspace_shapes() {
        let c = Workspace::DEFAULT;
        assert!(c.validate().is_ok());
        assert!(c.contains(&Point3::new(56.0, 0.0, 213.0)));
        assert!(!c.contains(&Point3::new(56.0, 0.0, -1.0)));
        assert!(!c.contains(&Point3::new(600.0, 400.0, 100.0)));
        let b = Workspace::Box { min_mm: [0.0, -100.0, 50.0], max_mm: [300.0, 100.0, 400.0] };
        assert!(b.contains(&Point3::new(300.0, 100.0, 50.0)));
        assert!(!b.contains(&Point3::new(300.1, 0.0, 100.0)));
        assert!(Workspace::Box { min_mm: [1.0, 0.0, 0.0], max_mm: [0.0; 3] }.validate().is_err());
        assert!(Workspace::Cylinder { radius_mm: f64::NAN, z_min_mm: 0.0, z_max_mm: 1.0 }.validate().is_err());
    }
}
