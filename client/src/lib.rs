//! Client crate for the riskplan planning service.
