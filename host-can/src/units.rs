//! Physical quantities in the fixed-point steps the PiPER puts on the wire.
//!
//! Each type stores the exact wire integer (so decode → encode is lossless) and converts to and from
//! `f64` in SI-style units. Conversions from `f64` round to the nearest step (half away from zero) and
//! refuse non-finite values and values whose step count does not fit `i32`: an error, never a clamp.

use core::fmt;

/// Why a physical value could not be turned into wire steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnitError {
    /// NaN or an infinity.
    NotFinite(f64),
    /// The value in steps does not fit a signed 32-bit integer.
    Overflow(f64),
}

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotFinite(v) => write!(f, "{v} is not a finite number"),
            Self::Overflow(v) => write!(f, "{v} does not fit a 32-bit count of 0.001 steps"),
        }
    }
}

impl std::error::Error for UnitError {}

/// `value * 1000` rounded to an `i32`, or why not.
fn to_milli(value: f64) -> Result<i32, UnitError> {
    if !value.is_finite() {
        return Err(UnitError::NotFinite(value));
    }
    let steps = (value * 1000.0).round();
    if steps < f64::from(i32::MIN) || steps > f64::from(i32::MAX) {
        return Err(UnitError::Overflow(value));
    }
    #[allow(clippy::cast_possible_truncation)] // checked to be an integer inside i32 just above
    Ok(steps as i32)
}

macro_rules! milli_quantity {
    (
        $(#[$meta:meta])*
        $name:ident, $step:literal, $unit:literal,
        $from_steps:ident, $steps:ident, $from_unit:ident, $unit_fn:ident
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub struct $name(i32);

        impl $name {
            /// Zero.
            pub const ZERO: Self = Self(0);

            #[doc = concat!("From a count of ", $step, " steps (the wire integer), any `i32`.")]
            #[must_use]
            pub const fn $from_steps(steps: i32) -> Self {
                Self(steps)
            }

            #[doc = concat!("The count of ", $step, " steps (the wire integer).")]
            #[must_use]
            pub const fn $steps(self) -> i32 {
                self.0
            }

            #[doc = concat!("From ", $unit, ", rounded to the nearest ", $step, " step.")]
            ///
            /// # Errors
            /// [`UnitError::NotFinite`] for NaN or infinities, [`UnitError::Overflow`] when the step
            /// count does not fit `i32`.
            pub fn $from_unit(value: f64) -> Result<Self, UnitError> {
                to_milli(value).map(Self)
            }

            #[doc = concat!("The value in ", $unit, ".")]
            #[must_use]
            pub fn $unit_fn(self) -> f64 {
                f64::from(self.0) / 1000.0
            }
        }
    };
}

milli_quantity!(
    /// An angle in steps of 0.001 degree (joint angles, end-pose rotations), range of `i32`
    /// (about +-2.1e6 degrees).
    Angle, "0.001 degree", "degrees", from_millidegrees, millidegrees, from_degrees, degrees
);

impl Angle {
    /// From radians, rounded to the nearest 0.001 degree.
    ///
    /// # Errors
    /// As [`Angle::from_degrees`].
    pub fn from_radians(rad: f64) -> Result<Self, UnitError> {
        Self::from_degrees(rad.to_degrees())
    }

    /// The angle in radians.
    #[must_use]
    pub fn radians(self) -> f64 {
        self.degrees().to_radians()
    }
}

milli_quantity!(
    /// A length in steps of 0.001 mm (micrometres): end-pose positions, gripper stroke.
    Length, "0.001 mm", "millimetres", from_micrometers, micrometers, from_millimeters, millimeters
);

milli_quantity!(
    /// A torque in steps of 0.001 N*m: gripper effort.
    Torque, "0.001 N*m", "newton metres", from_millinewton_meters, millinewton_meters, from_newton_meters,
    newton_meters
);

milli_quantity!(
    /// An angular velocity in steps of 0.001 rad/s: motor speed feedback.
    AngularVelocity, "0.001 rad/s", "radians per second", from_milliradians_per_second,
    milliradians_per_second, from_radians_per_second, radians_per_second
);

milli_quantity!(
    /// An electric current in steps of 0.001 A (milliamperes): motor current feedback.
    Current, "0.001 A", "amperes", from_milliamperes, milliamperes, from_amperes, amperes
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_and_refusals() {
        assert_eq!(Angle::from_degrees(1.0005).unwrap().millidegrees(), 1001);
        assert_eq!(Angle::from_degrees(-1.0005).unwrap().millidegrees(), -1001);
        assert_eq!(Angle::from_degrees(-0.0).unwrap(), Angle::ZERO);
        assert!(matches!(Angle::from_degrees(f64::NAN), Err(UnitError::NotFinite(_))));
        assert!(matches!(Length::from_millimeters(f64::INFINITY), Err(UnitError::NotFinite(_))));
        assert!(matches!(Angle::from_degrees(2_147_484.0), Err(UnitError::Overflow(_))));
        assert_eq!(Angle::from_degrees(2_147_483.647).unwrap().millidegrees(), i32::MAX);
        assert_eq!(Angle::from_degrees(-2_147_483.648).unwrap().millidegrees(), i32::MIN);
        let a = Angle::from_radians(core::f64::consts::FRAC_PI_2).unwrap();
        assert_eq!(a.millidegrees(), 90_000);
        assert!((a.radians() - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((Torque::from_millinewton_meters(1500).newton_meters() - 1.5).abs() < 1e-15);
    }
}
