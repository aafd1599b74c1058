//! `fdi`: the launcher's binary. The command line and its dispatch are
//! `fdi::cli`; every failure is one line `fdi: …` and exit 1.

use std::process::ExitCode;

fn main() -> ExitCode {
    fdi::orchestra::procs::remember_umask();
    runtime::process::Binary::new("fdi").logging_by_run().run(fdi::cli::dispatch)
}
