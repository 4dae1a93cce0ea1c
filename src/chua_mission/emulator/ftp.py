"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) answered by a vehicle that has no files.

Spec: MAVLink's FTP protocol. The emulated vehicle has no file system, but it
answers every request at once so that a client (MAVSDK's component-metadata or parameter
download, MAVProxy's ``ftp``) falls back immediately instead of waiting for its timeout:

- None (0) and ResetSessions (2): ACK (128) ("None: ignored, always ACKed"; no sessions exist);
- requests that name a path (ListDirectory 3, OpenFileRO 4, CreateFile 6, RemoveFile 8,
  CreateDirectory 9, RemoveDirectory 10, OpenFileWO 11, Rename 13, CalcFileCRC32 14): NAK (129)
  with MAV_FTP_ERR_FILENOTFOUND (10);
- requests on a session (TerminateSession 1, ReadFile 5, WriteFile 7, TruncateFile 12,
  BurstReadFile 15): NAK with MAV_FTP_ERR_INVALIDSESSION (4);
- any other opcode: NAK with MAV_FTP_ERR_UNKNOWNCOMMAND (7).

Payload (251 bytes): seq_number u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32, data[239]. The response carries seq_number + 1, the
request's session and offset, req_opcode = the request's opcode; a NAK's data[0] is the error
code (size 1). A repeated request (same seq_number) gets the same response, as the spec asks.
"""

from __future__ import annotations

import struct

PAYLOAD_LEN = 251
_HEADER = struct.Struct("<HBBBBBBI")  # seq_number, session, opcode, size, req_opcode,
# burst_complete, padding, offset
ACK, NAK = 128, 129
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10
_PATH_OPS = {3, 4, 6, 8, 9, 10, 11, 13, 14}
_SESSION_OPS = {1, 5, 7, 12, 15}


def ftp_reply(payload: bytes | list[int]) -> bytes | None:
    """The 251-byte response payload to a request payload, or None for a response (opcode
    >= 128: not a request) or a payload too short to hold the header."""
    data = bytes(payload)
    if len(data) < _HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, offset = _HEADER.unpack_from(data)
    if opcode >= ACK:
        return None
    if opcode in (0, 2):
        code, error = ACK, None
    elif opcode in _PATH_OPS:
        code, error = NAK, ERR_FILE_NOT_FOUND
    elif opcode in _SESSION_OPS:
        code, error = NAK, ERR_INVALID_SESSION
    else:
        code, error = NAK, ERR_UNKNOWN_COMMAND
    body = b"" if error is None else bytes((error,))
    out = _HEADER.pack((seq + 1) & 0xFFFF, session, code, len(body), opcode, 0, 0, offset) + body
    return out.ljust(PAYLOAD_LEN, b"\x00")
