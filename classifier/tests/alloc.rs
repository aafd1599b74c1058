//! Nothing is allocated per estimate on the diagnosis path: diagnose, the
//! hand-over of the log line to its writer thread, screen state. (The
//! counter counts this thread only: the writer formats on its own.)
//! (Its own test binary, for its counting global allocator.)

use classifier::{Diagnoser, DiagnosisLog, Model, Monitor};
use shared::alloc_count::{Counting, allocations_in};
use shared::{Estimate, Stamps};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_path_allocates_nothing() {
    let model = Model::paper();
    let dir = tempfile::tempdir().unwrap();
    let log = DiagnosisLog::open(
        &dir.path().join("d.csv"),
        model.n_classes(),
        shared::StorageConfig::default(),
        dir.path(),
        // Real time: the hand-over never waits. (A lossless wait on a full
        // queue sets up the thread's waiting context once, on first use.)
        false,
        None,
    )
    .unwrap();
    let mut monitor = Monitor::new("motor0", &model, 10.828, 50, 600);
    let mut sut = Diagnoser::new(model, 10.828, 50);
    let mut step = |k: u64| {
        // sweep over every class and past them, in 20 ms steps of motor time
        let r = 2.0 + (k % 700) as f64 * 0.002;
        let e = Estimate {
            seq: k,
            stamps: Stamps {
                sample_ns: 1_000_000_000 + k * 20_000_000,
                estimate_published_ns: 1_006_000_000 + k * 20_000_000,
                ..Stamps::default()
            },
            r_ohm: r,
            // the predictive density's path (Σᵢ + P̂), and detected changes
            r_norm_ohm: r,
            r_norm_var: 1e-4 / (1 + k % 500) as f64,
            since_change: k % 500,
            ke_v_per_rpm: 0.0295,
            ..Estimate::default()
        };
        let (mut d, _) = sut.diagnose(&e, 1);
        d.stamps.diagnosis_published_ns = shared::monotonic_ns();
        let t = sut.motor_time_s(d.stamps.sample_ns);
        log.append(&d, t);
        monitor.record(&d, t, sut.hysteresis().reported_for());
    };
    for k in 0..3_000 {
        step(k);
    }
    let n = allocations_in(|| {
        for k in 3_000..10_000 {
            step(k);
        }
    });
    assert_eq!(n, 0, "allocations");
}
