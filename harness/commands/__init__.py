"""The ``rcbench`` command line: ``cli`` parses and dispatches, one module per command.

``trials`` (the acceptance suite), ``analyze``, ``export``, ``emulate`` (the emulators' launcher),
``design`` and ``simulate`` (the paper's design maths and offline simulation).
"""
