//! The one parameter-bounds check: a value must lie in `[min, max]` (NaN never does), and an
//! error type that can say so implements [`OutOfRange`].

/// An error type with an "out of range" case.
pub trait OutOfRange {
    /// The error for `field = value` outside `[min, max]`.
    fn out_of_range(field: &'static str, value: f64, min: f64, max: f64) -> Self;
}

/// `Ok` when `min <= value <= max`, else `E`'s out-of-range error naming `field`. Written so
/// that NaN fails.
pub fn check<E: OutOfRange>(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), E> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(E::out_of_range(field, value, min, max))
    }
}

/// Implements [`OutOfRange`] for an error enum whose `OutOfRange { field, value, min, max }`
/// variant is that case.
macro_rules! out_of_range_variant {
    ($error:ident) => {
        impl $crate::util::bounds::OutOfRange for $error {
            fn out_of_range(field: &'static str, value: f64, min: f64, max: f64) -> Self {
                $error::OutOfRange {
                    field,
                    value,
                    min,
                    max,
                }
            }
        }
    };
}
pub(crate) use out_of_range_variant;

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq)]
    struct E(&'static str, f64, f64, f64);

    impl OutOfRange for E {
        fn out_of_range(field: &'static str, value: f64, min: f64, max: f64) -> Self {
            E(field, value, min, max)
        }
    }

    #[test]
    fn bounds_are_inclusive_and_nan_and_outside_values_fail_with_the_field() {
        assert_eq!(check::<E>("x", 1.0, 1.0, 2.0), Ok(()));
        assert_eq!(check::<E>("x", 2.0, 1.0, 2.0), Ok(()));
        assert_eq!(check::<E>("x", 2.5, 1.0, 2.0), Err(E("x", 2.5, 1.0, 2.0)));
        assert_eq!(check::<E>("x", 0.5, 1.0, 2.0), Err(E("x", 0.5, 1.0, 2.0)));
        assert!(check::<E>("y", f64::NAN, 1.0, 2.0).is_err());
    }
}
