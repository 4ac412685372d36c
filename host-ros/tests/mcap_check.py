"""Reads an MCAP file written by vla-corrector-ros with Python `mcap` + `mcap-ros2-support` and with
`rosbags`, independently of the Rust code, and prints a JSON summary.

Every message is decoded by mcap-ros2-support (from the schema text in the file) and by rosbags (types
parsed from the same schema text), the two decodings are compared field by field, and rosbags'
re-serialization must equal the recorded bytes.

    python mcap_check.py FILE            # a finished file: the seeking reader (summary, footer)
    python mcap_check.py --stream FILE   # a possibly truncated file: records up to the first bad one
    python mcap_check.py --seek FILE...  # per file, what the seeking reader (make_reader) sees, or its error
"""

from __future__ import annotations

import json
import math
import struct
import sys
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema, Metadata
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

RULE = "=" * 80


def rosbags_types(schema: Schema) -> Any:
    text = schema.data.decode()
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    parts = text.split("\n" + RULE + "\n")
    types.update(get_types_from_msg(parts[0], schema.name))
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        assert head.startswith("MSG: "), head
        name = head[5:]
        pkg, _, base = name.partition("/")
        types.update(get_types_from_msg(body, f"{pkg}/msg/{base}"))
    store.register(types)
    return store


def same(a: Any, b: Any) -> bool:
    if isinstance(b, np.ndarray):
        a = np.asarray(a, dtype=b.dtype)
        return a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) or isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b) or (math.isnan(a) and math.isnan(b))
    if hasattr(b, "__dataclass_fields__"):
        return all(same(getattr(a, f), getattr(b, f)) for f in b.__dataclass_fields__ if f != "__msgtype__"
                   and not f.isupper())
    return bool(a == b)


def check(schema: Schema, channel: Channel, message: Message, decoders: dict, stores: dict, out: dict) -> None:
    assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg", (channel, schema)
    if schema.id not in decoders:
        decoders[schema.id] = DecoderFactory().decoder_for("cdr", schema)
        stores[schema.id] = rosbags_types(schema)
    via_mcap = decoders[schema.id](message.data)
    store = stores[schema.id]
    via_rosbags = store.deserialize_cdr(message.data, schema.name)
    assert same(via_mcap, via_rosbags), (schema.name, message.sequence)
    assert bytes(store.serialize_cdr(via_rosbags, schema.name)) == message.data, (schema.name, message.sequence)
    topic = out["topics"].setdefault(channel.topic, {"type": schema.name, "count": 0, "sequences": []})
    topic["count"] += 1
    topic["sequences"].append(message.sequence)
    if schema.name.endswith("/StepReport"):
        out["reports"].append({"step": via_mcap.step, "event": via_mcap.event, "state": via_mcap.state,
                               "score_bits": struct.unpack("<Q", struct.pack("<d", via_mcap.score))[0]})


def seek(path: str) -> dict[str, Any]:
    """What `make_reader` (the seeking reader: summary, indexes) reads in `path`: the summary's
    counts, each message's sequence number in the order of the chunk indexes, and how many
    messages mcap-ros2-support decodes; or the error it raises."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return {"error": "no summary or no statistics"}
            sequences = [m.sequence for _, _, m in reader.iter_messages(log_time_order=False)]
            decoded = sum(1 for _ in reader.iter_decoded_messages(log_time_order=False))
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            return {"error": None, "profile": reader.get_header().profile,
                    "statistics_messages": summary.statistics.message_count,
                    "chunks": len(summary.chunk_indexes), "sequences": sequences, "decoded": decoded,
                    "metadata": metadata}
    except Exception as e:  # what a user of make_reader would see
        return {"error": f"{type(e).__name__}: {e}"}


def main(argv: list[str]) -> int:
    if argv[1] == "--seek":
        print(json.dumps([seek(p) for p in argv[2:]]))
        return 0
    stream = argv[1] == "--stream"
    path = argv[-1]
    out: dict[str, Any] = {"topics": {}, "reports": [], "metadata": {}, "error": None, "profile": None}
    decoders: dict = {}
    stores: dict = {}
    with open(path, "rb") as f:
        if not stream:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            out["profile"] = reader.get_header().profile
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            out["statistics_messages"] = summary.statistics.message_count
            out["chunks"] = len(summary.chunk_indexes)
            out["compression"] = sorted({c.compression for c in summary.chunk_indexes})
            for m in reader.iter_metadata():
                out["metadata"][m.name] = dict(m.metadata)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                check(schema, channel, message, decoders, stores, out)
            # mcap-ros2-support's own entry point too.
            f.seek(0)
            out["decoded_by_mcap_ros2"] = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()])
                                              .iter_decoded_messages())
        else:
            schemas: dict[int, Schema] = {}
            channels: dict[int, Channel] = {}
            try:
                for record in StreamReader(f, emit_chunks=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Metadata):
                        out["metadata"][record.name] = dict(record.metadata)
                    elif isinstance(record, Message):
                        channel = channels[record.channel_id]
                        check(schemas[channel.schema_id], channel, record, decoders, stores, out)
            except Exception as e:  # the truncated end of a killed recording
                out["error"] = f"{type(e).__name__}: {e}"
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
