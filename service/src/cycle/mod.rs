//! cycle (work in progress).
