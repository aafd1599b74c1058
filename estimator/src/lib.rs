//! Estimator (in progress).
