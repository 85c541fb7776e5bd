//! Access control by machine.
