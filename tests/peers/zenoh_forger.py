#!/usr/bin/env python3
"""Checks the router's access control with Zenoh's own Python package: a listening station
(`--listener CONFIG`) subscribes to everything; a forging one (`--forger CONFIG`) puts
`{"forged": true}` on each of `--keys`, then its own heartbeat
(`sar/ground/<--user>/heartbeat`) as a marker. The listener waits for the marker (the
forger's samples before it have been routed by then) and prints one JSON line: how many
forged samples reached it, on which keys, and whether the marker came."""
import argparse
import json
import threading
import time

import zenoh


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listener", required=True)
    ap.add_argument("--forger", required=True)
    ap.add_argument("--user", required=True, help="the forger's user name (its heartbeat key)")
    ap.add_argument("--keys", required=True, help="comma-separated keys to forge")
    ap.add_argument("--timeout", type=float, default=15.0)
    a = ap.parse_args()
    seen: dict[str, int] = {}
    marker = threading.Event()
    marker_key = f"sar/ground/{a.user}/heartbeat"

    def on_sample(s: "zenoh.Sample") -> None:
        key = str(s.key_expr)
        text = s.payload.to_bytes().decode(errors="replace")
        if "forged" in text:
            seen[key] = seen.get(key, 0) + 1
        if key == marker_key and "marker" in text:
            marker.set()

    with zenoh.open(zenoh.Config.from_file(a.listener)) as listener:
        listener.declare_subscriber("sar/**", on_sample)
        with zenoh.open(zenoh.Config.from_file(a.forger)) as forger:
            end = time.monotonic() + a.timeout
            # Until the marker is routed (the listener's subscription may take a moment to
            # reach the router): each round forges every key again, then beats.
            while not marker.is_set() and time.monotonic() < end:
                for k in a.keys.split(","):
                    forger.put(k, json.dumps({"forged": True}), encoding=zenoh.Encoding.APPLICATION_JSON)
                forger.put(marker_key, json.dumps({"station": a.user, "marker": True}))
                marker.wait(0.5)
            # What was sent before the marker has been routed: one more moment for stragglers.
            time.sleep(0.2)
    print(json.dumps({"forged_seen": seen, "marker_seen": marker.is_set()}), flush=True)


if __name__ == "__main__":
    main()
