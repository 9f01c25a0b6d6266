#!/usr/bin/env python3
"""Independent MAVLink peer for the system tests, written against pymavlink only.

Modes:
  decode-sim PORT SECONDS   listen where PX4 SITL's companion listens, decode the simulated
                            vehicle's stream, check it looks like PX4, read a parameter and
                            arm it; print a JSON summary; exit 1 on any failed check.
  vehicle PORT SECONDS      play a scripted PX4 vehicle toward a bridge listening on PORT:
                            telemetry, a refused ARM, garbage bytes on the socket, parameter
                            answers; print what the bridge sent as JSON.
  drifting-vehicle PORT SECONDS   a hovering vehicle whose boot clock is $OFFSET_S ahead of
                            CLOCK_MONOTONIC and $DRIFT_PPM fast, answering TIMESYNC on it.
  silent-autopilot PORT SECONDS   an autopilot that sends only its 1 Hz HEARTBEAT until
                            asked for streams (MAV_CMD_SET_MESSAGE_INTERVAL), then streams
                            those at the asked rates; $AUTOPILOT=ardupilot says it is
                            ArduPilot. Prints the requests it got as JSON.
  intruder PORT SECONDS     another host on the network: claims to be the autopilot toward
                            the bridge's autopilot port (armed, offboard, a home far away)
                            and sends ARM to the bridge's ground-station port $GCS_PORT.
                            Prints what the bridge sent it as JSON.
"""
import json
import math
import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m2 = mavutil.mavlink

PX4_AUTO, PX4_LOITER, PX4_OFFBOARD = 4, 3, 6


def fail(summary, why):
    summary["failures"].append(why)


def decode_sim(port, seconds):
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    # Readiness: the socket is bound, nothing the simulator sends from now on is lost.
    print("ready", file=sys.stderr, flush=True)
    summary = {"failures": []}
    # The vehicle's own heartbeat: the simulator also forwards its ground station's (system
    # 255, MAV_TYPE_GCS), as PX4 forwards a GCS's MAVLink to the companion.
    hb = None
    deadline = time.time() + 10
    while hb is None and time.time() < deadline:
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if m is not None and m.get_srcSystem() == 1:
            hb = m
    hb_at = time.time()
    if hb is None:
        fail(summary, "no HEARTBEAT within 10 s")
        print(json.dumps(summary))
        return 1
    summary["heartbeat"] = {
        "type": hb.type,
        "autopilot": hb.autopilot,
        "base_mode": hb.base_mode,
        "custom_main_mode": (hb.custom_mode >> 16) & 0xFF,
        "custom_sub_mode": (hb.custom_mode >> 24) & 0xFF,
        "mode_string": conn.flightmode,
        "system_id": hb.get_srcSystem(),
    }
    if hb.type != m2.MAV_TYPE_QUADROTOR:
        fail(summary, f"heartbeat type {hb.type}, want MAV_TYPE_QUADROTOR")
    if hb.autopilot != m2.MAV_AUTOPILOT_PX4:
        fail(summary, f"autopilot {hb.autopilot}, want MAV_AUTOPILOT_PX4")
    if not hb.base_mode & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        fail(summary, "custom mode flag not set")
    if (summary["heartbeat"]["custom_main_mode"], summary["heartbeat"]["custom_sub_mode"]) != (PX4_AUTO, PX4_LOITER):
        fail(summary, f"initial mode {summary['heartbeat']}, want AUTO.LOITER (Hold)")
    # pymavlink's own PX4 mode table must name it too.
    if conn.flightmode not in ("LOITER", "AUTO_LOITER", "HOLD"):
        fail(summary, f"pymavlink reads the mode as {conn.flightmode}")

    # PX4 sends no GNSS (GPS_RAW_INT, positions, home) before its receiver has a fix: a
    # moment after its first heartbeat. Rates over a window of the stream from then on.
    gnss = conn.recv_match(type="GPS_RAW_INT", blocking=True, timeout=10)
    if gnss is None:
        fail(summary, "no GPS_RAW_INT within 10 s of the heartbeat")
    summary["gnss_after_heartbeat_s"] = time.time() - hb_at
    start = time.time()
    counts = {}
    while time.time() - start < seconds:
        msg = conn.recv_match(blocking=True, timeout=1)
        if msg is None:
            continue
        name = msg.get_type()
        if msg.get_srcSystem() != 1:
            if name == "HEARTBEAT" and msg.type == m2.MAV_TYPE_GCS:
                name = "GCS_HEARTBEAT"
            else:
                continue
        counts[name] = counts.get(name, 0) + 1
    elapsed = time.time() - start
    rates = {k: v / elapsed for k, v in counts.items()}
    summary["rates_hz"] = rates
    for name, lo, hi in [
        ("HEARTBEAT", 0.5, 2.0),
        ("GCS_HEARTBEAT", 3, 5),
        ("ATTITUDE_QUATERNION", 30, 70),
        ("GLOBAL_POSITION_INT", 20, 40),
        ("LOCAL_POSITION_NED", 20, 40),
        ("GPS_RAW_INT", 3, 8),
        ("SYS_STATUS", 1, 4),
        ("BATTERY_STATUS", 0.5, 2.0),
        ("EXTENDED_SYS_STATE", 1, 4),
        ("HOME_POSITION", 0.2, 1.0),
    ]:
        r = rates.get(name, 0.0)
        if not lo <= r <= hi:
            fail(summary, f"{name} at {r:.1f} Hz, want {lo}..{hi}")

    # A parameter, PX4-style bytewise integer.
    conn.mav.param_request_read_send(1, 1, b"COM_DL_LOSS_T", -1)
    pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
    if pv is None:
        fail(summary, "no PARAM_VALUE for COM_DL_LOSS_T")
    else:
        as_int = int.from_bytes(bytearray(__import__("struct").pack("<f", pv.param_value)), "little", signed=True)
        summary["COM_DL_LOSS_T"] = as_int
        if pv.param_type != m2.MAV_PARAM_TYPE_INT32 or as_int != 10:
            fail(summary, f"COM_DL_LOSS_T read as {pv.param_value} type {pv.param_type}")

    # Arm through pymavlink and check the acknowledgement and the heartbeat's armed flag.
    conn.mav.command_long_send(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    if ack is None or ack.command != m2.MAV_CMD_COMPONENT_ARM_DISARM or ack.result != m2.MAV_RESULT_ACCEPTED:
        fail(summary, f"arm ack {ack}")
    armed = False
    deadline = time.time() + 3
    while time.time() < deadline and not armed:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        armed = bool(hb and hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
    if not armed:
        fail(summary, "heartbeat never reported armed")
    print(json.dumps(summary))
    return 1 if summary["failures"] else 0


def vehicle(port, seconds):
    """A scripted PX4 quadrotor talking to a bridge at 127.0.0.1:PORT."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    raw = conn.port  # the UDP socket, for sending garbage
    home = (47.397742, 8.545594, 488.0)
    # 100 m north, 50 m east of home at 30 m: approximately, from the local radii.
    lat = home[0] + 100.0 / 111_200.0
    lon = home[1] + 50.0 / (111_200.0 * math.cos(math.radians(home[0])))
    seen = {"bridge_heartbeats": 0, "commands": [], "param_requests": [], "setpoints": 0, "garbage_sent": 0}
    params = {"GF_ACTION": (3, m2.MAV_PARAM_TYPE_INT32), "NAV_DLL_ACT": (0, m2.MAV_PARAM_TYPE_INT32)}
    start = time.time()
    next_fast = next_slow = 0.0
    custom = (PX4_LOITER << 24) | (PX4_AUTO << 16)
    while time.time() - start < seconds:
        now = time.time()
        if now >= next_slow:
            next_slow = now + 0.5
            conn.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4,
                                    m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, m2.MAV_STATE_STANDBY)
            conn.mav.home_position_send(int(home[0] * 1e7), int(home[1] * 1e7), int(home[2] * 1000),
                                        0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            conn.mav.sys_status_send(0, 0, 0, 500, 15800, 100, 76, 0, 0, 0, 0, 0, 0)
            # Garbage between valid frames: a broken frame and noise.
            raw.sendto(b"\xfd\x09\x00\x00\x00\x01\x01" + os.urandom(20), ("127.0.0.1", port))
            raw.sendto(b"this is not mavlink at all", ("127.0.0.1", port))
            seen["garbage_sent"] += 2
        if now >= next_fast:
            next_fast = now + 0.05
            t_ms = int((now - start) * 1000)
            conn.mav.global_position_int_send(t_ms, int(lat * 1e7), int(lon * 1e7), int((home[2] + 30) * 1000),
                                              30000, 0, 0, 0, 0)
            conn.mav.attitude_quaternion_send(t_ms, 1, 0, 0, 0, 0, 0, 0)
        msg = conn.recv_match(blocking=True, timeout=0.01)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.type == m2.MAV_TYPE_ONBOARD_CONTROLLER:
            seen["bridge_heartbeats"] += 1
        elif t == "COMMAND_LONG":
            seen["commands"].append({"command": msg.command, "param1": msg.param1, "confirmation": msg.confirmation})
            # This vehicle refuses to arm (an arming check failed, said first in a
            # STATUSTEXT as PX4 does) and accepts everything else.
            if msg.command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                conn.mav.statustext_send(m2.MAV_SEVERITY_CRITICAL, b"Preflight Fail: vertical velocity unstable")
                result = m2.MAV_RESULT_DENIED
            else:
                result = m2.MAV_RESULT_ACCEPTED
            conn.mav.command_ack_send(msg.command, result)
        elif t == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            seen["param_requests"].append(name)
            if name in params:
                value, ptype = params[name]
                as_float = __import__("struct").unpack("<f", int(value).to_bytes(4, "little", signed=True))[0]
                conn.mav.param_value_send(name.encode(), as_float, ptype, len(params), 0)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            seen["setpoints"] += 1
    print(json.dumps(seen))
    return 0


def drifting_vehicle(port, seconds):
    """A PX4-like vehicle whose boot clock is OFFSET_S (env) ahead of CLOCK_MONOTONIC and
    runs DRIFT_PPM (env) fast: every stamp it sends and every TIMESYNC answer is on that
    clock. It hovers 30 m above home, heading north. Prints its clock as JSON at the end."""
    offset_ns = int(float(os.environ["OFFSET_S"]) * 1e9)
    ppm = float(os.environ["DRIFT_PPM"])

    def boot_ns():
        return offset_ns + int(time.monotonic_ns() * (1.0 + ppm * 1e-6))

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    home = (47.397742, 8.545594, 488.0)
    custom = (PX4_LOITER << 24) | (PX4_AUTO << 16)
    answered = 0
    start = time.time()
    next_fast = next_slow = 0.0
    while time.time() - start < seconds:
        now = time.time()
        if now >= next_slow:
            next_slow = now + 0.5
            conn.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4,
                                    m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_SAFETY_ARMED,
                                    custom, m2.MAV_STATE_ACTIVE)
            conn.mav.home_position_send(int(home[0] * 1e7), int(home[1] * 1e7), int(home[2] * 1000),
                                        0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            conn.mav.gps_raw_int_send(boot_ns() // 1000, 3, int(home[0] * 1e7), int(home[1] * 1e7),
                                      int((home[2] + 30) * 1000), 80, 120, 0, 65535, 14)
            conn.mav.extended_sys_state_send(0, m2.MAV_LANDED_STATE_IN_AIR)
        if now >= next_fast:
            next_fast = now + 0.02
            ms = (boot_ns() // 1_000_000) & 0xFFFFFFFF
            conn.mav.attitude_quaternion_send(ms, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)
            conn.mav.global_position_int_send(ms, int(home[0] * 1e7), int(home[1] * 1e7),
                                              int((home[2] + 30) * 1000), 30000, 0, 0, 0, 0)
        msg = conn.recv_match(type="TIMESYNC", blocking=True, timeout=0.005)
        if msg is not None and msg.tc1 == 0:
            conn.mav.timesync_send(boot_ns(), msg.ts1)
            answered += 1
    print(json.dumps({"offset_ns": offset_ns, "drift_ppm": ppm, "timesync_answered": answered,
                      "monotonic_ns": time.monotonic_ns(), "boot_ns": boot_ns()}))
    return 0


def silent_autopilot(port, seconds):
    """Heartbeats only, until asked: then each requested message at its requested rate."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    ardupilot = os.environ.get("AUTOPILOT") == "ardupilot"
    key = os.environ.get("SIGNING_KEY")
    spoofer = None
    if key:
        # Signed both ways: what the bridge sends unsigned is rejected here too.
        conn.setup_signing(bytes.fromhex(key), sign_outgoing=True)
        spoofer = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    spoofs = 0
    autopilot = m2.MAV_AUTOPILOT_ARDUPILOTMEGA if ardupilot else m2.MAV_AUTOPILOT_PX4
    home = (47.397742, 8.545594, 488.0)
    custom = (PX4_LOITER << 24) | (PX4_AUTO << 16)

    def send(msg_id, t_ms):
        alt = int((home[2] + 30) * 1000)
        if msg_id == 31:
            conn.mav.attitude_quaternion_send(t_ms, 1, 0, 0, 0, 0, 0, 0)
        elif msg_id == 33:
            conn.mav.global_position_int_send(t_ms, int(home[0] * 1e7), int(home[1] * 1e7), alt, 30000, 0, 0, 0, 0)
        elif msg_id == 32:
            conn.mav.local_position_ned_send(t_ms, 0, 0, -30, 0, 0, 0)
        elif msg_id == 24:
            conn.mav.gps_raw_int_send(t_ms * 1000, 3, int(home[0] * 1e7), int(home[1] * 1e7), alt, 80, 120, 0,
                                      65535, 14)
        elif msg_id == 1:
            conn.mav.sys_status_send(0, 0, 0, 500, 15800, 100, 76, 0, 0, 0, 0, 0, 0)
        elif msg_id == 147:
            conn.mav.battery_status_send(0, 0, 0, 2500, [3950, 3950, 3950, 3950] + [65535] * 6, 100, -1, -1, 76)
        elif msg_id == 245:
            conn.mav.extended_sys_state_send(0, m2.MAV_LANDED_STATE_IN_AIR)
        elif msg_id == 242:
            conn.mav.home_position_send(int(home[0] * 1e7), int(home[1] * 1e7), int(home[2] * 1000),
                                        0, 0, 0, [1, 0, 0, 0], 0, 0, 0)

    streams = {}  # message id -> [interval s, next time]
    requests = []
    heartbeats = 0
    start = time.time()
    next_hb = 0.0
    while time.time() - start < seconds:
        now = time.time()
        if now >= next_hb:
            next_hb = now + 1.0
            heartbeats += 1
            if spoofer is not None:
                # An unsigned HOME_POSITION 5 km away from the autopilot's own socket (a
                # shared radio): only signing tells it from the autopilot's.
                fake = spoofer.home_position_encode(int(47.35e7), int(8.5e7), 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                conn.port.sendto(fake.pack(spoofer), conn.destination_addr)
                spoofs += 1
            conn.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, autopilot, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom,
                                    m2.MAV_STATE_STANDBY)
        t_ms = int((now - start) * 1000)
        for msg_id, s in streams.items():
            if now >= s[1]:
                s[1] = now + s[0]
                send(msg_id, t_ms)
        msg = conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.005)
        if msg is not None and msg.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
            requests.append({"id": int(msg.param1), "interval_us": msg.param2})
            if msg.param2 > 0:
                streams[int(msg.param1)] = [msg.param2 / 1e6, now]
            conn.mav.command_ack_send(msg.command, m2.MAV_RESULT_ACCEPTED)
    print(json.dumps({"requests": requests, "heartbeats": heartbeats, "spoofs": spoofs}))
    return 0


def intruder(port, seconds):
    """Speaks for the autopilot from the wrong address, and commands through the GCS port."""
    gcs_port = int(os.environ["GCS_PORT"])
    fake = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    custom = (0 << 24) | (PX4_OFFBOARD << 16)
    got = {"from_autopilot_port": {}, "from_gcs_port": 0, "sent": 0}
    start = time.time()
    next_send = 0.0
    while time.time() - start < seconds:
        now = time.time()
        if now >= next_send:
            next_send = now + 0.1
            fake.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4,
                                    m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_SAFETY_ARMED, custom,
                                    m2.MAV_STATE_ACTIVE)
            # A home 5 km away: every position would shift by it.
            fake.mav.home_position_send(int(47.35 * 1e7), int(8.5 * 1e7), 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            gcs.mav.command_long_send(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            got["sent"] += 3
        for conn, key in ((fake, "from_autopilot_port"), (gcs, "from_gcs_port")):
            msg = conn.recv_match(blocking=False)
            if msg is not None and msg.get_type() != "BAD_DATA":
                if key == "from_autopilot_port":
                    got[key][msg.get_type()] = got[key].get(msg.get_type(), 0) + 1
                else:
                    got[key] += 1
        time.sleep(0.002)
    print(json.dumps(got))
    return 0


if __name__ == "__main__":
    mode, port, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    modes = {"decode-sim": decode_sim, "vehicle": vehicle, "drifting-vehicle": drifting_vehicle,
             "silent-autopilot": silent_autopilot, "intruder": intruder}
    sys.exit(modes[mode](port, seconds))
