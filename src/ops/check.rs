//! `fdi check`: before an instance runs, everything it needs, one line
//! each, with what to do when a piece is missing.
//!
//! The checks are made for the account the instance will run as: the
//! `User=` of the installed units (`fdi`) when they are installed, else the
//! user running `fdi check` (who would use `fdi run`). Access is judged
//! from the owner, group and mode bits for that account; when it is the
//! caller's own account, the real operation is tried too (a read-only
//! mount, a full disk). Real-time limits are those the units set
//! (`LimitRTPRIO=`, `LimitMEMLOCK=`, with drop-ins) or, without units, the
//! caller's own.
//!
//! Every member of the instance's plan ([`plan::members`]) is checked, its
//! configuration resolved as the process resolves it at its start: acquisition
//! (`[link]`, `[scaling]`, the serial port and its adapter), estimator,
//! classifier (its model), and plant-link when `[mqtt] host` is set (`[mqtt]`,
//! the files it names, its broker's name); then each one's real-time wishes
//! against its limits, and its binary.

use std::ffi::CString;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use acquisition::master::LinkConfig;
use classifier::ModelError;
use runtime::ConfigFile;
use runtime::args::{ClassifierArgs, Common, EstimatorArgs};
use runtime::realtime::{Limits, Realtime};

use crate::orchestra::plan::{self, ACQUISITION, CLASSIFIER, ESTIMATOR, PLANT_LINK, in_stop_order};

/// How one check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Present and usable.
    Ok,
    /// Worth knowing; a run does not need it.
    Note,
    /// Missing or unusable: a run would fail or miss its deadlines.
    Fail,
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Finding {
    /// The outcome.
    pub verdict: Verdict,
    /// What was checked and, when missing, what to do.
    pub line: String,
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let tag = match self.verdict {
            Verdict::Ok => "ok  ",
            Verdict::Note => "note",
            Verdict::Fail => "FAIL",
        };
        write!(f, "{tag}  {}", self.line)
    }
}

/// The findings so far, in order.
#[derive(Debug, Default)]
struct Report(Vec<Finding>);

impl Report {
    fn add(&mut self, verdict: Verdict, line: String) {
        self.0.push(Finding { verdict, line });
    }
    fn ok(&mut self, line: String) {
        self.add(Verdict::Ok, line);
    }
    fn note(&mut self, line: String) {
        self.add(Verdict::Note, line);
    }
    fn fail(&mut self, line: String) {
        self.add(Verdict::Fail, line);
    }
}

/// What `fdi check` is asked.
#[derive(Debug, Clone, Default)]
pub struct CheckOptions {
    /// The instance.
    pub instance: String,
    /// `--config FILE` on top of the installed files.
    pub config: Option<PathBuf>,
    /// A port other than `[link] port`.
    pub port: Option<String>,
    /// The account to check for; see the module docs for the default.
    pub user: Option<String>,
    /// Where the units are; by default `/lib/systemd/system` when they are there.
    pub units_dir: Option<PathBuf>,
    /// The state directory, if not the default.
    pub state_dir: Option<PathBuf>,
}

/// The account a check is made for.
#[derive(Debug, Clone)]
struct Account {
    name: String,
    uid: u32,
    gid: u32,
    groups: Vec<u32>,
}

impl Account {
    fn named(name: &str) -> Result<Self, String> {
        let user = nix::unistd::User::from_name(name)
            .map_err(|e| format!("cannot look up user {name} ({e})"))?
            .ok_or_else(|| {
                format!(
                    "user {name} does not exist; install the package (it creates fdi) or give --user"
                )
            })?;
        let cname = CString::new(name).map_err(|_| format!("user name {name:?} has a NUL"))?;
        let groups = nix::unistd::getgrouplist(&cname, user.gid)
            .map(|g| g.into_iter().map(|g| g.as_raw()).collect())
            .unwrap_or_else(|_| vec![user.gid.as_raw()]);
        Ok(Self { name: name.to_owned(), uid: user.uid.as_raw(), gid: user.gid.as_raw(), groups })
    }

    fn current() -> Result<Self, String> {
        let uid = nix::unistd::geteuid();
        let name = nix::unistd::User::from_uid(uid)
            .ok()
            .flatten()
            .map_or_else(|| uid.to_string(), |u| u.name);
        Self::named(&name).or_else(|_| {
            Ok(Self {
                name,
                uid: uid.as_raw(),
                gid: nix::unistd::getegid().as_raw(),
                groups: nix::unistd::getgroups()
                    .map(|g| g.into_iter().map(|g| g.as_raw()).collect())
                    .unwrap_or_default(),
            })
        })
    }

    fn is_caller(&self) -> bool {
        self.uid == nix::unistd::geteuid().as_raw()
    }

    /// Whether the mode bits of `meta` grant `want` (r = 4, w = 2, x = 1, or'ed).
    fn may(&self, meta: &std::fs::Metadata, want: u32) -> bool {
        if self.uid == 0 {
            return true;
        }
        let mode = meta.mode();
        let bits = if meta.uid() == self.uid {
            (mode >> 6) & 7
        } else if self.gid == meta.gid() || self.groups.contains(&meta.gid()) {
            (mode >> 3) & 7
        } else {
            mode & 7
        };
        bits & want == want
    }
}

fn owner_text(meta: &std::fs::Metadata) -> String {
    let user = nix::unistd::User::from_uid(meta.uid().into())
        .ok()
        .flatten()
        .map_or_else(|| meta.uid().to_string(), |u| u.name);
    let group = nix::unistd::Group::from_gid(meta.gid().into())
        .ok()
        .flatten()
        .map_or_else(|| meta.gid().to_string(), |g| g.name);
    format!("{user}:{group} {:04o}", meta.mode() & 0o7777)
}

/// `LimitRTPRIO=`, `LimitMEMLOCK=` and `User=` of one unit, with its drop-ins.
#[derive(Debug, Clone, Default)]
struct UnitSettings {
    user: Option<String>,
    rtprio: Option<u64>,
    memlock: Option<u64>,
}

fn parse_limit(v: &str) -> Option<u64> {
    let v = v.trim();
    if v == "infinity" {
        return Some(u64::MAX);
    }
    // A soft:hard pair: the soft one counts.
    let v = v.split(':').next()?.trim();
    let (num, mult) = match v.chars().last()? {
        'K' => (&v[..v.len() - 1], 1u64 << 10),
        'M' => (&v[..v.len() - 1], 1 << 20),
        'G' => (&v[..v.len() - 1], 1 << 30),
        'T' => (&v[..v.len() - 1], 1 << 40),
        _ => (v, 1),
    };
    num.trim().parse::<u64>().ok().map(|n| n.saturating_mul(mult))
}

fn read_unit(settings: &mut UnitSettings, path: &Path) {
    let Ok(text) = std::fs::read_to_string(path) else { return };
    for line in text.lines().map(str::trim) {
        if let Some(v) = line.strip_prefix("User=") {
            settings.user = Some(v.trim().to_owned()).filter(|s| !s.is_empty());
        } else if let Some(v) = line.strip_prefix("LimitRTPRIO=") {
            settings.rtprio = parse_limit(v);
        } else if let Some(v) = line.strip_prefix("LimitMEMLOCK=") {
            settings.memlock = parse_limit(v);
        }
    }
}

/// The unit `fdi-<process>@.service` in `dir`, then its drop-ins in
/// `/etc/systemd/system` (template, then instance), later wins.
fn unit_settings(dir: &Path, process: &str, instance: &str) -> Option<UnitSettings> {
    let file = dir.join(format!("fdi-{process}@.service"));
    if !file.exists() {
        return None;
    }
    let mut s = UnitSettings::default();
    read_unit(&mut s, &file);
    for d in [
        format!("/etc/systemd/system/fdi-{process}@.service.d"),
        format!("/etc/systemd/system/fdi-{process}@{instance}.service.d"),
    ] {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        let mut files: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "conf"))
            .collect();
        files.sort();
        for f in files {
            read_unit(&mut s, &f);
        }
    }
    Some(s)
}

/// What one FDI process maps when it runs: `VmSize` measured during `fdi
/// bench latency` on the development machine was 77 MiB (acquisition), 78
/// MiB (estimator) and 83 MiB (classifier); rounded up to 96 MiB. The
/// memlock check's estimate when the instance is not running to be read.
const TYPICAL_MAPPED: u64 = 96 << 20;

fn running_pid(instance: &str, process: &str) -> Option<u32> {
    let holder = runtime::InstanceLock::holder(instance, process)?;
    holder.split_whitespace().last()?.parse().ok()
}

/// The verdict for the port's RS-485 mode: what the driver says now
/// (TIOCGRS485), against `[link] rs485` (`asked`).
pub fn rs485_verdict(
    port: &str,
    state: std::io::Result<Option<acquisition::transport::Rs485>>,
    asked: bool,
) -> Finding {
    let line = |verdict, line| Finding { verdict, line };
    match (state, asked) {
        (Ok(Some(m)), _) => line(
            Verdict::Ok,
            format!(
                "serial port {port}: RS-485 mode on (RTS on send {}, after send {}, delays {}/{} ms)",
                m.rts_on_send, m.rts_after_send, m.delay_before_send_ms, m.delay_after_send_ms
            ),
        ),
        (Ok(None), true) => line(
            Verdict::Ok,
            format!(
                "serial port {port}: RS-485 mode off now; acquisition turns it on at open ([link] rs485 = true)"
            ),
        ),
        (Ok(None), false) => line(
            Verdict::Note,
            format!(
                "serial port {port}: RS-485 mode off; a UART whose transceiver follows RTS needs [link] rs485 = true"
            ),
        ),
        (Err(e), true) => line(
            Verdict::Fail,
            format!(
                "serial port {port}: [link] rs485 = true, but its driver has no RS-485 mode ({e}); a USB adapter switches the transceiver itself: set rs485 = false"
            ),
        ),
        (Err(_), false) => line(
            Verdict::Ok,
            format!(
                "serial port {port}: its driver has no RS-485 mode (a USB adapter or a pseudo-terminal switches direction itself)"
            ),
        ),
    }
}

/// The verdict for the adapter's buffering: `latency_timer` of an FTDI
/// adapter in ms (from sysfs), and the driver's ASYNC_LOW_LATENCY flag
/// (`Err(ENOTTY)` for a pseudo-terminal); `sets_it`: acquisition asks for
/// the flag at open (`[link] low_latency`).
pub fn latency_verdict(
    port: &str,
    latency_timer_ms: Option<u32>,
    flag: Result<bool, i32>,
    sets_it: bool,
) -> Finding {
    let fail = |line: String| Finding { verdict: Verdict::Fail, line };
    let ok = |line: String| Finding { verdict: Verdict::Ok, line };
    if let Some(ms) = latency_timer_ms
        && ms > 1
    {
        return fail(format!(
            "adapter of {port}: FTDI latency timer is {ms} ms, so frames wait up to {ms} ms in the adapter; install the package's udev rule (99-fdi-rs485.rules) and re-plug it, or write 1 to its latency_timer in sysfs"
        ));
    }
    match flag {
        Err(libc::ENOTTY) => ok(format!(
            "adapter of {port}: no UART driver (a pseudo-terminal): nothing holds bytes back"
        )),
        Ok(true) => ok(format!("adapter of {port}: low-latency mode is on")),
        Ok(false) if sets_it => ok(format!(
            "adapter of {port}: low-latency mode is off now; acquisition turns it on when it opens the port ([link] low_latency = true)"
        )),
        Ok(false) => fail(format!(
            "adapter of {port}: low-latency mode is off and [link] low_latency = false; set it to true (a USB adapter may hold bytes up to 16 ms)"
        )),
        Err(e) => Finding {
            verdict: Verdict::Note,
            line: format!(
                "adapter of {port}: its low-latency mode cannot be read ({})",
                std::io::Error::from_raw_os_error(e)
            ),
        },
    }
}

/// Runs every check; the report is the findings in order.
pub fn check(opts: &CheckOptions) -> Vec<Finding> {
    let mut out = Report::default();
    if let Some(ctx) = Context::new(opts, &mut out) {
        let c = configuration(&ctx, &mut out);
        let port = opts.port.clone().or_else(|| c.link.as_ref().and_then(|l| l.port.clone()));
        match &port {
            None => out.fail(format!(
                "serial port: none set; set port in [link] of {}/{}.toml to the adapter's /dev/serial/by-id/ name",
                runtime::config::config_dir().display(),
                ctx.instance
            )),
            Some(port) => check_port(&mut out, port, &ctx.instance, &ctx.account, c.link.as_ref()),
        }
        check_realtime(&mut out, &c.realtime(&ctx), &ctx.account, &ctx.instance);
        check_state_dir(&mut out, &ctx, opts.state_dir.as_deref());
        check_shm(&mut out, &ctx.account);
        check_model(&mut out, &c.classifier);
        if let Some(settings) = &c.plant_link {
            check_plant_link(&mut out, settings);
        }
        check_binaries(&mut out, &ctx.members);
        check_running(&mut out, &ctx.instance, &ctx.members);
    }
    out.0
}

/// What every check needs: the instance, the account it runs as, the
/// units, its configuration and the members of its plan.
#[derive(Debug)]
struct Context {
    instance: String,
    account: Account,
    /// Where the units are, if they are installed.
    units_dir: Option<PathBuf>,
    /// The unit of each FDI process (`None`: not installed).
    units: Vec<(&'static str, Option<UnitSettings>)>,
    file: ConfigFile,
    /// The members of the instance's plan, in stop order (acquisition first).
    members: Vec<&'static str>,
}

impl Context {
    /// The instance's name, units, account and configuration; `None` after
    /// the FAIL line of the first that is missing (nothing else can be checked).
    fn new(opts: &CheckOptions, out: &mut Report) -> Option<Self> {
        let instance = opts.instance.as_str();
        if let Err(e) = shared::ipc::validate_instance(instance) {
            out.fail(e.to_string());
            return None;
        }
        // The units, and from them the account and the limits.
        let units_dir = opts.units_dir.clone().or_else(|| {
            let d = PathBuf::from("/lib/systemd/system");
            d.join("fdi-acquisition@.service").exists().then_some(d)
        });
        let unit = |p| units_dir.as_deref().and_then(|d| unit_settings(d, p, instance));
        let units: Vec<_> = FDI_PROCESSES.iter().map(|&p| (p, unit(p))).collect();
        let user =
            opts.user.clone().or_else(|| units.iter().find_map(|(_, u)| u.as_ref()?.user.clone()));
        let account = match user.map_or_else(Account::current, |name| Account::named(&name)) {
            Ok(a) => a,
            Err(e) => {
                out.fail(e);
                return None;
            }
        };
        match &units_dir {
            Some(d) => out.note(format!(
                "checking for user {} with the units in {}",
                account.name,
                d.display()
            )),
            None => out.note(format!(
                "checking for user {} (no units installed: as fdi run would)",
                account.name
            )),
        }
        let file = match runtime::config::load_for(instance, opts.config.as_deref()) {
            Ok(f) => f,
            Err(e) => {
                out.fail(format!("{e}"));
                return None;
            }
        };
        if file.files().next().is_none() {
            out.note(format!(
                "configuration: no file (looked for {0}/fdi.toml and {0}/{instance}.toml): every setting at its default",
                runtime::config::config_dir().display()
            ));
        }
        let members = in_stop_order(&plan::members(&file, false));
        Some(Self { instance: instance.to_owned(), account, units_dir, units, file, members })
    }

    fn unit(&self, member: &str) -> Option<&UnitSettings> {
        self.units.iter().find(|(m, _)| *m == member).and_then(|(_, u)| u.as_ref())
    }
}

/// The members every instance has, in stop order: their units give the account.
const FDI_PROCESSES: [&str; 3] = [ACQUISITION, ESTIMATOR, CLASSIFIER];

/// Each member's configuration, resolved as the process resolves it at its
/// start; `None` where it cannot be (a FAIL line says why).
#[derive(Debug)]
struct Configured {
    link: Option<LinkConfig>,
    estimator: Option<estimator::RunOptions>,
    classifier: Result<classifier::Settings, Option<ModelError>>,
    plant_link: Option<plant_link::Settings>,
}

impl Default for Configured {
    fn default() -> Self {
        Self { link: None, estimator: None, classifier: Err(None), plant_link: None }
    }
}

impl Configured {
    /// Each member's `realtime` table, named as in the configuration, with its unit.
    fn realtime<'a>(
        &self,
        ctx: &'a Context,
    ) -> Vec<(&'static str, &'static str, Realtime, Option<&'a UnitSettings>)> {
        ctx.members
            .iter()
            .filter_map(|&m| {
                let (table, rt) = match m {
                    ACQUISITION => ("link", self.link.as_ref()?.realtime),
                    ESTIMATOR => ("estimator", self.estimator.as_ref()?.realtime),
                    CLASSIFIER => ("classifier", self.classifier.as_ref().ok()?.config.realtime),
                    _ => return None,
                };
                Some((m, table, rt, ctx.unit(m)))
            })
            .collect()
    }
}

/// The configuration section: each member's tables, then `[storage]`; one
/// OK line when every file read is valid.
fn configuration(ctx: &Context, out: &mut Report) -> Configured {
    let mut fails = Vec::new();
    let mut c = Configured::default();
    for &m in &ctx.members {
        match m {
            ACQUISITION => c.link = acquisition_config(&ctx.file, &mut fails),
            ESTIMATOR => c.estimator = estimator_config(&ctx.instance, &ctx.file, &mut fails),
            CLASSIFIER => c.classifier = classifier_config(&ctx.instance, &ctx.file, &mut fails),
            PLANT_LINK => c.plant_link = plant_link_config(&ctx.instance, &ctx.file, &mut fails),
            _ => {}
        }
    }
    if let Err(e) = ctx.file.storage() {
        fails.push(format!("configuration: {e}"));
    }
    let ok = fails.is_empty();
    for f in fails {
        out.fail(f);
    }
    let files: Vec<String> = ctx.file.files().map(|p| p.display().to_string()).collect();
    if ok && !files.is_empty() {
        out.ok(format!("configuration: {} read and valid", files.join(", ")));
    }
    c
}

/// acquisition's `[link]` and `[scaling]`, through the resolver acquisition
/// itself uses (`ConfigFile::get`); the link even when the scaling fails.
/// The port is checked on its own (it may come from `--port`).
fn acquisition_config(file: &ConfigFile, fails: &mut Vec<String>) -> Option<LinkConfig> {
    if let Err(e) = file.get::<shared::Scaling>() {
        fails.push(format!("configuration: {e}"));
    }
    file.get::<LinkConfig>().map_err(|e| fails.push(format!("configuration: {e}"))).ok()
}

/// The estimator's tables, as its process resolves them.
fn estimator_config(
    instance: &str,
    file: &ConfigFile,
    fails: &mut Vec<String>,
) -> Option<estimator::RunOptions> {
    let args = EstimatorArgs { common: Common::for_instance(instance), ..EstimatorArgs::default() };
    // The state directory is only joined to the checkpoint's name here.
    estimator::resolve(file, &args, Path::new(""))
        .map_err(|e| fails.push(format!("configuration: {e}")))
        .ok()
}

/// The classifier's tables and its model, as its process resolves them
/// (a model that does not load is its own FAIL line, in [`check_model`]).
fn classifier_config(
    instance: &str,
    file: &ConfigFile,
    fails: &mut Vec<String>,
) -> Result<classifier::Settings, Option<ModelError>> {
    let args = ClassifierArgs { common: Common::for_instance(instance), ..Default::default() };
    // Nothing is written: the state directory only names the default log.
    classifier::resolve(file, &args, Path::new("")).map_err(|e| match e {
        classifier::SettingsError::Model(m) => Some(m),
        other => {
            fails.push(format!("configuration: {other}"));
            None
        }
    })
}

/// plant-link's `[mqtt]`, as its process resolves it.
fn plant_link_config(
    instance: &str,
    file: &ConfigFile,
    fails: &mut Vec<String>,
) -> Option<plant_link::Settings> {
    plant_link::resolve(file, instance)
        .map_err(|e| fails.push(format!("configuration: {e}")))
        .ok()
        .flatten()
}

/// The classifier's model loads, as the classifier resolved it (a relative
/// path is relative to the last config file read).
fn check_model(out: &mut Report, model: &Result<classifier::Settings, Option<ModelError>>) {
    match model {
        Ok(s) => {
            out.ok(format!("model {}: loads ({} classes)", s.model.name(), s.model.n_classes()))
        }
        Err(Some(e)) => out.fail(format!("model: {e}")),
        Err(None) => {}
    }
}

/// plant-link's files (TLS, password) read and its broker's name resolved,
/// as it does at its start.
fn check_plant_link(out: &mut Report, s: &plant_link::Settings) {
    let security = match s.security {
        plant_link::Security::Plain => "plain TCP",
        plant_link::Security::Tls { .. } => "TLS",
    };
    match plant_link::Connect::prepare(s) {
        Ok(c) => out.ok(format!(
            "plant link: broker {} ({security}): its files read, its host resolves",
            c.address
        )),
        Err(e) => out.fail(format!("plant link: {e}")),
    }
}

/// The state directory the account must create and write.
fn check_state_dir(out: &mut Report, ctx: &Context, given: Option<&Path>) {
    let systemd = ctx.units_dir.is_some();
    let state_dir = match given {
        Some(d) => Ok(std::path::absolute(d).unwrap_or_else(|_| d.to_owned())),
        None if systemd => Ok(PathBuf::from("/var/lib/fdi").join(&ctx.instance)),
        None => runtime::state::default_dir(&ctx.instance).map_err(|e| e.to_string()),
    };
    match state_dir {
        Err(e) => out.fail(format!("state directory: {e}")),
        Ok(dir) => check_dir(out, "state directory", &dir, &ctx.account, systemd),
    }
}

/// Every member's binary, beside this one (as installed; nothing is built here).
fn check_binaries(out: &mut Report, members: &[&str]) {
    let dir = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_owned));
    let missing: Vec<&str> = members
        .iter()
        .copied()
        .filter(|b| !dir.as_ref().is_some_and(|d| d.join(b).is_file()))
        .collect();
    let shown = dir.as_ref().map_or_else(|| "?".into(), |d| d.display().to_string());
    if missing.is_empty() {
        out.ok(format!("binaries: {} in {shown}", members.join(", ")));
    } else {
        out.fail(format!(
            "binaries: {} missing in {shown}; install the package (or all binaries in one directory)",
            missing.join(", ")
        ));
    }
}

/// Whether the instance runs: who holds its members' locks and the launcher's.
fn check_running(out: &mut Report, instance: &str, members: &[&str]) {
    let running: Vec<String> = members
        .iter()
        .chain(&["fdi"])
        .filter_map(|p| runtime::InstanceLock::holder(instance, p))
        .collect();
    if !running.is_empty() {
        out.note(format!("instance {instance} is running: {}", running.join(", ")));
    }
}

/// Each `realtime` table asked for, against the limits its process will
/// have: the unit's, or the caller's when no unit is installed.
fn check_realtime(
    out: &mut Report,
    wishes: &[(&str, &str, Realtime, Option<&UnitSettings>)],
    account: &Account,
    instance: &str,
) {
    let online = runtime::realtime::online_cpus();
    let isolated = std::fs::read_to_string("/sys/devices/system/cpu/isolated")
        .map(|t| runtime::realtime::parse_cpu_list(&t))
        .unwrap_or_default();
    let mut any_rt = false;
    for (process, table, rt, unit) in wishes {
        let (process, table, rt) = (*process, *table, *rt);
        if !rt.is_requested() {
            continue;
        }
        any_rt = true;
        let limits = match unit {
            Some(u) => Limits {
                rtprio: u.rtprio.unwrap_or(0),
                memlock: u.memlock.unwrap_or(8 << 20),
                cap_sys_nice: account.uid == 0,
                cap_ipc_lock: account.uid == 0,
            },
            None if account.is_caller() => Limits::current(),
            None => {
                Limits { rtprio: 0, memlock: 8 << 20, cap_sys_nice: false, cap_ipc_lock: false }
            }
        };
        let mapped = running_pid(instance, process)
            .and_then(runtime::realtime::mapped_bytes_of)
            .unwrap_or(TYPICAL_MAPPED);
        let refusals = rt.check(&limits, &online, mapped);
        let whose = match unit {
            Some(_) => format!("fdi-{process}@.service"),
            None if account.is_caller() => "this shell".into(),
            None => "a login shell of that user".into(),
        };
        if refusals.is_empty() {
            out.ok(format!("[{table}.realtime]: allowed by the limits of {whose}"));
        }
        for r in refusals {
            out.fail(format!("[{table}.realtime] {r} (limits of {whose})"));
        }
        if let Some(cpu) = rt.cpu
            && online.contains(&cpu)
            && !isolated.contains(&cpu)
        {
            out.note(format!(
                    "[{table}.realtime] cpu = {cpu} is not isolated; other work shares it (isolcpus={cpu} on the kernel command line keeps it free)"
                ),
            );
        }
    }
    if any_rt
        && std::fs::read_to_string("/sys/kernel/realtime").map(|t| t.trim() == "1").unwrap_or(false)
    {
        out.ok("kernel: PREEMPT_RT".into());
    } else if any_rt {
        out.note(
            "kernel: not PREEMPT_RT (linux-image-rt-amd64 gives bounded wake-up latency)".into(),
        );
    }
}

fn check_port(
    out: &mut Report,
    port: &str,
    instance: &str,
    account: &Account,
    link: Option<&LinkConfig>,
) {
    let path = Path::new(port);
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(_) => {
            out.fail(format!(
                    "serial port {port} does not exist; plug in the adapter, or set [link] port to its name under /dev/serial/by-id/"
                ),
            );
            return;
        }
    };
    let real = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_owned());
    if !port.starts_with("/dev/serial/by-id/") && real.to_string_lossy().contains("ttyUSB") {
        out.note(format!(
                "serial port {port}: a ttyUSB number can change at the next boot or re-plug; name it by /dev/serial/by-id/"
            ));
    }
    if account.may(&meta, 6) {
        out.ok(format!(
            "serial port {port}: user {} may read and write it ({})",
            account.name,
            owner_text(&meta)
        ));
    } else {
        let group = nix::unistd::Group::from_gid(meta.gid().into())
            .ok()
            .flatten()
            .map_or_else(|| meta.gid().to_string(), |g| g.name);
        let what_to_do = if meta.mode() & 0o060 == 0o060 && meta.gid() != 0 {
            format!("add the user to group {group} (adduser {} {group})", account.name)
        } else {
            "install the package's udev rule (group dialout, mode 0660) and re-plug the adapter"
                .to_owned()
        };
        out.fail(format!(
            "serial port {port}: user {} may not read and write it ({}); {what_to_do}",
            account.name,
            owner_text(&meta),
        ));
    }
    // Exclusive open: unless this instance's acquisition already holds it.
    let baud = link.map_or(shared::BAUD, |l| l.baud);
    if let Some(holder) = runtime::InstanceLock::holder(instance, "acquisition") {
        out.ok(format!("serial port {port}: in use by this instance ({holder})"));
        return;
    }
    match acquisition::transport::SerialTransport::open(port, baud) {
        Ok(t) => {
            out.ok(format!("serial port {port}: opens exclusively at {baud} 8N1"));
            let timer = acquisition::transport::latency_timer_ms(port);
            let flag = t.low_latency().map_err(|e| e.raw_os_error().unwrap_or(0));
            out.0.push(latency_verdict(port, timer, flag, link.is_none_or(|l| l.low_latency)));
            out.0.push(rs485_verdict(port, t.rs485(), link.is_some_and(|l| l.rs485)));
        }
        Err(e) => out.fail(format!("{e}")),
    }
}

/// A directory the account must be able to create and write.
fn check_dir(out: &mut Report, what: &str, dir: &Path, account: &Account, systemd_makes_it: bool) {
    // The directory, or the nearest parent that exists (it will be created).
    let mut existing = dir.to_owned();
    while !existing.exists() {
        match existing.parent() {
            Some(p) => existing = p.to_owned(),
            None => break,
        }
    }
    let shown = dir.display();
    if existing != dir && systemd_makes_it && dir.starts_with("/var/lib/fdi") {
        out.ok(format!(
            "{what} {shown}: systemd creates /var/lib/fdi for the unit (StateDirectory=fdi)"
        ));
        return;
    }
    let Ok(meta) = std::fs::metadata(&existing) else {
        out.fail(format!("{what} {shown}: cannot be reached; give a writable --state-dir"));
        return;
    };
    if !meta.is_dir() {
        out.fail(format!("{what} {shown}: {} is not a directory", existing.display()));
        return;
    }
    if !account.may(&meta, 3) {
        out.fail(format!(
                "{what} {shown}: user {} may not write {} ({}); chown it to the user or give another --state-dir",
                account.name,
                existing.display(),
                owner_text(&meta)
            ),
        );
        return;
    }
    if account.is_caller() {
        // The real thing: a read-only mount or a full disk shows here.
        let probe = existing.join(format!(".fdi-check-{}", std::process::id()));
        match std::fs::write(&probe, b"fdi check\n") {
            Ok(()) => {
                let _ = std::fs::remove_file(&probe);
            }
            Err(e) => {
                out.fail(format!(
                    "{what} {shown}: cannot write in {} ({e}); give a writable --state-dir",
                    existing.display()
                ));
                return;
            }
        }
    }
    let free = nix::sys::statvfs::statvfs(&existing)
        .map(|s| s.blocks_available() * s.fragment_size())
        .unwrap_or(0);
    if existing != dir {
        // say what is true: it is not there yet, and where it will be made
        out.note(format!(
            "{what} {shown}: does not exist yet; will be created in {}, writable by {} ({} MiB free)",
            existing.display(),
            account.name,
            free >> 20
        ));
    } else {
        out.ok(format!("{what} {shown}: writable by {} ({} MiB free)", account.name, free >> 20));
    }
}

fn check_shm(out: &mut Report, account: &Account) {
    let root = shared::ipc::root();
    let shm = Path::new("/dev/shm");
    match std::fs::metadata(shm) {
        Ok(m) if m.is_dir() && account.may(&m, 3) => {}
        Ok(m) => {
            out.fail(format!(
                "shared memory: /dev/shm is not writable by {} ({})",
                account.name,
                owner_text(&m)
            ));
            return;
        }
        Err(e) => {
            out.fail(format!("shared memory: /dev/shm is missing ({e}); mount a tmpfs there"));
            return;
        }
    }
    let mut existing = root.clone();
    while !existing.exists() {
        match existing.parent() {
            Some(p) => existing = p.to_owned(),
            None => break,
        }
    }
    let usable = std::fs::metadata(&existing).is_ok_and(|m| m.is_dir() && account.may(&m, 3));
    if !usable {
        out.fail(format!(
                "shared memory root {}: user {} may not create or write {}; chown -R {} it while no instance runs (the package's tmpfiles rule makes it so at boot)",
                root.display(),
                account.name,
                existing.display(),
                account.name
            ),
        );
        return;
    }
    if account.is_caller()
        && let Err(e) = shared::ipc::node("fdi-check")
    {
        out.fail(format!("shared memory root {}: {e}", root.display()));
        return;
    }
    let free = nix::sys::statvfs::statvfs(shm)
        .map(|s| s.blocks_available() * s.fragment_size())
        .unwrap_or(0);
    // An instance maps a few MiB of segments (its subscriber buffers).
    if free < 64 << 20 {
        out.fail(format!(
                "shared memory: /dev/shm has {} MiB free; an instance needs some tens of MiB (enlarge the tmpfs)",
                free >> 20
            ),
        );
        return;
    }
    out.ok(format!(
        "shared memory root {}: usable by {} (/dev/shm {} MiB free)",
        root.display(),
        account.name,
        free >> 20
    ));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ftdi_adapter_at_16_ms_fails_and_a_pty_passes() {
        let v = latency_verdict("/dev/ttyUSB0", Some(16), Ok(false), true);
        assert_eq!(v.verdict, Verdict::Fail);
        assert!(v.line.contains("16 ms") && v.line.contains("udev rule"), "{}", v.line);
        assert_eq!(latency_verdict("/dev/ttyUSB0", Some(1), Ok(true), true).verdict, Verdict::Ok);
        assert_eq!(
            latency_verdict("/dev/pts/3", None, Err(libc::ENOTTY), true).verdict,
            Verdict::Ok
        );
        let v = latency_verdict("/dev/ttyS0", None, Ok(false), false);
        assert_eq!(v.verdict, Verdict::Fail);
        assert!(v.line.contains("low_latency = false"), "{}", v.line);
        assert_eq!(latency_verdict("/dev/ttyS0", None, Ok(false), true).verdict, Verdict::Ok);
    }

    #[test]
    fn the_rs485_mode_is_judged_against_the_link_table() {
        use acquisition::transport::Rs485;
        let enotty = || Err(std::io::Error::from_raw_os_error(libc::ENOTTY));
        let v = rs485_verdict("/dev/ttyUSB0", enotty(), true);
        assert_eq!(v.verdict, Verdict::Fail);
        assert!(
            v.line.contains("rs485 = true") && v.line.contains("set rs485 = false"),
            "{}",
            v.line
        );
        assert_eq!(rs485_verdict("/dev/ttyUSB0", enotty(), false).verdict, Verdict::Ok);
        let on = Rs485 {
            rts_on_send: true,
            rts_after_send: false,
            delay_before_send_ms: 0,
            delay_after_send_ms: 2,
        };
        let v = rs485_verdict("/dev/ttyS1", Ok(Some(on)), true);
        assert_eq!(v.verdict, Verdict::Ok);
        assert!(v.line.contains("RS-485 mode on") && v.line.contains("0/2 ms"), "{}", v.line);
        assert_eq!(rs485_verdict("/dev/ttyS1", Ok(None), false).verdict, Verdict::Note);
    }

    #[test]
    fn unit_limits_parse_like_systemd() {
        assert_eq!(parse_limit("infinity"), Some(u64::MAX));
        assert_eq!(parse_limit("95"), Some(95));
        assert_eq!(parse_limit("64M"), Some(64 << 20));
        assert_eq!(parse_limit("8K:16K"), Some(8 << 10));
    }

    fn context(text: &str) -> Context {
        let file = ConfigFile::parse(Path::new("/etc/fdi/motor0.toml"), text).unwrap();
        Context {
            instance: "motor0".into(),
            account: Account::current().unwrap(),
            units_dir: None,
            units: Vec::new(),
            members: in_stop_order(&plan::members(&file, false)),
            file,
        }
    }

    #[test]
    fn every_member_of_the_plan_is_checked_the_plant_link_when_a_broker_is_set() {
        let sut = context("");
        let mut out = Report::default();
        let c = configuration(&sut, &mut out);
        assert_eq!(sut.members, [ACQUISITION, ESTIMATOR, CLASSIFIER]);
        assert!(c.link.is_some() && c.estimator.is_some() && c.classifier.is_ok());
        assert!(c.plant_link.is_none());
        let tables: Vec<_> = c.realtime(&sut).iter().map(|w| (w.0, w.1)).collect();
        assert_eq!(
            tables,
            [(ACQUISITION, "link"), (ESTIMATOR, "estimator"), (CLASSIFIER, "classifier")]
        );

        let sut = context("[mqtt]\nhost = \"localhost\"\nplain = true\n");
        let mut out = Report::default();
        let c = configuration(&sut, &mut out);
        assert_eq!(sut.members, [ACQUISITION, ESTIMATOR, CLASSIFIER, PLANT_LINK]);
        assert_eq!(
            c.plant_link.as_ref().map(|s| (s.host.as_str(), s.port)),
            Some(("localhost", 1883))
        );
        assert!(out.0.iter().all(|f| f.verdict != Verdict::Fail), "{:?}", out.0);
        assert_eq!(c.realtime(&sut).len(), 3, "plant-link has no real-time table");
    }

    #[test]
    fn a_broken_mqtt_table_is_a_configuration_failure() {
        let sut = context("[mqtt]\nhost = \"localhost\"\nbogus = 1\n");
        let mut out = Report::default();
        let c = configuration(&sut, &mut out);
        assert!(c.plant_link.is_none());
        let fails: Vec<_> = out.0.iter().filter(|f| f.verdict == Verdict::Fail).collect();
        assert_eq!(fails.len(), 1, "{fails:?}");
        assert!(
            fails[0].line.starts_with("configuration: ") && fails[0].line.contains("bogus"),
            "{}",
            fails[0].line
        );
    }
}
