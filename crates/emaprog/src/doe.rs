//! Designs of experiments (being written).
