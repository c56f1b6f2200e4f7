"""The harness: everything that runs a trial, records it and judges it (docs/design.md §2.1).

Four rooms, each with a map of its modules in its ``__init__``:

- :mod:`rcbench.harness.live` -- the run: the control loop and its clock, the safety supervisor, the
  robot and crane clients, CPU placement, the bench-health witness, the real bench's file and dry run.
- :mod:`rcbench.harness.recording` -- the MCAP file: its topics and schemas, the recorder and its writer
  process, the decoded channels, synthetic recordings for tests and benchmarks, provenance.
- :mod:`rcbench.harness.verdict` -- from a file to a verdict: the suite and its criteria, the analysis,
  the report and every figure.
- :mod:`rcbench.harness.commands` -- the ``rcbench`` command line, one module per command.

The suites (``suites/``) and the example bench file (``benches/``) are package data of this folder.
"""
