//! The paper scenarios' frames and truth, bit for bit, as board-sim made
//! them before motor files and duties existed (recorded then): a digest
//! per run, so a change to the board that moves a single bit fails here.

use acquisition::sim::{Board, Profile, Scenario};

/// FNV-1a over every frame's bytes and the truth's physical values.
fn digest(profile: Profile, scenario: &str, seconds: f64, seed: u64) -> u64 {
    let mut s = Scenario::builtin(scenario).unwrap();
    s.duration_s = seconds;
    let mut board = Board::new(profile, s, seed, 20);
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    while let Some(f) = board.next_frame() {
        let t = f.truth;
        eat(&f.bytes);
        for x in [t.motor_time_s, t.r_ohm, t.ke_v_per_rpm, t.winding_c, t.supply_v, t.load_nm] {
            eat(&x.to_bits().to_le_bytes());
        }
        eat(&[t.class as u8]);
    }
    h
}

#[test]
fn the_paper_scenarios_make_the_frames_they_always_made() {
    let runs = [
        (Profile::paper(), "paper-1", 900.0, 1, 0xe2c8_5048_d2d4_66b8),
        (Profile::paper(), "paper-2", 120.0, 1, 0xde72_b667_6252_bde1),
        (Profile::paper(), "paper-3", 120.0, 1, 0x523a_7522_72e3_7768),
        (Profile::ideal(), "paper-1", 400.0, 1, 0xc456_5e4b_27b6_9ecc),
        (Profile::paper(), "paper-1", 400.0, 7, 0xd625_320e_c90a_6211),
    ];
    for (profile, scenario, seconds, seed, want) in runs {
        let name = profile.name.clone();
        let got = digest(profile, scenario, seconds, seed);
        assert_eq!(got, want, "{name} {scenario} {seconds} s seed {seed}: {got:#018x}");
    }
}
