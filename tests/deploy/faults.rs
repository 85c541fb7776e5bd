//! Faults survived.
