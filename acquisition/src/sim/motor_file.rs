//! Motor files: a board-sim [`Profile`] in TOML, so that board-sim runs any
//! motor. The shipped ones (`motors/*.toml` at the repository's root:
//! `paper`, `fan-12v`, `pump-48v`, `conveyor-24v`) are built in by name;
//! any other is read from its path. `motors/paper.toml` is the format by
//! example, every key with what it is:
//!
//! ```toml
//! name = "fan-12v"     # optional: the file's stem
//! supply_v = 12.0      # V, nominal bridge supply
//! substeps = 40        # integration sub-steps per frame period
//! [electrical]         # r20_ohm, ke_v_per_rpm, l_h, kt_nm_per_a, pole_pairs
//! [mechanical]         # j_kgm2, coulomb_nm, viscous_nm_s
//! [thermal]            # r_th_k_per_w, tau_s, ambient_c
//! [drive]              # base_duty, speed_setpoint_rpm (none: open loop),
//!                      # speed_loop_tau_s, amplitude, bit_frames
//! [wander]             # supply_cycle_amp, supply_cycle_s, supply_rel_sigma,
//!                      # supply_tau_s, ambient_sigma_k, ambient_tau_s
//! [noise]              # ib_sigma_a, phase_sigma_a, rpm_sigma
//! [scaling]            # optional: the board's [scaling] (shared::Scaling), by default SPEC §2's
//! [[fault]]            # optional: 5 tables, classes 0–4 in order: added_r_ohm, load_nm
//! ```
//!
//! Without `[[fault]]` tables the classes are the paper's scaled to the
//! motor ([`Profile::scaled_faults`]). Every key but the optional ones is
//! required; an unknown key, a missing one or a value out of its range is
//! one line naming the file and the key and saying what to give.

use std::path::Path;

use shared::Scaling;

use super::motor::{MotorParams, ThermalParams};
use super::profile::{Excitation, FaultEffect, N_CLASSES, Noise, Profile, Wander};

/// The shipped motor files, by name.
pub const SHIPPED: [(&str, &str); 4] = [
    ("paper", include_str!("../../../motors/paper.toml")),
    ("fan-12v", include_str!("../../../motors/fan-12v.toml")),
    ("pump-48v", include_str!("../../../motors/pump-48v.toml")),
    ("conveyor-24v", include_str!("../../../motors/conveyor-24v.toml")),
];

/// A motor that cannot be loaded, with what to give.
#[derive(Debug, thiserror::Error)]
pub enum MotorFileError {
    /// Neither a shipped motor, a built-in profile nor a readable file.
    #[error(
        "motor {0:?} is neither a shipped motor (paper, fan-12v, pump-48v, conveyor-24v), the ideal profile nor a readable file ({1})"
    )]
    NotFound(String, std::io::Error),
    /// The file's text is not a motor: the file, then what to give.
    #[error("motor file {0}: {1}")]
    Invalid(String, String),
}

impl Profile {
    /// A built-in profile (`paper`, `ideal`), a shipped motor file by name
    /// (`motors/paper.toml` is the built-in `paper`), or a motor file at a
    /// path.
    pub fn load(name_or_path: &str) -> Result<Self, MotorFileError> {
        if let Some(p) = Self::by_name(name_or_path) {
            return Ok(p);
        }
        if let Some((name, text)) = SHIPPED.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(text, name, &format!("motors/{name}.toml"));
        }
        let text = read_text(name_or_path)
            .map_err(|e| MotorFileError::NotFound(name_or_path.to_owned(), e))?;
        let stem = Path::new(name_or_path)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::parse(&text, &stem, name_or_path)
    }

    /// Parses a motor file's text; `name` is used where the text names
    /// none, `file` in the errors.
    pub fn parse(text: &str, name: &str, file: &str) -> Result<Self, MotorFileError> {
        let invalid = |m: String| MotorFileError::Invalid(file.to_owned(), m);
        let root: toml::Table = toml::from_str(text).map_err(|e: toml::de::Error| {
            let line = e.span().map(|s| text[..s.start].lines().count().max(1));
            let at = line.map(|l| format!("line {l}: ")).unwrap_or_default();
            invalid(format!("{at}{}", e.message().replace('\n', " ")))
        })?;
        read(&root, name).map_err(invalid)
    }
}

/// The text of a regular file of at most [`MAX_FILE`] bytes (not a device
/// that never ends).
fn read_text(path: &str) -> std::io::Result<String> {
    use std::io::Read;
    let file = std::fs::File::open(path)?;
    if !file.metadata()?.is_file() {
        return Err(std::io::Error::other("not a regular file"));
    }
    let mut text = String::new();
    file.take(MAX_FILE).read_to_string(&mut text)?;
    Ok(text)
}

/// The longest motor file read (bytes): a few kB is a motor.
const MAX_FILE: u64 = 1 << 20;

/// A table of a motor file being read: its path for the messages.
struct Section<'a> {
    path: String,
    table: &'a toml::Table,
}

impl<'a> Section<'a> {
    /// The sub-table `key` of `parent`, `None` when absent.
    fn sub(parent: &'a toml::Table, key: &str) -> Result<Option<Self>, String> {
        match parent.get(key) {
            None => Ok(None),
            Some(toml::Value::Table(table)) => Ok(Some(Self { path: format!("{key}."), table })),
            Some(other) => Err(format!("{key} = {other}: give a table [{key}]")),
        }
    }

    /// Refuses a key that is not one of `keys`.
    fn only(&self, keys: &[&str]) -> Result<(), String> {
        match self.table.keys().find(|k| !keys.contains(&k.as_str())) {
            None => Ok(()),
            Some(k) => {
                Err(format!("{}{k} is not a key here: give one of {}", self.path, keys.join(", ")))
            }
        }
    }

    /// The number at `key`, `None` when absent; `give` says what it is
    /// and the range `ok` accepts.
    fn opt(&self, key: &str, give: &str, ok: impl Fn(f64) -> bool) -> Result<Option<f64>, String> {
        let v = match self.table.get(key) {
            None => return Ok(None),
            Some(toml::Value::Float(f)) => *f,
            Some(toml::Value::Integer(i)) => *i as f64,
            Some(other) => return Err(format!("{}{key} = {other}: give {give}", self.path)),
        };
        if !(v.is_finite() && ok(v)) {
            return Err(format!("{}{key} = {v}: give {give}", self.path));
        }
        Ok(Some(v))
    }

    /// The number at `key`, required.
    fn num(&self, key: &str, give: &str, ok: impl Fn(f64) -> bool) -> Result<f64, String> {
        self.opt(key, give, ok)?
            .ok_or_else(|| format!("{}{key} is missing: give {give}", self.path))
    }

    /// A positive number at `key`, required.
    fn positive(&self, key: &str, what: &str) -> Result<f64, String> {
        self.num(key, &format!("{what}, a positive number"), |v| v > 0.0)
    }

    /// A number ≥ 0 at `key`, required.
    fn non_negative(&self, key: &str, what: &str) -> Result<f64, String> {
        self.num(key, &format!("{what}, a number ≥ 0"), |v| v >= 0.0)
    }

    /// A whole number in `lo..=hi` at `key`, required.
    fn count(&self, key: &str, what: &str, lo: u32, hi: u32) -> Result<u32, String> {
        let give = format!("{what}, a whole number {lo}–{hi}");
        let ok = |v: f64| v.fract() == 0.0 && (f64::from(lo)..=f64::from(hi)).contains(&v);
        Ok(self.num(key, &give, ok)? as u32)
    }
}

const TOP_KEYS: [&str; 11] = [
    "name",
    "supply_v",
    "substeps",
    "electrical",
    "mechanical",
    "thermal",
    "drive",
    "wander",
    "noise",
    "scaling",
    "fault",
];

/// The profile a motor file's tables describe.
fn read(root: &toml::Table, name: &str) -> Result<Profile, String> {
    let top = Section { path: String::new(), table: root };
    top.only(&TOP_KEYS)?;
    let name = match root.get("name") {
        None => name.to_owned(),
        Some(toml::Value::String(s)) if !s.trim().is_empty() => s.clone(),
        Some(other) => return Err(format!("name = {other}: give the motor's name, a string")),
    };
    let section = |key: &str| -> Result<Section<'_>, String> {
        Section::sub(root, key)?
            .ok_or_else(|| format!("[{key}] is missing: give the table (see motors/paper.toml)"))
    };
    let motor = read_motor(&section("electrical")?, &section("mechanical")?)?;
    let thermal = read_thermal(&section("thermal")?)?;
    let scaling = match Section::sub(root, "scaling")? {
        Some(s) => read_scaling(&s)?,
        None => Scaling::default(),
    };
    let excitation = read_drive(&section("drive")?, &scaling)?;
    let mut profile = Profile {
        name,
        motor,
        thermal,
        supply_v: top.positive("supply_v", "the nominal bridge supply (V)")?,
        excitation,
        wander: read_wander(&section("wander")?)?,
        noise: read_noise(&section("noise")?)?,
        faults: [FaultEffect { added_r_ohm: 0.0, load_nm: 0.0 }; N_CLASSES],
        substeps: top.count("substeps", "integration sub-steps per frame period", 1, 10_000)?,
        scaling,
    };
    profile.faults = match root.get("fault") {
        None => profile.scaled_faults(),
        Some(v) => read_faults(v)?,
    };
    Ok(profile)
}

fn read_motor(e: &Section, m: &Section) -> Result<MotorParams, String> {
    e.only(&["r20_ohm", "ke_v_per_rpm", "l_h", "kt_nm_per_a", "pole_pairs"])?;
    m.only(&["j_kgm2", "coulomb_nm", "viscous_nm_s"])?;
    Ok(MotorParams {
        r20_ohm: e.positive("r20_ohm", "the equivalent winding resistance at 20 °C (Ω)")?,
        ke_v_per_rpm: e.positive("ke_v_per_rpm", "the back-EMF constant K_E (V/rpm)")?,
        l_h: e.positive("l_h", "the winding inductance (H)")?,
        kt_nm_per_a: e.positive("kt_nm_per_a", "the torque constant K_T (N·m/A)")?,
        pole_pairs: e.count("pole_pairs", "the rotor's pole pairs", 1, 64)?,
        j_kgm2: m.positive("j_kgm2", "the inertia of rotor and load (kg·m²)")?,
        coulomb_nm: m.non_negative("coulomb_nm", "the Coulomb friction torque (N·m)")?,
        viscous_nm_s: m.non_negative("viscous_nm_s", "the viscous friction (N·m per rad/s)")?,
    })
}

fn read_thermal(t: &Section) -> Result<ThermalParams, String> {
    t.only(&["r_th_k_per_w", "tau_s", "ambient_c"])?;
    Ok(ThermalParams {
        r_th_k_per_w: t
            .positive("r_th_k_per_w", "the winding → ambient thermal resistance (K/W)")?,
        tau_s: t.positive("tau_s", "the winding's thermal time constant (s)")?,
        ambient_c: t.num("ambient_c", "the mean ambient temperature, −50–100 °C", |v| {
            (-50.0..=100.0).contains(&v)
        })?,
    })
}

fn read_drive(d: &Section, scaling: &Scaling) -> Result<Excitation, String> {
    d.only(&["base_duty", "speed_setpoint_rpm", "speed_loop_tau_s", "amplitude", "bit_frames"])?;
    let amplitude =
        d.num("amplitude", "the PRBS duty step either side of the base, 0–0.5", |v| {
            v > 0.0 && v < 0.5
        })?;
    let base_duty = d.num(
        "base_duty",
        &format!("the start-up duty, between amplitude and 1 − amplitude ({amplitude})"),
        |v| v > amplitude && v < 1.0 - amplitude,
    )?;
    let max_rpm = 255.0 * scaling.rpm_per_count;
    Ok(Excitation {
        base_duty,
        speed_setpoint_rpm: d.opt(
            "speed_setpoint_rpm",
            &format!(
                "the drive's speed set-point (rpm), above 0 and at most what the speed byte \
                 carries ({max_rpm} rpm at scaling.rpm_per_count); leave it out for open loop"
            ),
            |v| v > 0.0 && v <= max_rpm,
        )?,
        speed_loop_tau_s: d.positive("speed_loop_tau_s", "the speed loop's integral time (s)")?,
        amplitude,
        bit_frames: d.count("bit_frames", "frames per PRBS bit", 1, 1000)?,
    })
}

fn read_wander(w: &Section) -> Result<Wander, String> {
    w.only(&[
        "supply_cycle_amp",
        "supply_cycle_s",
        "supply_rel_sigma",
        "supply_tau_s",
        "ambient_sigma_k",
        "ambient_tau_s",
    ])?;
    let relative = |key: &str, what: &str| {
        w.num(key, &format!("{what}, a fraction of the supply 0–0.2"), |v| {
            (0.0..=0.2).contains(&v)
        })
    };
    Ok(Wander {
        supply_cycle_amp: relative("supply_cycle_amp", "the supply's plant-cycle amplitude")?,
        supply_cycle_s: w.positive("supply_cycle_s", "the plant cycle's period (s)")?,
        supply_rel_sigma: relative("supply_rel_sigma", "the supply wander's standard deviation")?,
        supply_tau_s: w.positive("supply_tau_s", "the supply wander's correlation time (s)")?,
        ambient_sigma_k: w
            .non_negative("ambient_sigma_k", "the ambient's standard deviation (K)")?,
        ambient_tau_s: w.positive("ambient_tau_s", "the ambient wander's correlation time (s)")?,
    })
}

fn read_noise(n: &Section) -> Result<Noise, String> {
    n.only(&["ib_sigma_a", "phase_sigma_a", "rpm_sigma"])?;
    Ok(Noise {
        ib_sigma_a: n.non_negative("ib_sigma_a", "the bridge-current noise (A)")?,
        phase_sigma_a: n.non_negative("phase_sigma_a", "the phase-current noise (A)")?,
        rpm_sigma: n.non_negative("rpm_sigma", "the speed noise (rpm)")?,
    })
}

/// `[scaling]`: shared::Scaling's keys, each by default SPEC §2's, within
/// the wire format (10-bit codes, a PWM byte).
fn read_scaling(s: &Section) -> Result<Scaling, String> {
    s.only(&[
        "phase_zero_code",
        "phase_amps_per_code",
        "bridge_amps_per_code",
        "pwm_full_scale",
        "rpm_per_count",
    ])?;
    let d = Scaling::default();
    let positive = |key: &str, what: &str, default: f64| {
        Ok::<_, String>(
            s.opt(key, &format!("{what}, a positive number"), |v| v > 0.0)?.unwrap_or(default),
        )
    };
    Ok(Scaling {
        phase_zero_code: s
            .opt("phase_zero_code", "the phase-current code of 0 A, 0–1023", |v| {
                (0.0..=1023.0).contains(&v)
            })?
            .unwrap_or(d.phase_zero_code),
        phase_amps_per_code: positive(
            "phase_amps_per_code",
            "A per phase-current code",
            d.phase_amps_per_code,
        )?,
        bridge_amps_per_code: positive(
            "bridge_amps_per_code",
            "A per bridge-current code",
            d.bridge_amps_per_code,
        )?,
        pwm_full_scale: s
            .opt("pwm_full_scale", "the PWM byte of duty 1, 1–255", |v| {
                (1.0..=255.0).contains(&v)
            })?
            .unwrap_or(d.pwm_full_scale),
        rpm_per_count: positive("rpm_per_count", "rpm per speed count", d.rpm_per_count)?,
    })
}

/// `[[fault]]`: one table per class, 0–4 in order.
fn read_faults(v: &toml::Value) -> Result<[FaultEffect; N_CLASSES], String> {
    let give = "give 5 [[fault]] tables, classes 0–4 in order, or none (the paper's classes scaled to the motor)";
    let Some(list) = v.as_array().filter(|a| a.len() == N_CLASSES) else {
        return Err(format!("fault: {give}"));
    };
    let mut out = [FaultEffect { added_r_ohm: 0.0, load_nm: 0.0 }; N_CLASSES];
    for (class, (item, effect)) in list.iter().zip(&mut out).enumerate() {
        let Some(table) = item.as_table() else { return Err(format!("fault: {give}")) };
        let f = Section { path: format!("fault #{class}."), table };
        f.only(&["added_r_ohm", "load_nm"])?;
        *effect = FaultEffect {
            added_r_ohm: f
                .non_negative("added_r_ohm", "the resistance the class adds in series (Ω)")?,
            load_nm: f
                .non_negative("load_nm", "the load torque the class puts on the shaft (N·m)")?,
        };
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> &'static str {
        SHIPPED.iter().find(|(n, _)| *n == name).unwrap().1
    }

    /// The paper's motor file with `from` replaced by `to`.
    fn paper_with(from: &str, to: &str) -> Result<Profile, String> {
        let text = shipped("paper");
        assert!(text.contains(from), "{from}");
        Profile::parse(&text.replacen(from, to, 1), "t", "/etc/fdi/t.toml")
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_paper_motor_file_is_the_built_in_paper_profile() {
        let sut = Profile::parse(shipped("paper"), "paper", "motors/paper.toml").unwrap();
        assert_eq!(sut, Profile::paper());
    }

    #[test]
    fn every_shipped_motor_loads_by_name_with_its_name() {
        for (name, _) in SHIPPED {
            let sut = Profile::load(name).unwrap();
            assert_eq!(sut.name, name);
        }
        assert_eq!(Profile::load("ideal").unwrap(), Profile::ideal());
        let e = Profile::load("/nonexistent/motor.toml").unwrap_err().to_string();
        assert!(e.contains("fan-12v") && e.contains("/nonexistent/motor.toml"), "{e}");
        let e = Profile::load("/dev/zero").unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
    }

    #[test]
    fn a_motor_file_at_a_path_loads_named_by_its_stem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("my-pump.toml");
        std::fs::write(&path, shipped("pump-48v")).unwrap();
        let sut = Profile::load(path.to_str().unwrap()).unwrap();
        assert_eq!(sut.name, "my-pump");
        assert_eq!(sut.motor, Profile::load("pump-48v").unwrap().motor);
    }

    #[test]
    fn at_least_one_shipped_motor_scales_its_board_otherwise() {
        let fan = Profile::load("fan-12v").unwrap();
        assert_eq!(fan.scaling.rpm_per_count, 10.0);
        assert_ne!(fan.scaling, Scaling::default());
    }

    #[test]
    fn without_fault_tables_the_classes_are_the_papers_scaled_to_the_motor() {
        for (name, text) in SHIPPED.iter().filter(|(n, _)| *n != "paper") {
            // the shipped motors state their own classes: without them
            let own = text.find("[[fault]]").unwrap_or(text.len());
            let sut = Profile::parse(&text[..own], name, name).unwrap();
            let m = sut.motor;
            let set = sut.excitation.speed_setpoint_rpm.unwrap();
            let omega = set * std::f64::consts::TAU / 60.0;
            // ī_healthy at the set-point: K_T ī = T_c + B ω.
            let i_healthy = (m.coulomb_nm + m.viscous_nm_s * omega) / m.kt_nm_per_a;
            for (f, (rel_r, rel_i)) in sut.faults.iter().zip(shared::paper::RELATIVE_SIGNATURES) {
                assert!((f.added_r_ohm - rel_r * m.r20_ohm).abs() < 1e-12, "{name} {f:?}");
                let want = rel_i * m.kt_nm_per_a * i_healthy;
                assert!((f.load_nm - want).abs() < 1e-12, "{name} {f:?} vs {want}");
            }
            assert_eq!(sut.faults[0], FaultEffect { added_r_ohm: 0.0, load_nm: 0.0 });
            assert!(sut.faults[4].load_nm > sut.faults[3].load_nm && sut.faults[3].load_nm > 0.0);
        }
    }

    #[test]
    fn fault_tables_give_the_class_effects() {
        let sut = paper_with("load_nm = 0.3405", "load_nm = 0.5").unwrap();
        assert_eq!(sut.faults[4], FaultEffect { added_r_ohm: 0.0, load_nm: 0.5 });
        let text = shipped("paper");
        let four = &text[..text.rfind("[[fault]]").unwrap()];
        let e = Profile::parse(four, "t", "t.toml").unwrap_err().to_string();
        assert!(e.contains("give 5 [[fault]] tables"), "{e}");
    }

    #[test]
    fn open_loop_when_the_set_point_is_left_out() {
        let sut = paper_with("speed_setpoint_rpm = 360.0", "").unwrap();
        assert_eq!(sut.excitation.speed_setpoint_rpm, None);
        // The unloaded DC balances at the base duty: d·V = R ī + K_E n, K_T ī = T_c + B ω.
        let n = sut.nominal_rpm();
        let m = sut.motor;
        let i = (m.coulomb_nm + m.viscous_nm_s * n * std::f64::consts::TAU / 60.0) / m.kt_nm_per_a;
        assert!((0.5 * 24.0 - (m.r20_ohm * i + m.ke_v_per_rpm * n)).abs() < 1e-9, "{n}");
    }

    #[test]
    fn a_bad_key_or_value_is_one_line_naming_the_file_and_the_key() {
        for (from, to, want) in [
            (
                "r20_ohm = 2.0793",
                "r20 = 2.0793",
                "electrical.r20 is not a key here: give one of r20_ohm",
            ),
            (
                "r20_ohm = 2.0793",
                "r20_ohm = -1",
                "electrical.r20_ohm = -1: give the equivalent winding",
            ),
            ("r20_ohm = 2.0793", "r20_ohm = \"2\"", "electrical.r20_ohm = \"2\": give"),
            ("r20_ohm = 2.0793", "", "electrical.r20_ohm is missing: give"),
            (
                "pole_pairs = 4",
                "pole_pairs = 2.5",
                "electrical.pole_pairs = 2.5: give the rotor's pole pairs, a whole number",
            ),
            (
                "base_duty = 0.5",
                "base_duty = 0.99",
                "drive.base_duty = 0.99: give the start-up duty",
            ),
            (
                "speed_setpoint_rpm = 360.0",
                "speed_setpoint_rpm = 2000.0",
                "drive.speed_setpoint_rpm = 2000: give",
            ),
            ("[noise]", "[nose]", "nose is not a key here"),
            ("[noise]", "[noise]\nfoo = 1", "noise.foo is not a key here"),
            ("load_nm = 0.3405", "load_nm = -0.1", "fault #4.load_nm = -0.1: give"),
            (
                "supply_v = 24.0",
                "supply_v = 0",
                "supply_v = 0: give the nominal bridge supply (V), a positive number",
            ),
            ("[thermal]", "[thermal]\n[thermal]", "line "),
        ] {
            let e = paper_with(from, to).unwrap_err();
            assert!(e.starts_with("motor file /etc/fdi/t.toml: "), "{e}");
            assert!(e.contains(want), "{to:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
        let e = Profile::parse("supply_v = 24\n", "t", "t.toml").unwrap_err().to_string();
        assert!(e.contains("[electrical] is missing"), "{e}");
        let scaled = format!("{}\n[scaling]\nrpm_per_count = 0\n", shipped("paper"));
        let e = Profile::parse(&scaled, "t", "t.toml").unwrap_err().to_string();
        assert!(e.contains("scaling.rpm_per_count = 0: give rpm per speed count"), "{e}");
        let scaled = format!("{}\n[scaling]\npwm_full_scale = 300\n", shipped("paper"));
        let e = Profile::parse(&scaled, "t", "t.toml").unwrap_err().to_string();
        assert!(
            e.contains("scaling.pwm_full_scale = 300: give the PWM byte of duty 1, 1–255"),
            "{e}"
        );
    }
}
