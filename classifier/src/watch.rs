//! `classifier watch`: a motor's full dashboard, from another process.
//!
//! It subscribes to a running instance's `fdi/<instance>/diagnosis` and
//! `fdi/<instance>/link` (only if they exist: it never creates an
//! instance's service) and draws the same dashboard as the classifier's
//! own, until `q` or Ctrl-C. `fdi top` opens it for the row picked. It
//! only reads: the instance goes on exactly as before, with one more
//! subscriber.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use runtime::wait::Wait;
use shared::{Diagnosis, Inlet, LinkHealth, topic};

use crate::config::Settings;
use crate::error::RunError;
use crate::screen::Monitor;
use crate::screen::thread::{Output, ScreenThread};
use crate::screen::tui::Tui;

/// Draws the dashboard of `settings.instance` (its model, bound and hold,
/// as its configuration gives them) until `q` or a signal.
pub fn run(settings: &Settings) -> Result<(), RunError> {
    let instance = settings.instance.as_str();
    shared::shutdown::install().map_err(RunError::Signals)?;
    let node = shared::ipc::node("classifier-watch")?;
    let diagnosis = Inlet::<Diagnosis>::open_existing(&node, instance, topic::DIAGNOSIS)?;
    let link = Inlet::<LinkHealth>::open_existing(&node, instance, topic::LINK).ok();
    let monitor = Arc::new(Mutex::new(Monitor::new(
        instance,
        &settings.model,
        settings.unknown_bound,
        settings.config.hold_estimates,
        settings.period_ms,
        settings.chart_span_s(),
    )));
    let tui = Tui::enter().map_err(RunError::Terminal)?;
    let screen = ScreenThread::spawn(Output::Tui(Box::new(tui)), monitor.clone(), None)
        .map_err(RunError::Terminal)?;
    let mut reported_for = 0u64;
    let mut last_reported = shared::CLASS_NONE;
    // Woken by the classifier's notification; once a second regardless (a
    // stopped instance, a q typed).
    let mut wait =
        Wait::on([diagnosis.listener()]).with_tick(Duration::from_secs(1), shared::monotonic_ns());
    while !shared::shutdown::requested() {
        if wait.wait()?.any_ready() {
            diagnosis.drain_events()?;
        }
        let mut m = monitor.lock().unwrap_or_else(|e| e.into_inner());
        while let Some(d) = diagnosis.receive()? {
            if d.reported_class == last_reported {
                reported_for += 1;
            } else {
                last_reported = d.reported_class;
                reported_for = 0;
            }
            m.record(&d, f64::NAN, reported_for);
        }
        if let Some(l) = &link {
            while let Some(h) = l.receive()? {
                m.record_link(&h, shared::monotonic_ns());
            }
        }
    }
    screen.stop(Duration::from_secs(2));
    Ok(())
}
