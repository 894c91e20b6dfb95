//! The cleaning core.
