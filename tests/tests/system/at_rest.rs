//! The simulated PX4 and the bridge's own code, in process, against the planner's
//! pre-flight check and the failsafe: what a real PX4 showed at rest on the fence's corner
//! (GNSS wandering across the line) and to a bridge restarted in flight (its state before
//! its GPS message; its offboard stream before PX4's home, in PX4's order of events).

use sar_failsafe::Failsafe;
use sar_interfaces::config::{FailsafePolicy, PlannerConfig};
use sar_interfaces::messages::{FailsafeAction, FailsafeReason, FlightMode, GroundLinkVia, LandedState};
use sar_interfaces::scenario::Scenario;
use sar_planner::mission::{Mission, Progress};
use sar_px4_bridge::vehicle_state::VehicleStateTracker;
use sar_sim_vehicle::autopilot::Autopilot;

use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage};

const DT: f64 = 0.01;

fn command(ap: &mut Autopilot, command: MavCmd, param1: f32, param7: f32) {
    let c = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        param7,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    ap.handle(&c);
}

fn ns(ap: &Autopilot) -> u64 {
    (ap.t * 1e9) as u64
}

#[test]
fn a_vehicle_at_rest_on_the_fence_corner_passes_the_geofence_check_wherever_gnss_puts_it() {
    // The paper scenario's home is the fence's south-west corner.
    let scenario = Scenario::paper_default();
    let fence = scenario.fence();
    let mut ap = Autopilot::new(&scenario);
    let mut bridge = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
    let mut mission = Mission::new(
        &scenario,
        PlannerConfig::default(),
        &Default::default(),
        Progress::default(),
    );
    let (mut outside, mut checked) = (0, 0);
    for k in 0..(180.0 / DT) as u64 {
        ap.step(DT);
        for m in ap.streams_due() {
            bridge.apply(1, 1, &m, ns(&ap));
        }
        let v = bridge.state;
        if k % 50 != 0 || !v.home_valid {
            continue;
        }
        checked += 1;
        outside += !fence.contains([v.position_ned.north, v.position_ned.east]) as u32;
        mission.on_vehicle(&v);
        let failed = mission.preflight(ns(&ap));
        assert!(
            !failed.iter().any(|f| f.contains("geofence")),
            "at {:.1} s, ({:.2}, {:.2}): {failed:?}",
            ap.t,
            v.position_ned.north,
            v.position_ned.east
        );
    }
    assert!(
        outside * 5 > checked,
        "GNSS put the vehicle outside the fence {outside} times of {checked}: the test must test the edge"
    );
}

#[test]
fn a_bridge_restarted_in_flight_says_gnss_unknown_before_px4s_gps_message_and_the_failsafe_does_not_hold() {
    let scenario = Scenario::paper_default();
    let mut ap = Autopilot::new(&scenario);
    let run = |ap: &mut Autopilot, seconds: f64| {
        for _ in 0..(seconds / DT) as usize {
            ap.step(DT);
            ap.streams_due();
        }
    };
    run(&mut ap, 3.0);
    command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
    command(&mut ap, MavCmd::MAV_CMD_NAV_TAKEOFF, f32::NAN, 528.0);
    // In the air, just after a GPS message (5 Hz) and just before a heartbeat (1 Hz).
    let until_just_before_a_heartbeat = 26.0 - DT - ap.t;
    run(&mut ap, until_just_before_a_heartbeat);
    assert_eq!(ap.mode(), FlightMode::Hold);
    let mut bridge = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
    let mut failsafe = Failsafe::new(FailsafePolicy::default(), scenario.fence());
    let mut first_state = None;
    for _ in 0..(2.0 / DT) as usize {
        ap.step(DT);
        let now = ns(&ap);
        // The bridge publishes a state after each datagram once it heard a heartbeat.
        for m in ap.streams_due() {
            bridge.apply(1, 1, &m, now);
            let s = bridge.state;
            if s.flight_mode == FlightMode::Unknown {
                continue;
            }
            first_state.get_or_insert(s);
            failsafe.on_vehicle(&s, now);
            failsafe.on_ground_heartbeat(now, GroundLinkVia::Zenoh);
            let d = failsafe.update(now);
            assert!(
                d.action == FailsafeAction::None || d.reason != FailsafeReason::GpsLoss,
                "held for GNSS: {d:?} from {s:?}"
            );
        }
    }
    let first = first_state.expect("a state");
    assert_eq!(
        first.gps_fix,
        sar_interfaces::messages::GpsFix::Unknown,
        "the first state is before PX4's GPS message"
    );
    assert!(first.armed && first.landed_state != LandedState::OnGround);
}

/// The real order of events of a bridge SIGKILLed in flight on PX4 SITL: restarted by the
/// supervisor in 0.1 s, it hears PX4 still in offboard (COM_OF_LOSS_T has not run out),
/// PX4's local position before its home, and the planner's setpoint at once. PX4's local
/// frame has its estimator's origin 3 m south, 2 m east and 1.5 m up of home. The new
/// bridge holds in PX4's frame until home comes, then flies the planner's leg about home:
/// the vehicle stays at the planned 40 m and on the leg (on PX4 SITL a bridge that kept its
/// first point in the wrong frame flew the rest of the leg 1.5 m low).
#[test]
fn a_bridge_restarted_in_flight_before_px4s_offboard_loss_keeps_the_leg_and_its_altitude() {
    use sar_interfaces::config::Px4BridgeConfig;
    use sar_interfaces::messages::{
        CommandKind, CommandSource, FailsafeState, Ned, Setpoint, VehicleCommand,
    };
    use sar_px4_bridge::bridge::Bridge;

    let mut scenario = Scenario::paper_default();
    scenario.autopilot.estimator_origin_m = [-3.0, 2.0, -1.5];
    let mut ap = Autopilot::new(&scenario);
    let px4 = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let new_bridge = || {
        Bridge::new(
            Px4BridgeConfig::default(),
            &FailsafePolicy::default(),
            Some(scenario.fence()),
        )
    };
    let leg = Setpoint {
        position: Ned::new(20.0, 590.0, -40.0),
        speed_m_s: 5.0,
        ..Default::default()
    };
    // One 10 ms step of PX4 and, unless it is dead, the bridge with the planner and the
    // failsafe beside it.
    let step = |ap: &mut Autopilot, bridge: Option<&mut Bridge>| {
        ap.step(DT);
        let now = ns(ap);
        let telemetry = ap.streams_due();
        let Some(b) = bridge else { return };
        for m in &telemetry {
            b.on_mavlink(&px4, m, now);
        }
        b.on_failsafe(
            &FailsafeState {
                stamp_ns: now,
                ..Default::default()
            },
            now,
        );
        b.on_setpoint(Setpoint { stamp_ns: now, ..leg }, now);
        for m in b.tick(now) {
            for reply in ap.handle(&m) {
                b.on_mavlink(&px4, &reply, now);
            }
        }
    };
    run_up(&mut ap);
    let mut bridge = new_bridge();
    for _ in 0..(2.0 / DT) as usize {
        step(&mut ap, Some(&mut bridge));
    }
    bridge.on_command(
        VehicleCommand {
            sequence: 1,
            kind: CommandKind::StartOffboard,
            source: CommandSource::Planner,
            ..Default::default()
        },
        ns(&ap),
    );
    // The kill 0.35 s before a PX4 heartbeat (1 Hz, on the second), so the new bridge hears
    // one 0.15 s after it starts, as on PX4 SITL (0.13 s). Until a heartbeat says it is
    // PX4 nothing of it is believed and nothing is streamed: a later heartbeat leaves PX4's
    // own offboard-loss fallback to hold it (the lock-step mission tests take that path).
    while ap.t < 40.65 - DT / 2.0 {
        step(&mut ap, Some(&mut bridge));
    }
    assert_eq!(ap.mode(), FlightMode::Offboard, "the first bridge flies the leg");
    let east_at_kill = ap.body.position.east;
    // SIGKILL; the supervisor's 0.1 s backoff and a process start.
    drop(bridge);
    for _ in 0..(0.2 / DT).round() as usize {
        step(&mut ap, None);
    }
    let mut bridge = new_bridge();
    let (mut low, mut high, mut off_leg) = (f64::MAX, f64::MIN, 0.0f64);
    for _ in 0..(30.0 / DT) as usize {
        step(&mut ap, Some(&mut bridge));
        assert_eq!(
            ap.mode(),
            FlightMode::Offboard,
            "PX4 never left offboard at {:.2} s",
            ap.t
        );
        // Where the body is, about home (where it armed, at its boot place).
        let p = ap.body.position;
        low = low.min(-p.down);
        high = high.max(-p.down);
        // The leg runs from home, where the first bridge took offboard, to its end.
        let (n, e) = (leg.position.north, leg.position.east);
        off_leg = off_leg.max((p.north * e - p.east * n).abs() / n.hypot(e));
    }
    assert!(
        low >= 39.5 && high <= 40.5,
        "flew at {low:.2} to {high:.2} m after the restart, planned 40 m"
    );
    assert!(off_leg <= 1.0, "{off_leg:.2} m off the leg");
    assert!(
        ap.body.position.east - east_at_kill > 120.0,
        "the leg went on: {:.0} m since the kill",
        ap.body.position.east - east_at_kill
    );
}

/// Boots, arms and takes off to 40 m above home, in Hold there.
fn run_up(ap: &mut Autopilot) {
    for _ in 0..(3.0 / DT) as usize {
        ap.step(DT);
        ap.streams_due();
    }
    command(ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
    command(ap, MavCmd::MAV_CMD_NAV_TAKEOFF, f32::NAN, 528.0);
    for _ in 0..(25.0 / DT) as usize {
        ap.step(DT);
        ap.streams_due();
    }
    assert_eq!(ap.mode(), FlightMode::Hold);
}
