//! The bridge on timelines: MAVLink frames and bus messages in at chosen times, what it
//! sends and reports asserted.

use super::*;
use mavlink::dialects::common::*;
use sar_interfaces::messages::ControlHolder;

const MS: u64 = 1_000_000;

fn px4() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

fn cmd(kind: CommandKind, source: CommandSource, sequence: u64) -> VehicleCommand {
    VehicleCommand {
        stamp_ns: 0,
        sequence,
        kind,
        source,
        altitude_m: 40.0,
    }
}

fn longs(out: &[MavMessage]) -> Vec<COMMAND_LONG_DATA> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(c) => Some(c.clone()),
            _ => None,
        })
        .collect()
}

/// A bridge that has heard the failsafe but not the autopilot yet.
fn unheard_bridge() -> Bridge {
    let mut b = Bridge::new(
        Px4BridgeConfig::default(),
        &FailsafePolicy::default(),
        Some(Polygon::new(vec![
            [-50.0, -50.0],
            [500.0, -50.0],
            [500.0, 500.0],
            [-50.0, 500.0],
        ])),
    );
    b.on_failsafe(&FailsafeState::default(), 0);
    b
}

/// A bridge locked to a disarmed PX4 in Hold that has reported its position and home.
fn bridge() -> Bridge {
    let mut b = unheard_bridge();
    b.on_mavlink(&px4(), &px4_heartbeat(false, 4), 0);
    b.on_mavlink(&px4(), &local_position(Ned::default()), 0);
    let home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 473_977_420,
        longitude: 85_455_940,
        altitude: 488_000,
        ..Default::default()
    });
    b.on_mavlink(&px4(), &home, 0);
    // The tests move the offboard point by the mission clock: no autopilot stamps yet.
    b.vehicle.autopilot_boot_ns = None;
    b
}

#[test]
fn offboard_is_requested_only_after_priming_the_stream() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 3), 0);
    let mut streamed = 0;
    let mut mode_request_at = None;
    for t in (0..1000).step_by(10) {
        let out = b.tick(t * MS);
        streamed += out
            .iter()
            .filter(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
            .count();
        if let Some(c) = longs(&out).first() {
            assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
            assert_eq!((c.param2, c.param3), (6.0, 0.0));
            mode_request_at.get_or_insert(t);
        }
    }
    let at = mode_request_at.expect("offboard was requested");
    assert!(at >= 500, "requested after {at} ms of streaming");
    assert!(streamed >= 18, "{streamed} setpoints in 1 s at 20 Hz");
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            result: MavResult::MAV_RESULT_ACCEPTED,
        }),
        1000 * MS,
    );
    let reports = b.take_reports();
    assert!(reports.iter().any(
        |r| matches!(r, Report::Command(c) if c.sequence == 3 && c.outcome == CommandOutcome::Accepted)
    ));
    assert_eq!(b.offboard, Offboard::Active);
}

fn command_results(b: &mut Bridge) -> Vec<CommandResult> {
    b.take_reports()
        .into_iter()
        .filter_map(|r| match r {
            Report::Command(c) => Some(c),
            _ => None,
        })
        .collect()
}

#[test]
fn an_offboard_request_dropped_while_priming_is_answered_superseded() {
    for interrupt in ["hold", "land", "failsafe"] {
        let mut b = bridge();
        b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 7), 0);
        b.tick(100 * MS);
        match interrupt {
            "hold" => b.on_command(cmd(CommandKind::Hold, CommandSource::Operator, 8), 200 * MS),
            "land" => b.on_command(cmd(CommandKind::Land, CommandSource::Operator, 8), 200 * MS),
            _ => b.on_failsafe(
                &FailsafeState {
                    action: FailsafeAction::Hold,
                    ..Default::default()
                },
                200 * MS,
            ),
        }
        let results = command_results(&mut b);
        let answer = results.iter().find(|r| r.sequence == 7);
        assert!(
            matches!(answer, Some(r) if r.outcome == CommandOutcome::Superseded && r.kind == CommandKind::StartOffboard),
            "{interrupt}: {results:?}"
        );
        // And offboard is never requested afterwards.
        let later = b.tick(2_000 * MS);
        assert!(
            longs(&later)
                .iter()
                .all(|c| c.command != MavCmd::MAV_CMD_DO_SET_MODE || c.param2 as u8 != 6),
            "{interrupt}: offboard requested after being dropped"
        );
    }
}

#[test]
fn a_non_finite_setpoint_is_dropped_and_the_previous_one_kept() {
    let mut b = bridge();
    let good = Setpoint {
        position: Ned::new(10.0, 20.0, -40.0),
        ..Default::default()
    };
    b.on_setpoint(good, 0);
    for bad in [f64::NAN, f64::INFINITY] {
        b.on_setpoint(
            Setpoint {
                position: Ned::new(bad, 0.0, -40.0),
                ..Default::default()
            },
            0,
        );
    }
    assert_eq!(b.refused_setpoints, 2);
    assert_eq!(b.setpoint, Some(good));
}

#[test]
fn takeoff_altitude_is_sent_above_mean_sea_level() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::Takeoff, CommandSource::Operator, 1), 0);
    let c = longs(&b.tick(0)).pop().unwrap();
    assert_eq!(c.command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(c.param7, 528.0);
}

#[test]
fn failsafe_overrides_the_planner() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    b.on_setpoint(
        Setpoint {
            position: Ned::new(100.0, 0.0, -40.0),
            ..Default::default()
        },
        0,
    );
    b.tick(0);
    let fs = FailsafeState {
        action: FailsafeAction::ReturnToLaunch,
        ..Default::default()
    };
    b.on_failsafe(&fs, 10 * MS);
    let out = b.tick(10 * MS);
    let c = longs(&out).pop().expect("RTL sent at once");
    assert_eq!(c.command, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
    assert!(!b.offboard_streaming());
    b.take_reports();
    b.on_command(
        cmd(CommandKind::StartOffboard, CommandSource::Planner, 2),
        20 * MS,
    );
    let reports = b.take_reports();
    assert!(
        matches!(&reports[..], [Report::Command(c)] if c.outcome == CommandOutcome::Refused && c.sequence == 2)
    );
    assert!(!b.offboard_streaming());
}

fn px4_heartbeat(armed: bool, main_mode: u8) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: (main_mode as u32) << 16,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn armed_heartbeat(mode: FlightMode) -> MavMessage {
    let (main, sub) = px4::encode_mode(mode);
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: ((main as u32) << 16) | ((sub as u32) << 24),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn is_hold(c: &COMMAND_LONG_DATA) -> bool {
    let (main, sub) = px4::encode_mode(FlightMode::Hold);
    c.command == MavCmd::MAV_CMD_DO_SET_MODE && (c.param2, c.param3) == (main as f32, sub as f32)
}

/// Ticks every 10 ms from `from_ms` to `to_ms`; the first command sent, with its time.
fn first_command(b: &mut Bridge, from_ms: u64, to_ms: u64) -> Option<(u64, COMMAND_LONG_DATA)> {
    (from_ms..to_ms)
        .step_by(10)
        .find_map(|t| longs(&b.tick(t * MS)).pop().map(|c| (t, c)))
}

#[test]
fn armed_without_a_failsafe_heartbeat_the_bridge_holds_within_half_a_second() {
    let mut b = bridge();
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
    let (at, c) = first_command(&mut b, 0, 2000).expect("a hold");
    assert!(is_hold(&c), "{c:?}");
    assert!((500..=520).contains(&at), "held at {at} ms");
    assert!(
        b.take_reports()
            .iter()
            .any(|r| matches!(r, Report::Watchdog(Some(w)) if w.contains("failsafe")))
    );
    // Nobody takes control back while the failsafe is silent.
    b.on_command(
        cmd(CommandKind::StartOffboard, CommandSource::Planner, 4),
        2000 * MS,
    );
    assert!(
        command_results(&mut b)
            .iter()
            .any(|r| r.sequence == 4 && r.outcome == CommandOutcome::Refused)
    );
    // A failsafe heard again lets go.
    b.on_failsafe(&FailsafeState::default(), 2100 * MS);
    assert!(
        b.take_reports()
            .iter()
            .any(|r| matches!(r, Report::Watchdog(None)))
    );
}

#[test]
fn no_arming_without_a_failsafe() {
    let mut b = Bridge::new(Px4BridgeConfig::default(), &FailsafePolicy::default(), None);
    b.on_command(cmd(CommandKind::Arm, CommandSource::Operator, 1), 0);
    let r = command_results(&mut b);
    assert!(
        matches!(&r[..], [r] if r.outcome == CommandOutcome::Refused),
        "{r:?}"
    );
    assert!(longs(&b.tick(0)).is_empty());
}

/// A bridge flying offboard for the planner since 600 ms, its one setpoint sent at 0.
fn offboard_for_the_planner() -> Bridge {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    b.on_setpoint(
        Setpoint {
            position: Ned::new(10.0, 0.0, -40.0),
            ..Default::default()
        },
        0,
    );
    let (_, c) = first_command(&mut b, 0, 1000).unwrap();
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result: MavResult::MAV_RESULT_ACCEPTED,
        }),
        600 * MS,
    );
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 600 * MS);
    b
}

/// When (ms) the bridge first sends a Hold between 600 ms and 3 s, the failsafe beating
/// every 10 ms and the planner sending `setpoint` with it (or nothing).
fn held_at(b: &mut Bridge, setpoint: Option<Setpoint>) -> Option<u64> {
    for t in (600..3000).step_by(10) {
        b.on_failsafe(&FailsafeState::default(), t * MS);
        if let Some(sp) = setpoint {
            b.on_setpoint(sp, t * MS);
        }
        if let Some(c) = longs(&b.tick(t * MS)).pop() {
            assert!(is_hold(&c));
            return Some(t);
        }
    }
    None
}

#[test]
fn stale_setpoints_make_the_bridge_hold() {
    let mut b = offboard_for_the_planner();
    // The failsafe keeps beating; the planner has gone quiet since t = 0.
    let held = held_at(&mut b, None);
    assert_eq!(held, Some(1510), "1.5 s after the last setpoint");
    assert!(!b.offboard_streaming());
}

#[test]
fn a_refused_return_home_is_escalated_to_land() {
    let mut b = bridge();
    b.on_failsafe(
        &FailsafeState {
            action: FailsafeAction::ReturnToLaunch,
            ..Default::default()
        },
        10 * MS,
    );
    let rtl = longs(&b.tick(10 * MS)).pop().unwrap();
    assert_eq!(rtl.command, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            result: MavResult::MAV_RESULT_DENIED,
        }),
        20 * MS,
    );
    let land = longs(&b.tick(20 * MS)).pop().expect("land sent");
    assert_eq!(land.command, MavCmd::MAV_CMD_NAV_LAND);
    assert!(b.take_reports().iter().any(|r| matches!(
        r,
        Report::Escalated {
            from: CommandKind::ReturnToLaunch,
            to: CommandKind::Land
        }
    )));
}

#[test]
fn setpoints_outside_the_fence_hold_naming_the_fence_until_one_inside_comes() {
    let mut b = offboard_for_the_planner();
    b.take_reports();
    // The planner keeps talking, but every setpoint from 600 ms on is outside the fence.
    let outside = Setpoint {
        position: Ned::new(600.0, 100.0, -40.0),
        ..Default::default()
    };
    let held = held_at(&mut b, Some(outside));
    assert_eq!(held, Some(1510), "1.5 s after the last setpoint inside");
    assert_eq!(b.watchdog.as_deref(), Some(SETPOINTS_OUTSIDE));
    assert!(
        b.take_reports()
            .iter()
            .any(|r| matches!(r, Report::Watchdog(Some(w)) if w.contains("outside the geofence")))
    );
    b.on_setpoint(
        Setpoint {
            position: Ned::new(20.0, 0.0, -40.0),
            ..Default::default()
        },
        1600 * MS,
    );
    assert_eq!(b.watchdog, None, "a setpoint inside ends the bridge's hold");
}

#[test]
fn a_setpoint_outside_the_fence_is_never_sent() {
    let mut b = bridge();
    let inside = Setpoint {
        position: Ned::new(100.0, 100.0, -40.0),
        ..Default::default()
    };
    b.on_setpoint(inside, 0);
    b.on_setpoint(
        Setpoint {
            position: Ned::new(600.0, 100.0, -40.0),
            ..Default::default()
        },
        0,
    );
    assert_eq!(b.refused_setpoints, 1);
    assert_eq!(b.setpoint, Some(inside));
}

#[test]
fn ground_station_heartbeats_become_the_ground_link() {
    let mut b = bridge();
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    });
    b.take_reports();
    b.on_mavlink(&gcs, &hb, 123 * MS);
    let reports = b.take_reports();
    let link = reports.iter().find_map(|r| match r {
        Report::Ground(g) => Some(g.clone()),
        _ => None,
    });
    let link = link.expect("a ground-link report");
    assert_eq!(link.last_heard_ns(), Some(123 * MS));
    assert_eq!(link.peers[0].id, 255);
    // And it is no autopilot heartbeat: the vehicle's state is untouched.
    assert!(!b.vehicle.state.armed);
}

#[test]
fn a_bridge_restarted_in_flight_keeps_pxs_offboard_with_the_planners_setpoints() {
    let mut b = unheard_bridge();
    let planned = Ned::new(100.0, 100.0, -40.0);
    b.on_setpoint(
        Setpoint {
            position: planned,
            speed_m_s: 5.0,
            ..Default::default()
        },
        0,
    );
    // Nothing is streamed before the vehicle's position is heard: the default point is
    // PX4's origin, on the ground.
    assert!(position_targets(&b.tick(0)).is_empty());
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 10 * MS);
    assert!(b.offboard_streaming(), "offboard carried on");
    assert!(
        longs(&b.tick(20 * MS)).is_empty(),
        "no mode request: it is already offboard"
    );
    // PX4's local position first (home, as on PX4 SITL, 1.5 m below the estimator's
    // origin, and here 1.5 m north and 3 m east of it): the vehicle is held where it is in
    // PX4's frame; the planner's setpoint is about a home not heard yet, so not sent.
    let home_local = Ned::new(1.5, 3.0, 1.5);
    let vehicle_local = Ned::new(21.5, 373.0, -38.4);
    b.on_mavlink(&px4(), &local_position(vehicle_local), 30 * MS);
    let held = position_targets(&b.tick(100 * MS));
    assert_eq!(held.len(), 1);
    assert_eq!(
        (held[0].x, held[0].y, held[0].z),
        (21.5, 373.0, -38.4),
        "held in PX4's frame"
    );
    let home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 473_977_420,
        longitude: 85_455_940,
        altitude: 488_000,
        x: home_local.north as f32,
        y: home_local.east as f32,
        z: home_local.down as f32,
        ..Default::default()
    });
    b.on_mavlink(&px4(), &home, 120 * MS);
    // Home heard: the stream goes on from the same place in PX4's frame, then to the
    // planner's point, sent in PX4's frame (PX4 follows the point closely).
    let mut sent = Vec::new();
    for t in (150..20_000).step_by(50) {
        b.on_failsafe(&FailsafeState::default(), t * MS);
        b.on_setpoint(
            Setpoint {
                position: planned,
                speed_m_s: 5.0,
                ..Default::default()
            },
            t * MS,
        );
        // PX4's clock, which the point moves in, as its stamped messages bring it.
        b.vehicle.autopilot_boot_ns = Some(t * MS);
        let out = b.tick(t * MS);
        if let Some(p) = position_targets(&out).pop() {
            b.vehicle.state.position_ned = Ned::new(p.x as f64, p.y as f64, p.z as f64) - home_local;
            sent.push(p);
        }
    }
    let first = &sent[0];
    assert!(
        (first.x - 21.5).abs() < 0.3 && (first.y - 373.0).abs() < 0.3 && (first.z + 38.4).abs() < 0.05,
        "the same place after home: {first:?}"
    );
    let last = sent.last().unwrap();
    let want = b.vehicle.to_px4_local(&planned);
    assert_eq!(want, planned + home_local);
    // Home-NED -38.4 is 0.1 m above the plan: never more than that from it (a point kept in
    // PX4's frame and read about home would be 1.5 m low, as on PX4 SITL).
    let worst = sent
        .iter()
        .map(|p| (p.z as f64 - want.down).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 0.1 + 1e-3, "{worst:.2} m from the planned altitude");
    let to_go =
        |p: &SET_POSITION_TARGET_LOCAL_NED_DATA| (p.x as f64 - want.north).hypot(p.y as f64 - want.east);
    assert!(
        to_go(first) - to_go(last) > 80.0,
        "on its way to the planned point at about 5 m/s for 20 s: {last:?}"
    );
    // Restarted with the vehicle in another mode: who chose it is unknown here, so the
    // vehicle's own position streams for PROBE_NS (PX4 ignores it unless its
    // offboard-loss fallback holds), never the planner's target, and no mode is asked.
    let mut b = unheard_bridge();
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Hold), 0);
    b.on_mavlink(&px4(), &local_position(Ned::new(0.3, -0.2, -40.0)), 0);
    b.on_setpoint(
        Setpoint {
            position: Ned::new(100.0, 100.0, -40.0),
            ..Default::default()
        },
        0,
    );
    assert_eq!(b.vehicle.state.control.holder, ControlHolder::Px4);
    assert!(b.vehicle.state.control.probing);
    let streamed = |b: &mut Bridge, t: u64| {
        let out = b.tick(t);
        assert!(longs(&out).is_empty(), "no mode request");
        position_targets(&out)
    };
    let first = streamed(&mut b, 100 * MS);
    assert_eq!(first.len(), 1);
    assert!(first[0].x.abs() < 1.0 && first[0].y.abs() < 1.0, "{:?}", first[0]);
    assert!(
        streamed(&mut b, PROBE_NS + 200 * MS).is_empty(),
        "the probe ended"
    );
    assert!(!b.offboard_streaming());
    assert!(!b.vehicle.state.control.probing);
}

#[test]
fn a_refused_arm_carries_the_autopilots_reason_and_another_system_cannot_move_home() {
    let mut b = bridge();
    let home = b.vehicle.state.home;
    b.on_command(cmd(CommandKind::Arm, CommandSource::Planner, 5), 0);
    assert_eq!(longs(&b.tick(10 * MS)).len(), 1);
    let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_CRITICAL,
        text: "Preflight Fail: vertical velocity unstable".into(),
    });
    b.on_mavlink(&px4(), &text, 20 * MS);
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_DENIED,
        }),
        30 * MS,
    );
    let reports = b.take_reports();
    assert!(reports.iter().any(|r| matches!(r, Report::Text(t)
        if t.severity == 2 && t.text.to_string().starts_with("Preflight Fail"))));
    let refused = reports
        .iter()
        .find_map(|r| match r {
            Report::Command(c) if c.sequence == 5 => Some(*c),
            _ => None,
        })
        .unwrap();
    assert_eq!(refused.outcome, CommandOutcome::Refused);
    assert_eq!(
        refused.reason.to_string(),
        "Preflight Fail: vertical velocity unstable"
    );
    // A second "autopilot" (system 2) moving home, acking or heartbeating armed: dropped.
    let intruder = MavHeader {
        system_id: 2,
        component_id: 1,
        sequence: 0,
    };
    let fake_home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 473_000_000,
        longitude: 85_000_000,
        altitude: 488_000,
        ..Default::default()
    });
    assert_eq!(b.on_mavlink(&intruder, &fake_home, 40 * MS), Admission::Dropped);
    assert_eq!(
        b.on_mavlink(&intruder, &armed_heartbeat(FlightMode::Offboard), 40 * MS),
        Admission::Dropped
    );
    assert_eq!(b.vehicle.state.home, home);
    assert!(!b.vehicle.state.armed);
    assert_eq!(b.autopilot.foreign_frames, 2);
}

#[test]
fn under_a_failsafe_land_a_ground_station_may_land_but_not_hold_or_return() {
    let mut b = bridge();
    b.on_failsafe(
        &FailsafeState {
            action: FailsafeAction::Land,
            ..Default::default()
        },
        0,
    );
    b.take_reports();
    for (kind, seq) in [(CommandKind::Hold, 1), (CommandKind::ReturnToLaunch, 2)] {
        b.on_command(cmd(kind, CommandSource::Ground, seq), 10 * MS);
    }
    b.on_command(cmd(CommandKind::Land, CommandSource::Ground, 3), 10 * MS);
    let results = command_results(&mut b);
    assert_eq!(results.len(), 2, "{results:?}");
    for r in &results {
        assert_eq!(r.outcome, CommandOutcome::Refused);
        assert_eq!(r.reason.to_string(), "failsafe Land is in force");
    }
    assert!(b.commands.busy(), "the Land is queued");
}

/// PX4 accepts every command in `out`.
fn local_position(p: Ned) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        x: p.north as f32,
        y: p.east as f32,
        z: p.down as f32,
        ..Default::default()
    })
}

/// Restarted in flight with the planner silent, the bridge hears PX4's heartbeat
/// (offboard) before any position: it holds where the vehicle is once heard, never at the
/// default point, which is PX4's origin on the ground.
#[test]
fn a_restarted_bridge_never_holds_at_px4s_origin() {
    let mut b = unheard_bridge();
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
    for t in (0..500).step_by(50) {
        assert!(
            position_targets(&b.tick(t * MS)).is_empty(),
            "nothing before a position"
        );
    }
    let here = Ned::new(40.0, 120.0, -41.5);
    b.on_mavlink(&px4(), &local_position(here), 500 * MS);
    let held = position_targets(&b.tick(600 * MS));
    assert_eq!(held.len(), 1);
    assert_eq!((held[0].x, held[0].y, held[0].z), (40.0, 120.0, -41.5));
}

fn accept_all(b: &mut Bridge, out: &[MavMessage], now_ns: u64) {
    for c in longs(out) {
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result: MavResult::MAV_RESULT_ACCEPTED,
        });
        b.on_mavlink(&px4(), &ack, now_ns);
    }
}

fn position_targets(out: &[MavMessage]) -> Vec<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => Some(t.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn the_offboard_stream_is_a_point_moving_to_the_target_at_the_planners_speed_with_its_velocity() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    let target = Ned::new(400.0, 0.0, 0.0);
    let mut sent = Vec::new();
    for t in (0..30_000).step_by(50) {
        b.on_failsafe(&FailsafeState::default(), t * MS);
        b.on_setpoint(
            Setpoint {
                position: target,
                speed_m_s: 5.0,
                ..Default::default()
            },
            t * MS,
        );
        let out = b.tick(t * MS);
        accept_all(&mut b, &out, t * MS);
        let targets = position_targets(&out);
        // PX4 follows the point closely (its velocity feed-forward).
        if let Some(p) = targets.last() {
            b.vehicle.state.position_ned = Ned::new(p.x as f64, p.y as f64, p.z as f64);
        }
        sent.extend(targets.into_iter().map(|p| (t, p)));
    }
    // Not the far target itself (PX4 would fly there at 12 m/s): a point from the
    // vehicle's place, never faster than 5 m/s, accelerating at the configured 2 m/s².
    let (t0, first) = &sent[0];
    assert_eq!(*t0, 0);
    assert!(first.x.abs() < 0.5 && first.vx.abs() < 0.5, "{first:?}");
    let mut max_speed = 0.0f32;
    for w in sent.windows(2) {
        let ((ta, a), (tb, p)) = (&w[0], &w[1]);
        let dt = (tb - ta) as f32 / 1e3;
        assert!((p.x - a.x) / dt <= 5.0 + 1e-3, "{a:?} -> {p:?}");
        assert!((p.vx - a.vx).abs() / dt <= 2.0 + 1e-3, "{a:?} -> {p:?}");
        assert!(
            !p.type_mask
                .intersects(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE),
            "velocity feed-forward"
        );
        max_speed = max_speed.max(p.vx);
    }
    assert!((max_speed - 5.0).abs() < 1e-3, "{max_speed}");
}

#[test]
fn the_offboard_point_waits_for_a_vehicle_that_lags() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    let mut last = None;
    // The vehicle never moves: the point stops at the lead limit (8 m).
    for t in (0..20_000).step_by(50) {
        b.on_failsafe(&FailsafeState::default(), t * MS);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(400.0, 0.0, 0.0),
                speed_m_s: 5.0,
                ..Default::default()
            },
            t * MS,
        );
        let out = b.tick(t * MS);
        accept_all(&mut b, &out, t * MS);
        last = position_targets(&out).pop().or(last);
    }
    let last = last.unwrap();
    // Slowing from 4 m, stopped from 8 m on, within its braking distance (5 m/s at
    // 2 m/s²: 6.25 m).
    assert!(last.x > 4.0 && last.x < 8.0 + 6.25, "{last:?}");
    assert!(last.vx.abs() < 1e-3, "{last:?}");
}

#[test]
fn a_refusal_waits_for_px4s_reason_which_comes_after_the_ack() {
    let mut b = bridge();
    b.on_command(cmd(CommandKind::Takeoff, CommandSource::Operator, 9), 0);
    assert_eq!(longs(&b.tick(10 * MS)).len(), 1);
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            result: MavResult::MAV_RESULT_DENIED,
        }),
        20 * MS,
    );
    b.tick(20 * MS);
    assert!(command_results(&mut b).is_empty(), "waits for the reason");
    b.on_mavlink(
        &px4(),
        &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: "Takeoff denied: vehicle not armed".into(),
        }),
        25 * MS,
    );
    let r = command_results(&mut b);
    assert!(
        matches!(&r[..], [r] if r.sequence == 9 && r.reason == "Takeoff denied: vehicle not armed"),
        "{r:?}"
    );
    // A refusal PX4 never explains still goes out, at most half a second late.
    b.on_failsafe(&FailsafeState::default(), 4_000 * MS);
    b.on_command(cmd(CommandKind::Arm, CommandSource::Operator, 10), 4_000 * MS);
    b.tick(4_000 * MS);
    b.on_mavlink(
        &px4(),
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_DENIED,
        }),
        4_010 * MS,
    );
    b.tick(4_400 * MS);
    assert!(command_results(&mut b).is_empty());
    b.tick(4_510 * MS);
    let r = command_results(&mut b);
    assert!(
        matches!(&r[..], [r] if r.sequence == 10 && r.reason.is_empty()),
        "{r:?}"
    );
}

#[test]
fn the_bridge_heartbeats_for_the_ground_only_while_the_stack_hears_it() {
    let mut b = bridge();
    assert!(b.ground_heartbeat(0).is_none(), "no ground station heard");
    // The telemetry's Zenoh ground station, reported on the bus.
    let mut g = GroundLink {
        stamp_ns: 100 * MS,
        via: GroundLinkVia::Zenoh,
        ..Default::default()
    };
    let _ = g.peers.push(GroundPeer {
        id: 7,
        last_heard_ns: 100 * MS,
    });
    b.on_ground_link(&g);
    let hb = b.ground_heartbeat(200 * MS).expect("a relayed heartbeat");
    assert!(matches!(hb, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_GCS));
    assert!(b.ground_heartbeat(700 * MS).is_none(), "once a second");
    assert!(
        b.ground_heartbeat(1_200 * MS).is_none(),
        "ground lost after link_loss_s"
    );
    // Off by configuration.
    let cfg = Px4BridgeConfig {
        relay_ground_heartbeat: false,
        ..Default::default()
    };
    let mut b = Bridge::new(cfg, &FailsafePolicy::default(), None);
    b.on_ground_link(&g);
    assert!(b.ground_heartbeat(200 * MS).is_none());
}

#[test]
fn a_failsafe_hold_unanswered_on_a_silent_link_is_sent_again_when_px4_is_heard_never_landed() {
    let mut b = bridge();
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
    // The link goes silent at 0; the failsafe holds at 100 ms.
    b.on_failsafe(
        &FailsafeState {
            action: FailsafeAction::Hold,
            ..Default::default()
        },
        100 * MS,
    );
    let mut sent = Vec::new();
    for t in (100..4_000).step_by(10) {
        b.on_failsafe(
            &FailsafeState {
                action: FailsafeAction::Hold,
                ..Default::default()
            },
            t * MS,
        );
        sent.extend(longs(&b.tick(t * MS)));
    }
    let modes = |c: &[COMMAND_LONG_DATA]| -> Vec<COMMAND_LONG_DATA> {
        c.iter()
            .filter(|c| c.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            .cloned()
            .collect()
    };
    let sent = modes(&sent);
    assert!(!sent.is_empty() && sent.iter().all(is_hold), "{sent:?}");
    assert!(
        !b.take_reports()
            .iter()
            .any(|r| matches!(r, Report::Escalated { .. })),
        "no answer on a dead link is no refusal"
    );
    // PX4 is heard again: the Hold goes again.
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Hold), 4_000 * MS);
    let again = modes(&longs(&b.tick(4_000 * MS)));
    assert!(matches!(&again[..], [c] if is_hold(c)), "{again:?}");
}

/// A 1.6 s dropout swallows every attempt of the failsafe's Hold; the link is back
/// before the last attempt times out, so PX4 is heard when the Hold gives up. The
/// attempts never reached PX4: that is no refusal, and the Hold goes again (the old
/// rule, silence at the moment of giving up, escalated it to a Land in the field).
#[test]
fn a_failsafe_hold_lost_in_a_dropout_that_ended_before_it_gave_up_is_sent_again_not_landed() {
    let mut b = bridge();
    b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Offboard), 0);
    let hold = FailsafeState {
        action: FailsafeAction::Hold,
        ..Default::default()
    };
    let mut sent = Vec::new();
    let mut reports = Vec::new();
    for t in (100..3_000u64).step_by(10) {
        b.on_failsafe(&hold, t * MS);
        if t >= 1_700 && t.is_multiple_of(100) {
            // PX4 speaks again (its offboard-loss fallback holds), answering nothing.
            b.on_mavlink(&px4(), &armed_heartbeat(FlightMode::Hold), t * MS);
        }
        let out = longs(&b.tick(t * MS));
        sent.extend(out.into_iter().filter(is_hold).map(|c| (t, c.confirmation)));
        reports.extend(b.take_reports());
    }
    assert!(
        !reports.iter().any(|r| matches!(r, Report::Escalated { .. })),
        "{reports:?}"
    );
    let first_again = sent
        .iter()
        .find(|(t, c)| *t > 1_700 && *c == 0)
        .unwrap_or_else(|| panic!("the Hold was not sent again: {sent:?}"));
    // Given up at 2.1 s (4 attempts of 0.5 s from 0.1 s), sent again at the next frame.
    assert!((2_100..=2_200).contains(&first_again.0), "{sent:?}");
    assert_eq!(b.vehicle.state.control.holder, ControlHolder::Failsafe);
}

#[test]
fn the_watchdog_guards_offboard_only_and_never_replaces_a_return_under_way() {
    for mode in [FlightMode::ReturnToLaunch, FlightMode::Land, FlightMode::Position] {
        let mut b = bridge();
        b.on_mavlink(&px4(), &armed_heartbeat(mode), 0);
        // The failsafe went silent at 0.
        let sent: Vec<_> = (0..3000)
            .step_by(10)
            .flat_map(|t| longs(&b.tick(t * MS)))
            .filter(|c| c.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            .collect();
        assert!(sent.is_empty(), "{mode:?}: {sent:?}");
    }
}

#[test]
fn the_offboard_point_moves_in_the_autopilots_own_time() {
    // A SITL whose clock runs at 70 % of ours: its physics and its velocities are in
    // its time, so the point must cover 5 m per second of that clock, not of ours.
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    let mut sent = Vec::new();
    for t in (0..20_000u64).step_by(50) {
        let boot_ms = (1_000.0 + t as f64 * 0.7) as u32;
        let att = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: boot_ms,
            q1: 1.0,
            ..Default::default()
        });
        b.on_mavlink(&px4(), &att, t * MS);
        b.on_failsafe(&FailsafeState::default(), t * MS);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(400.0, 0.0, 0.0),
                speed_m_s: 5.0,
                ..Default::default()
            },
            t * MS,
        );
        let out = b.tick(t * MS);
        accept_all(&mut b, &out, t * MS);
        if let Some(p) = position_targets(&out).pop() {
            b.vehicle.state.position_ned = Ned::new(p.x as f64, p.y as f64, p.z as f64);
            sent.push((t, boot_ms, p));
        }
    }
    // At cruise, 10 s to 15 s of our clock: 3.5 m a second of ours, 5 of its.
    let at = |ms: u64| sent.iter().find(|(t, _, _)| *t >= ms).unwrap();
    let ((t0, b0, p0), (t1, b1, p1)) = (at(10_000), at(15_000));
    let ours = (p1.x - p0.x) as f64 / ((t1 - t0) as f64 / 1e3);
    let its = (p1.x - p0.x) as f64 / ((b1 - b0) as f64 / 1e3);
    assert!(
        (its - 5.0).abs() < 0.05 && (ours - 3.5).abs() < 0.05,
        "{its} {ours}"
    );
}

#[test]
fn a_vehicle_trailing_the_point_by_a_metre_and_a_half_is_flown_at_the_full_planned_speed() {
    // What a real PX4 SITL showed: its state trails the point by a metre or so (its loop,
    // the telemetry's age). That is keeping up, not lagging: no slowing down for it.
    let mut b = bridge();
    b.on_command(cmd(CommandKind::StartOffboard, CommandSource::Planner, 1), 0);
    let mut speeds = Vec::new();
    let mut last: Option<(u64, f32)> = None;
    for t in (0..30_000u64).step_by(50) {
        b.on_failsafe(&FailsafeState::default(), t * MS);
        b.on_setpoint(
            Setpoint {
                position: Ned::new(400.0, 0.0, 0.0),
                speed_m_s: 5.0,
                ..Default::default()
            },
            t * MS,
        );
        let out = b.tick(t * MS);
        accept_all(&mut b, &out, t * MS);
        if let Some(p) = position_targets(&out).pop() {
            b.vehicle.state.position_ned = Ned::new(p.x as f64 - 1.5, p.y as f64, p.z as f64);
            if let Some((t0, x0)) = last
                && t > 10_000
            {
                speeds.push((p.x - x0) as f64 / ((t - t0) as f64 / 1e3));
            }
            last = Some((t, p.x));
        }
    }
    let slowest = speeds.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((slowest - 5.0).abs() < 1e-3, "{slowest} m/s");
}
