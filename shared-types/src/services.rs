//! services (work in progress).
