//! Readers of the labelled data sets the evaluations and training use.
pub mod albl;
pub mod crops;
pub mod halmstad;
