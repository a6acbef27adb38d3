//! A synthetic run with known answers, for the analysis tests.
//!
//! Plant time is `k / 2048` s (exact in binary), 10 240 samples (5 s); one telemetry
//! record, sensor frame and command per plant truth, so every value below is known
//! exactly.

use crate::recording::run_data::RunData;
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, Header, PlantTruth, SensorFrame, amp,
};

/// Samples per second of plant time.
pub const RATE: f64 = 2048.0;
/// Number of samples generated (before drops).
pub const N: u64 = 10_240;
/// First sample with contact (t = 0.75 s).
pub const K_CONTACT: u64 = 1536;
/// Telemetry records dropped (seq 100..=104).
pub const DROPPED_TELEMETRY: std::ops::RangeInclusive<u64> = 100..=104;
/// Plant truths dropped (seq 200, 201).
pub const DROPPED_PLANT: [u64; 2] = [200, 201];
/// Spike of em inside the steady window, m.
pub const EM_SPIKE: f64 = 5e-6;
/// Spike of er1 inside the window, m.
pub const ER1_SPIKE: f64 = 8e-6;
/// Spike of er2 inside the window (negative), m.
pub const ER2_SPIKE: f64 = -7e-6;
/// A large em spike before the window (must not count), m.
pub const EM_EARLY_SPIKE: f64 = 1e-3;
/// Peak contact force, N.
pub const FORCE_PEAK: f64 = 432.1;
/// Peak |τ1| computed, N·m.
pub const TAU1_PEAK: f64 = 123.5;
/// Largest wake lateness, ns.
pub const WAKE_MAX: i64 = 2_000_000;
/// Largest sensor-to-command latency, ns.
pub const S2C_MAX: u64 = 900_000;
/// Final θ̂dk.
pub const THETA_DK_FINAL: f64 = 0.00512;
/// First sample with the amplifier fault latched.
pub const K_FAULT: u64 = N - 10;

/// Plant time of sample k, s.
pub fn t(k: u64) -> f64 {
    k as f64 / RATE
}

fn em_of(k: u64) -> f64 {
    let tk = t(k);
    match k {
        8000 => EM_SPIKE,
        5000 => EM_EARLY_SPIKE,
        _ => 0.03 * (-tk / 0.2).exp() + 3e-6 * (2.0 * std::f64::consts::PI * 7.0 * tk).sin(),
    }
}

fn er1_of(k: u64) -> f64 {
    match k {
        9000 => ER1_SPIKE,
        _ => 0.2 * (-t(k) / 0.2).exp() - 4e-6 * (2.0 * std::f64::consts::PI * 3.0 * t(k)).cos(),
    }
}

fn er2_of(k: u64) -> f64 {
    match k {
        7000 => ER2_SPIKE,
        _ => -0.111 * (-t(k) / 0.25).exp() + 2e-6 * (2.0 * std::f64::consts::PI * 5.0 * t(k)).sin(),
    }
}

/// Contact force of sample k: none before `K_CONTACT`; in the last 2 s none on every
/// fourth sample (k % 4 == 0); one spike.
pub fn force_of(k: u64) -> f64 {
    if k < K_CONTACT {
        0.0
    } else if k == 2000 {
        FORCE_PEAK
    } else if k >= 6143 && k.is_multiple_of(4) {
        0.0
    } else {
        45.0 + 10.0 * (t(k) * 9.0).sin()
    }
}

/// The scenario of the synthetic run.
pub fn scenario() -> Scenario {
    Scenario {
        name: "synthetic".into(),
        mode: TimeMode::Realtime,
        duration_s: 5.0,
        ..Scenario::default()
    }
}

/// Builds the synthetic run. `final_status` is the status of the last telemetry record.
pub fn synthetic_run(final_status: ControllerStatus) -> RunData {
    let sc = scenario();
    let (xmd, xrd2) = (sc.controller.xmd, sc.controller.xrd2);
    let mut run = RunData {
        scenario: Some(sc),
        ..RunData::default()
    };
    for k in 0..N {
        let stamp = 1_000_000_000 + k * 488_281;
        let header = Header {
            seq: k,
            stamp_ns: stamp,
        };
        let xrd1 = 0.2322 + 1e-4 * (t(k) * 2.0).sin();
        run.sensor.push(SensorFrame {
            header,
            sample_ns: stamp,
            plant_time_ns: (t(k) * 1e9).round() as u64,
            ..SensorFrame::default()
        });
        run.command.push(Command {
            header,
            sensor_seq: k,
            sensor_sample_ns: stamp,
            read_ns: stamp + 20_000,
            enable: 1,
            ..Command::default()
        });
        let tau1 = if k == 3000 {
            -TAU1_PEAK
        } else {
            80.0 * (t(k) * 3.0).sin()
        };
        let tau2 = 30.25 * (t(k) * 4.0).cos();
        let status = if k + 1 == N {
            final_status
        } else {
            ControllerStatus::Running
        };
        if !DROPPED_TELEMETRY.contains(&k) {
            let mut theta_r = msr_shared::constants::THETA_R_TRUE.map(|v| 0.5 * v);
            theta_r[9] *= 1.0 + t(k) / 5.0;
            run.controller.push(ControllerTelemetry {
                header,
                sensor_seq: k,
                sensor_sample_ns: stamp,
                read_ns: stamp + 20_000,
                wake_lateness_ns: if k == 4321 {
                    WAKE_MAX
                } else {
                    20_000 + (k % 100) as i64 * 100
                },
                compute_ns: 5_000 + (k % 50) * 10,
                sample_age_ns: 1_000 + (k % 7) as i64 * 100,
                overruns: k / 4000,
                status: status as u32,
                law: msr_shared::config::LawKind::Adaptive.code(),
                xm: xmd - em_of(k),
                em: em_of(k),
                xrd1,
                theta_dk: if k + 1 == N {
                    THETA_DK_FINAL
                } else {
                    0.005 - 0.0025 * (-t(k)).exp()
                },
                theta_r,
                tau_computed: [tau1, tau2],
                tau_applied: [tau1.clamp(-60.0, 60.0), tau2.clamp(-15.0, 15.0)],
                ..ControllerTelemetry::default()
            });
        }
        if !DROPPED_PLANT.contains(&k) {
            // Before the first command the plant reports u64::MAX (and the analysis skips
            // it); `c` is only for the arithmetic.
            let c = k.saturating_sub(1) / 2;
            let cmd = if k == 0 { u64::MAX } else { c };
            let s2c = if c == 1234 {
                S2C_MAX
            } else {
                40_000 + (c % 100) * 10
            };
            let fault = if k >= K_FAULT {
                amp::FAULT | amp::TRIP
            } else {
                amp::ENABLED
            };
            run.plant.push(PlantTruth {
                header,
                time_s: t(k),
                xm: xmd - em_of(k),
                xr: [xrd1 - er1_of(k), xrd2 - er2_of(k)],
                contact_force: force_of(k),
                tau_applied: [tau1.clamp(-60.0, 60.0), tau2.clamp(-15.0, 15.0)],
                amp_status: [fault, amp::ENABLED],
                command_seq: cmd,
                command_sample_ns: 5_000_000 + c * 1_000,
                command_applied_ns: 5_000_000 + c * 1_000 + s2c,
                command_sent_ns: 5_000_000 + c * 1_000 + 30_000,
                command_received_ns: 5_000_000 + c * 1_000 + 31_500,
                ..PlantTruth::default()
            });
        }
    }
    run.events.push(serde_json::json!({
        "source": "controller", "kind": "started", "t_ns": 1
    }));
    run
}
