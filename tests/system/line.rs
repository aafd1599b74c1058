//! A noisy line (issue 14): bit errors at 10⁻⁴ … 10⁻² over 30 000 frames,
//! plus corruptions that keep the checksum made on purpose (board-sim's
//! `sum_keeping`), through the whole pipeline of separate processes.
//! Never a wrong class; R̂ where a class is reported stays within 0.01 Ω of
//! the same frames' estimate on a clean line; at BER ≤ 10⁻³ the class is
//! reported, above it the diagnosis says `degraded`; and a real abrupt fault
//! under bit errors is still found in seconds.

use std::collections::HashMap;
use std::time::Duration;

use fdi_tests::{Row, TempDir, demo, watchdog};
use shared::DiagnosisState;

/// Motor time (s) from which the run counts as its second half.
const SECOND_HALF_S: f64 = 300.0;

/// Class 1 (+2 Ω) for 600 s (30 000 frames), with `link` tables.
fn scenario(dir: &TempDir, name: &str, link: &str) -> String {
    let path = dir.join(&format!("{name}.toml"));
    std::fs::write(&path, format!("duration_s = 600\n[[fault]]\nat_s = 0\nclass = 1\n{link}"))
        .unwrap();
    path.to_str().unwrap().to_owned()
}

fn bit_errors(ber: f64) -> String {
    format!(
        "[[link]]\nkind = \"bit_errors\"\nfrom_s = 0\nto_s = 600\nber = {ber:e}\n\
         [[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 600\nrate = 1e-3\n"
    )
}

/// Frame index on the board (motor time / 20 ms) → row, for joined rows.
fn by_frame(rows: &[Row]) -> HashMap<u64, Row> {
    rows.iter().filter(|r| r.truth >= 0).map(|r| ((r.t / 0.02).round() as u64, *r)).collect()
}

fn gated(summary: &str) -> u64 {
    summary
        .lines()
        .find_map(|l| l.strip_prefix("Line: "))
        .and_then(|l| l.split("; ").nth(1))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

#[test]
fn what_the_checksum_cannot_see_never_changes_the_class() {
    let _w =
        watchdog("what_the_checksum_cannot_see_never_changes_the_class", Duration::from_secs(600));
    let dir = TempDir::new("line-scn");
    let clean = demo("line-clean", &scenario(&dir, "clean", ""), 1);
    let reference = by_frame(&clean.rows);
    for ber in [1e-4, 1e-3, 3e-3, 1e-2] {
        let d = demo("line-ber", &scenario(&dir, &format!("ber{ber:e}"), &bit_errors(ber)), 1);
        let s = &d.summary;
        let frames = by_frame(&d.rows);
        // what passed every check of the protocol yet was never sent: the
        // 30 made on purpose, and those of the bit errors
        let unmatched = d.rows.iter().filter(|r| r.truth < 0).count();
        assert!(unmatched >= 20, "BER {ber:e}: only {unmatched} altered frames came through\n{s}");
        assert!(gated(s) > 0, "BER {ber:e}: no frame gated\n{s}");
        // never a wrong class
        let wrong: Vec<&Row> =
            frames.values().filter(|r| r.reported >= 0 && r.reported != r.truth).collect();
        assert!(wrong.is_empty(), "BER {ber:e}: wrong class at {:?}\n{s}", &wrong[..1]);
        let second: Vec<(&u64, &Row)> =
            frames.iter().filter(|(_, r)| r.t >= SECOND_HALF_S).collect();
        // where a class is reported, R̂ as on a clean line
        for (k, r) in second.iter().filter(|(_, r)| r.reported >= 0) {
            if let Some(c) = reference.get(k) {
                assert!(
                    (r.r_ohm - c.r_ohm).abs() <= 0.01,
                    "BER {ber:e} at {:.2} s: R̂ {:.4} Ω, on a clean line {:.4} Ω\n{s}",
                    r.t,
                    r.r_ohm,
                    c.r_ohm
                );
            }
        }
        let share = |f: &dyn Fn(&Row) -> bool| {
            second.iter().filter(|(_, r)| f(r)).count() as f64 / second.len().max(1) as f64
        };
        let reported = share(&|r| r.reported == 1);
        let degraded = share(&|r| r.state == DiagnosisState::Degraded);
        if ber <= 1e-3 {
            assert!(reported >= 0.99, "BER {ber:e}: class 1 on {:.2} %\n{s}", 100.0 * reported);
            assert_eq!(degraded, 0.0, "BER {ber:e}: a needless degraded\n{s}");
        } else {
            assert!(degraded >= 0.99, "BER {ber:e}: degraded on {:.2} %\n{s}", 100.0 * degraded);
        }
        eprintln!(
            "BER {ber:e}: {} diagnoses, {unmatched} altered, {} gated, class 1 on {:.2} %, degraded on {:.2} %",
            d.rows.len(),
            gated(s),
            100.0 * reported,
            100.0 * degraded
        );
    }
}

/// With `degraded` turned off, the gate alone keeps the diagnosis at 10⁻²
/// (without it, this run reported +4 Ω on 101 diagnoses of its second half).
#[test]
fn the_gate_alone_holds_the_class_on_a_line_of_ber_1e_2() {
    let _w =
        watchdog("the_gate_alone_holds_the_class_on_a_line_of_ber_1e_2", Duration::from_secs(300));
    let dir = TempDir::new("line-gate");
    let config = dir.join("fdi.toml");
    std::fs::write(&config, "[classifier]\nundetected_max = 0\n").unwrap();
    let d = fdi_tests::demo_with(
        "line-gate",
        &scenario(&dir, "ber1e-2", &bit_errors(1e-2)),
        1,
        &["--config", config.to_str().unwrap()],
    );
    let frames = by_frame(&d.rows);
    assert!(frames.values().all(|r| r.reported < 0 || r.reported == 1), "{}", d.summary);
    let second: Vec<&Row> = frames.values().filter(|r| r.t >= SECOND_HALF_S).collect();
    let on = second.iter().filter(|r| r.reported == 1).count() as f64 / second.len() as f64;
    assert!(on >= 0.99, "class 1 on {:.2} % of the second half\n{}", 100.0 * on, d.summary);
    assert!(second.iter().all(|r| r.state != DiagnosisState::Degraded));
}

/// A real abrupt fault under BER 10⁻³ is isolated as on a clean line: the
/// gate holds one frame out, not a lasting shift.
#[test]
fn an_abrupt_fault_is_still_isolated_under_bit_errors() {
    let _w =
        watchdog("an_abrupt_fault_is_still_isolated_under_bit_errors", Duration::from_secs(300));
    let dir = TempDir::new("line-step");
    let path = dir.join("steps.toml");
    std::fs::write(
        &path,
        "duration_s = 600\n[[fault]]\nat_s = 0\nclass = 0\n[[fault]]\nat_s = 200\nclass = 1\n\
         [[fault]]\nat_s = 400\nclass = 2\n[[link]]\nkind = \"bit_errors\"\nfrom_s = 0\nto_s = 600\nber = 1e-3\n\
         [[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 600\nrate = 1e-3\n",
    )
    .unwrap();
    let d = demo("line-step", path.to_str().unwrap(), 2);
    let s = &d.summary;
    let rows: Vec<&Row> = d.rows.iter().filter(|r| r.truth >= 0).collect();
    for (at, before, after, end) in [(200.0, 0, 1, 400.0), (400.0, 1, 2, 600.0)] {
        let first = rows.iter().find(|r| r.t >= at && r.reported == after).map(|r| r.t - at);
        assert!(first.is_some_and(|t| t <= 10.0), "class {after} first after {first:?} s\n{s}");
        let late: Vec<&&Row> = rows.iter().filter(|r| r.t >= at + 30.0 && r.t < end).collect();
        let on = late.iter().filter(|r| r.reported == after).count() as f64 / late.len() as f64;
        assert!(on >= 0.99, "class {after} on {:.2} % from +30 s\n{s}", 100.0 * on);
        let allowed = [before, after, shared::CLASS_NONE, shared::CLASS_UNKNOWN];
        assert!(
            rows.iter().filter(|r| r.t >= at && r.t < end).all(|r| allowed.contains(&r.reported)),
            "another class after {at} s\n{s}"
        );
    }
    assert!(rows.iter().all(|r| r.state != DiagnosisState::Degraded), "{s}");
}
