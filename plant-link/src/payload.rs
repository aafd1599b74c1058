//! The JSON the plant sees: the state ([`StateRecord`], retained on
//! `<prefix>/<instance>/state`) and the events ([`EventRecord`], on
//! `<prefix>/<instance>/events`). The records are made on the diagnosis
//! side and turned into text on the forwarding side ([`state_json`],
//! [`event_json`]).
//!
//! A number that is not finite (an unknown R̂) is `null`.
//!
//! The state carries the size of the departure from the healthy motor
//! whatever the class: `delta_r_ohm` (ΔR̂, Ω), `delta_i_a` (Δī, A) and
//! their standard deviations `delta_r_sd`, `delta_i_sd`; and `why`, the
//! sentence saying why the instant decision named no class
//! ([`shared::why::text`]), only when there is one.

use std::time::SystemTime;

use serde::{Deserialize, Serialize};
use shared::{Diagnosis, DiagnosisState, LinkHealth};

/// What is reported: the class (only in state `ok`) and the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reported {
    /// The reported class number; `None` unless a class holds.
    pub class: Option<i32>,
    /// The diagnosis state.
    pub state: DiagnosisState,
}

impl Reported {
    /// What `d` reports.
    pub fn of(d: &Diagnosis) -> Self {
        let state = d.state();
        let class =
            (state == DiagnosisState::Ok && d.reported_class >= 0).then_some(d.reported_class);
        Self { class, state }
    }

    /// The state the plant link itself reports when the classifier is silent.
    pub const STALE: Self = Self { class: None, state: DiagnosisState::Stale };
}

/// The link's health as the state shows it (from acquisition's last
/// `LinkHealth`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinkView {
    /// The port is open and frames arrive; false too when no report came
    /// for [`crate::report::LINK_STALE`].
    pub connected: bool,
    /// Valid frames decoded so far.
    pub frames_good: u64,
    /// Candidate frames rejected (no EOT, bad checksum, code out of range).
    pub frames_bad: u64,
    /// Bytes dropped looking for a frame's start.
    pub bytes_dropped: u64,
    /// Frame slots that passed without a frame.
    pub deadline_misses: u64,
    /// Times the port was reopened.
    pub reopens: u64,
    /// Frames the estimator held out of the estimate (they passed the
    /// protocol's checks but not the gate), from the last diagnosis.
    pub frames_gated: u64,
    /// The line's bit-error rate as its detected errors show it.
    pub ber: f64,
    /// Estimated frames per frame that pass every check altered; above
    /// the classifier's `undetected_max` the state is `degraded`.
    pub undetected_per_frame: f64,
}

impl LinkView {
    /// The view of `h`, with the gate's count and the line's rates of
    /// diagnosis `d`; `fresh`: reported recently enough to be believed.
    pub fn of(h: &LinkHealth, d: &Diagnosis, fresh: bool) -> Self {
        Self {
            connected: fresh && h.connected != 0,
            frames_good: h.frames_good,
            frames_bad: h.bad_eot + h.bad_checksum + h.bad_range,
            bytes_dropped: h.bad_sot,
            deadline_misses: h.deadline_misses,
            reopens: h.reopens,
            frames_gated: d.gated,
            ber: d.ber,
            undetected_per_frame: d.undetected_rate,
        }
    }
}

/// One state publication.
#[derive(Debug, Clone, PartialEq)]
pub struct StateRecord {
    /// What is reported.
    pub reported: Reported,
    /// Posterior of each class of the model (empty when unknown).
    pub posteriors: Vec<f64>,
    /// R̂ (Ω).
    pub r_ohm: f64,
    /// K̂_E (V/rpm).
    pub ke_v_per_rpm: f64,
    /// ΔR̂ (Ω), the resistance beyond the healthy coil's.
    pub delta_r_ohm: f64,
    /// Its standard deviation (Ω).
    pub delta_r_sd: f64,
    /// Δī (A), the mean current beyond the healthy motor's at this speed.
    pub delta_i_a: f64,
    /// Its standard deviation (A).
    pub delta_i_sd: f64,
    /// Why the instant decision named no class ([`shared::why::text`]);
    /// empty when it named one.
    pub why: &'static str,
    /// The link, if acquisition has reported.
    pub link: Option<LinkView>,
    /// The frame's motor time (s): its sequence number × the frame period;
    /// `None` for a diagnosis without a frame (a heartbeat).
    pub motor_time_s: Option<f64>,
    /// When the record was made.
    pub time: SystemTime,
}

/// One change of what is reported.
#[derive(Debug, Clone, PartialEq)]
pub struct EventRecord {
    /// Before the change (`None`: the first since the queue file was made).
    pub before: Option<Reported>,
    /// After it.
    pub after: Reported,
    /// R̂ (Ω) of the diagnosis that changed it.
    pub r_ohm: f64,
    /// K̂_E (V/rpm).
    pub ke_v_per_rpm: f64,
    /// As [`StateRecord::motor_time_s`].
    pub motor_time_s: Option<f64>,
    /// When it changed.
    pub time: SystemTime,
}

/// RFC 3339 in UTC, to the millisecond: `2026-12-16T20:13:04.123Z`.
pub fn rfc3339(t: SystemTime) -> String {
    use time::format_description::well_known::Rfc3339;
    let t = time::OffsetDateTime::from(t);
    let t = t.replace_millisecond(t.millisecond()).unwrap_or(t);
    t.format(&Rfc3339).unwrap_or_default()
}

/// `{class, class_name, state}`.
#[derive(Debug, Serialize, Deserialize)]
struct ReportedJson<'a> {
    class: Option<i32>,
    #[serde(borrow)]
    class_name: Option<std::borrow::Cow<'a, str>>,
    state: std::borrow::Cow<'a, str>,
}

/// Class number → name: `names[class]`, else `class N`.
pub fn class_name(names: &[String], class: i32) -> String {
    usize::try_from(class)
        .ok()
        .and_then(|i| names.get(i))
        .cloned()
        .unwrap_or_else(|| format!("class {class}"))
}

fn reported_json<'a>(r: &Reported, names: &[String]) -> ReportedJson<'a> {
    ReportedJson {
        class: r.class,
        class_name: r.class.map(|c| class_name(names, c).into()),
        state: r.state.as_str().into(),
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

#[derive(Serialize)]
struct StateJson<'a> {
    class: Option<i32>,
    class_name: Option<std::borrow::Cow<'a, str>>,
    state: &'static str,
    posteriors: Vec<Option<f64>>,
    r_ohm: Option<f64>,
    ke_v_per_rpm: Option<f64>,
    delta_r_ohm: Option<f64>,
    delta_r_sd: Option<f64>,
    delta_i_a: Option<f64>,
    delta_i_sd: Option<f64>,
    #[serde(skip_serializing_if = "str::is_empty")]
    why: &'static str,
    link: Option<LinkView>,
    motor_time_s: Option<f64>,
    time: String,
}

/// The state topic's payload.
pub fn state_json(s: &StateRecord, names: &[String]) -> String {
    let j = StateJson {
        class: s.reported.class,
        class_name: s.reported.class.map(|c| class_name(names, c).into()),
        state: s.reported.state.as_str(),
        posteriors: s.posteriors.iter().copied().map(finite).collect(),
        r_ohm: finite(s.r_ohm),
        ke_v_per_rpm: finite(s.ke_v_per_rpm),
        delta_r_ohm: finite(s.delta_r_ohm),
        delta_r_sd: finite(s.delta_r_sd),
        delta_i_a: finite(s.delta_i_a),
        delta_i_sd: finite(s.delta_i_sd),
        why: s.why,
        link: s.link,
        motor_time_s: s.motor_time_s.and_then(finite),
        time: rfc3339(s.time),
    };
    serde_json::to_string(&j).unwrap_or_default()
}

#[derive(Serialize)]
struct EventJson<'a> {
    seq: u64,
    before: Option<ReportedJson<'a>>,
    after: ReportedJson<'a>,
    r_ohm: Option<f64>,
    ke_v_per_rpm: Option<f64>,
    motor_time_s: Option<f64>,
    time: String,
}

/// An event's payload, numbered `seq` (also the line of the queue file).
pub fn event_json(e: &EventRecord, seq: u64, names: &[String]) -> String {
    let j = EventJson {
        seq,
        before: e.before.as_ref().map(|r| reported_json(r, names)),
        after: reported_json(&e.after, names),
        r_ohm: finite(e.r_ohm),
        ke_v_per_rpm: finite(e.ke_v_per_rpm),
        motor_time_s: e.motor_time_s.and_then(finite),
        time: rfc3339(e.time),
    };
    serde_json::to_string(&j).unwrap_or_default()
}

/// The `after` of an event's payload: what was last reported when the
/// queue file was written, so that a restarted plant link goes on from it.
pub fn after_of(event: &str) -> Option<Reported> {
    #[derive(Deserialize)]
    struct Ev<'a> {
        #[serde(borrow)]
        after: ReportedJson<'a>,
    }
    let e: Ev<'_> = serde_json::from_str(event).ok()?;
    let state = DiagnosisState::parse(&e.after.state)?;
    Some(Reported { class: e.after.class, state })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        vec!["fault free".into(), "+2 Ω on a phase".into()]
    }

    fn keys(v: &serde_json::Value) -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    }

    #[test]
    fn state_has_exactly_the_documented_keys() {
        let s = StateRecord {
            reported: Reported { class: Some(1), state: DiagnosisState::Ok },
            posteriors: vec![0.01, 0.99],
            r_ohm: 2.33,
            ke_v_per_rpm: f64::NAN,
            delta_r_ohm: 0.165,
            delta_r_sd: 0.004,
            delta_i_a: f64::NAN,
            delta_i_sd: f64::NAN,
            why: "",
            link: Some(LinkView::of(
                &LinkHealth {
                    connected: 1,
                    frames_good: 9,
                    bad_checksum: 2,
                    bad_eot: 1,
                    ..LinkHealth::default()
                },
                &Diagnosis { gated: 4, ber: 1e-3, undetected_rate: 9e-5, ..Diagnosis::default() },
                true,
            )),
            motor_time_s: Some(1.5),
            time: SystemTime::UNIX_EPOCH,
        };
        let v: serde_json::Value = serde_json::from_str(&state_json(&s, &names())).unwrap();
        let want = [
            "class",
            "class_name",
            "state",
            "posteriors",
            "r_ohm",
            "ke_v_per_rpm",
            "delta_r_ohm",
            "delta_r_sd",
            "delta_i_a",
            "delta_i_sd",
            "link",
            "motor_time_s",
            "time",
        ];
        let mut want: Vec<String> = want.iter().map(|s| (*s).to_owned()).collect();
        want.sort();
        assert_eq!(keys(&v), want);
        assert_eq!(v["class"], 1);
        assert_eq!(v["class_name"], "+2 Ω on a phase");
        assert_eq!(v["state"], "ok");
        assert_eq!(v["posteriors"], serde_json::json!([0.01, 0.99]));
        assert_eq!(v["ke_v_per_rpm"], serde_json::Value::Null);
        assert_eq!((&v["delta_r_ohm"], &v["delta_r_sd"]), (&0.165.into(), &0.004.into()));
        assert_eq!(v["delta_i_a"], serde_json::Value::Null);
        assert_eq!(v["time"], "1970-01-01T00:00:00Z");
        assert_eq!(
            keys(&v["link"]),
            [
                "ber",
                "bytes_dropped",
                "connected",
                "deadline_misses",
                "frames_bad",
                "frames_gated",
                "frames_good",
                "reopens",
                "undetected_per_frame"
            ]
        );
        assert_eq!(v["link"]["frames_bad"], 3);
        assert_eq!(v["link"]["frames_gated"], 4);
        assert_eq!(v["link"]["ber"], 1e-3);
        assert_eq!(v["link"]["connected"], true);
    }

    #[test]
    fn no_class_is_null_and_names_nothing() {
        let d = Diagnosis {
            reported_class: shared::CLASS_NONE,
            state: DiagnosisState::Changing as u8,
            ..Diagnosis::default()
        };
        let r = Reported::of(&d);
        assert_eq!(r, Reported { class: None, state: DiagnosisState::Changing });
        let s = StateRecord {
            reported: r,
            posteriors: vec![],
            r_ohm: 0.0,
            ke_v_per_rpm: 0.0,
            delta_r_ohm: 0.61,
            delta_r_sd: 0.02,
            delta_i_a: 0.0,
            delta_i_sd: 0.01,
            why: shared::why::text(shared::why::SETTLING),
            link: None,
            motor_time_s: None,
            time: SystemTime::UNIX_EPOCH,
        };
        let v: serde_json::Value = serde_json::from_str(&state_json(&s, &names())).unwrap();
        assert_eq!(
            (&v["class"], &v["class_name"], &v["link"], &v["motor_time_s"]),
            (
                &serde_json::Value::Null,
                &serde_json::Value::Null,
                &serde_json::Value::Null,
                &serde_json::Value::Null
            )
        );
        assert_eq!(v["state"], "changing");
        // the size of the departure, and why no class
        assert_eq!((&v["delta_r_ohm"], &v["delta_i_sd"]), (&0.61.into(), &0.01.into()));
        assert_eq!(v["why"], "no class credible while the estimate settles");
    }

    #[test]
    fn event_has_seq_before_and_after_and_round_trips_its_after() {
        let e = EventRecord {
            before: Some(Reported { class: Some(0), state: DiagnosisState::Ok }),
            after: Reported { class: None, state: DiagnosisState::Changing },
            r_ohm: 2.3,
            ke_v_per_rpm: 0.01,
            motor_time_s: Some(3.0),
            time: SystemTime::UNIX_EPOCH + std::time::Duration::from_micros(1_234_567),
        };
        let text = event_json(&e, 42, &names());
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            keys(&v),
            ["after", "before", "ke_v_per_rpm", "motor_time_s", "r_ohm", "seq", "time"]
        );
        assert_eq!(v["seq"], 42);
        assert_eq!(
            v["before"],
            serde_json::json!({"class": 0, "class_name": "fault free", "state": "ok"})
        );
        assert_eq!(
            v["after"],
            serde_json::json!({"class": null, "class_name": null, "state": "changing"})
        );
        assert_eq!(v["time"], "1970-01-01T00:00:01.234Z");
        assert_eq!(after_of(&text), Some(e.after));
        let first = EventRecord { before: None, ..e };
        let v: serde_json::Value = serde_json::from_str(&event_json(&first, 1, &names())).unwrap();
        assert_eq!(v["before"], serde_json::Value::Null);
    }

    #[test]
    fn a_class_past_the_names_is_numbered() {
        assert_eq!(class_name(&names(), 5), "class 5");
    }
}
