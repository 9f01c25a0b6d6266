//! What PX4 streams to a companion, at PX4-like rates in sim time: heartbeat with the
//! PX4 mode, attitude, local and global position, GPS, system and battery status, landed
//! state and home; then its texts and parameter announcements. Position, GNSS and home
//! only once the receiver reports (PX4's LOCAL_POSITION_NED needs a valid estimate).

use super::{Autopilot, Phase};
use mavlink::dialects::common::*;
use sar_mavlink::px4;

/// A message rate schedule in sim time.
#[derive(Debug, Clone)]
struct Every {
    period: f64,
    next: f64,
}

impl Every {
    fn hz(rate: f64) -> Self {
        Self {
            period: 1.0 / rate,
            next: 0.0,
        }
    }
    fn due(&mut self, t: f64) -> bool {
        if t + 1e-9 >= self.next {
            self.next = (self.next + self.period).max(t);
            true
        } else {
            false
        }
    }
}

#[derive(Debug, Clone)]
pub(super) struct Schedule {
    heartbeat: Every,
    attitude: Every,
    local: Every,
    global: Every,
    gps: Every,
    sys_status: Every,
    battery: Every,
    extended: Every,
    home: Every,
    timesync: Every,
    rc: Every,
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            heartbeat: Every::hz(1.0),
            attitude: Every::hz(50.0),
            local: Every::hz(30.0),
            global: Every::hz(30.0),
            gps: Every::hz(5.0),
            sys_status: Every::hz(2.0),
            battery: Every::hz(1.0),
            extended: Every::hz(2.0),
            home: Every::hz(0.5),
            timesync: Every::hz(1.0),
            rc: Every::hz(5.0),
        }
    }
}

impl Autopilot {
    fn base_mode(&self) -> MavModeFlag {
        let mut m =
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            m |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if !matches!(self.phase, Phase::Idle) {
            m |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
        }
        m
    }

    fn landed_state(&self) -> MavLandedState {
        match self.phase {
            _ if !self.armed || self.body.on_ground() && !matches!(self.phase, Phase::Takeoff { .. }) => {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            }
            Phase::Takeoff { .. } => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
            Phase::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
            _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    /// The telemetry due at the current sim time.
    pub fn streams_due(&mut self) -> Vec<MavMessage> {
        let t = self.t;
        // Stamps on the autopilot's own boot clock, as PX4's are.
        let boot_ns = self.clock.boot_ns(t);
        let ms = (boot_ns / 1_000_000) as u32;
        let mut out = Vec::new();
        // What GNSS and the estimator report: the velocity over the ground, wind included.
        let mut b = self.body;
        b.velocity = b.ground_velocity();
        if self.schedule.heartbeat.due(t) {
            let (main, sub) = px4::encode_mode(self.mode());
            let status = if self.battery.percent < self.param_f("BAT_CRIT_THR") * 100.0 {
                MavState::MAV_STATE_CRITICAL
            } else if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            };
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: px4::custom_mode(main, sub),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: self.base_mode(),
                system_status: status,
                mavlink_version: 3,
            }));
        }
        if self.schedule.attitude.due(t) {
            let q = b.attitude();
            out.push(MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: ms,
                q1: q.w as f32,
                q2: q.x as f32,
                q3: q.y as f32,
                q4: q.z as f32,
                ..Default::default()
            }));
        }
        let gnss = self.gnss_reporting();
        if self.schedule.local.due(t) && gnss {
            let local = b.position - self.origin;
            out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: local.north as f32,
                y: local.east as f32,
                z: local.down as f32,
                vx: b.velocity.north as f32,
                vy: b.velocity.east as f32,
                vz: b.velocity.down as f32,
            }));
        }
        if self.schedule.global.due(t) && gnss {
            let g = self.frame.to_geo(&b.position);
            out.push(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: ms,
                lat: (g.lat_deg * 1e7).round() as i32,
                lon: (g.lon_deg * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                relative_alt: (-b.position.down * 1e3).round() as i32,
                vx: (b.velocity.north * 100.0).round() as i16,
                vy: (b.velocity.east * 100.0).round() as i16,
                vz: (b.velocity.down * 100.0).round() as i16,
                hdg: ((b.yaw_rad.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
            }));
        }
        if self.schedule.gps.due(t) && t >= self.gnss_start_s {
            let g = self.frame.to_geo(&b.position);
            out.push(MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: boot_ns / 1_000,
                lat: (g.lat_deg * 1e7).round() as i32,
                lon: (g.lon_deg * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                eph: if self.gps_ok { 80 } else { u16::MAX },
                epv: if self.gps_ok { 120 } else { u16::MAX },
                vel: (b.velocity.north.hypot(b.velocity.east) * 100.0) as u16,
                cog: u16::MAX,
                fix_type: if self.gps_ok {
                    GpsFixType::GPS_FIX_TYPE_3D_FIX
                } else {
                    GpsFixType::GPS_FIX_TYPE_NO_FIX
                },
                satellites_visible: if self.gps_ok { 14 } else { 0 },
            }));
        }
        if self.schedule.sys_status.due(t) {
            out.push(MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: (self.battery.voltage() * 1000.0) as u16,
                current_battery: if self.armed { 1500 } else { 50 },
                battery_remaining: self.battery.percent.round() as i8,
                load: 300,
                ..Default::default()
            }));
        }
        if self.schedule.battery.due(t) {
            let mut voltages = [u16::MAX; 10];
            for v in voltages.iter_mut().take(self.battery.cells() as usize) {
                *v = self.battery.cell_mv();
            }
            out.push(MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                voltages,
                current_battery: if self.armed { 1500 } else { 50 },
                battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                battery_remaining: self.battery.percent.round() as i8,
                temperature: i16::MAX,
                current_consumed: -1,
                energy_consumed: -1,
                id: 0,
            }));
        }
        if self.schedule.extended.due(t) {
            out.push(MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }));
        }
        if self.schedule.timesync.due(t) {
            // PX4 asks the companion for its time too.
            out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: boot_ns as i64,
            }));
        }
        if let Some(c) = self.rc
            && self.schedule.rc.due(t)
        {
            out.push(MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
                time_boot_ms: (boot_ns / 1_000_000) as u32,
                chan1_raw: c[0],
                chan2_raw: c[1],
                chan3_raw: c[2],
                chan4_raw: c[3],
                chan5_raw: c[4],
                chan6_raw: c[5],
                chan7_raw: c[6],
                chan8_raw: c[7],
                chan9_raw: c[8],
                chan10_raw: c[9],
                chan11_raw: c[10],
                chan12_raw: c[11],
                chan13_raw: c[12],
                chan14_raw: c[13],
                chan15_raw: c[14],
                chan16_raw: c[15],
                chan17_raw: c[16],
                chan18_raw: c[17],
                chancount: 18,
                rssi: 200,
            }));
        }
        if let Some(home) = self.home
            && self.schedule.home.due(t)
        {
            let g = self.home_geo();
            let home = home - self.origin;
            out.push(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (g.lat_deg * 1e7).round() as i32,
                longitude: (g.lon_deg * 1e7).round() as i32,
                altitude: (g.alt_m * 1e3).round() as i32,
                x: home.north as f32,
                y: home.east as f32,
                z: home.down as f32,
                q: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            }));
        }
        out.extend(self.due_texts());
        out.extend(self.due_announcements());
        out
    }
}
