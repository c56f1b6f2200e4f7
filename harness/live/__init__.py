"""The live run: what happens while a trial runs (docs/design.md §2, §4, §5).

- ``session``: one suite run -- the bench it holds (``SuiteBench``, a context manager) and the trial
  loop (attempts, their judge, the start pose).
- ``runtime``: the control loop hosting both admittance controllers, its phases (move, hold, trial).
- ``scheduler``: the loop's clock -- absolute deadlines, the short spin, real-time priority.
- ``supervisor``: the safety checks made every cycle before anything is sent.
- ``iiwa_client``, ``crane_client``: the harness side of the UDP and CAN wires (emulator or real device).
- ``placement``: the control thread's CPU and priority, the other bench processes elsewhere.
- ``witness``, ``canary``: the bench-health witness (steal, run-queue wait, canary lateness).
- ``hardware``: the real bench's file and ``rcbench trials --dry-run``.
"""
