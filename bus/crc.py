"""CRC-8 SAE J1850 over a frame's id and payload (the end-to-end check of the
DBC's ``CRC8`` signals, as in AUTOSAR E2E profile 1's data id)."""

from __future__ import annotations

from collections.abc import Callable


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: The lookup table of CRC-8 SAE J1850 (polynomial 0x1D), for loops that run it inline.
CRC8_J1850_TABLE = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in bytes(data):
        crc = CRC8_J1850_TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(frame_id: int, payload_without_crc: bytes | bytearray) -> int:
    """The checksum carried by control-path frames (see module docstring)."""
    return crc8_sae_j1850(frame_id.to_bytes(2, "big") + bytes(payload_without_crc))


def _xor8(data: bytes | bytearray) -> int:
    out = 0
    for byte in data:
        out ^= byte
    return out


#: Checksums a deployment can declare for a signal of a command message (config
#: ``[signals.extras]``, ``"checksum:<kind>"``): kind -> f(frame id, the payload
#: without the checksum byte) -> the byte. ``crc8_j1850``: CRC-8/SAE-J1850 of the
#: payload; ``crc8_j1850_id``: the same with the 11-bit id first (as twinrig's own
#: ``CRC8``); ``xor8``: XOR of the bytes; ``sum8``: their sum modulo 256.
CHECKSUMS: dict[str, Callable[[int, bytes], int]] = {
    "crc8_j1850": lambda _frame_id, data: crc8_sae_j1850(data),
    "crc8_j1850_id": frame_crc,
    "xor8": lambda _frame_id, data: _xor8(data),
    "sum8": lambda _frame_id, data: sum(data) & 0xFF,
}
