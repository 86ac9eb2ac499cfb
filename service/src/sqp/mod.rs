//! sqp (work in progress).
