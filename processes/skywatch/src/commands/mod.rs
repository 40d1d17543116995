//! One module per command of the `skywatch` binary; commands share the
//! supervisor, the summary and the data-set readers, never each other.
pub mod bench;
pub mod check;
pub mod crops;
pub mod eval;
pub mod render;
pub mod run;
pub mod soak;
pub mod starve;
