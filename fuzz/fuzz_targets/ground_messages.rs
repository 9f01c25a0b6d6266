//! What a ground station sends the vehicle and the vehicle sends the ground, decoded as
//! `sar-telemetry` and `sar ground` do: a command query (key, parameters, payload) through
//! `decide_command`, an events query's `since`, and vehicle samples through the ground
//! station's view, whose invariant is that a sample that does not parse changes nothing.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_interfaces::messages::{FailsafeAction, GeoPoint};
use sar_telemetry::ground::GroundView;
use sar_telemetry::{
    CommandLimit, CommandOutcomeOnGround, CommandQuery, Keys, decide_command, since_of, station_of,
};

const FAILSAFES: [FailsafeAction; 5] = [
    FailsafeAction::None,
    FailsafeAction::Warn,
    FailsafeAction::Hold,
    FailsafeAction::ReturnToLaunch,
    FailsafeAction::Land,
];
/// The keys a vehicle publishes under `sar/<id>/` (and two the ground view skips).
const KEYS: [&str; 12] = [
    "state",
    "rois",
    "route",
    "planner",
    "failsafe",
    "link",
    "mission",
    "statustext",
    "events/1",
    "detections",
    "cmd/hold",
    "thumb/1",
];

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    if mode & 1 == 0 {
        // The vehicle's side: one command query. Bit 1 puts the fuzzer's key under the
        // vehicle's command prefix, so it gets past the prefix check.
        let keys = Keys::new("sar1");
        let mut parts = rest.splitn(3, |&b| b == 0);
        let key_tail = String::from_utf8_lossy(parts.next().unwrap_or_default()).into_owned();
        let parameters = String::from_utf8_lossy(parts.next().unwrap_or_default()).into_owned();
        let payload = parts.next().unwrap_or_default();
        let key = if mode & 2 != 0 {
            keys.of("cmd/") + &key_tail
        } else {
            key_tail
        };
        let failsafe = FAILSAFES[(mode as usize >> 2) % FAILSAFES.len()];
        let home = GeoPoint {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 500.0,
        };
        let _ = since_of(&parameters);
        let _ = station_of(&key);
        // A fresh budget: every query is decided on its content, the rate aside.
        let mut limit = CommandLimit::default();
        match decide_command(&keys, &key, &parameters, payload, home, failsafe, (&mut limit, 0)) {
            CommandQuery::NotACommand => assert!(key.contains('*')),
            CommandQuery::Unknown { why, .. } => assert!(!why.is_empty()),
            CommandQuery::Refused { reply, .. } => {
                assert_eq!(reply.outcome, CommandOutcomeOnGround::Refused);
                assert!(!reply.reason.is_empty());
            }
            CommandQuery::Accepted {
                command,
                station,
                target,
            } => {
                assert_eq!(
                    key,
                    keys.of("cmd/") + command.name(),
                    "a command from another key"
                );
                assert_eq!(
                    command.refused_by(failsafe),
                    None,
                    "a command the failsafe forbids"
                );
                assert!(!station.is_empty() && station.chars().count() <= 64);
                assert!(target.north.is_finite() && target.east.is_finite() && target.down == 0.0);
            }
        }
    } else {
        // The ground's side: samples of two vehicles, each record [key][vehicle][payload]
        // up to the next 0 byte.
        let mut view = GroundView::default();
        for (i, record) in rest.split(|&b| b == 0).enumerate() {
            let [what, vehicle, payload @ ..] = record else {
                continue;
            };
            let key = format!("sar/v{}/{}", vehicle % 2, KEYS[*what as usize % KEYS.len()]);
            let vehicles: Vec<String> = view.vehicles.keys().cloned().collect();
            let (malformed, samples) = (
                view.malformed,
                view.vehicles.values().map(|v| v.samples).sum::<u64>(),
            );
            view.on_sample(&key, payload, i as f64);
            if view.malformed > malformed {
                assert_eq!(
                    view.vehicles.keys().cloned().collect::<Vec<_>>(),
                    vehicles,
                    "garbage made a vehicle"
                );
                assert_eq!(view.vehicles.values().map(|v| v.samples).sum::<u64>(), samples);
            }
        }
    }
});
