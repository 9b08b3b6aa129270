//! Training databases: generation, Parquet I/O, verification (being written).
