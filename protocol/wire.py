"""The wire format: a Message as bytes that any Troupe process, on any host, can check and decode.

A message is a fixed little-endian header, the sender's name, a msgpack body and a CRC-32 trailer:

    magic        4 bytes   b"\\x89TRP"
    version      u16       PROTOCOL_VERSION
    type         u16       MessageType id
    priority     i16
    seq          u64
    sender_len   u16
    body_len     u64
    sender       sender_len bytes, utf-8
    body         body_len bytes, msgpack of the payload
    crc32        u32 over every byte before it

Magic and version open the message in every version, so that any two versions recognise a mismatch as one.
The checksum is there because a flipped bit inside an array would otherwise decode to a valid, wrong tile.
numpy arrays travel as a msgpack extension holding the dtype string, the shape and the raw C-order buffer; only
numeric and bool dtypes are accepted, so decoding builds nothing but plain values and arrays — it never runs code.
"""
from __future__ import annotations

import re
import struct
import zlib

import msgpack
import numpy as np

from .messages import Message, MessageType

PROTOCOL_VERSION = 3  # 2: COMPILING; 3: rasterizer owners (OWNERSHIP, TILE_DONE, REGION; SCENE's "owners")
MAGIC = b"\x89TRP"  # the high first byte fails fast on text and on 7-bit-clean transports
HEADER = struct.Struct("<4sHHhQHQ")
CHECKSUM = struct.Struct("<I")
_MAGIC_AND_VERSION = struct.Struct("<4sH")

NDARRAY_EXT = 1
_ARRAY_KINDS = "biufc"
_ARRAY_DTYPE = re.compile(rb"[<>|][biufc][0-9]{1,2}")
_MAX_DIMS = 32  # numpy's own limit


class WireError(ValueError):
    """Bytes that are not a valid Troupe message, or a payload that cannot be encoded.

    `sender` is the name in the message's header when it could be read, else None.
    """

    def __init__(self, reason: str, sender: str | None = None) -> None:
        super().__init__(reason)
        self.sender = sender


def encode(msg: Message) -> bytes:
    """The bytes of `msg`. Raises WireError for a payload outside the plain values and numeric arrays that
    Message allows (dict keys must be str, int or bytes; tuples arrive as lists), or out-of-range header fields."""
    try:
        sender = msg.sender.encode("utf-8")
    except (AttributeError, UnicodeEncodeError) as err:
        raise WireError(f"cannot encode sender {msg.sender!r}: {err}") from None
    if len(sender) > 0xFFFF:
        raise WireError(f"sender name is {len(sender)} bytes long; at most 65535 fit")
    if not -0x8000 <= msg.priority <= 0x7FFF:
        raise WireError(f"priority {msg.priority} of a {msg.type.name} from {msg.sender} is outside i16")
    if not 0 <= msg.seq < 1 << 64:
        raise WireError(f"sequence number {msg.seq} of a {msg.type.name} from {msg.sender} is outside u64")
    try:
        body = msgpack.packb(msg.payload, default=_pack_extension, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as err:
        raise WireError(f"cannot encode the payload of a {msg.type.name} from {msg.sender}: {err}") from None
    try:
        header = HEADER.pack(MAGIC, PROTOCOL_VERSION, msg.type, msg.priority, msg.seq, len(sender), len(body))
    except struct.error as err:
        raise WireError(f"cannot encode the header of a {msg.type.name} from {msg.sender}: {err}") from None
    prefix = header + sender
    checksum = zlib.crc32(body, zlib.crc32(prefix))  # incremental: the body is not copied one extra time
    return b"".join((prefix, body, CHECKSUM.pack(checksum)))


def decode(data: bytes | bytearray | memoryview) -> Message:
    """The Message in `data`. Raises WireError, and nothing else, for anything that is not one intact message of
    this protocol version; its text says what was wrong and, where the header shows it, who sent it."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"expected the bytes of a message, got {type(data).__name__}")
    try:
        view = memoryview(data).cast("B")
    except TypeError as err:
        raise WireError(f"expected a flat buffer of bytes: {err}") from None
    size = len(view)
    opening = bytes(view[: len(MAGIC)])
    if opening != MAGIC[: len(opening)]:
        raise WireError(_foreign(view))
    if size >= _MAGIC_AND_VERSION.size:
        version = _MAGIC_AND_VERSION.unpack_from(view)[1]
        if version != PROTOCOL_VERSION:
            # The sender is read with this version's layout: right while versions keep the header, else a guess.
            sender = _unverified_sender(view)
            raise WireError(
                f"protocol version {version} from {sender or 'an unknown sender'}, this side speaks {PROTOCOL_VERSION}",
                sender,
            )
    if size < HEADER.size + CHECKSUM.size:
        raise WireError(f"truncated message: {size} bytes, less than the {HEADER.size + CHECKSUM.size} of an empty one")

    _, _, type_id, priority, seq, sender_len, body_len = HEADER.unpack_from(view)
    hint = _unverified_sender(view)
    sender_from = f" from {hint}" if hint else ""
    expected = HEADER.size + sender_len + body_len + CHECKSUM.size
    if size < expected:
        raise WireError(f"truncated message{sender_from}: {size} bytes, its header says {expected}", hint)
    if size > expected:
        raise WireError(
            f"stray bytes after the end of a message{sender_from}: {size} bytes, its header says {expected}", hint
        )
    (checksum,) = CHECKSUM.unpack_from(view, size - CHECKSUM.size)
    if zlib.crc32(view[: size - CHECKSUM.size]) != checksum:
        raise WireError(f"checksum mismatch in a message{sender_from}: corrupted in transit", hint)

    sender_end = HEADER.size + sender_len
    try:
        sender = str(view[HEADER.size : sender_end], "utf-8")
    except UnicodeDecodeError:
        raise WireError("the sender's name is not valid utf-8") from None
    try:
        msg_type = MessageType(type_id)
    except ValueError:
        raise WireError(f"unknown message type id {type_id} from {sender}", sender) from None
    try:
        payload = msgpack.unpackb(
            view[sender_end : sender_end + body_len], ext_hook=_unpack_extension, raw=False, strict_map_key=False
        )
    except Exception as err:  # whatever msgpack or our hook found wrong, the caller sees one error type
        raise WireError(f"malformed payload in a {msg_type.name} from {sender}: {err}", sender) from None
    return Message(msg_type, sender, payload, seq, priority)


def _pack_extension(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        return _pack_array(obj)
    if isinstance(obj, (np.bool_, np.integer, np.floating)):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not a plain value or numpy array")


def _pack_array(array: np.ndarray) -> msgpack.ExtType:
    if array.dtype.kind not in _ARRAY_KINDS:
        raise TypeError(f"numpy arrays of dtype {array.dtype} cannot travel; only numeric and bool dtypes can")
    dtype = array.dtype.str.encode("ascii")
    head = struct.pack(f"<B{len(dtype)}sB{array.ndim}Q", len(dtype), dtype, array.ndim, *array.shape)
    return msgpack.ExtType(NDARRAY_EXT, head + array.tobytes(order="C"))


def _unpack_extension(code: int, data: bytes) -> np.ndarray:
    if code != NDARRAY_EXT:
        raise ValueError(f"unknown msgpack extension type {code}")
    if not data:
        raise ValueError("empty array extension")
    dtype_len = data[0]
    dtype_end = 1 + dtype_len
    if len(data) < dtype_end + 1:
        raise ValueError("array extension ends inside its dtype")
    dtype_str = data[1:dtype_end]
    if not _ARRAY_DTYPE.fullmatch(dtype_str):
        raise ValueError(f"array dtype {dtype_str!r} is not a numeric or bool dtype")
    dtype = np.dtype(dtype_str.decode("ascii"))
    ndim = data[dtype_end]
    if ndim > _MAX_DIMS:
        raise ValueError(f"array has {ndim} dimensions; numpy allows {_MAX_DIMS}")
    shape_end = dtype_end + 1 + 8 * ndim
    if len(data) < shape_end:
        raise ValueError("array extension ends inside its shape")
    shape = struct.unpack_from(f"<{ndim}Q", data, dtype_end + 1)
    count = 1
    for extent in shape:
        count *= extent
    if count * dtype.itemsize != len(data) - shape_end:
        raise ValueError(
            f"array of shape {shape} and dtype {dtype} needs {count * dtype.itemsize} bytes, "
            f"the message holds {len(data) - shape_end}"
        )
    # A copy: writable, aligned, and independent of the received buffer.
    return np.frombuffer(data, dtype=dtype, count=count, offset=shape_end).reshape(shape).copy()


def _unverified_sender(view: memoryview) -> str | None:
    """The sender's name as the header gives it, for error messages only: the bytes may be corrupt."""
    if len(view) < HEADER.size:
        return None
    sender_len = HEADER.unpack_from(view)[5]
    if len(view) < HEADER.size + sender_len:
        return None
    try:
        return str(view[HEADER.size : HEADER.size + sender_len], "utf-8") or None
    except UnicodeDecodeError:
        return None


def _foreign(view: memoryview) -> str:
    opening = bytes(view[:8])
    guess = " (it looks like a pickle, which Troupe never accepts)" if opening[:1] == b"\x80" else ""
    return f"not a Troupe message: it starts with {opening!r}, not the magic {MAGIC!r}{guess}"
