//! Safety gates on the URDF of a real arm layout (tests/fixtures/urdf/panda.urdf: the Franka
//! Panda chain and limits of franka_description): limits read from the URDF, forward kinematics
//! against poses computed by hand (and by the Panda's modified DH parameters, an independent
//! formulation), each gate clipping or rejecting as configured, bad URDFs.

use internvla_model::policy::ControlMode;
use internvla_runtime::safety::{
    ChunkStatus, GateMode, RobotDescription, SafetyConfig, SafetyGates, StepGate, StepLimit,
    WorkspaceGate,
};
use internvla_runtime::RuntimeError;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::path::{Path, PathBuf};

fn urdf() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/urdf/panda.urdf")
}

fn joints() -> Vec<String> {
    let mut j: Vec<String> = (1..=7).map(|i| format!("panda_joint{i}")).collect();
    j.push(String::new()); // the gripper command is no URDF joint
    j
}

fn config() -> SafetyConfig {
    SafetyConfig {
        urdf: Some(urdf()),
        joints: joints(),
        end_effector: Some("panda_link8".into()),
        control_hz: Some(10.0),
        ..Default::default()
    }
}

fn gates(c: &SafetyConfig) -> SafetyGates {
    SafetyGates::new(c, None, 8, ControlMode::Joint, None, "panda test").unwrap()
}

fn row(q: [f64; 7]) -> Vec<f32> {
    let mut r: Vec<f32> = q.iter().map(|&x| x as f32).collect();
    r.push(0.5);
    r
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) {
    for i in 0..3 {
        assert!((a[i] - b[i]).abs() < tol, "{a:?} vs {b:?}");
    }
}

#[test]
fn limits_come_from_the_urdf() {
    let robot = RobotDescription::from_path(&urdf()).unwrap();
    let j4 = robot.joint("panda_joint4").unwrap();
    assert_eq!(j4.position, Some((-3.0718, -0.0698)));
    assert_eq!(j4.velocity, Some(2.175));
    assert_eq!(robot.joint("panda_joint7").unwrap().velocity, Some(2.61));
    // Fixed joints have no limits; the chain to the flange is 7 revolute + 1 fixed.
    assert_eq!(robot.joint("panda_joint8").unwrap().position, None);
    assert_eq!(robot.chain_to("panda_link8").unwrap().len(), 8);
}

#[test]
fn forward_kinematics_matches_hand_computed_poses() {
    let g = gates(&config());
    // q = 0: the arm stands straight; the flange is 0.088 out (joint 7 offset) and
    // 0.333 + 0.316 + 0.384 − 0.107 up.
    close(
        g.end_effector(&row([0.0; 7])).unwrap(),
        [0.088, 0.0, 0.926],
        1e-6,
    );
    // Joint 1 by +90°: the same, turned about z.
    close(
        g.end_effector(&row([FRAC_PI_2, 0., 0., 0., 0., 0., 0.]))
            .unwrap(),
        [0.0, 0.088, 0.926],
        1e-6,
    );
    // Elbow −90°, wrist +90°: forearm horizontal, x = 0.0825 + 0.384 + 0.088, z = 0.649 + 0.0825 − 0.107.
    close(
        g.end_effector(&row([0., 0., 0., -FRAC_PI_2, 0., FRAC_PI_2, FRAC_PI_4]))
            .unwrap(),
        [0.5545, 0.0, 0.6245],
        1e-6,
    );
    // The Panda's "ready" pose, checked against its modified DH parameters (numpy, by hand).
    close(
        g.end_effector(&row([
            0.,
            -FRAC_PI_4,
            0.,
            -3.0 * FRAC_PI_4,
            0.,
            FRAC_PI_2,
            FRAC_PI_4,
        ]))
        .unwrap(),
        [0.306891, 0.0, 0.590282],
        1e-6,
    );
}

#[test]
fn joint_position_limits_clip_or_reject() {
    let mut c = config();
    c.joint_velocity = Some(GateMode::Off);
    let state = row([0., 0., 0., -1.0, 0., 1.0, 0.]);
    // Joint 4 at +0.5 is above its upper limit −0.0698; joint 6 at −1 below −0.0175.
    let mut actions = [
        row([0., 0., 0., 0.5, 0., -1.0, 0.]),
        row([0., 0., 0., -1.0, 0., 1.0, 0.]),
    ]
    .concat();
    let report = gates(&c).apply(&mut actions, &state);
    assert_eq!(report.status, ChunkStatus::Clipped);
    assert_eq!(report.violations.joint_position, 2);
    assert!((actions[3] - (-0.0698)).abs() < 1e-6 && (actions[5] - (-0.0175)).abs() < 1e-6);
    c.joint_position = Some(GateMode::Reject);
    let mut actions = row([0., 0., 0., 0.5, 0., 1.0, 0.]);
    let report = gates(&c).apply(&mut actions, &state);
    assert_eq!(report.status, ChunkStatus::Rejected);
    assert_eq!(report.violations.joint_position, 1);
    assert!(!report.reasons.is_empty());
}

#[test]
fn velocity_and_step_limits_count_each_step() {
    // 10 Hz: joint 1 may move 0.2175 rad a step; 0.5 rad steps are clipped to it.
    let state = row([0., 0., 0., -1.0, 0., 1.0, 0.]);
    let mut actions = [
        row([0.5, 0., 0., -1.0, 0., 1.0, 0.]),
        row([1.0, 0., 0., -1.0, 0., 1.0, 0.]),
    ]
    .concat();
    let report = gates(&config()).apply(&mut actions, &state);
    assert_eq!(report.status, ChunkStatus::Clipped);
    assert_eq!(report.violations.joint_velocity, 2);
    assert!((actions[0] - 0.2175).abs() < 1e-5 && (actions[8] - 0.435).abs() < 1e-5);
    // A maximum step of 0.1 that rejects (velocity off).
    let mut c = config();
    c.joint_velocity = Some(GateMode::Off);
    c.max_step = Some(StepGate {
        max: StepLimit::All(0.1),
        gate: GateMode::Reject,
    });
    let mut actions = [
        row([0.05, 0., 0., -1.0, 0., 1.0, 0.]),
        row([0.3, 0., 0., -1.0, 0., 1.0, 0.]),
    ]
    .concat();
    let report = gates(&c).apply(&mut actions, &state);
    assert_eq!(report.status, ChunkStatus::Rejected);
    assert_eq!(report.violations.max_step, 1);
}

#[test]
fn workspace_box_through_forward_kinematics() {
    let mut c = config();
    c.workspace = Some(WorkspaceGate {
        min: [0.2, -0.5, 0.3],
        max: [0.8, 0.5, 0.8],
        gate: GateMode::Reject,
    });
    let g = gates(&c);
    let state = row([0., 0., 0., -FRAC_PI_2, 0., FRAC_PI_2, FRAC_PI_4]);
    let mut inside = state.clone();
    let report = g.apply(&mut inside, &state);
    assert_eq!(report.status, ChunkStatus::Ok);
    close(report.end_effector.unwrap(), [0.5545, 0.0, 0.6245], 1e-6);
    // Straight up (z = 0.926) leaves the box; the step from the state is within limits only
    // with velocity off.
    c.joint_velocity = Some(GateMode::Off);
    let mut up = row([0.0; 7]);
    let report = gates(&c).apply(&mut up, &state);
    assert_eq!(report.status, ChunkStatus::Rejected);
    assert_eq!(report.violations.workspace, 1);
    // End-effector mode: the action's x, y, z are clipped into the box.
    c.urdf = None;
    c.joints.clear();
    c.end_effector = None;
    c.joint_velocity = None;
    c.workspace.as_mut().unwrap().gate = GateMode::Clip;
    let g = SafetyGates::new(&c, None, 7, ControlMode::EndEffector, None, "ee").unwrap();
    let mut a = vec![1.0, 0.0, 0.5, 0., 0., 0., 1.0];
    let report = g.apply(&mut a, &[0.0; 7]);
    assert_eq!(report.status, ChunkStatus::Clipped);
    assert_eq!(a[0], 0.8);
}

#[test]
fn nan_actions_are_always_rejected() {
    let mut a = row([0.0; 7]);
    a[2] = f32::NAN;
    let report = SafetyGates::nonfinite_only(8).apply(&mut a, &[]);
    assert_eq!(report.status, ChunkStatus::Rejected);
    assert_eq!(report.violations.nonfinite, 1);
}

#[test]
fn staleness_needs_a_clock() {
    let mut c = config();
    c.max_age_ms = Some(100.0);
    let g = gates(&c);
    assert_eq!(
        g.too_old(Some(1_000_000_000), None),
        None,
        "replay has no clock"
    );
    assert_eq!(g.too_old(Some(1_000_000_000), Some(1_050_000_000)), None);
    assert_eq!(
        g.too_old(Some(1_000_000_000), Some(1_200_000_000)),
        Some(200.0)
    );
}

#[test]
fn bad_urdfs_and_unmapped_joints_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let broken =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/urdf/not_urdf.urdf");
    let e = RobotDescription::from_path(&broken)
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not parse"), "{e}");
    let mut c = config();
    c.urdf = Some(dir.path().join("missing.urdf"));
    let e = SafetyGates::new(&c, None, 8, ControlMode::Joint, None, "t").unwrap_err();
    assert!(matches!(e, RuntimeError::Io { .. }), "{e}");
    let mut c = config();
    c.joints[2] = "panda_joint33".into();
    let e = SafetyGates::new(&c, None, 8, ControlMode::Joint, None, "t")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no joint \"panda_joint33\"") && e.contains("panda_joint3"),
        "{e}"
    );
    // A chain joint that no action dim feeds.
    let mut c = config();
    c.joints[6] = String::new();
    let e = SafetyGates::new(&c, None, 8, ControlMode::Joint, None, "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("panda_joint7"), "{e}");
    let mut c = config();
    c.end_effector = Some("panda_link99".into());
    let e = SafetyGates::new(&c, None, 8, ControlMode::Joint, None, "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("no link \"panda_link99\""), "{e}");
}
