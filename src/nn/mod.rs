//! Reference networks on faer.
