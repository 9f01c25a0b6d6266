//! Who holds the vehicle, proven in whole lock-step missions where the order of events is
//! a real flight's: a pilot's choice made while the stack's safety net holds is kept; a
//! bridge restarted in flight and a short companion↔PX4 dropout end in a completed
//! mission, not a vehicle hovering for good or landed in the field.

use sar_system_tests::*;

fn show(run: &SimRun) -> String {
    let all: Vec<&str> = run.stderr.lines().collect();
    let tail = all[all.len().saturating_sub(80)..].join("\n");
    format!("{}\n--- stderr (tail) ---\n{tail}", run.stdout)
}

fn modes_after(run: &SimRun, t_s: f64) -> Vec<String> {
    run.flight_modes()
        .into_iter()
        .filter(|(_, t)| *t >= t_s)
        .map(|(m, _)| m)
        .collect()
}

/// The ground link drops at 60 s: the failsafe holds. At 62 s the pilot switches PX4 to
/// return home; the link is back at 64 s and the failsafe lets go of its Hold. The
/// return is the pilot's: nothing in the stack asks for offboard again, and the vehicle
/// lands at home.
#[test]
fn a_pilots_return_during_a_failsafe_hold_is_kept_and_lands_at_home() {
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra = "[[fault]]\nkind = \"ground_link_loss\"\nstart_s = 60.0\nend_s = 64.0\n\
                          [[fault]]\nkind = \"mode_switch\"\nat_s = 62.0\nmode = \"return_to_launch\"\n"
        .into();
    sim.args = vec!["--max-sim-time".into(), "200".into()];
    let run = sim.run();
    let log = show(&run);
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert_eq!(why, "LinkLoss", "{log}");
    assert!(hold < 62.0, "held at {hold}: {log}");
    assert!(
        run.failsafe_events()
            .iter()
            .any(|(t, a, _)| *t > 64.0 && a == "None"),
        "the failsafe never let go: {log}"
    );
    let after = modes_after(&run, 62.0);
    assert!(
        !after.iter().any(|m| m == "Offboard"),
        "the stack took the vehicle back from the pilot: {after:?}\n{log}"
    );
    assert!(!run.stderr.contains("asking for offboard"), "{log}");
    assert_eq!(after.first().map(String::as_str), Some("ReturnToLaunch"), "{log}");
    let (from_home, disarmed) = run.final_position();
    assert!(from_home < 3.0 && disarmed, "not landed at home: {log}");
}

/// The bridge is SIGKILLed at 60 s and restarted by the supervisor. PX4 takes its
/// offboard-loss Hold (COM_OF_LOSS_T) before the new bridge speaks; the new bridge, not
/// knowing who chose Hold, streams the vehicle's position, and PX4's fallback ends on it
/// (the pilot chose nothing): PX4 is back in offboard by its own rule, and the mission goes
/// on to the end. Nobody in the stack asked for offboard.
///
/// PX4's local frame has its estimator's origin 25 m south, 15 m east and 1.5 m up of home
/// (its first fix where the vehicle was switched on, its height drifting before take-off):
/// the new bridge hears PX4's local position before home and holds in PX4's frame, then
/// moves what it keeps to the frame about home, so the sweep stays at its altitude (on
/// PX4 SITL a bridge that did not flew the rest of the leg 1.5 m low).
#[test]
fn a_bridge_killed_in_flight_and_restarted_completes_the_mission() {
    let mut sim = SmallSim::new("synthetic");
    sim.args = vec!["--kill".into(), "px4-bridge@60".into()];
    sim.scenario_extra = "[autopilot]\nestimator_origin_m = [-25.0, 15.0, -1.5]\n".into();
    let run = sim.run();
    let log = show(&run);
    let (low, high) = run.sweep_altitude();
    assert!(
        (39.5..=40.5).contains(&low) && (39.5..=40.5).contains(&high),
        "swept at {low:.2} to {high:.2} m, planned 40 m: {log}"
    );
    assert!(
        run.stdout.contains("in the air outside the fence 0 time(s)"),
        "{log}"
    );
    assert!(run.stdout.contains("killed px4-bridge at 60.0 s"), "{log}");
    assert!(
        run.stderr
            .contains("mode Offboard -> Hold (offboard setpoints stopped (COM_OF_LOSS_T))"),
        "{log}"
    );
    assert!(
        run.stderr.contains("PX4 is back in offboard on the stream"),
        "{log}"
    );
    assert!(!run.stderr.contains("asking for offboard"), "{log}");
    assert!(run.success, "{log}");
    assert!(run.stdout.contains("result: OK"), "{log}");
    assert!(!run.stdout.contains("  Paused after "), "{log}");
}

/// No MAVLink either way for 4 s in mid-sweep, with the vehicle's own ground-link limit
/// (QGroundControl's 1 Hz heartbeat: 2.5 s): the bridge hears nothing, so the failsafe
/// holds (the vehicle unheard; the ground heartbeat, which comes through PX4, stops too);
/// its Hold's attempts go into the dead link, which is no refusal. When the link is back the
/// Hold goes again, the failsafe lets go, and the mission completes: no Land in the field.
#[test]
fn a_four_second_mavlink_dropout_is_ridden_out_and_the_mission_completes() {
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra = "[[fault]]\nkind = \"link_loss\"\nstart_s = 60.0\nend_s = 64.0\n".into();
    sim.config_edits = vec![("link_loss_s = 0.8".into(), "link_loss_s = 2.5".into())];
    let run = sim.run();
    let log = show(&run);
    assert!(
        !run.failsafe_events().iter().any(|(_, a, _)| a == "Land"),
        "{log}"
    );
    assert!(!run.stderr.contains("landing instead"), "escalated: {log}");
    let (hold, why) = run.first("Hold").unwrap_or_else(|| panic!("no hold: {log}"));
    assert!((60.5..=63.0).contains(&hold), "held at {hold} ({why}): {log}");
    assert!(run.success, "{log}");
    assert!(run.stdout.contains("result: OK"), "{log}");
}

/// A 2 s dropout: PX4 takes its offboard-loss Hold at 61 s, the failsafe holds for the
/// unheard vehicle; when the link is back the failsafe lets go and the mission goes on,
/// the stack's own hold taken back by the stack.
#[test]
fn a_two_second_mavlink_dropout_is_ridden_out_too() {
    let mut sim = SmallSim::new("synthetic");
    sim.scenario_extra = "[[fault]]\nkind = \"link_loss\"\nstart_s = 60.0\nend_s = 62.0\n".into();
    sim.config_edits = vec![("link_loss_s = 0.8".into(), "link_loss_s = 2.5".into())];
    let run = sim.run();
    let log = show(&run);
    assert!(
        run.failsafe_events()
            .iter()
            .all(|(_, a, _)| a == "None" || a == "Hold"),
        "{log}"
    );
    assert_eq!(modes_after(&run, 59.0)[..2], ["Hold", "Offboard"], "{log}");
    assert!(run.success, "{log}");
    assert!(run.stdout.contains("result: OK"), "{log}");
}
