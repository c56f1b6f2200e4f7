"""The recording: one MCAP file per run, the engineer's data (docs/design.md §7).

- ``schema``: every topic -- name, schema, encoding -- in one table.
- ``recorder``: the control thread's cheap side and the writer process that owns the file.
- ``decode``: the decoded channels the writer makes beside the raw records.
- ``reader``: a file back into numpy arrays, its topics decoded in bulk (what the verdict reads).
- ``synthetic``: suite runs written through the real recorder, for tests and benchmarks.
- ``provenance``: the rcbench version and git revision a file or a report comes from.
"""
