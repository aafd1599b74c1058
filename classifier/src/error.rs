//! The error enums of the library, one per operation; each `Display` is one
//! line saying what is wrong and what to do.

use std::path::PathBuf;

use shared::MAX_CLASSES;

/// What is wrong with one class (or the set of classes) of a model.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ClassDefect {
    /// No class at all.
    #[error("the model has no classes; give at least one [[class]]")]
    NoClasses,
    /// More than [`MAX_CLASSES`].
    #[error("{0} classes, more than the {max} a model may have; merge or drop classes", max = MAX_CLASSES)]
    TooManyClasses(usize),
    /// A mean or covariance entry is NaN or infinite.
    #[error("its {0} is not finite; give finite numbers")]
    NotFinite(&'static str),
    /// Σᵢⱼ ≠ Σⱼᵢ.
    #[error("its covariance is not symmetric; make covariance[i][j] equal covariance[j][i]")]
    NotSymmetric,
    /// Σ is singular or indefinite (Cholesky fails or is numerically singular).
    #[error(
        "its covariance is not positive definite (singular or indefinite); give every feature a positive variance and no perfect correlation, or retrain on more varied samples"
    )]
    NotPositiveDefinite,
    /// A prior outside (0, 1].
    #[error("its prior {0} is not in (0, 1]; give a positive prior")]
    Prior(f64),
    /// Σ P(ωᵢ) ≠ 1.
    #[error(
        "the priors sum to {0}, not 1; make them sum to 1, or leave all of them out for equal priors"
    )]
    PriorSum(f64),
}

/// A model (file or built-in) that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The model file could not be read.
    #[error("model file {path}: cannot read it ({source}); give an existing file or --model paper")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid TOML, or not the model schema, or wrong dimensions.
    #[error("model {model}: {message}")]
    Invalid {
        /// The file, or "paper".
        model: String,
        /// What is wrong and what to do, on one line.
        message: String,
    },
    /// One class is defective.
    #[error("model {model}: class {class}{name}: {defect}")]
    Class {
        /// The file, or "paper".
        model: String,
        /// The class number (its position in the file, from 0).
        class: usize,
        /// ` ("its name")`, or empty.
        name: String,
        /// What is wrong.
        defect: ClassDefect,
    },
    /// The set of classes is defective (count, prior sum).
    #[error("model {model}: {defect}")]
    Classes {
        /// The file, or "paper".
        model: String,
        /// What is wrong.
        defect: ClassDefect,
    },
}

/// A CSV input that cannot be used: names the file, the line and the column.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// The file could not be opened or read.
    #[error("{file}: cannot read it ({source})")]
    Io {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// A field that is missing or cannot be parsed.
    #[error("{file}:{line}: column {column}: {message}")]
    Field {
        /// The file.
        file: String,
        /// 1-based line number (1 is the header).
        line: usize,
        /// Column name.
        column: String,
        /// What is wrong and what is expected.
        message: String,
    },
}

/// `classifier train` failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The labeled CSV is bad.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// The classes found cannot form a model.
    #[error("{file}: {message}")]
    Classes {
        /// The input file.
        file: String,
        /// What is wrong and what to do.
        message: String,
    },
    /// The trained model is not usable (e.g. a singular covariance).
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// `classifier classify` failed.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// The features CSV is bad.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// The posteriors file could not be written.
    #[error("{path}: cannot write posteriors ({source})")]
    Write {
        /// The output file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// The diagnosis log cannot be opened or written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// open / read / truncate / write failed.
    #[error(
        "diagnosis log {path}: cannot {what} ({source}); check the directory exists and is writable"
    )]
    Io {
        /// The log file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// The log cannot be opened (a wrong path, not a full disk).
    #[error(transparent)]
    Open(runtime::storage::LogOpenError),
}

/// The classifier process cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The process could not start: another classifier runs this instance,
    /// the instance name, the signal handlers or the iceoryx2 node.
    #[error(transparent)]
    Start(#[from] runtime::process::StartError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(#[from] shared::IpcError),
    /// The wait on the listeners failed.
    #[error(transparent)]
    Wait(#[from] runtime::wait::WaitError),
    /// The diagnosis log failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The terminal could not be set up for the dashboard.
    #[error("terminal: {0}; use --screen plain or --screen off")]
    Terminal(std::io::Error),
    /// The signal handler could not be installed (`classifier watch`).
    #[error("cannot install the SIGINT/SIGTERM handler ({0})")]
    Signals(std::io::Error),
}
