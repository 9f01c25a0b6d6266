"""An independent reader of our recordings: the `mcap` package (Foxglove's Python reader)
reads every message of every channel; every JSON message is checked against its
channel's JSON Schema with `jsonschema`. Prints one JSON object with the counts.

A file that was never closed (no summary: the recorder was killed) is read from the
start up to where it ends, and `truncated` says what stopped the reader.

Usage: mcap_check.py FILE
"""

import json
import sys

import jsonschema
from mcap.reader import NonSeekingReader, make_reader


def main(path):
    counts, schemas, encodings, invalid, metadata = {}, {}, {}, [], {}
    validators = {}
    truncated = None

    def read(schema, channel, message):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        encodings[channel.topic] = channel.message_encoding
        if schema is None:
            return
        schemas[channel.topic] = schema.name
        if channel.message_encoding == "json" and schema.encoding == "jsonschema":
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            for e in validators[schema.id].iter_errors(json.loads(message.data)):
                invalid.append(f"{channel.topic}: {e.message}")

    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # no footer: a file cut short
            summary = None
    with open(path, "rb") as f:
        reader = make_reader(f) if summary else NonSeekingReader(f)
        try:
            # In file order: sorting by log time would first read to the end (and lose all).
            for item in reader.iter_messages(log_time_order=False):
                read(*item)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()} if summary else {}
        except Exception as e:  # the end of a file cut short
            truncated = repr(e)
    print(
        json.dumps(
            {
                "counts": counts,
                "schemas": schemas,
                "encodings": encodings,
                "invalid": invalid[:20],
                "invalid_count": len(invalid),
                "summary_messages": summary.statistics.message_count if summary and summary.statistics else None,
                "format_version": metadata.get("sar", {}).get("format_version"),
                "truncated": truncated,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
