"""Reference CRC for the crane tests, written independently of protocols/crane.py."""


def ref_crc8(data: bytes) -> int:
    """Bitwise CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def sealed(body7: bytes) -> bytes:
    """Seven payload bytes plus their CRC in byte 7."""
    assert len(body7) == 7
    return body7 + bytes([ref_crc8(body7)])
