//! Timelines: advance the mission clock, feed inputs, `update`, assert the action (as
//! PX4's `failsafe_test.cpp` does).

use super::*;
use crate::fixtures::flying;
use sar_interfaces::Vector;
use sar_interfaces::messages::{Ned, ServiceHealth};

const MS: u64 = 1_000_000;

fn fence() -> Polygon {
    Polygon::new(vec![[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [0.0, 200.0]])
}

/// A failsafe with the vehicle sweeping at (100, 100), planner and ground link alive.
struct Flight {
    fs: Failsafe,
    v: VehicleState,
    now: u64,
    ground: bool,
    planner: bool,
    /// The bridge publishes vehicle states.
    bridge: bool,
    /// How the ground station's heartbeats come (through the bridge, or by Zenoh).
    ground_via: GroundLinkVia,
    /// What the planner says it is doing.
    planner_mode: PlannerMode,
}

impl Flight {
    fn new() -> Self {
        Self::with(FailsafePolicy::default())
    }

    fn with(policy: FailsafePolicy) -> Self {
        Self {
            fs: Failsafe::new(policy, fence()),
            v: flying(100.0, 100.0, 0.0),
            now: 0,
            ground: true,
            planner: true,
            bridge: true,
            ground_via: GroundLinkVia::Zenoh,
            planner_mode: PlannerMode::Sweep,
        }
    }

    /// Runs in 50 ms steps until `until_s`, ground heartbeats at 4 Hz and planner status
    /// and setpoints at 5 Hz while they are alive; the actions seen, with their times.
    fn run(&mut self, until_s: f64) -> Vec<(f64, FailsafeAction)> {
        let mut seen = Vec::new();
        while (self.now as f64) < until_s * 1e9 {
            self.now += 50 * MS;
            // Through the bridge, the ground is heard only while the bridge runs.
            let reaches = self.ground_via == GroundLinkVia::Zenoh || self.bridge;
            if self.ground && reaches && self.now.is_multiple_of(250 * MS) {
                self.fs.on_ground_heartbeat(self.now, self.ground_via);
            }
            if self.planner && self.now.is_multiple_of(200 * MS) {
                let status = PlannerStatus {
                    mode: self.planner_mode,
                    ..Default::default()
                };
                self.fs.on_planner_status(&status, self.now);
                self.fs.on_setpoint(self.now);
            }
            self.v.stamp_ns = self.now;
            if self.bridge {
                self.fs.on_vehicle(&self.v, self.now);
            }
            let a = self.fs.update(self.now).action;
            if seen.last().is_none_or(|(_, last)| *last != a) {
                seen.push((self.now as f64 / 1e9, a));
            }
        }
        seen
    }

    fn action(&self) -> FailsafeAction {
        self.fs.state.action
    }
}

#[test]
fn nominal_flight_is_nominal() {
    let mut f = Flight::new();
    assert_eq!(f.run(60.0), vec![(0.05, FailsafeAction::None)]);
}

#[test]
fn a_pause_nobody_resumes_returns_home_after_pause_rth_s_and_a_pilot_flying_is_left_alone() {
    let mut f = Flight::new();
    f.run(10.0);
    // The mission paused and the vehicle hovering: nobody drives it.
    f.planner_mode = PlannerMode::Paused;
    f.v.flight_mode = FlightMode::Hold;
    let seen = f.run(10.0 + 119.0);
    assert_eq!(f.action(), FailsafeAction::None, "{seen:?}");
    let seen = f.run(10.0 + 121.0);
    let rth = seen
        .iter()
        .find(|(_, a)| *a == FailsafeAction::ReturnToLaunch)
        .unwrap();
    // The planner says it paused at its next status (5 Hz).
    assert!((130.0..=130.25).contains(&rth.0), "{seen:?}");
    assert_eq!(f.fs.state.reason, FailsafeReason::Unattended);
    // Latched: resuming the mission does not cancel the return.
    f.planner_mode = PlannerMode::Sweep;
    f.v.flight_mode = FlightMode::Offboard;
    f.run(140.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);

    // A pilot flying in Position mode, or a resume before the limit: no return.
    for resumed in [false, true] {
        let mut f = Flight::new();
        f.run(10.0);
        f.planner_mode = PlannerMode::Paused;
        f.v.flight_mode = if resumed {
            FlightMode::Hold
        } else {
            FlightMode::Position
        };
        f.run(100.0);
        if resumed {
            f.planner_mode = PlannerMode::Sweep;
            f.v.flight_mode = FlightMode::Offboard;
            f.run(110.0);
            f.planner_mode = PlannerMode::Paused;
            f.v.flight_mode = FlightMode::Hold;
        }
        let seen = f.run(200.0);
        assert!(
            seen.iter().all(|(_, a)| *a == FailsafeAction::None),
            "{resumed}: {seen:?}"
        );
    }
}

#[test]
fn link_loss_holds_then_returns_at_ten_seconds() {
    let mut f = Flight::new();
    f.run(10.0);
    f.ground = false;
    let lost_at = 10.0;
    let seen = f.run(30.0);
    let hold = seen.iter().find(|(_, a)| *a == FailsafeAction::Hold).unwrap().0;
    let rth = seen
        .iter()
        .find(|(_, a)| *a == FailsafeAction::ReturnToLaunch)
        .unwrap()
        .0;
    assert!(
        hold - lost_at <= 1.0,
        "hold {:.2} s after the loss",
        hold - lost_at
    );
    assert!(
        (rth - hold - 10.0).abs() <= 0.06,
        "return {:.2} s after the hold",
        rth - hold
    );
    // The link comes back during the return: PX4's way, keep going home.
    f.ground = true;
    f.run(60.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
}

#[test]
fn link_back_during_hold_clears_after_the_regain_time() {
    let mut f = Flight::new();
    f.run(5.0);
    f.ground = false;
    f.run(8.0);
    assert_eq!(f.action(), FailsafeAction::Hold);
    f.ground = true;
    let seen = f.run(15.0);
    let cleared = seen.iter().find(|(_, a)| *a == FailsafeAction::None).unwrap().0;
    assert!((cleared - 8.0 - 2.0).abs() < 0.3, "cleared at {cleared}");
}

#[test]
fn link_back_resumes_when_configured() {
    let mut f = Flight::with(FailsafePolicy {
        link_back_resumes: true,
        ..Default::default()
    });
    f.run(1.0);
    f.ground = false;
    f.run(15.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
    f.ground = true;
    f.run(20.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn a_link_flapping_every_half_second_gives_at_most_one_hold() {
    let mut f = Flight::new();
    f.run(2.0);
    let mut holds = 0;
    let mut last = FailsafeAction::None;
    for half in 0..120 {
        f.ground = half % 2 == 1;
        for (_, a) in f.run(2.0 + 0.5 * (half + 1) as f64) {
            if a == FailsafeAction::Hold && last != FailsafeAction::Hold {
                holds += 1;
            }
            last = a;
        }
    }
    assert!(holds <= 1, "{holds} holds");
    assert_ne!(f.action(), FailsafeAction::ReturnToLaunch);
}

#[test]
fn no_link_rule_before_a_ground_station_was_ever_heard() {
    let mut f = Flight::new();
    f.ground = false;
    assert_eq!(f.run(30.0), vec![(0.05, FailsafeAction::None)]);
}

#[test]
fn battery_warns_then_lands_latched() {
    let mut f = Flight::new();
    f.v.battery_percent = 20.0;
    f.run(1.0);
    assert_eq!(f.action(), FailsafeAction::Warn);
    assert_eq!(f.fs.state.reason, FailsafeReason::BatteryLow);
    f.v.battery_percent = 20.5; // within the hysteresis: still a warning
    f.run(2.0);
    assert_eq!(f.action(), FailsafeAction::Warn);
    f.v.battery_percent = 15.0;
    f.run(3.0);
    assert_eq!(f.action(), FailsafeAction::Land);
    f.v.battery_percent = 40.0; // a reading that bounces back cancels nothing
    f.run(10.0);
    assert_eq!(f.action(), FailsafeAction::Land);
    assert_eq!(f.fs.state.reason, FailsafeReason::BatteryCritical);
}

#[test]
fn energy_to_home_returns_before_twenty_percent_when_far() {
    let mut f = Flight::with(FailsafePolicy {
        // A big area: 4 km from home.
        ..Default::default()
    });
    f.fs.fence = Polygon::new(vec![
        [-5000.0, -5000.0],
        [5000.0, -5000.0],
        [5000.0, 5000.0],
        [-5000.0, 5000.0],
    ]);
    f.v = flying(4000.0, 0.0, 0.0);
    // 0.1 % a second, read in whole percent as PX4 sends it: 800 s home at 5 m/s plus
    // 40 s down takes 84 %, + 15 % auto-land + 5 % reserve.
    let mut pct = 99.0f32;
    let mut returned_at = None;
    for step in 0..4000 {
        f.v.battery_percent = pct.round();
        f.run(step as f64 * 0.1 + 0.1);
        pct -= 0.01;
        if f.action() == FailsafeAction::ReturnToLaunch {
            returned_at = Some(pct);
            break;
        }
    }
    let at = returned_at.expect("returned home");
    assert_eq!(f.fs.state.reason, FailsafeReason::EnergyToHome);
    // As soon as the rate is measured (30 s in): it was never enough to come back.
    assert!(at > 95.0, "returned at {at} %");
}

/// The energy rule does not take over a return the planner already flies; it returns
/// home itself when the planner stops returning.
#[test]
fn energy_to_home_only_warns_while_the_planner_is_already_returning() {
    let mut f = Flight::new();
    f.fs.fence = Polygon::new(vec![
        [-5000.0, -5000.0],
        [5000.0, -5000.0],
        [5000.0, 5000.0],
        [-5000.0, 5000.0],
    ]);
    f.v = flying(4000.0, 0.0, 0.0);
    f.planner_mode = PlannerMode::Return;
    let mut pct = 99.0f32;
    for step in 0..600 {
        f.v.battery_percent = pct.round();
        f.run(step as f64 * 0.1 + 0.1);
        pct -= 0.01;
    }
    assert_eq!(f.action(), FailsafeAction::Warn, "{}", f.fs.detail());
    assert_eq!(f.fs.state.reason, FailsafeReason::EnergyToHome);
    assert!(
        f.fs.detail().contains("already returning home"),
        "{}",
        f.fs.detail()
    );
    // The pilot or PX4 took it, or an operator paused: nobody flies it home any more.
    f.planner_mode = PlannerMode::Paused;
    f.run(60.2);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
    assert_eq!(f.fs.state.reason, FailsafeReason::EnergyToHome);
    // Latched from here on, whatever the planner says.
    f.planner_mode = PlannerMode::Return;
    f.run(61.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
    // The critical battery still lands a returning vehicle.
    f.v.battery_percent = 9.0;
    f.run(62.0);
    assert_eq!(f.action(), FailsafeAction::Land);
}

#[test]
fn one_sudden_drop_does_not_make_the_consumption_rate() {
    let mut f = Flight::new();
    f.v = flying(150.0, 150.0, 0.0);
    f.run(40.0);
    f.v.battery_percent = 50.0; // 30 % lost at once (a cell fault), then steady
    f.run(80.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn a_predicted_breach_returns_before_the_fence_is_crossed() {
    let mut f = Flight::new();
    // 5 m/s toward the north edge (200 m): the stop is 1.5 + 6.25 m ahead.
    let mut north = 150.0;
    let mut returned_at = None;
    while north < 210.0 {
        f.v = flying(north, 100.0, 5.0);
        f.run(f.now as f64 / 1e9 + 0.05);
        if f.action() == FailsafeAction::ReturnToLaunch {
            returned_at = Some(north);
            break;
        }
        north += 0.25;
    }
    let at = returned_at.expect("returned");
    assert!(at < 200.0 && at > 190.0, "returned at north {at}");
    assert_eq!(f.fs.state.reason, FailsafeReason::Geofence);
    // Latched: braking to a stop inside changes nothing.
    f.v = flying(195.0, 100.0, 0.0);
    f.run(f.now as f64 / 1e9 + 5.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
}

#[test]
fn braking_to_a_waypoint_near_the_fence_is_no_breach() {
    // The planner's legs end 2 m inside; the vehicle brakes at 2.4 m/s² (the simulator's
    // controller), so its speed at d metres short is sqrt(4.8 d).
    let mut f = Flight::new();
    for i in 0..200 {
        let d = 10.0 - i as f64 * 0.05;
        let v = (4.8 * d).sqrt().min(5.0);
        f.v = flying(198.0 - d, 100.0, v);
        f.run(f.now as f64 / 1e9 + 0.05);
    }
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn the_way_home_is_no_breach_when_home_is_on_the_fence() {
    let mut f = Flight::new();
    f.v = flying(3.0, 1.0, -5.0);
    f.v.flight_mode = FlightMode::ReturnToLaunch;
    f.run(2.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn a_concave_fence_is_respected() {
    // An L: the notch (100..200, 100..200) is outside.
    let mut f = Flight::new();
    f.fs.fence = Polygon::new(vec![
        [0.0, 0.0],
        [200.0, 0.0],
        [200.0, 100.0],
        [100.0, 100.0],
        [100.0, 200.0],
        [0.0, 200.0],
    ]);
    f.v = flying(150.0, 50.0, 0.0);
    f.v.velocity_ned = Ned::new(0.0, 5.0, 0.0); // east, toward the notch
    f.v.position_ned.east = 95.0; // stops 7.75 m on: 2.75 m into the notch
    f.run(1.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
}

#[test]
fn a_stale_planner_holds_and_a_restarted_one_clears_it() {
    let mut f = Flight::new();
    f.run(5.0);
    f.planner = false;
    let seen = f.run(8.0);
    let hold = seen.iter().find(|(_, a)| *a == FailsafeAction::Hold).unwrap().0;
    assert!(
        hold - 5.0 <= 1.25,
        "hold {:.2} s after the planner went quiet",
        hold - 5.0
    );
    assert_eq!(f.fs.state.reason, FailsafeReason::PlannerStale);
    f.planner = true;
    f.run(9.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

fn health(planner: ServiceRunState) -> SupervisorHealth {
    let mut h = SupervisorHealth::default();
    for (name, state) in [("planner", planner), ("camera", ServiceRunState::Running)] {
        let _ = h.services.push(ServiceHealth::new(name, state, 0, 0));
    }
    h
}

#[test]
fn a_planner_given_up_holds_then_returns() {
    let mut f = Flight::new();
    f.run(5.0);
    f.planner = false;
    f.fs.on_health(&health(ServiceRunState::GaveUp));
    let seen = f.run(30.0);
    assert_eq!(seen[0].1, FailsafeAction::Hold);
    assert!(seen[0].0 - 5.0 <= 0.06);
    let rth = seen
        .iter()
        .find(|(_, a)| *a == FailsafeAction::ReturnToLaunch)
        .unwrap()
        .0;
    assert!((rth - 5.0 - 10.0).abs() < 0.1, "returned at {rth}");
    assert_eq!(f.fs.state.reason, FailsafeReason::ProcessLoss);
}

#[test]
fn perception_silence_warns_then_returns() {
    let mut f = Flight::new();
    f.fs.on_detections(0);
    f.run(1.0);
    let seen = f.run(60.0);
    let warn = seen.iter().find(|(_, a)| *a == FailsafeAction::Warn).unwrap().0;
    let rth = seen
        .iter()
        .find(|(_, a)| *a == FailsafeAction::ReturnToLaunch)
        .unwrap()
        .0;
    assert!((warn - 5.0).abs() < 0.1, "warned at {warn}");
    assert!((rth - 30.0).abs() < 0.1, "returned at {rth}");
    assert_eq!(f.fs.state.reason, FailsafeReason::PerceptionLoss);
}

#[test]
fn gnss_loss_holds_then_lands_and_a_short_loss_clears() {
    let mut f = Flight::new();
    f.run(1.0);
    f.v.gps_fix = GpsFix::NoFix;
    f.run(3.0);
    assert_eq!(f.action(), FailsafeAction::Hold);
    f.v.gps_fix = GpsFix::Fix3d;
    f.run(5.0);
    assert_eq!(f.action(), FailsafeAction::None);
    f.v.gps_fix = GpsFix::Fix2d;
    let seen = f.run(20.0);
    let land = seen.iter().find(|(_, a)| *a == FailsafeAction::Land).unwrap().0;
    assert!((land - 15.0).abs() < 0.1, "landed at {land}");
}

#[test]
fn gnss_not_reported_yet_is_not_lost() {
    // A bridge restarted in flight publishes PX4's state before PX4's GPS message.
    let mut f = Flight::new();
    f.run(1.0);
    f.v.gps_fix = GpsFix::Unknown;
    f.run(5.0);
    assert_eq!(f.action(), FailsafeAction::None);
    // Unknown during a loss changes nothing: still lost, landing on time.
    f.v.gps_fix = GpsFix::NoFix;
    f.run(6.0);
    assert_eq!(f.action(), FailsafeAction::Hold);
    f.v.gps_fix = GpsFix::Unknown;
    let seen = f.run(20.0);
    let land = seen.iter().find(|(_, a)| *a == FailsafeAction::Land).unwrap().0;
    assert!((land - 15.0).abs() < 0.1, "landed at {land}");
}

#[test]
fn a_vehicle_unheard_is_blamed_on_the_bridge_not_the_planner_and_returns_if_it_stays_so() {
    let mut f = Flight::new();
    // The ground station is heard through the bridge (PX4 forwards its heartbeats): a dead
    // bridge silences it too, and that is no lost ground station either.
    f.ground_via = GroundLinkVia::Mavlink;
    f.run(5.0);
    // The bridge dies: no vehicle state, and the planner (which steps on them) falls
    // silent too.
    f.bridge = false;
    f.planner = false;
    let seen = f.run(8.0);
    let hold = seen.iter().find(|(_, a)| *a == FailsafeAction::Hold).unwrap().0;
    assert!((hold - 6.0).abs() <= 0.1, "hold at {hold}");
    assert_eq!(f.fs.state.reason, FailsafeReason::VehicleUnheard);
    assert!(
        f.fs.detail().contains("is sar-px4-bridge running"),
        "{}",
        f.fs.detail()
    );
    assert_eq!(f.fs.state.active_rules & FailsafeReason::PlannerStale.bit(), 0);
    assert_eq!(f.fs.state.active_rules & FailsafeReason::LinkLoss.bit(), 0);
    let seen = f.run(20.0);
    let rtl = seen
        .iter()
        .find(|(_, a)| *a == FailsafeAction::ReturnToLaunch)
        .unwrap()
        .0;
    assert!((rtl - 16.0).abs() <= 0.1, "return at {rtl}");
    // A bridge that reports PX4's link lost is the same.
    let mut f = Flight::new();
    f.run(1.0);
    f.v.link = LinkStatus::Lost;
    f.run(1.5);
    assert_eq!(f.action(), FailsafeAction::Hold);
    assert_eq!(f.fs.state.reason, FailsafeReason::VehicleUnheard);
    f.v.link = LinkStatus::Connected;
    f.run(2.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn the_most_severe_rule_wins_and_every_active_one_is_told() {
    let mut f = Flight::new();
    f.run(1.0);
    f.v.battery_percent = 19.0;
    f.v.gps_fix = GpsFix::NoFix;
    f.run(2.0);
    assert_eq!(f.action(), FailsafeAction::Hold);
    assert_eq!(f.fs.state.reason, FailsafeReason::GpsLoss);
    let bits = f.fs.state.active_rules;
    assert_ne!(bits & FailsafeReason::BatteryLow.bit(), 0);
    assert_ne!(bits & FailsafeReason::GpsLoss.bit(), 0);
    let t = f.fs.take_transitions();
    assert!(
        t.iter()
            .any(|t| t.to == FailsafeAction::Hold && t.detail.contains("GNSS")),
        "{t:?}"
    );
}

#[test]
fn nothing_acts_on_the_ground() {
    let mut f = Flight::new();
    f.v.armed = false;
    f.v.landed_state = LandedState::OnGround;
    f.v.position_ned = Ned::new(500.0, 500.0, 0.0); // outside the fence, on the ground
    f.ground = false;
    f.planner = false;
    f.v.gps_fix = GpsFix::NoFix;
    assert_eq!(f.run(30.0), vec![(0.05, FailsafeAction::None)]);
}

#[test]
fn a_failsafe_that_landed_the_vehicle_holds_until_it_is_disarmed() {
    let mut f = Flight::new();
    f.run(1.0);
    f.ground = false;
    f.run(15.0);
    assert_eq!(f.action(), FailsafeAction::ReturnToLaunch);
    // Touched down at home, still armed (PX4 disarms a moment later).
    f.v.landed_state = LandedState::OnGround;
    f.run(17.0);
    assert_eq!(
        f.action(),
        FailsafeAction::ReturnToLaunch,
        "given back before the disarm"
    );
    f.v.armed = false;
    f.run(18.0);
    assert_eq!(f.action(), FailsafeAction::None);
}

#[test]
fn no_battery_report_yet_is_no_empty_battery() {
    let mut f = Flight::new();
    f.v.battery_percent = 0.0;
    f.v.battery_voltage = 0.0;
    assert_eq!(f.run(5.0), vec![(0.05, FailsafeAction::None)]);
}
