"""Test helper: the samples of a backplane payload.  The emulators send their recorded telemetry in
batches (:class:`rcbench.protocols.backplane.SampleBatch`); a test that collects a key gets each
sample as its own payload, as the recorder does."""

from __future__ import annotations

from rcbench.harness.recording import schema as rs
def split_samples(bench: str, key: str, payload: bytes) -> list[bytes]:
    layout = rs.TOPIC_BY_NAME[rs.topic_for_key(bench, key)].sample_layout
    return (layout.split(payload) if layout is not None else None) or [payload]


def world_command(bench: str, base_port: int) -> list[str]:
    """``python -m`` arguments of the world process on a bench: the devices' physics."""
    return ["rcbench.emulators.world", "--bench", bench, "--base-port", str(base_port)]
