//! The simulated PX4's telemetry folded by the bridge's own tracker, in process, against
//! the planner's pre-flight check and the failsafe: what a real PX4 showed at rest on the
//! fence's corner (GNSS wandering across the line) and to a bridge restarted in flight
//! (its state before its GPS message).

use sar_failsafe::Failsafe;
use sar_interfaces::config::{FailsafePolicy, PlannerConfig};
use sar_interfaces::messages::{FailsafeAction, FailsafeReason, FlightMode, GroundLinkVia, LandedState};
use sar_interfaces::scenario::Scenario;
use sar_planner::mission::{Mission, Progress};
use sar_px4_bridge::telemetry::TelemetryTracker;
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
    let mut bridge = TelemetryTracker::new(1, 1, 3.0, 10_000_000);
    let mut mission = Mission::new(&scenario, PlannerConfig::default(), Progress::default());
    let (mut outside, mut checked) = (0, 0);
    for k in 0..(180.0 / DT) as u64 {
        ap.step(DT);
        for m in ap.telemetry() {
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
            ap.telemetry();
        }
    };
    run(&mut ap, 3.0);
    command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
    command(&mut ap, MavCmd::MAV_CMD_NAV_TAKEOFF, f32::NAN, 528.0);
    // In the air, just after a GPS message (5 Hz) and just before a heartbeat (1 Hz).
    let until_just_before_a_heartbeat = 26.0 - DT - ap.t;
    run(&mut ap, until_just_before_a_heartbeat);
    assert_eq!(ap.mode(), FlightMode::Hold);
    let mut bridge = TelemetryTracker::new(1, 1, 3.0, 10_000_000);
    let mut failsafe = Failsafe::new(FailsafePolicy::default(), scenario.fence());
    let mut first_state = None;
    for _ in 0..(2.0 / DT) as usize {
        ap.step(DT);
        let now = ns(&ap);
        // The bridge publishes a state after each datagram once it heard a heartbeat.
        for m in ap.telemetry() {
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
