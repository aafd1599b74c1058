//! Classifier (in progress).
