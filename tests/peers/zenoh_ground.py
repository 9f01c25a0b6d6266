#!/usr/bin/env python3
"""A ground station written with Zenoh's own Python package, to check `sar-telemetry` from
outside our code: it listens (peer mode) where the vehicle connects, sends its heartbeat,
takes every sample under `sar/<vehicle>/**` until it has `--wait-events` live events, a
sample of `--wait-key` and a query answering `--wait-queried` events (or `--timeout`
passes; the heartbeat every 0.2 s paces the loop), then asks, as a late joiner would, for the
newest of every key and the events after `--since`, and sends each of `--commands` (a
query on `sar/<vehicle>/cmd/<name>?station=...`, answered with the outcome). Prints
"ready" once listening, then one JSON summary."""
import argparse
import json
import threading
import time

import zenoh


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", help="peer mode, listening here (the vehicle connects)")
    ap.add_argument("--config", help="a Zenoh configuration file instead (a client of a router)")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--station", default="ground1")
    ap.add_argument("--wait-events", type=int, default=0)
    ap.add_argument("--wait-key", default="")
    ap.add_argument("--wait-queried", type=int, default=0, help="events a query must answer")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--since", type=int, default=0)
    ap.add_argument("--heartbeat", type=int, default=1, help="0: send no heartbeat")
    ap.add_argument("--beat-s", type=float, default=0.2, help="the heartbeat's period (wall clock)")
    ap.add_argument("--commands", default="", help="comma-separated: hold,resume,return_home,land")
    ap.add_argument("--add-roi", default="", help="after the commands, add_roi with this JSON payload")
    ap.add_argument("--until-quiet", type=float, default=0.0,
                    help="after the waits, go on listening until no sample came for this long (s)")
    a = ap.parse_args()
    if a.config:
        conf = zenoh.Config.from_file(a.config)
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
        conf.insert_json5("scouting/multicast/enabled", "false")
    samples: dict[str, list] = {}
    encodings: dict[str, str] = {}
    arrivals: list = []  # events as they came, to see their order
    lock = threading.Lock()

    sizes: dict[str, int] = {}
    heads: dict[str, str] = {}
    last_sample = [time.monotonic()]

    def on_sample(s: "zenoh.Sample") -> None:
        key = str(s.key_expr)
        raw = s.payload.to_bytes()
        with lock:
            last_sample[0] = time.monotonic()
            sizes[key] = sizes.get(key, 0) + len(raw)
            text = raw.decode() if str(s.encoding).startswith("application/json") else ""
            if not text:
                heads[key] = raw[:4].hex()
            samples.setdefault(key, []).append((time.monotonic(), text))
            encodings[key] = str(s.encoding)
            if key.startswith(f"sar/{a.vehicle}/events/"):
                arrivals.append(json.loads(s.payload.to_bytes().decode()))

    try:
        session = zenoh.open(conf)
    except Exception as e:  # refused at the handshake (no certificate, a wrong password)
        print("ready", flush=True)
        print(json.dumps({"open_error": str(e)}), flush=True)
        return
    with session:
        sub = session.declare_subscriber(f"sar/{a.vehicle}/**", on_sample)
        hb = session.declare_publisher(f"sar/ground/{a.station}/heartbeat")
        print("ready", flush=True)
        end = time.monotonic() + a.timeout
        wait_key = f"sar/{a.vehicle}/{a.wait_key}"

        def queried() -> int:
            if not a.wait_queried:
                return 0
            replies = session.get(
                f"sar/{a.vehicle}/events/*?since={a.since}",
                timeout=2.0,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            return sum(1 for r in replies if r.ok is not None)

        def done() -> bool:
            with lock:
                live = len(arrivals) >= a.wait_events and (not a.wait_key or wait_key in samples)
            return live and queried() >= a.wait_queried

        while time.monotonic() < end and not done():
            if a.heartbeat:
                hb.put(json.dumps({"station": a.station}))
            time.sleep(a.beat_s)
        while a.until_quiet and time.monotonic() - last_sample[0] < a.until_quiet:
            if a.heartbeat:
                hb.put(json.dumps({"station": a.station}))
            time.sleep(0.2)
        commands = []
        asks = [(c, None) for c in a.commands.split(",") if c]
        if a.add_roi:
            asks.append(("add_roi", a.add_roi))
        for name, payload in asks:
            answers = []
            for r in session.get(f"sar/{a.vehicle}/cmd/{name}?station={a.station}", timeout=8.0, payload=payload):
                if r.ok is not None:
                    answers.append({"ok": json.loads(r.ok.payload.to_bytes().decode()),
                                    "encoding": str(r.ok.encoding)})
                else:
                    answers.append({"err": r.err.payload.to_bytes().decode()})
            commands.append({"name": name, "answers": answers})
        latest = {}
        for r in session.get(f"sar/{a.vehicle}/**", timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is not None and str(r.ok.encoding).startswith("application/json"):
                latest.setdefault(str(r.ok.key_expr), []).append(r.ok.payload.to_bytes().decode())
            elif r.ok is not None:
                latest.setdefault(str(r.ok.key_expr), []).append(json.dumps({"bytes": len(r.ok.payload.to_bytes())}))
        events = []
        # No consolidation: every reply, in the order it came (the order is the test's).
        for r in session.get(
            f"sar/{a.vehicle}/events/*?since={a.since}",
            timeout=5.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        ):
            if r.ok is not None:
                events.append(json.loads(r.ok.payload.to_bytes().decode()))
        sub.undeclare()
        with lock:
            times = {k: [t for t, _ in v] for k, v in samples.items()}
            live = list(arrivals)
        print(
            json.dumps(
                {
                    "counts": {k: len(v) for k, v in samples.items()},
                    "encodings": encodings,
                    "span_s": {k: (max(t) - min(t)) if t else 0 for k, t in times.items()},
                    "events_live": live,
                    "latest_keys": sorted(latest),
                    "latest": {k: json.loads(v[-1]) for k, v in latest.items()},
                    "events_queried": events,
                    "commands": commands,
                    "bytes": sizes,
                    "heads": heads,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
