"""``rcbench export FILE.mcap [--csv DIR] [--parquet DIR] [--can FILE.{log,asc,blf}] [--topic T]``: a
recording out of MCAP, into the tools an engineer already has.

* ``--csv DIR``: one CSV per topic (``control.cycle.csv`` for ``/control/cycle``) plus ``topics.csv`` (topic,
  file, rows, schema).  Every table starts with ``log_time_ns`` (the message's MCAP log time: UTC
  nanoseconds) followed by the message's fields; units are in the column names (``force_N``, ``x_m``,
  ``t_ns`` = the monotonic stamp, ...), byte strings are hex (``data_hex``), nested JSON stays JSON text.
* ``--parquet DIR``: the same tables as Parquet files, and the same index as ``topics.parquet`` (needs
  ``pyarrow``: ``pip install 'rcbench[export]'``).
* ``--can FILE``: every CAN frame the harness sent and received (``/wire/can/tx``, ``/wire/can/rx``) through
  python-can's writer for the file's suffix: ``.log`` (candump -l / can-utils), ``.asc`` (Vector ASCII),
  ``.blf`` (Vector binary) — readable by ``can.LogReader``, ``python -m can.player``, candump-compatible
  tools and CANalyzer-style viewers.  Timestamps: the frame's UTC log time in seconds.
* ``--topic T`` (repeatable): only these topics, named as in the file (``/control/cycle``), without the
  leading ``/`` or as their file stem (``control.cycle``); a name the file does not have is an error.

Each fixed-layout topic is decoded with the ROS 1 schema stored in the file itself, so a recording made
before a layout changed (e.g. the crane DBC's signals) exports as it was written, and any flat ROS 1
message (``rcbench simulate``'s ``rcbench/SimSample``) is a table too.  A topic whose messages neither its
schema nor this rcbench's layout describes is left out with one warning naming it; a file cut off
mid-write exports what it holds, with a warning; a file that is not MCAP is one error line.

A recording into pandas, in Python::

    from rcbench.harness.commands.export import read_tables
    import pandas as pd
    tables = read_tables("trials.mcap")                      # topic -> {column: numpy array or list}
    cycle = pd.DataFrame(tables["/control/cycle"])
    cycle["time"] = pd.to_datetime(cycle["log_time_ns"], unit="ns", utc=True)
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rcbench.harness.recording import schema as rs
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

log = logging.getLogger("rcbench.harness.commands.export")

#: ROS 1 primitive types of a fixed size -> numpy type (little-endian, as ROS 1 serialises them)
_ROS1_NUMPY = {"bool": "u1", "int8": "i1", "byte": "i1", "uint8": "u1", "char": "u1", "int16": "<i2",
               "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8",
               "float32": "<f4", "float64": "<f8"}


def _ros1_fields(text: str) -> list[tuple[str, str]] | None:
    """The (type, name) fields of a ROS 1 message definition (constants and comments left out; the
    definitions of nested types after a ``===`` line are not needed by any layout this module decodes)."""
    fields = []
    for line in text.splitlines():
        if line.startswith("==="):
            break
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2:
            return None
        if "=" in line:                      # a constant: not on the wire
            continue
        fields.append((parts[0], parts[1]))
    return fields


def _file_layout(schema_encoding: str, schema_text: str) -> tuple[str, np.dtype | None]:
    """What a ROS 1 schema in the file says a message is: ("fixed", dtype) for fixed-size fields only,
    ("prefix", dtype) for fixed fields followed by ``uint8[] data``, ("raw", None) for rcbench's
    ``string key, uint8[] data``, or ("", None) if it is none of these."""
    if schema_encoding != "ros1msg":
        return "", None
    fields = _ros1_fields(schema_text)
    if not fields:
        return "", None
    if [t for t, _ in fields] == ["string", "uint8[]"]:
        return "raw", None
    kind = "fixed"
    if fields[-1][0] == "uint8[]":
        kind, fields = "prefix", fields[:-1]
    if not fields or not all(t in _ROS1_NUMPY for t, _ in fields) or len({n for _, n in fields}) != len(fields):
        return "", None
    return kind, np.dtype([(n, _ROS1_NUMPY[t]) for t, n in fields])


def _check_magic(path: Path) -> None:
    from rcbench.harness.recording.reader import MCAP_MAGIC, RecordingError

    if not path.is_file():
        raise FileNotFoundError(f"recording {'is not a file' if path.exists() else 'not found'}: {path}")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if len(head) < len(MCAP_MAGIC) or head != MCAP_MAGIC:
        why = "the file is empty" if not head else "no MCAP magic at the start"
        raise RecordingError(f"{path}: not an MCAP file ({why})")


class _Messages:
    """What the file holds: topic -> [(log_time_ns, payload)] in file order, each topic's schema (name,
    encoding, text) and message encoding, every channel's topic, and the reader's warnings."""

    def __init__(self) -> None:
        self.messages: dict[str, list] = {}
        self.schema: dict[str, tuple[str, str, str]] = {}
        self.encoding: dict[str, str] = {}
        self.topics: list[str] = []
        self.warnings: list[str] = []


def _read_messages(path: Path, wanted: Callable[[str], bool] | None) -> _Messages:
    """Every record in file order, with the plain ``mcap`` stream reader (no summary needed: a file cut
    off mid-write yields every message up to its last complete record or chunk, with a warning)."""
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    _check_magic(path)
    out = _Messages()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    keep: set[int] = set()
    complete = False
    size = path.stat().st_size
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=size)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    if record.channel_id in keep:
                        out.messages.setdefault(channels[record.channel_id].topic, []).append(
                            (record.log_time, record.data))
                elif isinstance(record, Channel):
                    if record.id not in channels:
                        channels[record.id] = record
                        if wanted is None or wanted(record.topic):
                            keep.add(record.id)
                        if record.topic not in out.topics:
                            out.topics.append(record.topic)
                        sch = schemas.get(record.schema_id)
                        out.schema[record.topic] = ((sch.name, sch.encoding, bytes(sch.data).decode(errors="replace"))
                                                    if sch is not None else ("", "", ""))
                        out.encoding[record.topic] = record.message_encoding
                elif isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, DataEnd):
                    complete = True          # the summary after it holds no messages
                    break
                elif isinstance(record, Footer):
                    complete = True
                    break
        except Exception as exc:       # cut off or corrupt from here on: keep what was read
            from mcap.exceptions import EndOfFile

            n = sum(len(v) for v in out.messages.values())
            detail = "" if isinstance(exc, EndOfFile) else f": {type(exc).__name__}: {exc}"
            out.warnings.append(f"{path}: recording is truncated (no MCAP footer; its last record is cut off or "
                                f"unreadable{detail}); exporting the {n} messages before it")
    if not complete and not out.warnings:
        out.warnings.append(f"{path}: recording is truncated (no MCAP footer); exporting what it holds")
    return out


def _fixed_table(dtype: np.dtype, log_t: np.ndarray, payloads: list[bytes]) -> Table:
    rows = np.frombuffer(b"".join(payloads), dtype)
    return {"log_time_ns": log_t, **{name: rows[name] for name in rows.dtype.names}}


def _prefix_table(dtype: np.dtype, log_t: np.ndarray, payloads: list[bytes]) -> Table:
    size = dtype.itemsize
    head = np.frombuffer(b"".join(p[:size] for p in payloads), dtype)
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


def _sizes_fit(kind: str, size: int, payloads: list[bytes]) -> bool:
    if kind == "fixed":
        return all(len(p) == size for p in payloads)
    return all(len(p) >= size + 4 and int.from_bytes(p[size:size + 4], "little") == len(p) - size - 4
               for p in payloads)


def _decode_topic(topic: str, schema: tuple[str, str, str], encoding: str, log_t: np.ndarray,
                  payloads: list[bytes]) -> tuple[Table | None, str | None, str | None]:
    """(table, None, None), or (None, reason, None) for a topic that is no table (protobuf), or
    (None, None, warning) for one whose messages cannot be decoded."""
    name, schema_encoding, text = schema
    # 1. what the file says: its own ROS 1 schema, if that describes every message
    kind, dtype = _file_layout(schema_encoding, text) if encoding == "ros1" else ("", None)
    if kind == "raw":
        return _raw_table(log_t, payloads), None, None
    if dtype is not None and _sizes_fit(kind, dtype.itemsize, payloads):
        return (_fixed_table if kind == "fixed" else _prefix_table)(dtype, log_t, payloads), None, None
    # 2. this rcbench's layout of the topic, if the file's messages have its size
    known = rs.TOPIC_BY_NAME.get(topic)
    if known is not None and known.schema_name != name:
        known = None
    layout = known.layout or known.prefix if known is not None else None
    if layout is not None:
        k = "fixed" if known.layout is not None else "prefix"
        if _sizes_fit(k, layout.size, payloads):
            return (_fixed_table if k == "fixed" else _prefix_table)(layout.numpy_dtype(), log_t, payloads), None, None
        sizes = sorted({len(p) for p in payloads})
        return None, None, (f"layout of this file's {topic} differs from this rcbench's ({layout.size}"
                            f"{'+' if k == 'prefix' else ''} bytes a message, the file's: "
                            f"{', '.join(map(str, sizes[:5]))}{', ...' if len(sizes) > 5 else ''}) and its "
                            f"schema does not describe them: not exported")
    if dtype is not None:
        return None, None, (f"messages of this file's {topic} do not have the size its schema {name} says "
                            f"({dtype.itemsize} bytes): not exported")
    if encoding == "json":
        return _json_table(log_t, payloads, name), None, None
    return None, f"schema {name or 'none'} is not a table", None


def read_tables(path: str | Path, topics: list[str] | None = None) -> dict[str, Table]:
    """Every topic of the file that is a table (column -> values), decoded with the layout the file's own
    schema gives (so a recording made by an older rcbench reads as it was written).  Topics that are no
    table (the protobuf scene topics, which Foxglove shows) are left out; a topic whose messages cannot be
    decoded is left out with a logged warning, as is the part of a truncated file after its last complete
    record.  A file that is not an MCAP recording raises :class:`~rcbench.harness.verdict.analysis.RecordingError`
    (a ``ValueError``); ``topics`` may be given with or without the leading ``/``."""
    tables, _, warnings, _ = _read(Path(path), topics)
    for w in warnings:
        log.warning(w)
    return tables


def _normalise_topics(wanted: list[str], available: list[str], path: Path) -> list[str]:
    """``--topic`` names as the file spells them: ``control/cycle`` or ``control.cycle`` for
    ``/control/cycle``; an unknown one is an error listing the file's topics."""
    out = []
    for t in wanted:
        match = next((a for a in available if t in (a, a.lstrip("/"), table_file_stem(a))), None)
        if match is None:
            raise ValueError(f"--topic {t}: no such topic in {path}; its topics: "
                             f"{', '.join(sorted(available)) or 'none'}")
        out.append(match)
    return out


def _read(path: Path, topics: list[str] | None, extra: tuple[str, ...] = ()
          ) -> tuple[dict[str, Table], dict[str, str], list[str], dict[str, str]]:
    """(tables, skipped topic -> why it is no table, warnings, topic -> schema name) of ``topics`` (None =
    every topic; each must be in the file) and of the ``extra`` topics the file has."""
    names = None if topics is None else [*topics, *extra]
    got = _read_messages(path, None if names is None else
                         (lambda topic: any(t in (topic, topic.lstrip("/"), table_file_stem(topic)) for t in names)))
    if topics is not None:
        _normalise_topics(topics, got.topics, path)      # an unknown name is an error
    tables: dict[str, Table] = {}
    skipped: dict[str, str] = {}
    warnings = list(got.warnings)
    for topic, items in got.messages.items():
        log_t = np.array([t for t, _ in items], np.int64)
        payloads = [bytes(p) for _, p in items]
        try:
            table, reason, warning = _decode_topic(topic, got.schema[topic], got.encoding[topic], log_t, payloads)
        except Exception as exc:          # one topic never stops the export
            table, reason, warning = None, None, f"{topic}: not exported: {type(exc).__name__}: {exc}"
        if table is not None:
            tables[topic] = table
        elif reason is not None:
            skipped[topic] = reason
        else:
            warnings.append(warning)
    return tables, skipped, warnings, {t: s[0] for t, s in got.schema.items()}


# --- writing -----------------------------------------------------------------------------------------

def _cell(v: Any) -> Any:
    if isinstance(v, (np.floating, float)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return "" if v is None else v


def _index(tables: dict[str, Table], files: list[Path], schemas: dict[str, str] | None) -> list[tuple]:
    return [(topic, path.name, len(tables[topic]["log_time_ns"]), (schemas or {}).get(topic, ""))
            for topic, path in zip(sorted(tables), files)]


INDEX_COLUMNS = ("topic", "file", "rows", "schema")


def write_csv(tables: dict[str, Table], out_dir: Path, schemas: dict[str, str] | None = None) -> list[Path]:
    """One CSV per topic and ``topics.csv`` (topic, file, rows, schema: the topic's MCAP schema name)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, table in sorted(tables.items()):
        path = out_dir / f"{table_file_stem(topic)}.csv"
        cols = list(table)
        columns = [table[c].tolist() if isinstance(table[c], np.ndarray) else table[c] for c in cols]
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows([[_cell(v) for v in row] for row in zip(*columns)])
        written.append(path)
    with open(out_dir / "topics.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(INDEX_COLUMNS)
        w.writerows(_index(tables, written, schemas))
    return written


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError("--parquet needs pyarrow: pip install 'rcbench[export]'") from None
    return pa, pq


def write_parquet(tables: dict[str, Table], out_dir: Path, schemas: dict[str, str] | None = None) -> list[Path]:
    """One Parquet file per topic and ``topics.parquet`` (topic, file, rows, schema), as ``write_csv``."""
    pa, pq = _pyarrow()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, table in sorted(tables.items()):
        path = out_dir / f"{table_file_stem(topic)}.parquet"
        pq.write_table(pa.table({c: v for c, v in table.items()}), path, compression="zstd")
        written.append(path)
    index = _index(tables, written, schemas)
    pq.write_table(pa.table({c: [row[k] for row in index] for k, c in enumerate(INDEX_COLUMNS)},
                            schema=pa.schema([(c, pa.int64() if c == "rows" else pa.string()) for c in INDEX_COLUMNS])),
                   out_dir / "topics.parquet")
    return written


def can_messages(tables: dict[str, Table], channel: str) -> list:
    """The recorded CAN frames as ``can.Message`` (UTC seconds), tx and rx merged in time order."""
    import can

    frames = []
    for topic in CAN_TOPICS:
        t = tables.get(topic)
        if t is None or "ident" not in t or "data_hex" not in t:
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


def check_output_folder(flag: str, path: Path | None) -> None:
    """An output folder: it, or its first existing ancestor, must be a folder (checked before any work;
    ``rcbench analyze`` checks its report folders with it too)."""
    if path is None:
        return
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"{flag}: {p} is a file; give a folder")
            return


def check_output_file(flag: str, path: Path | None) -> None:
    """An output file: not a folder, in a folder that is one (or will be)."""
    if path is None:
        return
    if path.is_dir():
        raise ValueError(f"{flag}: {path} is a folder; give a file name")
    check_output_folder(flag, path.parent)


def run(args: argparse.Namespace) -> int:
    if not (args.csv or args.parquet or args.can):
        raise ValueError("nothing to do: give --csv DIR, --parquet DIR and/or --can FILE")
    if args.can is not None and args.can.suffix.lower() not in CAN_SUFFIXES:
        raise ValueError(f"--can: unsupported suffix {args.can.suffix!r} (use one of {', '.join(CAN_SUFFIXES)})")
    check_output_folder("--csv", args.csv)
    check_output_folder("--parquet", args.parquet)
    check_output_file("--can", args.can)
    if args.parquet:
        _pyarrow()
    as_tables = bool(args.csv or args.parquet)
    if as_tables:
        # the tables asked for (every topic by default), and the CAN wire topics for --can
        tables, skipped, warnings, schemas = _read(args.file, args.topic, CAN_TOPICS if args.can else ())
    else:
        # --can alone: only the CAN wire topics are read
        tables, skipped, warnings, schemas = _read(args.file, [], CAN_TOPICS)
    selected = tables
    if args.topic is not None:
        names = set(_normalise_topics(args.topic, list(schemas), args.file))
        selected = {k: v for k, v in tables.items() if k in names}
        skipped = {k: v for k, v in skipped.items() if k in names}
    for w in warnings:
        print(f"rcbench export: warning: {w}", file=sys.stderr)
    if args.csv:
        files = write_csv(selected, args.csv, schemas)
        print(f"wrote {len(files)} CSV files to {args.csv}")
    if args.parquet:
        files = write_parquet(selected, args.parquet, schemas)
        print(f"wrote {len(files)} Parquet files to {args.parquet}")
    if args.can:
        n = write_can(tables, args.can, args.can_channel)
        print(f"wrote {n} CAN frames to {args.can}")
    if as_tables:
        for topic, reason in sorted(skipped.items()):
            print(f"not exported ({reason}): {topic}")
    return 0
