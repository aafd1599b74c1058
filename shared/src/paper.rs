//! The paper's fault classes (Suh & Woo, Table 2) and its measured class
//! statistics on R (Table 4), in one place: the classifier's `paper` model,
//! board-sim's calibration and the launcher's plots all read them here.

/// Number of fault classes (Table 2).
pub const N_CLASSES: usize = 5;

/// Table 4 on R per class: mean (Ω) and variance (Ω²) (SPEC §4).
pub const TABLE4_R: [(f64, f64); N_CLASSES] = [
    (2.1819, 8.6493e-4),
    (2.3264, 6.4188e-4),
    (2.4658, 1.3e-3),
    (2.5920, 6.0077e-4),
    (3.1124, 2.6e-3),
];

/// The classes' names (Table 2): fault free, a resistor on one phase, a mass on the shaft.
pub const CLASS_NAMES: [&str; N_CLASSES] =
    ["fault free", "+2 Ω on a phase", "+4 Ω on a phase", "+1 kg load", "+2 kg load"];

/// Copper's temperature coefficient of resistance (1/K), 0.39 %/K: the
/// winding's R rises by this per kelvin (board-sim's motor, the estimator's
/// thermal model).
pub const COPPER_ALPHA_PER_K: f64 = 0.0039;

/// The paper's fault classes 1–4 as departures from the healthy motor,
/// relative to it, so that they scale to any motor (`fdi commission` without
/// a fault list, and board-sim's motor files without their own fault
/// effects): per class, (ΔR / R₂₀, Δī / ī_healthy).
///
/// On board-sim's paper motor (R₂₀ 2.0793 Ω) the paper's +2 Ω and +4 Ω on a
/// phase are 0.165 Ω and 0.316 Ω in series with the equivalent winding
/// (`acquisition`'s `Profile::paper`, calibrated to Table 4); its +1 kg
/// and +2 kg loads raise the mean current from 0.619 A to 1.939 A and
/// 2.561 A (the trained `default` model's class means).
pub const RELATIVE_SIGNATURES: [(f64, f64); N_CLASSES] = [
    (0.0, 0.0),
    (0.165 / 2.0793, 0.0),
    (0.316 / 2.0793, 0.0),
    (0.0, (1.9394 - 0.6192) / 0.6192),
    (0.0, (2.5607 - 0.6192) / 0.6192),
];
