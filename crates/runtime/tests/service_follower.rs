//! The action follower: index by time, skip elapsed steps, refuse stale and older chunks, and
//! the linear cross-fade over the overlap.

use internvla_runtime::service::{Follower, FollowerError, Plan};

const DT: u64 = 100_000_000; // 10 Hz
const T0: u64 = 1_000_000_000_000;

/// A chunk of `h` steps of width 2 whose step k is [base + k, −(base + k)].
fn plan(t0: u64, base: f32, h: usize) -> Plan {
    Plan {
        t0_ns: t0,
        dt_ns: DT,
        actions: (0..h)
            .flat_map(|k| [base + k as f32, -(base + k as f32)])
            .collect(),
        dim: 2,
    }
}

#[test]
fn indexes_by_time_and_skips_elapsed_steps() {
    let mut f = Follower::new(0, None);
    assert_eq!(f.action(T0), Err(FollowerError::NoChunk));
    f.push(plan(T0, 0.0, 10), T0).unwrap();
    assert_eq!(f.action(T0).unwrap(), vec![0.0, -0.0]);
    assert_eq!(f.action(T0 + DT / 2).unwrap(), vec![0.0, -0.0]);
    // 3.5 steps late (inference latency): steps 0–2 are skipped.
    assert_eq!(f.action(T0 + 7 * DT / 2).unwrap(), vec![3.0, -3.0]);
    // Before t0: action 0.
    assert_eq!(f.action(T0 - DT).unwrap(), vec![0.0, -0.0]);
    assert_eq!(
        f.action(T0 + 10 * DT),
        Err(FollowerError::Exhausted {
            horizon: 10,
            index: 10
        })
    );
}

#[test]
fn refuses_stale_older_and_empty_chunks() {
    let mut f = Follower::new(0, Some(300_000_000));
    let e = f.push(plan(T0, 0.0, 10), T0 + 400_000_000).unwrap_err();
    assert!(matches!(e, FollowerError::Stale { .. }), "{e}");
    f.push(plan(T0, 0.0, 10), T0 + 100_000_000).unwrap();
    let e = f
        .push(plan(T0 - DT, 5.0, 10), T0 + 100_000_000)
        .unwrap_err();
    assert!(matches!(e, FollowerError::Older { .. }), "{e}");
    let mut empty = plan(T0 + DT, 0.0, 10);
    empty.actions.clear();
    assert!(matches!(
        f.push(empty, T0 + DT),
        Err(FollowerError::Unusable(_))
    ));
    // Still following the accepted chunk.
    assert_eq!(f.action(T0 + 2 * DT).unwrap(), vec![2.0, -2.0]);
}

#[test]
fn cross_fades_linearly_over_the_overlap() {
    let mut f = Follower::new(4, None);
    f.push(plan(T0, 0.0, 20), T0).unwrap();
    // A new chunk (observation at T0 + 2 dt) arrives at T0 + 3 dt; its step k is 100 + k.
    let switch = T0 + 3 * DT;
    f.push(plan(T0 + 2 * DT, 100.0, 20), switch).unwrap();
    for s in 0..=5u64 {
        let now = switch + s * DT;
        let old = 3.0 + s as f32; // old chunk index 3 + s
        let new = 100.0 + 1.0 + s as f32; // new chunk index 1 + s
        let w = (s as f32 / 4.0).min(1.0);
        let want = (1.0 - w) * old + w * new;
        let got = f.action(now).unwrap();
        assert!((got[0] - want).abs() < 1e-4, "step {s}: {got:?} vs {want}");
        assert!((got[1] + want).abs() < 1e-4);
    }
    // Halfway through a step the weight is halfway too: continuous, no jump.
    let got = f.action(switch + DT / 2).unwrap();
    let want = (1.0 - 0.125) * 3.0 + 0.125 * 101.0;
    assert!((got[0] - want).abs() < 1e-4, "{got:?} vs {want}");
}

#[test]
fn without_overlap_the_switch_is_immediate() {
    let mut f = Follower::new(0, None);
    f.push(plan(T0, 0.0, 20), T0).unwrap();
    f.push(plan(T0 + DT, 50.0, 20), T0 + 2 * DT).unwrap();
    assert_eq!(f.action(T0 + 2 * DT).unwrap(), vec![51.0, -51.0]);
}
