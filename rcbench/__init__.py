"""rcbench: the robot–crane collaboration bench.

The package is assembled from the repository's top-level folders:
``rcbench.controllers`` (pure control and design maths), ``rcbench.protocols``
(wire codecs, the CAN DBC, the Zenoh key layout), ``rcbench.emulators`` (iiwa,
crane PLC, plant processes) and ``rcbench.harness`` (trials, recorder,
supervisor, analysis, report, CLI).
"""

__version__ = "0.1.0"
