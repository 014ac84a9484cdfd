"""Framing the records of a decompressed MCAP chunk in bounded time: one compiled pass over the bytes.

A chunk holds Schema (0x03), Channel (0x04) and Message (0x05) records (MCAP spec), each opcode u8,
length u64, body. Walking them one by one in Python costs about a microsecond a record, so a hostile
chunk of 9-byte records (a zero-filled one) or of 31-byte empty messages (a record storm) took tens of
seconds for 60 MiB; :func:`walk` does it in one numba pass (two: count, then fill) and stops at the first
record that cannot be in a chunk. Opcodes from 0x80 (user records) are skipped, as the spec allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from svfdi_stream.config import JIT

OK, BAD_OPCODE, SHORT_MESSAGE, TOO_MANY_DEFINITIONS = 0, 1, 2, 3
_MSG_HEAD = 22


@dataclass
class Framed:
    """Where the records of a chunk are.

    ``stop``: where the walk ended (the end of the data when it is complete, else the start of a record
    that runs past the end or, with ``status`` not OK, of the record at fault). Messages: positions of
    their records, body lengths, channel ids, log times. Definitions (schemas and channels): positions.
    """

    status: int
    stop: int
    msg_pos: np.ndarray
    msg_len: np.ndarray
    cid: np.ndarray
    log_time: np.ndarray
    def_pos: np.ndarray


@njit(**JIT)
def _u64(data, at):
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(data[at + k]) << np.uint64(8 * k)
    return v


@njit(**JIT)
def _count(data, max_defs):
    n = data.shape[0]
    pos = 0
    n_msg = 0
    n_def = 0
    status = OK
    while pos + 9 <= n:
        op = data[pos]
        ln = _u64(data, pos + 1)
        if ln > np.uint64(n - pos - 9):
            break
        if op == 0x05:
            if ln < np.uint64(_MSG_HEAD):
                status = SHORT_MESSAGE
                break
            n_msg += 1
        elif op == 0x03 or op == 0x04:
            n_def += 1
            if n_def > max_defs:
                status = TOO_MANY_DEFINITIONS
                break
        elif op < 0x80:
            status = BAD_OPCODE
            break
        pos += 9 + np.int64(ln)
    return status, pos, n_msg, min(n_def, max_defs)


@njit(**JIT)
def _fill(data, stop, n_msg, n_def):
    msg_pos = np.empty(n_msg, np.int64)
    msg_len = np.empty(n_msg, np.int64)
    cid = np.empty(n_msg, np.uint16)
    log_time = np.empty(n_msg, np.int64)
    def_pos = np.empty(n_def, np.int64)
    pos = 0
    i = 0
    j = 0
    while pos < stop:
        op = data[pos]
        ln = np.int64(_u64(data, pos + 1))
        if op == 0x05:
            msg_pos[i] = pos
            msg_len[i] = ln
            cid[i] = np.uint16(data[pos + 9]) | (np.uint16(data[pos + 10]) << np.uint16(8))
            log_time[i] = np.int64(_u64(data, pos + 15))
            i += 1
        elif (op == 0x03 or op == 0x04) and j < n_def:
            def_pos[j] = pos
            j += 1
        pos += 9 + ln
    return msg_pos, msg_len, cid, log_time, def_pos


def walk(data: bytes, max_definitions: int) -> Framed:
    """Frame the records of ``data`` (a decompressed chunk); see :class:`Framed`."""
    raw = np.frombuffer(data, np.uint8)
    status, stop, n_msg, n_def = _count(raw, max_definitions)
    msg_pos, msg_len, cid, log_time, def_pos = _fill(raw, stop, n_msg, n_def)
    return Framed(int(status), int(stop), msg_pos, msg_len, cid, log_time, def_pos)
