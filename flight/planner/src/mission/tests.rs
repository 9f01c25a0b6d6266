//! The mission executive on timelines: vehicle states, ROI snapshots, results and
//! operator commands in, setpoints and commands out.

use super::*;
use sar_interfaces::Vector;

/// The simulation's settings: starts by itself once the checks pass.
fn auto() -> PlannerConfig {
    PlannerConfig {
        auto_start: true,
        preflight_requires_detector: false,
        require_px4_failsafes: false,
        ..Default::default()
    }
}

fn nominal() -> FailsafeState {
    FailsafeState::default()
}

fn vehicle(north: f64, east: f64, mode: FlightMode, t: u64) -> VehicleState {
    VehicleState {
        stamp_ns: t,
        position_ned: Ned::new(north, east, -40.0),
        armed: true,
        home_valid: true,
        home: Scenario::paper_default().home,
        clock_synced: true,
        battery_percent: 80.0,
        flight_mode: mode,
        link: LinkStatus::Connected,
        gps_fix: GpsFix::Fix3d,
        landed_state: LandedState::InAir,
        ..Default::default()
    }
}

fn rois(list: &[(u32, f64, f64)]) -> RoiArray {
    let mut a = RoiArray::default();
    for &(id, n, e) in list {
        a.items
            .push(Roi {
                id,
                state: RoiState::Confirmed,
                position_ned: Ned::new(n, e, 0.0),
                ..Default::default()
            })
            .unwrap();
    }
    a
}

/// Flies the mission kinematically: jump to each setpoint.
fn fly(m: &mut Mission, steps: usize) -> Vec<Setpoint> {
    let mut sps = Vec::new();
    let mut pos = [0.0, 0.0];
    for t in 0..steps {
        m.on_vehicle(&vehicle(
            pos[0],
            pos[1],
            FlightMode::Offboard,
            t as u64 * 1_000_000,
        ));
        let out = m.step();
        if let Some(sp) = out.setpoint {
            pos = [sp.position.north, sp.position.east];
            sps.push(sp);
        }
    }
    sps
}

#[test]
fn in_a_concave_fence_every_leg_to_an_roi_and_back_stays_inside_and_off_the_corner() {
    let mut s = Scenario::paper_default();
    // `sar bench mission`'s generated 7: the north-east quarter cut out. Flown straight,
    // the way from the east arm to a victim in the north arm crosses the notch.
    let ell = vec![
        [-20.0, -20.0],
        [219.0, -20.0],
        [219.0, 160.0],
        [99.5, 160.0],
        [99.5, 340.0],
        [-20.0, 340.0],
    ];
    s.geofence.polygon = Some(ell.clone());
    s.geofence.latlon = None;
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    let mut sps = fly(&mut m, 300);
    // The vehicle is in the east arm by now; a victim appears in the north arm.
    assert!(m.on_rois(&rois(&[(1, 200.0, 40.0), (2, 60.0, 330.0)])).is_empty());
    let last = sps.last().unwrap().position;
    let mut pos = [last.north, last.east];
    for t in 300..3000u64 {
        m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
        if let Some(sp) = m.step().setpoint {
            pos = [sp.position.north, sp.position.east];
            sps.push(sp);
        }
    }
    assert_eq!(m.progress.serviced, BTreeSet::from([1, 2]));
    assert!(m.progress.sweep_done);
    let poly = sar_interfaces::geo::Polygon::new(ell);
    let plain = Fence::new(poly.clone());
    let corner = [99.5, 160.0];
    for w in sps.windows(2) {
        let (a, b) = (
            [w[0].position.north, w[0].position.east],
            [w[1].position.north, w[1].position.east],
        );
        assert!(plain.visible(a, b), "{a:?} -> {b:?} leaves the fence");
        let d = sar_interfaces::geo::point_segment_distance(corner, a, b);
        assert!(
            d >= 1.99,
            "{a:?} -> {b:?} passes {d:.2} m from the notch's corner"
        );
    }
}

#[test]
fn an_roi_just_outside_the_fence_is_flown_to_from_inside_it() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    // The fence's south edge is north = 0: a victim on it, placed a metre outside.
    let notes = m.on_rois(&rois(&[(1, -1.2, 300.0), (2, -6.0, 200.0)]));
    assert!(
        notes[0].contains("ROI 1") && notes[0].contains("flown to (2.0, 300.0)"),
        "{notes:?}"
    );
    assert!(
        notes[1].contains("refusing ROI 2") && notes[1].contains("outside the geofence by 6.0 m"),
        "{notes:?}"
    );
    let sps = fly(&mut m, 400);
    let service: Vec<&Setpoint> = sps
        .iter()
        .filter(|s| s.purpose == SetpointPurpose::ServiceRoi)
        .collect();
    assert!(service.iter().all(|s| s.roi_id == 1), "{service:?}");
    let p = service.first().expect("ROI 1 serviced").position;
    assert!(
        s.fence().contains([p.north, p.east]) && (p.north - 2.0).abs() < 1e-9,
        "{p:?}"
    );
}

#[test]
fn sweeps_services_rois_and_resumes_the_sweep_then_returns() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    assert!(
        m.on_rois(&rois(&[(1, 100.0, 300.0), (2, 110.0, 320.0)]))
            .is_empty()
    );
    let notes = m.on_rois(&rois(&[(3, 500.0, 100.0)]));
    assert!(
        notes[0].contains("ROI 3") && notes[0].contains("outside the geofence"),
        "{notes:?}"
    );
    let sps = fly(&mut m, 400);
    let serviced: Vec<u32> = sps
        .iter()
        .filter(|s| s.purpose == SetpointPurpose::ServiceRoi)
        .map(|s| s.roi_id)
        .collect();
    assert!(serviced.contains(&1) && serviced.contains(&2) && !serviced.contains(&3));
    assert_eq!(m.progress.serviced, BTreeSet::from([1, 2]));
    assert!(m.progress.sweep_done, "the whole sweep was flown");
    for sp in &sps {
        assert!(m.fence.contains([sp.position.north, sp.position.east]), "{sp:?}");
    }
    assert!(m.progress.returning);
    // After servicing, the sweep resumed where it was left.
    let first_service = sps
        .iter()
        .position(|s| s.purpose == SetpointPurpose::ServiceRoi)
        .unwrap();
    // Left before the first waypoint (no leg flown yet), the sweep goes on there.
    let left_at = if first_service == 0 {
        let w = m.sweep[0];
        Ned::new(w[0], w[1], -40.0)
    } else {
        sps[first_service - 1].position
    };
    let back = sps[first_service..]
        .iter()
        .find(|s| s.purpose == SetpointPurpose::Sweep)
        .unwrap()
        .position;
    assert!(
        back.horizontal_distance(&left_at) < 10.0,
        "left the sweep at {left_at:?}, came back at {back:?}"
    );
}

#[test]
fn the_sweep_is_resumed_on_its_leg_not_where_px4_drifted_past_the_fence() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    let corner = m.sweep[2];
    let mut t = 0u64;
    let mut pos = [0.0, 0.0];
    // Flown to the first leg's end; the east edge's short leg is next.
    while m.progress.sweep_index < 2 {
        t += 1;
        m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
        let sp = m.step().setpoint.expect("sweeping");
        pos = [sp.position.north, sp.position.east];
    }
    // As a real PX4 flew it: on the leg along the east edge, 0.6 m outside the fence,
    // when a victim 12 m inside is confirmed.
    let drifted = [corner[0] - 0.9, s.fence().bounds().1[1] + 0.6];
    assert!(!s.fence().contains(drifted));
    assert!(
        m.on_rois(&rois(&[(4, corner[0] - 1.8, corner[1] - 11.7)]))
            .is_empty()
    );
    let mut sps = Vec::new();
    pos = drifted;
    for _ in 0..20 {
        t += 1;
        m.on_vehicle(&vehicle(pos[0], pos[1], FlightMode::Offboard, t * 1_000_000));
        let sp = m.step().setpoint.expect("flying");
        pos = [sp.position.north, sp.position.east];
        sps.push(sp);
    }
    assert!(m.progress.serviced.contains(&4));
    for sp in &sps {
        assert!(
            s.fence().contains([sp.position.north, sp.position.east]),
            "{sp:?}"
        );
    }
    let back = sps
        .iter()
        .skip_while(|sp| sp.purpose != SetpointPurpose::ServiceRoi)
        .find(|sp| sp.purpose == SetpointPurpose::Sweep)
        .expect("the sweep resumed")
        .position;
    // On the leg, level with where it was left.
    assert!(
        (back.east - corner[1]).abs() < 1e-9 && (back.north - drifted[0]).abs() < 1e-9,
        "{back:?}"
    );
}

#[test]
fn a_command_without_a_result_is_given_up_and_sent_again() {
    let s = Scenario::paper_default();
    let cfg = PlannerConfig {
        command_timeout_s: 3.0,
        ..auto()
    };
    let mut m = Mission::new(&s, cfg, &Default::default(), Progress::default());
    let on_ground = |t: u64| VehicleState {
        armed: false,
        flight_mode: FlightMode::Hold,
        landed_state: LandedState::OnGround,
        ..vehicle(0.0, 0.0, FlightMode::Hold, t)
    };
    const S: u64 = 1_000_000_000;
    m.on_vehicle(&on_ground(0));
    m.on_failsafe(&nominal(), 0);
    m.step();
    m.on_vehicle(&on_ground(S / 10));
    let first = m.step().command.expect("arm is sent");
    assert_eq!(first.kind, CommandKind::Arm);
    // No result: nothing else is sent while the command is in flight...
    for t in 1..=30 {
        m.on_vehicle(&on_ground(S / 10 + t * S / 10));
        assert!(m.step().command.is_none(), "sent again at {t}/10 s");
    }
    // ...and after the timeout it is given up and sent again with a new sequence.
    m.on_vehicle(&on_ground(S / 10 + 31 * S / 10));
    let out = m.step();
    assert!(
        out.notes.iter().any(|n| n.contains("no result")),
        "{:?}",
        out.notes
    );
    let again = out.command.expect("arm is sent again");
    assert_eq!(again.kind, CommandKind::Arm);
    assert!(again.sequence > first.sequence);
}

#[test]
fn a_restarted_planner_carries_on_from_its_progress() {
    let s = Scenario::paper_default();
    let progress = Progress {
        sweep_index: 5,
        serviced: BTreeSet::from([1]),
        ..Default::default()
    };
    let mut m = Mission::new(&s, auto(), &Default::default(), progress);
    m.on_rois(&rois(&[(1, 100.0, 300.0), (2, 50.0, 50.0)]));
    m.on_vehicle(&vehicle(0.0, 0.0, FlightMode::Offboard, 0));
    let out = m.step();
    assert!(
        out.notes
            .iter()
            .any(|n| n.contains("carrying on from sweep waypoint 5")),
        "{:?}",
        out.notes
    );
    let sp = out.setpoint.unwrap();
    assert_eq!(sp.roi_id, 2, "ROI 1 was serviced before the restart");
    assert_eq!(m.status().sweep_index, 5);
    assert_eq!(m.status().serviced_roi_ids.as_slice(), &[1]);
}

#[test]
fn arms_takes_off_and_starts_offboard_in_order() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
    v.armed = false;
    v.position_ned.down = 0.0;
    v.landed_state = LandedState::OnGround;
    m.on_vehicle(&v);
    assert!(m.step().command.is_none(), "no failsafe heard yet: no start");
    m.on_failsafe(&nominal(), 0);
    assert!(m.step().command.is_none(), "first step only notices readiness");
    let arm = m.step().command.unwrap();
    assert_eq!(arm.kind, CommandKind::Arm);
    assert!(m.step().command.is_none(), "waits for the result");
    let ok = |c: &VehicleCommand| CommandResult {
        sequence: c.sequence,
        kind: c.kind,
        source: CommandSource::Planner,
        outcome: CommandOutcome::Accepted,
        ..Default::default()
    };
    m.on_result(&ok(&arm));
    let takeoff = m.step().command.unwrap();
    assert_eq!((takeoff.kind, takeoff.altitude_m), (CommandKind::Takeoff, 40.0));
    m.on_result(&ok(&takeoff));
    assert!(m.step().command.is_none(), "not at altitude yet");
    m.on_vehicle(&vehicle(0.0, 0.0, FlightMode::Hold, 1));
    let out = m.step();
    assert_eq!(out.command.unwrap().kind, CommandKind::StartOffboard);
    assert!(out.setpoint.is_some(), "a setpoint streams before offboard");
}

/// A mission flying its sweep in offboard, at t = 1 s.
fn flying_mission() -> Mission {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    m.on_failsafe(&nominal(), 0);
    m.on_vehicle(&held_by(ControlHolder::Planner, FlightMode::Offboard, 1));
    assert!(m.step().setpoint.is_some());
    assert_eq!(m.status().mode, PlannerMode::Sweep);
    m
}

/// The bridge's word: `holder` has the vehicle, in `mode`, at `t_s`.
fn held_by(holder: ControlHolder, mode: FlightMode, t_s: u64) -> VehicleState {
    let mut v = vehicle(10.0, 10.0, mode, t_s * 1_000_000_000);
    v.control = ControlState {
        holder,
        action: if holder == ControlHolder::Failsafe {
            FailsafeAction::Hold
        } else {
            FailsafeAction::None
        },
        reason: static_str("switched to it by the pilot"),
        ..Default::default()
    };
    v
}

fn released(mut v: VehicleState) -> VehicleState {
    v.control.released = true;
    v
}

/// One step a second from `from_s` for `n` seconds with the vehicle as `v` says;
/// every step's (planner mode, command sent, setpoint streamed).
fn steps(
    m: &mut Mission,
    from_s: u64,
    n: u64,
    v: VehicleState,
) -> Vec<(PlannerMode, Option<VehicleCommand>, bool)> {
    (from_s..from_s + n)
        .map(|t| {
            m.on_vehicle(&VehicleState {
                stamp_ns: t * 1_000_000_000,
                ..v
            });
            let out = m.step();
            (m.status().mode, out.command, out.setpoint.is_some())
        })
        .collect()
}

fn commands(s: &[(PlannerMode, Option<VehicleCommand>, bool)]) -> Vec<CommandKind> {
    s.iter().filter_map(|(_, c, _)| c.map(|c| c.kind)).collect()
}

fn modes(s: &[(PlannerMode, Option<VehicleCommand>, bool)]) -> Vec<PlannerMode> {
    s.iter().map(|(m, _, _)| *m).collect()
}

fn resume(m: &mut Mission) -> MissionCommandResult {
    m.on_mission_command(&MissionCommand {
        kind: MissionCommandKind::Resume,
        source: CommandSource::Ground,
        ..Default::default()
    })
}

#[test]
fn under_a_failsafe_hold_the_planner_waits_and_takes_over_when_it_is_released() {
    use ControlHolder::*;
    let mut m = flying_mission();
    let held = steps(&mut m, 2, 20, held_by(Failsafe, FlightMode::Hold, 0));
    assert!(
        modes(&held).iter().all(|m| *m == PlannerMode::Overridden),
        "{held:?}"
    );
    assert!(
        held.iter().all(|(_, c, sp)| c.is_none() && !sp),
        "it only waits: {held:?}"
    );
    let back = steps(&mut m, 22, 4, released(held_by(Failsafe, FlightMode::Hold, 0)));
    // Asked once (PX4 gets OFFBOARD_GRACE_NS to switch), streaming meanwhile.
    assert_eq!(commands(&back), [CommandKind::StartOffboard], "{back:?}");
    assert!(back.iter().all(|(_, _, sp)| *sp));
    let on = steps(&mut m, 26, 2, held_by(Planner, FlightMode::Offboard, 0));
    assert_eq!(modes(&on), [PlannerMode::Sweep, PlannerMode::Sweep]);
}

#[test]
fn a_pilots_return_during_a_failsafe_hold_is_never_undone_only_an_operator_resumes() {
    use ControlHolder::*;
    let mut m = flying_mission();
    let t = steps(&mut m, 2, 2, held_by(Failsafe, FlightMode::Hold, 0));
    assert_eq!(modes(&t), [PlannerMode::Overridden; 2]);
    let t = steps(&mut m, 4, 2, held_by(Pilot, FlightMode::ReturnToLaunch, 0));
    assert_eq!(modes(&t), [PlannerMode::Paused; 2]);
    // The failsafe lets go: the vehicle is the pilot's all the same.
    let mut v = held_by(Pilot, FlightMode::ReturnToLaunch, 0);
    v.control.released = true;
    let t = steps(&mut m, 6, 120, v);
    assert!(commands(&t).is_empty(), "{t:?}");
    assert!(t.iter().all(|(m, _, sp)| *m == PlannerMode::Paused && !sp));
    assert!(resume(&mut m).accepted);
    let t = steps(&mut m, 126, 1, v);
    assert_eq!(commands(&t), [CommandKind::StartOffboard]);
}

#[test]
fn the_pilot_switching_mode_pauses_the_planner_until_a_resume() {
    let mut m = flying_mission();
    m.on_vehicle(&held_by(ControlHolder::Pilot, FlightMode::Position, 2));
    let out = m.step();
    assert!(
        out.notes
            .iter()
            .any(|n| n.contains("paused: Pilot has the vehicle")),
        "{:?}",
        out.notes
    );
    assert!(out.setpoint.is_none() && out.command.is_none());
    let t = steps(
        &mut m,
        3,
        60,
        held_by(ControlHolder::Pilot, FlightMode::Position, 0),
    );
    assert!(commands(&t).is_empty(), "{t:?}");
    let r = resume(&mut m);
    assert!(r.accepted && r.note.to_string().contains("resuming"), "{r:?}");
    let t = steps(
        &mut m,
        63,
        1,
        held_by(ControlHolder::Pilot, FlightMode::Position, 0),
    );
    assert_eq!(commands(&t), [CommandKind::StartOffboard]);
}

#[test]
fn px4s_own_return_and_landing_are_not_undone() {
    let mut m = flying_mission();
    let mut t = steps(
        &mut m,
        2,
        60,
        held_by(ControlHolder::Px4, FlightMode::ReturnToLaunch, 0),
    );
    t.extend(steps(
        &mut m,
        62,
        60,
        held_by(ControlHolder::Px4, FlightMode::Land, 0),
    ));
    assert!(commands(&t).is_empty(), "{t:?}");
    assert_eq!(m.status().mode, PlannerMode::Paused);
}

#[test]
fn px4_back_in_offboard_after_its_offboard_loss_fallback_is_flown_on() {
    // A restarted bridge (or a dropout): PX4's own Hold, the bridge streaming to see.
    let mut m = flying_mission();
    let mut probing = held_by(ControlHolder::Px4, FlightMode::Hold, 0);
    probing.control.probing = true;
    let t = steps(&mut m, 2, 2, probing);
    assert!(t.iter().all(|(_, c, sp)| c.is_none() && !sp), "{t:?}");
    let t = steps(
        &mut m,
        4,
        2,
        held_by(ControlHolder::Planner, FlightMode::Offboard, 0),
    );
    assert_eq!(modes(&t), [PlannerMode::Sweep; 2]);
    assert!(t.iter().all(|(_, _, sp)| *sp));
}

#[test]
fn an_operators_pause_holds_as_the_operators_and_a_resume_takes_the_mission_back() {
    let mut m = flying_mission();
    let r = m.on_mission_command(&MissionCommand {
        kind: MissionCommandKind::Pause,
        ..Default::default()
    });
    assert!(r.accepted, "{r:?}");
    let t = steps(
        &mut m,
        2,
        1,
        held_by(ControlHolder::Planner, FlightMode::Offboard, 0),
    );
    let hold = t[0].1.expect("a Hold");
    assert_eq!(
        (hold.kind, hold.source),
        (CommandKind::Hold, CommandSource::Operator)
    );
    m.on_result(&CommandResult {
        sequence: hold.sequence,
        kind: CommandKind::Hold,
        source: CommandSource::Operator,
        outcome: CommandOutcome::Accepted,
        ..Default::default()
    });
    // Still offboard for a moment, then the operator's Hold: paused all along.
    let mut t = steps(
        &mut m,
        3,
        1,
        held_by(ControlHolder::Planner, FlightMode::Offboard, 0),
    );
    t.extend(steps(
        &mut m,
        4,
        30,
        held_by(ControlHolder::Operator, FlightMode::Hold, 0),
    ));
    assert!(
        commands(&t).is_empty() && modes(&t).iter().all(|m| *m == PlannerMode::Paused),
        "{t:?}"
    );
    assert!(resume(&mut m).accepted);
    let t = steps(
        &mut m,
        34,
        1,
        held_by(ControlHolder::Operator, FlightMode::Hold, 0),
    );
    assert_eq!(commands(&t), [CommandKind::StartOffboard]);
}

#[test]
fn a_restarted_planner_takes_back_the_stacks_hold_and_not_a_pilots() {
    use ControlHolder::*;
    // Slower to start than the failsafe's stale limit: the failsafe held, and let go
    // once this planner spoke; or the pilot had switched meanwhile.
    for (first, expect_offboard) in [
        (held_by(Failsafe, FlightMode::Hold, 45), true),
        (released(held_by(Failsafe, FlightMode::Hold, 45)), true),
        (released(held_by(Watchdog, FlightMode::Hold, 45)), true),
        (held_by(Pilot, FlightMode::Hold, 45), false),
        (held_by(Operator, FlightMode::Hold, 45), false),
    ] {
        let s = Scenario::paper_default();
        let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
        m.on_failsafe(&nominal(), 45_000_000_000);
        let mut t = steps(&mut m, 45, 1, first);
        t.extend(steps(&mut m, 46, 3, released(first)));
        assert_eq!(
            commands(&t).contains(&CommandKind::StartOffboard),
            expect_offboard,
            "{first:?}: {t:?}"
        );
    }
}

#[test]
fn landed_by_the_failsafe_the_mission_ends() {
    let mut m = flying_mission();
    m.on_failsafe(
        &FailsafeState {
            action: FailsafeAction::Land,
            ..Default::default()
        },
        2_000_000_000,
    );
    let mut v = vehicle(10.0, 10.0, FlightMode::Land, 3_000_000_000);
    v.armed = false;
    v.landed_state = LandedState::OnGround;
    m.on_vehicle(&v);
    let out = m.step();
    assert!(
        out.notes.iter().any(|n| n.contains("mission ended")),
        "{:?}",
        out.notes
    );
    assert_eq!(m.status().mode, PlannerMode::Done);
}

#[test]
fn a_launch_point_on_the_fence_edge_starts_and_a_px4_home_on_another_field_does_not() {
    let s = Scenario::paper_default();
    let m = |v: &VehicleState| {
        let mut m = Mission::new(
            &s,
            PlannerConfig::default(),
            &Default::default(),
            Progress::default(),
        );
        m.on_vehicle(v);
        m.preflight(0)
    };
    let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
    v.armed = false;
    v.landed_state = LandedState::OnGround;
    v.position_ned.down = 0.0;
    // Home is the fence's corner; GNSS at rest puts the vehicle half a metre outside.
    v.position_ned.north = -0.5;
    v.position_ned.east = -0.4;
    let failed = m(&v);
    assert!(!failed.iter().any(|f| f.contains("geofence")), "{failed:?}");
    // Three metres outside is no launch point on the edge.
    v.position_ned.north = -3.0;
    let failed = m(&v);
    assert!(
        failed.iter().any(|f| f.contains("3.0 m outside the geofence")),
        "{failed:?}"
    );
    // PX4's home where SIH starts by default, 6,000 km from the mission's.
    v.position_ned.north = 0.0;
    v.home = GeoPoint {
        lat_deg: 45.467,
        lon_deg: -73.758,
        alt_m: 30.0,
    };
    let failed = m(&v);
    let home = failed
        .iter()
        .find(|f| f.contains("PX4's home"))
        .unwrap_or_else(|| panic!("{failed:?}"));
    assert!(
        home.contains("(45.467000, -73.758000)")
            && home.contains("(47.397742, 8.545594)")
            && home.contains(" km "),
        "{home}"
    );
    // A few metres off (placed by hand) is fine.
    v.home = GeoPoint {
        lat_deg: s.home.lat_deg + 3e-5,
        ..s.home
    };
    assert!(!m(&v).iter().any(|f| f.contains("PX4's home")));
}

#[test]
fn without_auto_start_only_an_operator_starts_and_failing_checks_are_named() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(
        &s,
        PlannerConfig::default(),
        &Default::default(),
        Progress::default(),
    );
    let mut v = vehicle(0.0, 0.0, FlightMode::Hold, 0);
    v.armed = false;
    v.landed_state = LandedState::OnGround;
    v.position_ned.down = 0.0;
    v.gps_fix = GpsFix::Fix2d;
    v.battery_percent = 30.0;
    m.on_vehicle(&v);
    for _ in 0..10 {
        assert!(m.step().command.is_none(), "armed by itself");
    }
    let start = MissionCommand {
        kind: MissionCommandKind::Start,
        ..Default::default()
    };
    let r = m.on_mission_command(&start);
    assert!(!r.accepted);
    let notes = r.note.to_string();
    for failing in [
        "GNSS Fix2d",
        "battery 30 %",
        "no failsafe state",
        "no detections",
        "PX4's failsafe parameters not checked",
    ] {
        assert!(notes.contains(failing), "{failing} not named in: {notes}");
    }
    assert!(m.step().command.is_none(), "a refused start arms nothing");
    v.gps_fix = GpsFix::Fix3d;
    v.battery_percent = 90.0;
    m.on_vehicle(&v);
    m.on_failsafe(&nominal(), 0);
    m.on_detections(FrameOrigin::TestPattern, 0);
    m.on_link(&LinkReport {
        px4_params: Px4ParamCheck::Differs,
        px4_params_bad: 0b10,
        ..Default::default()
    });
    let notes = m.on_mission_command(&start).note.to_string();
    assert!(notes.contains("streams TestPattern frames"), "{notes}");
    assert!(notes.contains("differ from [failsafe]: NAV_DLL_ACT ("), "{notes}");
    assert!(!notes.contains("GNSS") && !notes.contains("battery"), "{notes}");
    m.on_detections(FrameOrigin::Camera, 0);
    m.on_link(&LinkReport {
        px4_params: Px4ParamCheck::Consistent,
        ..Default::default()
    });
    let r = m.on_mission_command(&start);
    assert!(r.accepted && r.note.to_string().contains("passed"), "{r:?}");
    m.step();
    assert_eq!(m.step().command.map(|c| c.kind), Some(CommandKind::Arm));
}

/// The ground's `add_roi` at (north, east), as sequence 7.
fn add(m: &mut Mission, north: f64, east: f64) -> MissionCommandResult {
    m.on_mission_command(&MissionCommand {
        kind: MissionCommandKind::AddRoi,
        source: CommandSource::Ground,
        sequence: 7,
        target: Ned::new(north, east, 0.0),
        ..Default::default()
    })
}

#[test]
fn the_ground_adds_an_roi_inside_the_fence_and_one_outside_is_refused() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    let r = add(&mut m, 100.0, 100.0);
    assert!(r.accepted, "{r:?}");
    assert_eq!((r.sequence, r.source), (7, CommandSource::Ground));
    assert_eq!(
        r.note.to_string(),
        "ROI 1000001 added at (100.0, 100.0) m: it is in the route"
    );
    assert_eq!(m.status().pending_rois, 1);
    let r = add(&mut m, 5000.0, 100.0);
    assert!(!r.accepted);
    assert!(r.note.to_string().contains("outside the geofence"), "{r:?}");
    let r = add(&mut m, f64::NAN, 0.0);
    assert!(!r.accepted);
    assert_eq!(m.status().pending_rois, 1);
}

#[test]
fn an_operator_roi_at_the_fence_is_flown_to_inside_it_and_their_number_is_capped() {
    let s = Scenario::paper_default();
    let mut m = Mission::new(&s, auto(), &Default::default(), Progress::default());
    // 0.05 m inside the north edge (400 m): flown to fence_margin_m inside it.
    let r = add(&mut m, 399.95, 300.0);
    assert!(
        r.accepted && r.note.to_string().contains("flown to (398.0, 300.0)"),
        "{r:?}"
    );
    let target = m.rois[&(OPERATOR_ROI_BASE + 1)];
    assert!(
        (target[0] - 398.0).abs() < 1e-6 && (target[1] - 300.0).abs() < 1e-6,
        "{target:?}"
    );
    for i in 1..MAX_OPERATOR_ROIS {
        assert!(add(&mut m, 100.0 + i as f64 * 10.0, 100.0).accepted);
    }
    let r = add(&mut m, 50.0, 50.0);
    assert!(!r.accepted && r.note.to_string().contains("at most 16"), "{r:?}");
    assert_eq!(m.status().pending_rois as usize, MAX_OPERATOR_ROIS);
}
