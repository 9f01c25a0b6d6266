//! Uplink: the commands a ground station sends as queries on `sar/<vehicle_id>/cmd/<name>`,
//! checked against the same [`Authority`] the bridge enforces, and matched to the
//! planner's or the bridge's answer so every command is answered: accepted, refused with
//! why, or timed out.

use crate::downlink::Keys;
use sar_interfaces::authority::Authority;
use sar_interfaces::messages::*;
use sar_interfaces::rate::TokenBucket;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What a ground station may ask of the vehicle: `sar/<vehicle_id>/cmd/<name>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundCommand {
    /// The planner pauses the mission and holds where it is.
    Hold,
    /// The planner takes the mission up again (after a Hold, or after the pilot or PX4
    /// took control).
    Resume,
    /// PX4 returns home and lands.
    ReturnHome,
    /// PX4 lands where it is.
    Land,
    /// The planner visits a place as an ROI: the query's payload is
    /// `{"north": m, "east": m}` about home, or `{"lat": deg, "lon": deg}`.
    AddRoi,
}

/// What a [`GroundCommand`] becomes on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusCommand {
    /// To the planner.
    Mission(MissionCommandKind),
    /// To the bridge (the autopilot).
    Vehicle(CommandKind),
}

impl GroundCommand {
    pub const ALL: [GroundCommand; 5] = [
        GroundCommand::Hold,
        GroundCommand::Resume,
        GroundCommand::ReturnHome,
        GroundCommand::Land,
        GroundCommand::AddRoi,
    ];

    pub fn name(self) -> &'static str {
        match self {
            GroundCommand::Hold => "hold",
            GroundCommand::Resume => "resume",
            GroundCommand::ReturnHome => "return_home",
            GroundCommand::Land => "land",
            GroundCommand::AddRoi => "add_roi",
        }
    }

    /// The command a query names: exactly `sar/<vehicle_id>/cmd/<name>`. A wildcard query
    /// (`sar/v1/**`, `cmd/*`) is never a command: nobody lands a vehicle by asking for
    /// everything.
    pub fn of_key(keys: &Keys, key: &str) -> Result<Self, String> {
        let name = key
            .strip_prefix(&keys.of("cmd/"))
            .ok_or_else(|| format!("`{key}` is no command of {}", keys.prefix))?;
        Self::ALL.into_iter().find(|c| c.name() == name).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|c| c.name()).collect();
            format!("no command `{name}`: the commands are {}", names.join(", "))
        })
    }

    pub fn on_bus(self) -> BusCommand {
        match self {
            GroundCommand::Hold => BusCommand::Mission(MissionCommandKind::Pause),
            GroundCommand::Resume => BusCommand::Mission(MissionCommandKind::Resume),
            GroundCommand::ReturnHome => BusCommand::Vehicle(CommandKind::ReturnToLaunch),
            GroundCommand::Land => BusCommand::Vehicle(CommandKind::Land),
            GroundCommand::AddRoi => BusCommand::Mission(MissionCommandKind::AddRoi),
        }
    }

    /// Why the failsafe's action in force does not let this command through: the
    /// bridge's own rule ([`Authority`]), so the ground hears the refusal the bridge would
    /// give. A resume takes control as offboard does; a place to look at moves nothing.
    pub fn refused_by(self, failsafe: FailsafeAction) -> Option<String> {
        let as_vehicle_command = match self {
            GroundCommand::Hold => CommandKind::Hold,
            GroundCommand::Resume => CommandKind::StartOffboard,
            GroundCommand::ReturnHome => CommandKind::ReturnToLaunch,
            GroundCommand::Land => CommandKind::Land,
            GroundCommand::AddRoi => return None,
        };
        let authority = Authority {
            failsafe,
            ..Authority::CLEAR
        };
        authority.permits(CommandSource::Ground, as_vehicle_command).err()
    }
}

/// Where an `add_roi` query asks to look: `{"north": m, "east": m}` about home, or
/// `{"lat": deg, "lon": deg}` (converted about `home`).
pub fn roi_target(payload: &[u8], home: GeoPoint) -> Result<Ned, String> {
    #[derive(Deserialize)]
    #[serde(untagged, deny_unknown_fields)]
    enum Target {
        Local { north: f64, east: f64 },
        Geo { lat: f64, lon: f64 },
    }
    let t: Target = serde_json::from_slice(payload).map_err(|_| {
        format!(
            "add_roi wants {{\"north\": m, \"east\": m}} or {{\"lat\": deg, \"lon\": deg}}, not `{}`",
            String::from_utf8_lossy(&payload[..payload.len().min(80)])
        )
    })?;
    let ned = match t {
        Target::Local { north, east } => Ned::new(north, east, 0.0),
        Target::Geo { lat, lon } => {
            if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
                return Err(format!("add_roi: ({lat}, {lon}) is no latitude and longitude"));
            }
            let mut p = sar_interfaces::geo::LocalFrame::new(home).to_ned(&GeoPoint {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: home.alt_m,
            });
            p.down = 0.0;
            p
        }
    };
    if ned.north.is_finite() && ned.east.is_finite() {
        Ok(ned)
    } else {
        Err("add_roi: the position is not finite".into())
    }
}

/// How a ground station's command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandOutcomeOnGround {
    Accepted,
    Refused,
    /// Nobody answered in time (the planner or the bridge is down).
    TimedOut,
}

/// The answer to a command query, as JSON.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandReply {
    pub command: GroundCommand,
    /// The station that asked, as it named itself (`?station=NAME`).
    pub station: String,
    /// The bus sequence it travelled with (0 if it never went out).
    pub sequence: u64,
    pub outcome: CommandOutcomeOnGround,
    /// Why, or what was made of it.
    pub reason: String,
}

#[derive(Debug, Clone)]
struct Pending {
    command: GroundCommand,
    station: String,
    deadline_ns: u64,
}

/// Commands sent to the bus, waiting for the planner's or the bridge's answer.
#[derive(Debug)]
pub struct PendingCommands {
    next_sequence: u64,
    pending: BTreeMap<u64, Pending>,
    timeout_ns: u64,
}

impl PendingCommands {
    pub fn new(timeout_s: f64) -> Self {
        Self {
            next_sequence: 1,
            pending: BTreeMap::new(),
            timeout_ns: (timeout_s * 1e9) as u64,
        }
    }

    /// Takes a command for the bus; its sequence (the answer names it).
    pub fn submit(&mut self, command: GroundCommand, station: &str, now_ns: u64) -> u64 {
        let sequence = self.next_sequence;
        self.next_sequence += 1;
        self.pending.insert(
            sequence,
            Pending {
                command,
                station: station.to_owned(),
                deadline_ns: now_ns + self.timeout_ns,
            },
        );
        sequence
    }

    fn finish(
        &mut self,
        sequence: u64,
        outcome: CommandOutcomeOnGround,
        reason: String,
    ) -> Option<CommandReply> {
        let p = self.pending.remove(&sequence)?;
        Some(CommandReply {
            command: p.command,
            station: p.station,
            sequence,
            outcome,
            reason,
        })
    }

    /// The bridge answered a vehicle command; the reply if it was one of ours.
    pub fn on_vehicle_result(&mut self, r: &CommandResult) -> Option<CommandReply> {
        if r.source != CommandSource::Ground {
            return None;
        }
        let (outcome, reason) = match r.outcome {
            CommandOutcome::Accepted => (
                CommandOutcomeOnGround::Accepted,
                "the autopilot accepted it".to_string(),
            ),
            CommandOutcome::TimedOut => (
                CommandOutcomeOnGround::TimedOut,
                "the autopilot did not answer".to_string(),
            ),
            CommandOutcome::Refused | CommandOutcome::Superseded if !r.reason.is_empty() => {
                (CommandOutcomeOnGround::Refused, r.reason.to_string())
            }
            CommandOutcome::Refused => (
                CommandOutcomeOnGround::Refused,
                format!("the autopilot refused it (MAV_RESULT {})", r.mav_result),
            ),
            CommandOutcome::Superseded => (
                CommandOutcomeOnGround::Refused,
                "replaced by a newer command".to_string(),
            ),
        };
        self.finish(r.sequence, outcome, reason)
    }

    /// The planner answered a mission command; the reply if it was one of ours.
    pub fn on_mission_result(&mut self, r: &MissionCommandResult) -> Option<CommandReply> {
        if r.source != CommandSource::Ground {
            return None;
        }
        let outcome = if r.accepted {
            CommandOutcomeOnGround::Accepted
        } else {
            CommandOutcomeOnGround::Refused
        };
        self.finish(r.sequence, outcome, r.note.to_string())
    }

    /// Commands nobody answered by their deadline.
    pub fn expired(&mut self, now_ns: u64) -> Vec<CommandReply> {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now_ns >= p.deadline_ns)
            .map(|(s, _)| *s)
            .collect();
        late.into_iter()
            .filter_map(|s| {
                let who = match self.pending[&s].command.on_bus() {
                    BusCommand::Mission(_) => "the planner",
                    BusCommand::Vehicle(_) => "the bridge",
                };
                self.finish(
                    s,
                    CommandOutcomeOnGround::TimedOut,
                    format!("no answer from {who}"),
                )
            })
            .collect()
    }
}

/// A reply to a command refused before it went out (the failsafe's priority, a bad key).
pub fn refused_at_once(command: GroundCommand, station: &str, reason: String) -> CommandReply {
    CommandReply {
        command,
        station: station.to_owned(),
        sequence: 0,
        outcome: CommandOutcomeOnGround::Refused,
        reason,
    }
}

/// The `station` a command query names itself with (`station=NAME`), or "unnamed".
pub fn station_of_query(parameters: &str) -> String {
    parameters
        .split([';', '&'])
        .find_map(|p| p.strip_prefix("station="))
        .filter(|s| !s.is_empty())
        .map(|s| s.chars().take(64).collect())
        .unwrap_or_else(|| "unnamed".to_string())
}

/// What the vehicle makes of one command query (key, parameters, payload: all of them the
/// ground's bytes), before anything goes on the bus.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandQuery {
    /// A wildcard query asks for everything: it is no command, and gets no answer.
    NotACommand,
    /// No such command: an error reply naming the commands there are.
    Unknown { station: String, why: String },
    /// Refused before it went out. `by_failsafe`: the failsafe's priority (also an event
    /// for every station), else a payload that is no place.
    Refused { reply: CommandReply, by_failsafe: bool },
    /// To the bus: the command and, for `add_roi`, where (NED about home, finite).
    Accepted {
        command: GroundCommand,
        station: String,
        target: Ned,
    },
}

/// Commands a second one station may send on average, and at once.
pub const STATION_COMMANDS_HZ: f64 = 2.0;
pub const STATION_COMMANDS_BURST: f64 = 10.0;
/// Mission commands (resume, pause, add_roi) a second from all stations together: what the
/// planner is given to take, whoever floods.
pub const MISSION_COMMANDS_HZ: f64 = 5.0;
pub const MISSION_COMMANDS_BURST: f64 = 20.0;
/// Stations whose budgets are remembered; beyond, those with a full budget are forgotten
/// first.
const STATIONS_REMEMBERED: usize = 64;

/// How many commands the ground may send: per station, and mission commands all together.
/// Hold, return and land are bounded per station only, so one station's flood of mission
/// commands never costs another its way to stop the vehicle.
#[derive(Debug)]
pub struct CommandLimit {
    mission: TokenBucket,
    stations: BTreeMap<String, TokenBucket>,
}

impl Default for CommandLimit {
    fn default() -> Self {
        Self {
            mission: TokenBucket::new(MISSION_COMMANDS_HZ, MISSION_COMMANDS_BURST),
            stations: BTreeMap::new(),
        }
    }
}

impl CommandLimit {
    /// `Err(why)` when `station`'s `command` at `now_ns` is over its rate.
    pub fn admit(&mut self, command: GroundCommand, station: &str, now_ns: u64) -> Result<(), String> {
        if self.stations.len() >= STATIONS_REMEMBERED && !self.stations.contains_key(station) {
            self.stations.retain(|_, b| !b.is_full(now_ns));
            // Names are the stations' own: one that invents a name per query must not grow
            // this without bound (the mission budget still holds it back).
            if self.stations.len() >= STATIONS_REMEMBERED {
                self.stations.pop_first();
            }
        }
        let own = self
            .stations
            .entry(station.to_owned())
            .or_insert_with(|| TokenBucket::new(STATION_COMMANDS_HZ, STATION_COMMANDS_BURST));
        if !own.admit(now_ns) {
            return Err(format!(
                "rate limit: station {station} sends more than {STATION_COMMANDS_HZ} commands a second ({} refused): try again in a second",
                own.refused
            ));
        }
        if matches!(command.on_bus(), BusCommand::Mission(_)) && !self.mission.admit(now_ns) {
            return Err(format!(
                "rate limit: the ground sends more than {MISSION_COMMANDS_HZ} mission commands a second ({} refused): try again in a second",
                self.mission.refused
            ));
        }
        Ok(())
    }
}

/// Decodes a command query: the exact key first (no wildcard), then the station's rate,
/// then the failsafe's priority over the command, then the payload of an `add_roi`.
pub fn decide_command(
    keys: &Keys,
    key: &str,
    parameters: &str,
    payload: &[u8],
    home: GeoPoint,
    failsafe: FailsafeAction,
    limit: (&mut CommandLimit, u64),
) -> CommandQuery {
    if key.contains('*') {
        return CommandQuery::NotACommand;
    }
    let station = station_of_query(parameters);
    let command = match GroundCommand::of_key(keys, key) {
        Ok(c) => c,
        Err(why) => return CommandQuery::Unknown { station, why },
    };
    if let Err(why) = limit.0.admit(command, &station, limit.1) {
        return CommandQuery::Refused {
            reply: refused_at_once(command, &station, why),
            by_failsafe: false,
        };
    }
    if let Some(why) = command.refused_by(failsafe) {
        return CommandQuery::Refused {
            reply: refused_at_once(command, &station, why),
            by_failsafe: true,
        };
    }
    let target = if command == GroundCommand::AddRoi {
        match roi_target(payload, home) {
            Ok(t) => t,
            Err(why) => {
                return CommandQuery::Refused {
                    reply: refused_at_once(command, &station, why),
                    by_failsafe: false,
                };
            }
        }
    } else {
        Ned::default()
    };
    CommandQuery::Accepted {
        command,
        station,
        target,
    }
}

#[cfg(test)]
mod command_tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_flooding_station_is_refused_with_the_reason_and_cannot_starve_another() {
        let mut limit = CommandLimit::default();
        // 2,000 add_roi in 10 s from one station.
        let refused: Vec<String> = (0..2000u64)
            .filter_map(|i| limit.admit(GroundCommand::AddRoi, "flood", i * 5_000_000).err())
            .collect();
        let admitted = 2000 - refused.len();
        assert!(
            admitted <= (STATION_COMMANDS_BURST + 10.0 * STATION_COMMANDS_HZ) as usize + 1,
            "{admitted} admitted"
        );
        assert!(refused[0].contains("rate limit: station flood"), "{}", refused[0]);
        // Another station still holds and lands the vehicle meanwhile.
        assert_eq!(limit.admit(GroundCommand::Hold, "pilot", 10 * S), Ok(()));
        assert_eq!(limit.admit(GroundCommand::Land, "pilot", 10 * S), Ok(()));
        // Stations renamed on every query share the mission-command budget: the planner is
        // never given more than its rate.
        let mut limit = CommandLimit::default();
        let admitted = (0..2000u64)
            .filter(|i| {
                limit
                    .admit(GroundCommand::AddRoi, &format!("s{i}"), i * 5_000_000)
                    .is_ok()
            })
            .count();
        assert!(
            admitted <= (MISSION_COMMANDS_BURST + 10.0 * MISSION_COMMANDS_HZ) as usize + 1,
            "{admitted} admitted"
        );
        assert!(
            limit.stations.len() <= STATIONS_REMEMBERED + 1,
            "{} remembered",
            limit.stations.len()
        );
    }

    #[test]
    fn only_an_exact_command_key_is_a_command() {
        let k = Keys::new("sar1");
        assert_eq!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/hold"),
            Ok(GroundCommand::Hold)
        );
        assert_eq!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/return_home"),
            Ok(GroundCommand::ReturnHome)
        );
        for bad in [
            "sar/sar1/cmd/*",
            "sar/sar1/**",
            "sar/sar2/cmd/land",
            "sar/sar1/cmd/selfdestruct",
        ] {
            assert!(GroundCommand::of_key(&k, bad).is_err(), "{bad}");
        }
        assert!(
            GroundCommand::of_key(&k, "sar/sar1/cmd/fly")
                .unwrap_err()
                .contains("hold, resume, return_home, land")
        );
    }

    #[test]
    fn the_failsafe_keeps_priority_over_the_ground() {
        use GroundCommand::*;
        let allowed = |f: FailsafeAction| -> Vec<GroundCommand> {
            GroundCommand::ALL
                .into_iter()
                .filter(|c| c.refused_by(f).is_none())
                .collect()
        };
        assert_eq!(allowed(FailsafeAction::None), GroundCommand::ALL.to_vec());
        assert_eq!(allowed(FailsafeAction::Warn), GroundCommand::ALL.to_vec());
        assert_eq!(
            allowed(FailsafeAction::Hold),
            vec![Hold, ReturnHome, Land, AddRoi]
        );
        assert_eq!(
            allowed(FailsafeAction::ReturnToLaunch),
            vec![ReturnHome, Land, AddRoi]
        );
        assert_eq!(allowed(FailsafeAction::Land), vec![Land, AddRoi]);
        assert_eq!(
            Hold.refused_by(FailsafeAction::Land).unwrap(),
            "failsafe Land is in force"
        );
    }

    #[test]
    fn every_command_is_answered_once_by_its_own_result_or_by_the_timeout() {
        let mut p = PendingCommands::new(5.0);
        let hold = p.submit(GroundCommand::Hold, "gcs-a", 0);
        let land = p.submit(GroundCommand::Land, "gcs-b", S);
        let stale = p.submit(GroundCommand::ReturnHome, "gcs-a", S);
        // Someone else's results (the planner's own, the RC switch's) are not ours.
        let mut other = MissionCommandResult {
            sequence: hold,
            source: CommandSource::Operator,
            accepted: true,
            ..Default::default()
        };
        assert_eq!(p.on_mission_result(&other), None);
        other.source = CommandSource::Ground;
        other.note = static_str("paused by an operator: holding");
        let r = p.on_mission_result(&other).unwrap();
        assert_eq!(
            (r.command, r.station.as_str(), r.outcome),
            (GroundCommand::Hold, "gcs-a", CommandOutcomeOnGround::Accepted)
        );
        assert_eq!(r.reason, "paused by an operator: holding");
        assert_eq!(p.on_mission_result(&other), None, "answered once");
        let refused = p
            .on_vehicle_result(&CommandResult {
                sequence: land,
                kind: CommandKind::Land,
                source: CommandSource::Ground,
                outcome: CommandOutcome::Refused,
                reason: static_str("failsafe Land is in force"),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(refused.outcome, CommandOutcomeOnGround::Refused);
        assert_eq!(refused.reason, "failsafe Land is in force");
        assert!(p.expired(5 * S).is_empty());
        let late = p.expired(6 * S);
        assert_eq!(late.len(), 1);
        assert_eq!(
            (late[0].sequence, late[0].outcome),
            (stale, CommandOutcomeOnGround::TimedOut)
        );
        assert_eq!(late[0].reason, "no answer from the bridge");
    }

    #[test]
    fn an_roi_to_add_is_read_in_metres_or_degrees_and_anything_else_is_refused_with_the_form() {
        let home = GeoPoint {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 500.0,
        };
        assert_eq!(
            roi_target(br#"{"north": 12.5, "east": -3}"#, home),
            Ok(Ned::new(12.5, -3.0, 0.0))
        );
        let p = roi_target(br#"{"lat": 47.001, "lon": 8.0}"#, home).unwrap();
        assert!((p.north - 111.2).abs() < 0.5 && p.east.abs() < 0.01, "{p:?}");
        for bad in [
            &b"{}"[..],
            b"hold",
            br#"{"north": 1}"#,
            br#"{"lat": 95, "lon": 0}"#,
        ] {
            assert!(roi_target(bad, home).is_err(), "{}", String::from_utf8_lossy(bad));
        }
        assert!(roi_target(b"[1,2]", home).unwrap_err().contains("add_roi wants"));
        assert_eq!(GroundCommand::AddRoi.refused_by(FailsafeAction::Land), None);
    }

    #[test]
    fn a_command_query_is_decided_key_first_then_the_failsafe_then_its_payload() {
        let k = Keys::new("sar1");
        let home = GeoPoint::default();
        let mut limit = CommandLimit::default();
        let mut decide = |key: &str, payload: &[u8], failsafe| {
            decide_command(&k, key, "station=g1", payload, home, failsafe, (&mut limit, 0))
        };
        assert_eq!(
            decide("sar/sar1/cmd/*", b"", FailsafeAction::None),
            CommandQuery::NotACommand
        );
        let CommandQuery::Unknown { station, why } = decide("sar/sar1/cmd/jump", b"", FailsafeAction::None)
        else {
            panic!("an unknown command is not refused as one");
        };
        assert_eq!(station, "g1");
        assert!(why.contains("no command `jump`"), "{why}");
        // The failsafe is asked before the payload is read: a Land in force refuses a hold
        // whatever it carries.
        let CommandQuery::Refused { reply, by_failsafe } =
            decide("sar/sar1/cmd/hold", b"\xff", FailsafeAction::Land)
        else {
            panic!("a hold under a Land went through");
        };
        assert!(by_failsafe);
        assert_eq!(
            (reply.command, reply.station.as_str()),
            (GroundCommand::Hold, "g1")
        );
        let CommandQuery::Refused { reply, by_failsafe } =
            decide("sar/sar1/cmd/add_roi", br#"{"north": "x"}"#, FailsafeAction::None)
        else {
            panic!("a bad place went through");
        };
        assert!(
            !by_failsafe && reply.reason.contains("add_roi wants"),
            "{}",
            reply.reason
        );
        assert_eq!(
            decide(
                "sar/sar1/cmd/add_roi",
                br#"{"north": 4, "east": 5}"#,
                FailsafeAction::Warn
            ),
            CommandQuery::Accepted {
                command: GroundCommand::AddRoi,
                station: "g1".into(),
                target: Ned::new(4.0, 5.0, 0.0),
            }
        );
        // Other commands carry no payload that matters.
        assert!(matches!(
            decide("sar/sar1/cmd/land", b"junk", FailsafeAction::None),
            CommandQuery::Accepted {
                command: GroundCommand::Land,
                ..
            }
        ));
    }

    #[test]
    fn the_station_is_named_by_the_query() {
        assert_eq!(station_of_query("station=ground-1"), "ground-1");
        assert_eq!(station_of_query("x=1;station=b"), "b");
        assert_eq!(station_of_query(""), "unnamed");
    }
}
