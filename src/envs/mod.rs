//! Ready-made goal environments.
