//! Folds the autopilot's telemetry into one [`VehicleState`], and watches the link.
//!
//! Invariant: positions in the state are NED about *home* (from HOME_POSITION), computed
//! from WGS84 through ECEF, whatever origin PX4's own local frame has; `px4_offset` is
//! what must be added to a home-NED point to get PX4's local NED (for setpoints). Until
//! home is known, positions are PX4's local ones and `px4_offset` is zero; when home comes
//! (or moves), [`VehicleStateTracker::take_frame_shift`] says by how much a point kept from
//! before must move to stay the same place. Every
//! value in the state is finite and physically plausible: a message carrying a NaN, a zero
//! quaternion or an absurd position is counted and dropped whole ([`implausible`]).

use mavlink::Message;
use mavlink::dialects::common::{
    ATTITUDE_QUATERNION_DATA, GLOBAL_POSITION_INT_DATA, GpsFixType, LOCAL_POSITION_NED_DATA, MavLandedState,
    MavMessage, MavModeFlag, MavType,
};
use sar_interfaces::geo::LocalFrame;
use sar_interfaces::messages::{
    FlightMode, GeoPoint, GpsFix, LandedState, LinkStatus, Ned, Quaternion, VehicleState,
};
use sar_mavlink::px4;
use sar_mavlink::timesync::TimeSync;

/// Limits beyond which a value is a corrupt or hostile message, not a flight.
const MAX_LOCAL_M: f32 = 100_000.0;
const MAX_SPEED_M_S: f32 = 200.0;
const ALT_RANGE_M: std::ops::RangeInclusive<f64> = -1_000.0..=20_000.0;

fn quaternion_norm(a: &mavlink::dialects::common::ATTITUDE_QUATERNION_DATA) -> f64 {
    [a.q1, a.q2, a.q3, a.q4]
        .iter()
        .map(|&q| (q as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn geo_ok(lat_e7: i32, lon_e7: i32, alt_mm: i32) -> bool {
    lat_e7.unsigned_abs() <= 900_000_000
        && lon_e7.unsigned_abs() <= 1_800_000_000
        && ALT_RANGE_M.contains(&(alt_mm as f64 * 1e-3))
}

fn local_ok(values: &[f32], limit: f32) -> bool {
    values.iter().all(|v| v.is_finite() && v.abs() <= limit)
}

/// Why `msg` cannot be folded into the state, if it cannot: a value that is not finite,
/// a quaternion that is not (close to) unit, a position off the Earth or absurdly far.
pub fn implausible(msg: &MavMessage) -> Result<(), String> {
    let bad = |what: &str| Err(format!("{}: {what}", msg.message_name()));
    match msg {
        MavMessage::GLOBAL_POSITION_INT(g) if !geo_ok(g.lat, g.lon, g.alt) => {
            bad("latitude, longitude or altitude out of range")
        }
        MavMessage::LOCAL_POSITION_NED(l)
            if !local_ok(&[l.x, l.y, l.z], MAX_LOCAL_M) || !local_ok(&[l.vx, l.vy, l.vz], MAX_SPEED_M_S) =>
        {
            bad("position or velocity not finite or out of range")
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            let n = quaternion_norm(a);
            if n.is_finite() && (0.9..=1.1).contains(&n) {
                Ok(())
            } else {
                bad("quaternion not finite or not unit")
            }
        }
        MavMessage::HOME_POSITION(h)
            if !geo_ok(h.latitude, h.longitude, h.altitude) || !local_ok(&[h.x, h.y, h.z], MAX_LOCAL_M) =>
        {
            bad("home out of range")
        }
        MavMessage::BATTERY_STATUS(b) if b.battery_remaining > 100 => bad("remaining charge above 100 %"),
        MavMessage::SYS_STATUS(st) if st.battery_remaining > 100 => bad("remaining charge above 100 %"),
        _ => Ok(()),
    }
}

/// A change of link status worth telling the rest of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent {
    Connected,
    Lost,
    Recovered,
}

#[derive(Debug, Clone)]
pub struct VehicleStateTracker {
    pub state: VehicleState,
    frame: Option<LocalFrame>,
    /// Home in PX4's local frame (HOME_POSITION x, y, z).
    home_local: Ned,
    /// What a point in the state's frame from before the last HOME_POSITION must add to be
    /// the same place now (home first known, or moved), until taken.
    frame_shift: Option<Ned>,
    /// A GLOBAL_POSITION_INT has arrived: `position_geo` is the vehicle's, not a default.
    have_geo: bool,
    /// `position_ned` is the vehicle's (a local or, with home, a global position came),
    /// not a default that would be PX4's origin on the ground.
    have_position: bool,
    /// No heartbeat for longer than this (ns) means the link is lost.
    link_timeout_ns: u64,
    /// Our monotonic ns of the last frame from the autopilot.
    last_rx_ns: Option<u64>,
    /// Our monotonic ns of the last heartbeat from the autopilot: the link's life.
    last_heartbeat_rx_ns: Option<u64>,
    pub losses: u32,
    /// The autopilot's boot clock against the mission clock.
    pub timesync: TimeSync,
    /// The autopilot's boot clock of its newest stamped message, ns: its own time, which
    /// the offboard reference moves in (a SITL's clock may run far from ours).
    pub autopilot_boot_ns: Option<u64>,
    /// The answer to the autopilot's own TIMESYNC request, to send.
    pub timesync_reply: Option<mavlink::dialects::common::TIMESYNC_DATA>,
    /// Messages dropped because a value was not finite or not plausible.
    pub implausible: u64,
    /// Why the last one was dropped, for the log.
    pub last_implausible: Option<String>,
    target_system: u8,
    target_component: u8,
}

fn ms_to_ns(ms: u64) -> u64 {
    ms * 1_000_000
}

impl VehicleStateTracker {
    pub fn new(
        target_system: u8,
        target_component: u8,
        link_timeout_s: f64,
        timesync_max_rtt_ns: u64,
    ) -> Self {
        Self {
            state: VehicleState::default(),
            frame: None,
            home_local: Ned::default(),
            frame_shift: None,
            have_geo: false,
            have_position: false,
            link_timeout_ns: (link_timeout_s * 1e9) as u64,
            last_rx_ns: None,
            last_heartbeat_rx_ns: None,
            losses: 0,
            timesync: TimeSync::new(timesync_max_rtt_ns),
            autopilot_boot_ns: None,
            timesync_reply: None,
            implausible: 0,
            last_implausible: None,
            target_system,
            target_component,
        }
    }

    pub fn home_frame(&self) -> Option<LocalFrame> {
        self.frame
    }

    /// Whether `state.position_ned` is where the vehicle is (any position message heard).
    pub fn position_known(&self) -> bool {
        self.have_position
    }

    /// How far points kept in the state's frame must move since the last call: the same
    /// place in PX4's local frame (which never moves) is `home_local` away from home, and
    /// before home was known the state's frame was PX4's own.
    pub fn take_frame_shift(&mut self) -> Option<Ned> {
        self.frame_shift.take()
    }

    /// Converts a point in NED about home to PX4's local NED.
    pub fn to_px4_local(&self, p: &Ned) -> Ned {
        Ned::new(
            p.north + self.home_local.north,
            p.east + self.home_local.east,
            p.down + self.home_local.down,
        )
    }

    /// Applies one message from (system, component) received at monotonic `now_ns`.
    /// Returns a link event when this heartbeat ends a silence (the link lives on
    /// heartbeats, as PX4's and MAVSDK's do: a stream of telemetry without them is no
    /// autopilot in charge). Messages from other systems or components (a camera, a
    /// gimbal) are ignored.
    pub fn apply(&mut self, system: u32, component: u8, msg: &MavMessage, now_ns: u64) -> Option<LinkEvent> {
        if system != self.target_system as u32 || component != self.target_component {
            return None;
        }
        self.last_rx_ns = Some(now_ns);
        let event = match msg {
            MavMessage::HEARTBEAT(hb) if hb.mavtype != MavType::MAV_TYPE_GCS => {
                self.last_heartbeat_rx_ns = Some(now_ns);
                let event = match self.state.link {
                    LinkStatus::NeverConnected => Some(LinkEvent::Connected),
                    LinkStatus::Lost => Some(LinkEvent::Recovered),
                    LinkStatus::Connected => None,
                };
                self.state.link = LinkStatus::Connected;
                event
            }
            _ => None,
        };
        if let Err(why) = implausible(msg) {
            self.implausible += 1;
            self.last_implausible = Some(why);
            return event;
        }
        if let MavMessage::TIMESYNC(ts) = msg {
            self.timesync_reply = self.timesync.on_message(ts, now_ns);
            self.state.clock_synced = self.timesync.status.synced;
            return event;
        }
        // The autopilot's boot time on the mission clock once time sync has converged;
        // until then the arrival time, and the state says it is not synced.
        if let MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA { time_boot_ms, .. })
        | MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { time_boot_ms, .. })
        | MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA { time_boot_ms, .. }) = msg
        {
            self.autopilot_boot_ns = Some(ms_to_ns(*time_boot_ms as u64));
        }
        let sync = &self.timesync;
        let stamp = |boot_ms: u32| sync.to_mission(ms_to_ns(boot_ms as u64)).unwrap_or(now_ns);
        self.state.clock_synced = sync.status.synced;
        let s = &mut self.state;
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    return event;
                }
                s.armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                s.flight_mode = if hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
                {
                    px4::decode_mode(hb.custom_mode)
                } else {
                    FlightMode::Unknown
                };
                s.last_heartbeat_ns = s.stamp_ns;
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                s.position_stamp_ns = stamp(g.time_boot_ms);
                s.stamp_ns = s.stamp_ns.max(s.position_stamp_ns);
                s.position_geo = GeoPoint {
                    lat_deg: g.lat as f64 * 1e-7,
                    lon_deg: g.lon as f64 * 1e-7,
                    alt_m: g.alt as f64 * 1e-3,
                };
                s.velocity_ned = Ned::new(g.vx as f64 * 0.01, g.vy as f64 * 0.01, g.vz as f64 * 0.01);
                self.have_geo = true;
                if let Some(f) = &self.frame {
                    s.position_ned = f.to_ned(&s.position_geo);
                    self.have_position = true;
                }
            }
            MavMessage::LOCAL_POSITION_NED(l) => {
                s.stamp_ns = s.stamp_ns.max(stamp(l.time_boot_ms));
                // Until home is known, PX4's local frame is the best NED we have.
                if self.frame.is_none() {
                    s.position_ned = Ned::new(l.x as f64, l.y as f64, l.z as f64);
                    s.position_stamp_ns = stamp(l.time_boot_ms);
                    self.have_position = true;
                }
                s.velocity_ned = Ned::new(l.vx as f64, l.vy as f64, l.vz as f64);
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                s.attitude_stamp_ns = stamp(a.time_boot_ms);
                s.stamp_ns = s.stamp_ns.max(s.attitude_stamp_ns);
                // Normalised: PX4's is unit to float precision; ours must be exactly.
                let n = quaternion_norm(a);
                s.attitude = Quaternion {
                    w: a.q1 as f64 / n,
                    x: a.q2 as f64 / n,
                    y: a.q3 as f64 / n,
                    z: a.q4 as f64 / n,
                };
            }
            MavMessage::BATTERY_STATUS(b) => {
                if b.battery_remaining >= 0 {
                    s.battery_percent = b.battery_remaining as f32;
                }
                let cells: u32 = b
                    .voltages
                    .iter()
                    .take_while(|&&v| v != u16::MAX)
                    .map(|&v| v as u32)
                    .sum();
                if cells > 0 {
                    s.battery_voltage = cells as f32 / 1000.0;
                }
            }
            MavMessage::SYS_STATUS(st) => {
                if st.voltage_battery != u16::MAX {
                    s.battery_voltage = st.voltage_battery as f32 / 1000.0;
                }
                if st.battery_remaining >= 0 {
                    s.battery_percent = st.battery_remaining as f32;
                }
            }
            MavMessage::GPS_RAW_INT(g) => {
                s.gps_fix = match g.fix_type {
                    GpsFixType::GPS_FIX_TYPE_2D_FIX => GpsFix::Fix2d,
                    GpsFixType::GPS_FIX_TYPE_3D_FIX => GpsFix::Fix3d,
                    GpsFixType::GPS_FIX_TYPE_DGPS => GpsFix::Dgps,
                    GpsFixType::GPS_FIX_TYPE_RTK_FLOAT => GpsFix::RtkFloat,
                    GpsFixType::GPS_FIX_TYPE_RTK_FIXED => GpsFix::RtkFixed,
                    _ => GpsFix::NoFix,
                };
                s.satellites = if g.satellites_visible == u8::MAX {
                    0
                } else {
                    g.satellites_visible
                };
            }
            MavMessage::HOME_POSITION(h) => {
                let home = GeoPoint {
                    lat_deg: h.latitude as f64 * 1e-7,
                    lon_deg: h.longitude as f64 * 1e-7,
                    alt_m: h.altitude as f64 * 1e-3,
                };
                let home_local = Ned::new(h.x as f64, h.y as f64, h.z as f64);
                let shift = self.home_local - home_local;
                if !s.home_valid || s.home != home || home_local != self.home_local {
                    self.frame_shift = Some(self.frame_shift.unwrap_or_default() + shift);
                }
                self.home_local = home_local;
                if !s.home_valid || s.home != home {
                    s.home = home;
                    s.home_valid = true;
                    let frame = LocalFrame::new(home);
                    // Home before the first global position: PX4's local position moved to
                    // about home, rather than the vehicle put at 0°N 0°E, thousands of km
                    // away.
                    if self.have_geo {
                        s.position_ned = frame.to_ned(&s.position_geo);
                        self.have_position = true;
                    } else if self.have_position {
                        s.position_ned = s.position_ned + shift;
                    }
                    self.frame = Some(frame);
                }
            }
            MavMessage::EXTENDED_SYS_STATE(e) => {
                s.landed_state = match e.landed_state {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND => LandedState::OnGround,
                    MavLandedState::MAV_LANDED_STATE_IN_AIR => LandedState::InAir,
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF => LandedState::Takeoff,
                    MavLandedState::MAV_LANDED_STATE_LANDING => LandedState::Landing,
                    _ => LandedState::Unknown,
                };
            }
            _ => {}
        }
        event
    }

    /// Checks for silence at monotonic `now_ns`; `Some(Lost)` once when the heartbeats stop.
    pub fn tick(&mut self, now_ns: u64) -> Option<LinkEvent> {
        let last = self.last_heartbeat_rx_ns?;
        if self.state.link == LinkStatus::Connected && now_ns.saturating_sub(last) > self.link_timeout_ns {
            self.state.link = LinkStatus::Lost;
            self.losses += 1;
            return Some(LinkEvent::Lost);
        }
        None
    }

    /// Milliseconds since the last frame (0 before the first).
    pub fn silence_ms(&self, now_ns: u64) -> u32 {
        self.last_rx_ns
            .map(|t| (now_ns.saturating_sub(t) / 1_000_000).min(u32::MAX as u64) as u32)
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    const S: u64 = 1_000_000_000;

    fn home_msg() -> MavMessage {
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: 473_977_420,
            longitude: 85_455_940,
            altitude: 488_000,
            x: 1.0,
            y: -2.0,
            z: 0.5,
            ..Default::default()
        })
    }

    fn px4_heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..Default::default()
        })
    }

    #[test]
    fn global_position_becomes_ned_about_home_and_setpoints_shift_to_px4_local() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        assert_eq!(t.apply(1, 1, &home_msg(), 0), None, "telemetry is no heartbeat");
        assert_eq!(t.apply(1, 1, &px4_heartbeat(), 0), Some(LinkEvent::Connected));
        let frame = t.home_frame().unwrap();
        let target = Ned::new(300.0, 500.0, -40.0);
        let g = frame.to_geo(&target);
        t.apply(
            1,
            1,
            &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 12_000,
                lat: (g.lat_deg * 1e7).round() as i32,
                lon: (g.lon_deg * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                vx: 500,
                ..Default::default()
            }),
            1,
        );
        let p = t.state.position_ned;
        // 1e-7 degrees is about 1 cm.
        assert!(
            p.horizontal_distance(&target) < 0.02 && (p.down - target.down).abs() < 0.01,
            "{p:?}"
        );
        assert_eq!(t.state.velocity_ned.north, 5.0);
        // Not time-synced yet: stamped by arrival (here 1 ns) and marked so.
        assert_eq!(t.state.stamp_ns, 1);
        assert!(!t.state.clock_synced);
        assert_eq!(
            t.to_px4_local(&Ned::new(10.0, 10.0, -40.0)),
            Ned::new(11.0, 8.0, -39.5)
        );
    }

    /// A bridge started in flight hears PX4's local position before its home: a point it
    /// keeps from then (the hold point) is in PX4's frame, and when home comes it must
    /// move by home's local position to be the same place (PX4 SITL: home 1.5 m below the
    /// estimator's origin, so a kept point flew the vehicle 1.5 m low for a whole leg).
    #[test]
    fn a_point_kept_from_before_home_moves_with_the_frame_and_stays_the_same_place() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        t.apply(1, 1, &px4_heartbeat(), 0);
        t.apply(
            1,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 1_000,
                x: 20.0,
                y: 370.0,
                z: -38.5,
                ..Default::default()
            }),
            1,
        );
        let kept = t.state.position_ned;
        assert_eq!(kept, Ned::new(20.0, 370.0, -38.5), "PX4's own frame before home");
        assert_eq!(t.to_px4_local(&kept), kept);
        assert_eq!(t.take_frame_shift(), None);
        t.apply(1, 1, &home_msg(), 2);
        let shift = t.take_frame_shift().expect("home came: the frame moved");
        assert_eq!(
            t.to_px4_local(&(kept + shift)),
            kept,
            "the same place in PX4's frame"
        );
        assert_eq!(t.state.position_ned, kept + shift, "the vehicle, about home now");
        assert_eq!(t.take_frame_shift(), None, "taken once");
        t.apply(1, 1, &home_msg(), 3);
        assert_eq!(t.take_frame_shift(), None, "the same home again moves nothing");
    }

    fn quat(q: [f32; 4]) -> MavMessage {
        MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: 5_000,
            q1: q[0],
            q2: q[1],
            q3: q[2],
            q4: q[3],
            ..Default::default()
        })
    }

    fn local(x: f32, z: f32, vx: f32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 5_000,
            x,
            z,
            vx,
            ..Default::default()
        })
    }

    #[test]
    fn non_finite_or_absurd_telemetry_is_counted_and_dropped_whole() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        t.apply(1, 1, &home_msg(), 0);
        t.apply(1, 1, &quat([0.0, 0.0, 0.0, 1.05]), 0);
        t.apply(1, 1, &local(3.0, -40.0, 1.0), 0);
        let good = t.state;
        assert_eq!(good.attitude.z, 1.0, "a near-unit quaternion is normalised");
        let nan = f32::NAN;
        let bad = [
            quat([nan, 0.0, 0.0, 1.0]),
            quat([f32::INFINITY, 0.0, 0.0, 0.0]),
            quat([0.0; 4]),
            quat([3.0, 0.0, 0.0, 0.0]),
            local(nan, -40.0, 0.0),
            local(3.0, f32::NEG_INFINITY, 0.0),
            local(3.0, -40.0, nan),
            local(1e9, -40.0, 0.0),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: 473_977_420,
                lon: 85_455_940,
                alt: 900_000_000,
                ..Default::default()
            }),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: 950_000_000,
                ..Default::default()
            }),
            MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: 473_977_420,
                x: nan,
                ..Default::default()
            }),
            MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                battery_remaining: 101,
                ..Default::default()
            }),
        ];
        for (i, m) in bad.iter().enumerate() {
            t.apply(1, 1, m, 0);
            assert_eq!(t.implausible, i as u64 + 1, "{m:?} was not refused");
            assert_eq!(t.state, good, "{m:?} changed the state");
            assert!(t.last_implausible.as_deref().unwrap().contains(m.message_name()));
        }
    }

    #[test]
    fn once_time_synced_autopilot_stamps_are_on_the_mission_clock() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        // The autopilot booted 2 h before the mission clock's zero.
        let boot = |mission_ns: u64| mission_ns + 7200 * S;
        for k in 1..=6u64 {
            let sent = k * S;
            let reply = MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: boot(sent + 1_000_000) as i64,
                ts1: sent as i64,
            });
            t.apply(1, 1, &reply, sent + 2_000_000);
        }
        assert!(t.state.clock_synced);
        t.apply(1, 1, &quat([1.0, 0.0, 0.0, 0.0]), 0);
        let at = 10 * S + 250_000_000;
        let msg = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: (boot(at) / 1_000_000) as u32,
            q1: 1.0,
            ..Default::default()
        });
        t.apply(1, 1, &msg, at + 40_000_000);
        assert_eq!(
            t.state.attitude_stamp_ns, at,
            "the measurement time, not the arrival"
        );
        // The autopilot's own request is answered with our time.
        let ask = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 99 });
        t.apply(1, 1, &ask, 123);
        assert_eq!(t.timesync_reply.map(|r| (r.tc1, r.ts1)), Some((123, 99)));
    }

    #[test]
    fn home_before_any_global_position_moves_the_local_position_about_home() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        t.apply(
            1,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x: 1.0,
                y: -2.0,
                z: 0.5,
                ..Default::default()
            }),
            0,
        );
        t.apply(1, 1, &home_msg(), 0);
        assert!(t.state.home_valid);
        // Standing where PX4's home is (not at 0°N 0°E, nor at PX4's local origin).
        assert_eq!(t.state.position_ned, Ned::new(0.0, 0.0, 0.0));
    }

    #[test]
    fn heartbeat_decodes_armed_and_px4_mode() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        t.apply(
            1,
            1,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: px4::custom_mode(6, 0),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
            0,
        );
        assert!(t.state.armed);
        assert_eq!(t.state.flight_mode, FlightMode::Offboard);
        // Another component (a camera) of the same system does not speak for the autopilot.
        assert_eq!(
            t.apply(1, 100, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), 0),
            None
        );
        assert!(t.state.armed);
    }

    #[test]
    fn heartbeats_once_a_second_never_flap_the_link_and_their_silence_is_reported_once() {
        let mut t = VehicleStateTracker::new(1, 1, 3.0, 10_000_000);
        assert_eq!(t.tick(10 * S), None, "no link yet, nothing to lose");
        // An autopilot that sends only its 1 Hz heartbeat (nothing streamed yet), with
        // the tick between them at 50 Hz: connected once, never lost.
        let mut events = Vec::new();
        for ms in (1_000..60_000u64).step_by(20) {
            if ms % 1_000 == 0 {
                events.extend(t.apply(1, 1, &px4_heartbeat(), ms * 1_000_000));
            }
            events.extend(t.tick(ms * 1_000_000));
        }
        assert_eq!(events, vec![LinkEvent::Connected]);
        // Telemetry keeps coming, heartbeats stop: that is a lost link.
        for ms in (59_000..62_100u64).step_by(20) {
            t.apply(1, 1, &home_msg(), ms * 1_000_000);
            events.extend(t.tick(ms * 1_000_000));
        }
        assert_eq!(events, vec![LinkEvent::Connected, LinkEvent::Lost]);
        assert_eq!(t.tick(70 * S), None);
        assert_eq!(t.state.link, LinkStatus::Lost);
        assert_eq!(t.apply(1, 1, &home_msg(), 71 * S), None);
        assert_eq!(
            t.apply(1, 1, &px4_heartbeat(), 71 * S),
            Some(LinkEvent::Recovered)
        );
        assert_eq!(t.losses, 1);
    }
}
