//! Run-time selection of an estimator variant by name: `thesis` (the thesis' 13-state
//! EKF, [`crate::thesis`]), `eskf` (the error-state filter, [`crate::eskf`]) and, with
//! the cargo feature `px4`, `px4` (PX4 EKF2, `crate::px4`).
//!
//! ```
//! let est = ekf_worker::registry::create("thesis", "thesis-a").unwrap();
//! assert_eq!(est.variant(), "thesis");
//! assert!(ekf_worker::registry::create("nope", "x").is_err());
//! ```

use crate::estimator::Estimator;

/// The requested variant is not built into this binary.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown estimator variant `{name}` (available: {available})")]
pub struct UnknownVariant {
    /// The name asked for.
    pub name: String,
    /// Comma-separated list of the variants that exist.
    pub available: String,
}

#[cfg(not(feature = "px4"))]
const VARIANTS: &[&str] = &["thesis", "eskf"];
#[cfg(feature = "px4")]
const VARIANTS: &[&str] = &["thesis", "eskf", "px4"];

/// Names of the variants built into this binary.
pub fn variants() -> &'static [&'static str] {
    VARIANTS
}

/// A new, uninitialised estimator of `variant` with instance id `id`.
pub fn create(variant: &str, id: &str) -> Result<Box<dyn Estimator>, UnknownVariant> {
    match variant {
        "thesis" => Ok(Box::new(crate::thesis::ThesisEkf::new(id))),
        "eskf" => Ok(Box::new(crate::eskf::new(id))),
        #[cfg(feature = "px4")]
        "px4" => Ok(Box::new(crate::px4::Px4Ekf::new(id))),
        _ => Err(UnknownVariant {
            name: variant.to_string(),
            available: variants().join(", "),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_variant_can_be_created() {
        for v in variants() {
            let e = create(v, "t").unwrap();
            assert_eq!(e.variant(), *v);
        }
        let err = create("kalman9000", "t").err().unwrap();
        assert!(err.to_string().contains("thesis"));
    }
}
