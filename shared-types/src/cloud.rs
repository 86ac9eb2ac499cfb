//! cloud (work in progress).
