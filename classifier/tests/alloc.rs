//! Nothing is allocated per estimate on the diagnosis path — diagnose,
//! publish, the hand-over of the log line to its writer thread, the latency
//! histograms, the dashboard's monitor (a screen on) — nor by the tick once
//! a second (the stats, the hand-over of the interval to the latency log's
//! thread). (The counter counts this thread only: the writers format on
//! their own.) (Its own test binary, for its counting global allocator.)

use std::sync::{Arc, Mutex};

use classifier::{Classifier, Model, Monitor, Outputs};
use fdi_testkit::alloc_count::{Counting, allocations_in};
use runtime::args::{ClassifierArgs, Common, Screen};
use shared::{Diagnosis, Estimate, IpcError, Stamps, Stats};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Outputs that take the messages and keep the last of each.
#[derive(Debug, Default)]
struct Last {
    diagnosis: Diagnosis,
    stats: Stats,
}

impl Outputs for Last {
    fn diagnosis(&mut self, d: &Diagnosis) -> Result<usize, IpcError> {
        self.diagnosis = *d;
        Ok(1)
    }

    fn stats(&mut self, s: &Stats) -> Result<usize, IpcError> {
        self.stats = *s;
        Ok(1)
    }
}

#[test]
fn steady_state_path_allocates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let args = ClassifierArgs {
        common: Common::for_instance("alloc-test"),
        model: Some("paper".into()),
        screen: Some(Screen::Off),
        ..ClassifierArgs::default()
    };
    let settings = classifier::resolve(&runtime::ConfigFile::empty(), &args, dir.path()).unwrap();
    let model = Model::paper();
    let monitor = Arc::new(Mutex::new(Monitor::new("alloc-test", &model, 10.828, 50, 20, 600)));
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&settings, Last::default(), Some(monitor), t0).unwrap();
    let step = |sut: &mut Classifier<Last>, k: u64| {
        // sweep over every class and past them, in 20 ms steps of motor time
        let r = 2.0 + (k % 700) as f64 * 0.002;
        let sample_ns = t0 + k * 20_000_000;
        let e = Estimate {
            seq: k,
            stamps: Stamps {
                sample_ns,
                last_byte_ns: sample_ns + 5_729_000,
                frame_published_ns: sample_ns + 5_800_000,
                frame_received_ns: sample_ns + 5_850_000,
                estimate_published_ns: sample_ns + 6_000_000,
                ..Stamps::default()
            },
            motor: shared::MotorState {
                r_ohm: r,
                since_change: k % 500,
                ke_v_per_rpm: 0.0295,
                ..Default::default()
            },
            // the predictive density's path (Σᵢ + P̂), and detected changes
            r_norm_ohm: r,
            r_norm_var: 1e-4 / (1 + k % 500) as f64,
            updated: 1,
            ..Estimate::default()
        };
        sut.on_estimate(&e, sample_ns + 6_100_000);
        if k % 50 == 49 {
            sut.on_tick(sample_ns + 6_200_000);
        }
    };
    for k in 0..3_000 {
        step(&mut sut, k);
    }
    let n = allocations_in(|| {
        for k in 3_000..10_000 {
            step(&mut sut, k);
        }
    });
    assert_eq!(n, 0, "allocations");
    assert_eq!(sut.outputs().diagnosis.seq, 9_999);
    assert_eq!(sut.outputs().stats.seq, 199);
    sut.shutdown();
}
