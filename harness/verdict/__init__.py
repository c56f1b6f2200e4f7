"""From a recording to a verdict, from the file alone (docs/design.md §6, §8).

- ``suite``: the trials, their parameters and criteria (kind, limit, source), loaded from TOML.
- ``analysis``: measures every criterion of a recording, judges each attempt PASS / FAIL / INVALID.
- ``report``: ``report.md``, ``report.html`` and ``junit.xml``.
- ``figures``: every figure (the paper's Fig. 7/9 layout, latency and wake-error histograms).
"""
