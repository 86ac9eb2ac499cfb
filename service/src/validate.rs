//! The range checks of settings and problem data, in one place: each names the setting
//! and what it must be ([`Error::InvalidSetting`]), so every message reads alike.

use crate::{Error, Result};

fn check(name: &'static str, ok: bool, must: &str, v: f64) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidSetting {
            name,
            reason: format!("must be {must}, got {v}"),
        })
    }
}

/// Finite and > 0.
pub(crate) fn positive(name: &'static str, v: f64) -> Result<()> {
    check(name, v.is_finite() && v > 0.0, "finite and > 0", v)
}

/// Finite and >= 0.
pub(crate) fn non_negative(name: &'static str, v: f64) -> Result<()> {
    check(name, v.is_finite() && v >= 0.0, "finite and >= 0", v)
}

/// In the open interval (0, 1).
pub(crate) fn fraction(name: &'static str, v: f64) -> Result<()> {
    check(name, v > 0.0 && v < 1.0, "in (0, 1)", v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_check_names_the_setting_and_refuses_nan() {
        assert!(positive("a", 1e-300).is_ok());
        assert!(non_negative("a", 0.0).is_ok());
        assert!(fraction("a", 0.5).is_ok());
        for bad in [f64::NAN, f64::INFINITY, -1.0] {
            let e = positive("fit.lambda", bad).expect_err("refused");
            assert!(e.to_string().contains("fit.lambda"), "{e}");
            assert!(non_negative("b", bad).is_err());
            assert!(fraction("c", bad).is_err());
        }
        assert!(positive("a", 0.0).is_err());
    }
}
