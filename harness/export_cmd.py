"""``rcbench export FILE.mcap [--csv DIR] [--parquet DIR] [--can FILE.{log,asc,blf}]``: a recording out of
MCAP, into the tools an engineer already has.

* ``--csv DIR``: one CSV per topic (``control.cycle.csv`` for ``/control/cycle``) plus ``topics.csv`` (topic,
  file, rows, schema).  Every table starts with ``log_time_ns`` (the message's MCAP log time: UTC
  nanoseconds) followed by the message's fields; units are in the column names (``force_N``, ``x_m``,
  ``t_ns`` = the monotonic stamp, ...), byte strings are hex (``data_hex``), nested JSON stays JSON text.
* ``--parquet DIR``: the same tables as Parquet files (needs ``pyarrow``: ``pip install 'rcbench[export]'``).
* ``--can FILE``: every CAN frame the harness sent and received (``/wire/can/tx``, ``/wire/can/rx``) through
  python-can's writer for the file's suffix: ``.log`` (candump -l / can-utils), ``.asc`` (Vector ASCII),
  ``.blf`` (Vector binary) — readable by ``can.LogReader``, ``python -m can.player``, candump-compatible
  tools and CANalyzer-style viewers.  Timestamps: the frame's UTC log time in seconds.

A recording into pandas, in Python::

    from rcbench.harness.export_cmd import read_tables
    import pandas as pd
    tables = read_tables("trials.mcap")                      # topic -> {column: numpy array or list}
    cycle = pd.DataFrame(tables["/control/cycle"])
    cycle["time"] = pd.to_datetime(cycle["log_time_ns"], unit="ns", utc=True)
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.harness import recording_schema as rs

CAN_SUFFIXES = (".log", ".asc", ".blf")
CAN_TOPICS = ("/wire/can/tx", "/wire/can/rx")
Table = dict[str, Any]          # column -> numpy array (fixed fields) or list


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE.mcap", help="an rcbench recording")
    parser.add_argument("--csv", type=Path, metavar="DIR", help="write one CSV per topic into DIR")
    parser.add_argument("--parquet", type=Path, metavar="DIR", help="write one Parquet file per topic (pyarrow)")
    parser.add_argument("--can", type=Path, metavar="FILE", help="write the CAN frames to FILE.log, .asc or .blf")
    parser.add_argument("--can-channel", default="can0", help="channel name written into the CAN log (can0)")
    parser.add_argument("--topic", action="append", default=None,
                        help="export only this topic (repeatable; default every topic)")


def table_file_stem(topic: str) -> str:
    return topic.strip("/").replace("/", ".") or "root"


# --- reading -----------------------------------------------------------------------------------------

def _read_messages(path: Path, topics: set[str] | None) -> tuple[dict[str, list], dict[str, str]]:
    """topic -> [(log_time_ns, payload)], and topic -> schema name, in file order."""
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    schemas: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=None if topics is None else list(topics),
                                                             log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
            schemas[channel.topic] = schema.name if schema is not None else ""
    return out, schemas


def _fixed_table(layout, log_t: np.ndarray, payloads: list[bytes]) -> Table:
    rows = np.frombuffer(b"".join(payloads), layout.numpy_dtype())
    return {"log_time_ns": log_t, **{name: rows[name] for name in rows.dtype.names}}


def _prefix_table(layout, log_t: np.ndarray, payloads: list[bytes]) -> Table:
    size = layout.size
    head = np.frombuffer(b"".join(p[:size] for p in payloads), layout.numpy_dtype())
    data = [p[size + 4:].hex() for p in payloads]
    return {"log_time_ns": log_t, **{name: head[name] for name in head.dtype.names}, "data_hex": data}


def _raw_table(log_t: np.ndarray, payloads: list[bytes]) -> Table:
    keys, data = [], []
    for p in payloads:
        (n,) = np.frombuffer(p[:4], "<u4")
        keys.append(p[4:4 + n].decode(errors="replace"))
        data.append(p[8 + n:].hex())
    return {"log_time_ns": log_t, "key": keys, "data_hex": data}


def _json_table(log_t: np.ndarray, payloads: list[bytes], schema: str) -> Table:
    docs = [json.loads(p) for p in payloads]
    if schema == "foxglove.Log":
        levels = {v: k.upper() for k, v in rs.LOG_LEVELS.items() if k != "warn"}
        return {"log_time_ns": log_t,
                "timestamp_ns": np.array([d["timestamp"]["sec"] * 1_000_000_000 + d["timestamp"]["nsec"]
                                          for d in docs], np.int64),
                "level": np.array([d.get("level", 0) for d in docs], np.int64),
                "level_name": [levels.get(d.get("level", 0), "UNKNOWN") for d in docs],
                "name": [d.get("name", "") for d in docs], "message": [d.get("message", "") for d in docs]}
    columns: list[str] = []
    for d in docs:
        columns += [k for k in (d if isinstance(d, dict) else {"value": d}) if k not in columns]
    table: Table = {"log_time_ns": log_t}
    for col in columns:
        values = []
        for d in docs:
            v = (d if isinstance(d, dict) else {"value": d}).get(col)
            values.append(json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else v)
        table[col] = values
    return table


def read_tables(path: str | Path, topics: list[str] | None = None) -> dict[str, Table]:
    """Every topic rcbench knows how to decode, as a table (column -> values).  Topics in a schema this
    module cannot decode (e.g. the protobuf scene topics, which Foxglove shows) are left out."""
    tables, _ = _read(Path(path), topics)
    return tables


def _read(path: Path, topics: list[str] | None) -> tuple[dict[str, Table], dict[str, str]]:
    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    messages, schemas = _read_messages(path, None if topics is None else set(topics))
    tables: dict[str, Table] = {}
    skipped: dict[str, str] = {}
    for topic, items in messages.items():
        log_t = np.array([t for t, _ in items], np.int64)
        payloads = [bytes(p) for _, p in items]
        known = rs.TOPIC_BY_NAME.get(topic)
        schema = schemas[topic]
        if known is not None and known.schema_name != schema:
            known = None
        if known is not None and known.layout is not None:
            tables[topic] = _fixed_table(known.layout, log_t, payloads)
        elif known is not None and known.prefix is not None:
            tables[topic] = _prefix_table(known.prefix, log_t, payloads)
        elif known is not None and known.schema_name == "rcbench/RawSample":
            tables[topic] = _raw_table(log_t, payloads)
        elif known is not None and known.message_encoding == "json":
            tables[topic] = _json_table(log_t, payloads, schema)
        else:
            skipped[topic] = schema
    return tables, skipped


# --- writing -----------------------------------------------------------------------------------------

def _cell(v: Any) -> Any:
    if isinstance(v, (np.floating, float)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return "" if v is None else v


def write_csv(tables: dict[str, Table], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    index = []
    for topic, table in sorted(tables.items()):
        path = out_dir / f"{table_file_stem(topic)}.csv"
        cols = list(table)
        columns = [table[c].tolist() if isinstance(table[c], np.ndarray) else table[c] for c in cols]
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows([[_cell(v) for v in row] for row in zip(*columns)])
        written.append(path)
        index.append((topic, path.name, len(table["log_time_ns"])))
    with open(out_dir / "topics.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["topic", "file", "rows"])
        w.writerows(index)
    return written


def write_parquet(tables: dict[str, Table], out_dir: Path) -> list[Path]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError("--parquet needs pyarrow: pip install 'rcbench[export]'") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, table in sorted(tables.items()):
        path = out_dir / f"{table_file_stem(topic)}.parquet"
        pq.write_table(pa.table({c: v for c, v in table.items()}), path, compression="zstd")
        written.append(path)
    return written


def can_messages(tables: dict[str, Table], channel: str) -> list:
    """The recorded CAN frames as ``can.Message`` (UTC seconds), tx and rx merged in time order."""
    import can

    frames = []
    for topic in CAN_TOPICS:
        t = tables.get(topic)
        if t is None:
            continue
        rx = topic.endswith("/rx")
        for log_ns, ident, data in zip(t["log_time_ns"].tolist(), t["ident"].tolist(), t["data_hex"]):
            frames.append((log_ns, rx, can.Message(timestamp=log_ns / 1e9, arbitration_id=ident,
                                                   is_extended_id=ident > 0x7FF, data=bytes.fromhex(data),
                                                   is_rx=rx, channel=channel)))
    frames.sort(key=lambda f: (f[0], f[1]))
    return [m for _, _, m in frames]


def write_can(tables: dict[str, Table], path: Path, channel: str = "can0") -> int:
    import can

    if path.suffix.lower() not in CAN_SUFFIXES:
        raise ValueError(f"--can: unsupported suffix {path.suffix!r} (use one of {', '.join(CAN_SUFFIXES)})")
    path.parent.mkdir(parents=True, exist_ok=True)
    messages = can_messages(tables, channel)
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)
    return len(messages)


def run(args: argparse.Namespace) -> int:
    if not (args.csv or args.parquet or args.can):
        raise ValueError("nothing to do: give --csv DIR, --parquet DIR and/or --can FILE")
    if args.can is not None and args.can.suffix.lower() not in CAN_SUFFIXES:
        raise ValueError(f"--can: unsupported suffix {args.can.suffix!r} (use one of {', '.join(CAN_SUFFIXES)})")
    topics = args.topic
    if args.can is not None and topics is not None:
        topics = [*topics, *CAN_TOPICS]
    tables, skipped = _read(args.file, topics)
    if args.csv:
        files = write_csv({k: v for k, v in tables.items() if args.topic is None or k in args.topic}, args.csv)
        print(f"wrote {len(files)} CSV files to {args.csv}")
    if args.parquet:
        files = write_parquet({k: v for k, v in tables.items() if args.topic is None or k in args.topic},
                              args.parquet)
        print(f"wrote {len(files)} Parquet files to {args.parquet}")
    if args.can:
        n = write_can(tables, args.can, args.can_channel)
        print(f"wrote {n} CAN frames to {args.can}")
    for topic, schema in sorted(skipped.items()):
        print(f"not exported (schema {schema or 'none'} is not a table): {topic}")
    return 0
