//! From fault estimates over flights to a prognosis: each fault's track fitted on a growth law,
//! the cycle at which it is predicted to cross a threshold, and the field's metrics of such
//! predictions.

pub mod growth;
pub mod metrics;
