#!/usr/bin/env python3
"""An independent reader of a `.rrd` (Rerun's own Python SDK, the version the Rust side
writes): prints JSON with, per entity, the rows logged and the component columns, and the
timelines, so a test can check what `sar rerun` wrote without our own code reading it."""
import json
import sys

import rerun
from rerun.experimental import RrdReader


def main() -> None:
    path = sys.argv[1]
    entities: dict[str, dict] = {}
    timelines: set[str] = set()
    for chunk in RrdReader(path).stream():
        e = entities.setdefault(chunk.entity_path, {"rows": 0, "components": set(), "static": False})
        e["rows"] += chunk.num_rows
        e["static"] = e["static"] or chunk.is_static
        timelines.update(chunk.timeline_names)
        batch = chunk.to_record_batch()
        for field in batch.schema:
            meta = field.metadata or {}
            component = meta.get(b"rerun:component") or meta.get(b"rerun.component")
            if component:
                e["components"].add(component.decode())
    print(
        json.dumps(
            {
                "rerun_version": rerun.__version__,
                "timelines": sorted(timelines),
                "entities": {
                    k.lstrip("/"): {**v, "components": sorted(v["components"])} for k, v in entities.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
