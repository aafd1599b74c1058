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
