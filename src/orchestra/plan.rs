//! The plan of one instance: which processes it runs, each with its typed
//! command line ([`runtime::args`]), how each is supervised, and the order
//! they start and stop in. It is assembled here once ([`Plan::new`] from a
//! [`Spec`]) for every way the launcher runs an instance: `fdi run --port`
//! (one motor, planned as each motor of a plant is), each `[[motor]]` of a
//! plant, the demo and the benchmarks; `fdi check` checks the same
//! [`members`].
//!
//! | member      | runs                            | starts            | stops       |
//! |-------------|---------------------------------|-------------------|-------------|
//! | board-sim   | in the lab (a simulated board)  | first, ready line | last group  |
//! | classifier  | always                          | second            | second group|
//! | estimator   | always                          | third             | second group|
//! | acquisition | always, once its port exists    | fourth            | first       |
//! | plant-link  | when `[mqtt] host` is set       | last              | last group  |
//!
//! The subscribers start before acquisition so that none misses the first
//! frame; board-sim is ready before acquisition opens its line.

use std::path::{Path, PathBuf};

use runtime::args::{
    AcquisitionArgs, BoardSimArgs, ClassifierArgs, Common, EstimatorArgs, PlantLinkArgs,
    ProcessArgs, Screen,
};
use runtime::{ConfigFile, StorageConfig};

use super::procs::{LogSpec, Proc, Stdout};
use super::supervise::{Member, OnExit};

/// The simulated board (the lab only).
pub const BOARD_SIM: &str = BoardSimArgs::BINARY;
/// The Bayes diagnosis.
pub const CLASSIFIER: &str = ClassifierArgs::BINARY;
/// The RLS estimator.
pub const ESTIMATOR: &str = EstimatorArgs::BINARY;
/// The serial master.
pub const ACQUISITION: &str = AcquisitionArgs::BINARY;
/// The MQTT link to the plant (when `[mqtt] host` is set).
pub const PLANT_LINK: &str = PlantLinkArgs::BINARY;

/// The order processes stop in, group by group: acquisition first (it
/// returns the token), then the rest, all motors together; the plant link
/// last, after it has the final diagnosis.
pub const STOP_ORDER: [&[&str]; 3] =
    [&[ACQUISITION], &[ESTIMATOR, CLASSIFIER], &[BOARD_SIM, PLANT_LINK]];

/// `names` in [`STOP_ORDER`], each once: acquisition, estimator,
/// classifier, board-sim, plant-link (the order locks are checked and
/// missing binaries named in).
pub fn in_stop_order(names: &[&str]) -> Vec<&'static str> {
    STOP_ORDER.iter().flat_map(|g| g.iter().copied()).filter(|n| names.contains(n)).collect()
}

/// Whether the instance that `file` configures links to the plant: its
/// configuration names a broker (`[mqtt] host`, not blank), as plant-link
/// itself decides. A `[mqtt]` table that does not resolve is planned, so
/// that [`Plan::check`] names what is wrong with it.
pub fn plant_link_configured(file: &ConfigFile) -> bool {
    file.get::<plant_link::MqttTable>().map_or(true, |t| t.host().is_some())
}

/// The members of the instance that `file` configures, in start order;
/// board-sim first when the board is `simulated`.
pub fn members(file: &ConfigFile, simulated: bool) -> Vec<&'static str> {
    let mut m = Vec::with_capacity(5);
    if simulated {
        m.push(BOARD_SIM);
    }
    m.extend([CLASSIFIER, ESTIMATOR, ACQUISITION]);
    if plant_link_configured(file) {
        m.push(PLANT_LINK);
    }
    m
}

/// A simulated board: board-sim's command line and what its exit means.
#[derive(Debug, Clone, PartialEq)]
pub struct Board {
    /// board-sim's command line; its `link` is acquisition's port.
    pub args: BoardSimArgs,
    /// [`OnExit::Fail`] in a demo (the scenario is the run),
    /// [`OnExit::Leave`] in a benchmark.
    pub on_exit: OnExit,
}

/// How an instance is run: what its [`Plan`] is made from.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// Instance name.
    pub instance: String,
    /// Its state directory (the process logs go there too).
    pub state_dir: PathBuf,
    /// Config file handed to every process. By default, none.
    pub config: Option<PathBuf>,
    /// `[storage]`, for the process logs. By default, the defaults.
    pub storage: StorageConfig,
    /// acquisition's serial line: the board's device, or the link board-sim makes.
    pub port: String,
    /// The simulated board. By default, none (a real board).
    pub board: Option<Board>,
    /// Back-pressure all along the pipeline. By default, false.
    pub lossless: bool,
    /// The classifier's screen. By default, [`Screen::Off`].
    pub screen: Screen,
    /// The classifier's diagnosis log. By default, its own default.
    pub log: Option<PathBuf>,
    /// acquisition records the frames in `frames.csv`. By default, false.
    pub record_frames: bool,
    /// The launcher subscribes to the frames too (the lab's truth join):
    /// with `lossless`, acquisition waits for it. By default, false.
    pub launcher_reads_frames: bool,
    /// What an FDI process's exit means. By default, [`OnExit::Restart`].
    pub on_exit: OnExit,
    /// The classifier runs (and plant-link when configured); false: only
    /// acquisition and the estimator, as `fdi commission` runs them. By
    /// default, true.
    pub diagnose: bool,
}

impl Spec {
    /// An instance on `port` with every other setting at its default.
    pub fn new(instance: &str, state_dir: &Path, port: &str) -> Self {
        Self {
            instance: instance.to_owned(),
            state_dir: state_dir.to_owned(),
            config: None,
            storage: StorageConfig::default(),
            port: port.to_owned(),
            board: None,
            lossless: false,
            screen: Screen::Off,
            log: None,
            record_frames: false,
            launcher_reads_frames: false,
            on_exit: OnExit::Restart,
            diagnose: true,
        }
    }
}

/// A member's typed command line.
#[derive(Debug, Clone, PartialEq)]
pub enum Args {
    /// board-sim.
    BoardSim(BoardSimArgs),
    /// classifier.
    Classifier(ClassifierArgs),
    /// estimator.
    Estimator(EstimatorArgs),
    /// acquisition.
    Acquisition(AcquisitionArgs),
    /// plant-link.
    PlantLink(PlantLinkArgs),
}

/// One planned process: its command line and how it is supervised.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    /// Its command line.
    pub args: Args,
    /// Where its stdout goes.
    pub stdout: Stdout,
    /// What its exit means.
    pub on_exit: OnExit,
    /// Started only once this path exists (acquisition's port).
    pub needs: Option<PathBuf>,
    /// At its first start, the stdout line it is waited for (board-sim's `ready`).
    pub ready: Option<&'static str>,
}

impl Planned {
    fn new(args: Args, on_exit: OnExit) -> Self {
        Self { args, stdout: Stdout::Null, on_exit, needs: None, ready: None }
    }

    /// Its binary's name, which is also its lock's.
    pub fn name(&self) -> &'static str {
        match &self.args {
            Args::BoardSim(_) => BOARD_SIM,
            Args::Classifier(_) => CLASSIFIER,
            Args::Estimator(_) => ESTIMATOR,
            Args::Acquisition(_) => ACQUISITION,
            Args::PlantLink(_) => PLANT_LINK,
        }
    }

    fn proc(&self, bins: &Path, log: LogSpec) -> Proc {
        let out = self.stdout;
        match &self.args {
            Args::BoardSim(a) => Proc::prepare_typed(bins, a, out, log),
            Args::Classifier(a) => Proc::prepare_typed(bins, a, out, log),
            Args::Estimator(a) => Proc::prepare_typed(bins, a, out, log),
            Args::Acquisition(a) => Proc::prepare_typed(bins, a, out, log),
            Args::PlantLink(a) => Proc::prepare_typed(bins, a, out, log),
        }
    }
}

/// One instance's processes, planned and not started.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Instance name.
    pub instance: String,
    /// Its state directory.
    pub state_dir: PathBuf,
    /// `[storage]` of the process logs.
    pub storage: StorageConfig,
    /// The members, in start order.
    pub members: Vec<Planned>,
}

impl Plan {
    /// The plan of `spec`, for the instance that `file` configures (it
    /// decides whether plant-link is a member).
    pub fn new(spec: &Spec, file: &ConfigFile) -> Self {
        let common = Common {
            instance: spec.instance.clone(),
            config: spec.config.clone(),
            state_dir: Some(spec.state_dir.clone()),
            lossless: spec.lossless,
        };
        let mut members = Vec::with_capacity(5);
        if let Some(board) = &spec.board {
            members.push(Planned {
                stdout: Stdout::Piped,
                ready: Some("ready"),
                ..Planned::new(Args::BoardSim(board.args.clone()), board.on_exit)
            });
        }
        let classifier = ClassifierArgs {
            common: common.clone(),
            screen: Some(spec.screen),
            log: spec.log.clone(),
            ..ClassifierArgs::default()
        };
        if spec.diagnose {
            members.push(Planned {
                stdout: if spec.screen == Screen::Off { Stdout::Null } else { Stdout::Inherit },
                ..Planned::new(Args::Classifier(classifier), spec.on_exit)
            });
        }
        let estimator = EstimatorArgs { common: common.clone(), ..EstimatorArgs::default() };
        members.push(Planned::new(Args::Estimator(estimator), spec.on_exit));
        let acquisition = AcquisitionArgs {
            common: common.clone(),
            port: Some(spec.port.clone()),
            record: spec.record_frames.then(|| spec.state_dir.join("frames.csv")),
            // Every subscriber of the frames must see the first one.
            wait_subscribers: match (spec.lossless, spec.launcher_reads_frames) {
                (false, _) => 0,
                (true, false) => 1,
                (true, true) => 2,
            },
            ..AcquisitionArgs::default()
        };
        members.push(Planned {
            needs: Some(PathBuf::from(&spec.port)),
            ..Planned::new(Args::Acquisition(acquisition), spec.on_exit)
        });
        if spec.diagnose && plant_link_configured(file) {
            members.push(Planned::new(Args::PlantLink(PlantLinkArgs { common }), spec.on_exit));
        }
        Self {
            instance: spec.instance.clone(),
            state_dir: spec.state_dir.clone(),
            storage: spec.storage,
            members,
        }
    }

    /// Resolves every member's configuration as the member itself will at
    /// its start (its own resolver over `file`, the instance's layers, with
    /// the planned flags on top), so a configuration a member would refuse
    /// stops the launcher before any process starts: one line, the member
    /// and its resolver's error (which names the file, the table and the
    /// key). board-sim reads the same layers (the installed files and its
    /// `--config`).
    pub fn check(&self, file: &ConfigFile) -> anyhow::Result<()> {
        let dir = &self.state_dir;
        for m in &self.members {
            let r: anyhow::Result<()> = match &m.args {
                Args::BoardSim(a) => runtime::config::load_for(&a.instance, a.config.as_deref())
                    .map_err(anyhow::Error::from)
                    .and_then(|f| acquisition::sim::resolve(&f, a).map(drop).map_err(Into::into)),
                Args::Classifier(a) => {
                    classifier::resolve(file, a, dir).map(drop).map_err(Into::into)
                }
                Args::Estimator(a) => {
                    estimator::resolve(file, a, dir).map(drop).map_err(Into::into)
                }
                Args::Acquisition(a) => {
                    acquisition::master::resolve(file, a, dir).map(drop).map_err(Into::into)
                }
                Args::PlantLink(a) => {
                    plant_link::resolve(file, &a.common.instance).map(drop).map_err(Into::into)
                }
            };
            r.map_err(|e| anyhow::anyhow!("{}: {}", m.name(), runtime::one_line(e.as_ref())))?;
        }
        Ok(())
    }

    /// The members' names, in start order.
    pub fn names(&self) -> Vec<&'static str> {
        self.members.iter().map(Planned::name).collect()
    }

    /// The members as supervised processes run from `bins`, each logging
    /// to `<state dir>/<name>.log`.
    pub fn prepare(&self, bins: &Path) -> Vec<Member<Proc>> {
        self.members
            .iter()
            .map(|p| {
                let log = LogSpec {
                    path: self.state_dir.join(format!("{}.log", p.name())),
                    storage: self.storage,
                    state_dir: self.state_dir.clone(),
                };
                let mut m = Member::new(p.proc(bins, log)).on_exit(p.on_exit);
                if let Some(path) = &p.needs {
                    m = m.needs(path);
                }
                if let Some(prefix) = p.ready {
                    m = m.ready_line(prefix);
                }
                m
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> ConfigFile {
        ConfigFile::parse(Path::new("/etc/fdi/motor0.toml"), text).unwrap()
    }

    fn spec() -> Spec {
        Spec::new("motor0", Path::new("/var/lib/fdi/motor0"), "/dev/ttyUSB0")
    }

    fn board() -> Board {
        let args = BoardSimArgs { link: Some("/run/demo/tty".into()), ..BoardSimArgs::default() };
        Board { args, on_exit: OnExit::Fail }
    }

    fn acquisition(plan: &Plan) -> &AcquisitionArgs {
        plan.members
            .iter()
            .find_map(|m| match &m.args {
                Args::Acquisition(a) => Some(a),
                _ => None,
            })
            .unwrap()
    }

    #[test]
    fn a_configuration_a_member_would_refuse_stops_the_plan_naming_it() {
        let sut = Plan::new(&spec(), &file(""));
        sut.check(&file("")).unwrap();
        let bad = file("[estimator]\nforgeting_factor = 0.99\n");
        let e = sut.check(&bad).unwrap_err().to_string();
        assert!(e.starts_with("estimator: config file /etc/fdi/motor0.toml: [estimator]"), "{e}");
        assert!(e.contains("forgeting_factor") && !e.contains('\n'), "{e}");
        let e = sut.check(&file("[link]\nperiod_ms = 0\n")).unwrap_err().to_string();
        assert!(
            e.starts_with("classifier: ")
                || e.starts_with("estimator: ")
                || e.starts_with("acquisition: "),
            "{e}"
        );
        assert!(e.contains("period_ms"), "{e}");
    }

    #[test]
    fn a_real_board_without_a_broker_runs_acquisition_estimator_classifier_subscribers_first() {
        let sut = Plan::new(&spec(), &file(""));
        assert_eq!(sut.names(), [CLASSIFIER, ESTIMATOR, ACQUISITION]);
        assert_eq!(members(&file(""), false), sut.names());
        let acq = sut.members.iter().find(|m| m.name() == ACQUISITION).unwrap();
        assert_eq!(
            acq.needs.as_deref(),
            Some(Path::new("/dev/ttyUSB0")),
            "held back until the port exists"
        );
        assert_eq!(acquisition(&sut).port.as_deref(), Some("/dev/ttyUSB0"));
        assert!(sut.members.iter().all(|m| m.on_exit == OnExit::Restart && m.ready.is_none()));
    }

    #[test]
    fn a_broker_in_the_configuration_adds_the_plant_link_last() {
        let mqtt = file("[mqtt]\nhost = \"broker.plant\"\n");
        let sut = Plan::new(&spec(), &mqtt);
        assert_eq!(sut.names(), [CLASSIFIER, ESTIMATOR, ACQUISITION, PLANT_LINK]);
        assert_eq!(
            members(&mqtt, true),
            [BOARD_SIM, CLASSIFIER, ESTIMATOR, ACQUISITION, PLANT_LINK]
        );
        let Args::PlantLink(a) = &sut.members[3].args else { panic!("plant-link last") };
        assert_eq!(a.common.instance, "motor0");
        // An [mqtt] table without a host, or with a blank one, links nothing
        // (plant-link would exit at once, and be restarted, forever).
        assert_eq!(members(&file("[mqtt]\nport = 1883\n"), false).len(), 3);
        assert_eq!(members(&file("[mqtt]\nhost = \" \"\n"), false).len(), 3);
        // A broken one is planned, for the plan's check to name it.
        assert_eq!(members(&file("[mqtt]\nhost = 7\n"), false).len(), 4);
    }

    #[test]
    fn the_lab_starts_its_board_first_and_waits_for_its_ready_line() {
        let s = Spec {
            board: Some(board()),
            port: "/run/demo/tty".into(),
            lossless: true,
            launcher_reads_frames: true,
            record_frames: true,
            on_exit: OnExit::Fail,
            ..spec()
        };
        let sut = Plan::new(&s, &file(""));
        assert_eq!(sut.names(), [BOARD_SIM, CLASSIFIER, ESTIMATOR, ACQUISITION]);
        assert_eq!(sut.members[0].ready, Some("ready"));
        assert_eq!(sut.members[0].stdout, Stdout::Piped);
        let acq = acquisition(&sut);
        assert_eq!(acq.wait_subscribers, 2, "the estimator and the launcher");
        assert_eq!(acq.record.as_deref(), Some(Path::new("/var/lib/fdi/motor0/frames.csv")));
        assert!(acq.common.lossless);
        assert!(sut.members.iter().all(|m| m.on_exit == OnExit::Fail));
    }

    #[test]
    fn acquisition_waits_for_every_subscriber_only_when_lossless() {
        let waits = |lossless, launcher_reads_frames| {
            let s = Spec { lossless, launcher_reads_frames, ..spec() };
            acquisition(&Plan::new(&s, &file(""))).wait_subscribers
        };
        assert_eq!(
            [waits(false, false), waits(false, true), waits(true, false), waits(true, true)],
            [0, 0, 1, 2]
        );
        assert_eq!(acquisition(&Plan::new(&spec(), &file(""))).record, None);
    }

    #[test]
    fn the_classifier_shows_its_screen_on_the_launchers_terminal_unless_off() {
        let s = Spec { screen: Screen::Tui, log: Some("/tmp/d.csv".into()), ..spec() };
        let sut = Plan::new(&s, &file(""));
        let cls = &sut.members[0];
        assert_eq!(cls.stdout, Stdout::Inherit);
        let Args::Classifier(a) = &cls.args else { panic!("classifier first") };
        assert_eq!(
            (a.screen, a.log.as_deref()),
            (Some(Screen::Tui), Some(Path::new("/tmp/d.csv")))
        );
        assert_eq!(Plan::new(&spec(), &file("")).members[0].stdout, Stdout::Null);
    }

    #[test]
    fn acquisition_stops_first_and_the_plant_link_after_the_classifier() {
        let group = |name: &str| STOP_ORDER.iter().position(|g| g.contains(&name)).unwrap();
        assert_eq!(group(ACQUISITION), 0);
        assert!(group(ESTIMATOR) > group(ACQUISITION));
        assert!(group(PLANT_LINK) > group(CLASSIFIER));
        assert!(group(BOARD_SIM) > group(ACQUISITION), "the board outlives its reader");
        let all = members(&file("[mqtt]\nhost = \"b\"\n"), true);
        assert!(all.iter().all(|m| STOP_ORDER.iter().filter(|g| g.contains(m)).count() == 1));
        assert_eq!(
            in_stop_order(&all),
            [ACQUISITION, ESTIMATOR, CLASSIFIER, BOARD_SIM, PLANT_LINK]
        );
        assert_eq!(in_stop_order(&members(&file(""), false)), [ACQUISITION, ESTIMATOR, CLASSIFIER]);
    }

    #[test]
    fn every_member_logs_to_its_own_file_in_the_state_directory() {
        let sut =
            Plan::new(&Spec { board: Some(board()), ..spec() }, &file("[mqtt]\nhost = \"b\"\n"));
        let procs = sut.prepare(Path::new("/usr/bin"));
        let logs: Vec<_> = procs.iter().map(|m| m.child.log_path().to_owned()).collect();
        let want: Vec<PathBuf> = sut
            .names()
            .iter()
            .map(|n| PathBuf::from(format!("/var/lib/fdi/motor0/{n}.log")))
            .collect();
        assert_eq!(logs, want);
    }
}
