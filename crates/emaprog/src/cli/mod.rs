//! One module per subcommand: argument parsing and printing only; the work lives in the library.

pub mod bench;
pub mod dataset;
pub mod evaluate;
pub mod export;
pub mod identifiability;
pub mod identify;
pub mod prognose;
pub mod reproduce;
pub mod scenario;
pub mod simulate;
pub mod train;
