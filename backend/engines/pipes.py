"""The local engine's transport: one pipe per sender and receiver, raw wire bytes, never a blocking write.

Every pipe has exactly one writing process, so a process killed in the middle of a message can cut only its own
pipes short: the receiver drops the partial message when it sees the pipe's end, and every other sender's way
to it is untouched (a queue shared by several writers would have stayed locked by the dead one). Nothing is
pickled: a message is a 4-byte big-endian length and the wire bytes of `troupe.protocol.encode`.

Writes never block. A process that blocked writing to a peer whose pipe is full, while that peer blocked writing
back to it, would deadlock the two (a master handing out a frame's RAYs, an actor sending its TILEs). So each
writer keeps what the pipe cannot take yet and sends it whenever its process next waits for mail: `Post.wait`
waits for any pipe to become readable or for a pending write to become possible, whichever comes first.
"""
from __future__ import annotations

import collections
import errno
import logging
import os
import select
import struct
import time

log = logging.getLogger(__name__)

_LENGTH = struct.Struct(">I")
# A longer frame is no message of ours (a TILE of 32 × 32 pixels with its features is about 50 KB; scene arrays
# travel through shared memory): the pipe is out of step, and is dropped rather than read as one huge message.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
_READ_CHUNK = 1 << 20


class PipeWriter:
    """The sending end of one pipe (a `multiprocessing` Connection, so it can be handed to a spawned process)."""

    def __init__(self, connection):
        self.connection = connection
        self.fd = connection.fileno()
        os.set_blocking(self.fd, False)
        self._unsent: collections.deque[memoryview] = collections.deque()
        self.broken = False

    def send_bytes(self, data: bytes) -> None:
        if self.broken:
            return  # the receiver is gone: like a message on a cut link, it is lost, and its host is told
        self._unsent.append(memoryview(_LENGTH.pack(len(data)) + bytes(data)))
        self.flush()

    @property
    def pending(self) -> bool:
        return bool(self._unsent) and not self.broken

    def flush(self) -> None:
        """Write what the pipe takes now, without waiting."""
        while self._unsent and not self.broken:
            chunk = self._unsent[0]
            try:
                written = os.write(self.fd, chunk)
            except BlockingIOError:
                return
            except OSError as err:  # EPIPE: the reading process has exited
                if err.errno not in (errno.EPIPE, errno.EBADF):
                    raise
                self.broken = True
                self._unsent.clear()
                return
            if written == len(chunk):
                self._unsent.popleft()
            else:
                self._unsent[0] = chunk[written:]

    def close(self) -> None:
        self._unsent.clear()
        self.broken = True
        self.connection.close()


class PipeReader:
    """The receiving end of one pipe: reassembles whole messages from whatever the pipe holds.

    The pipe is read into one buffer that lives as long as the reader, and each message is copied out of it once:
    a tile's 25 KB then costs the master a memcpy, not a new megabyte allocation and several copies."""

    def __init__(self, connection, sender: str):
        self.connection, self.sender = connection, sender
        self.fd = connection.fileno()
        os.set_blocking(self.fd, False)
        self._buffer = bytearray(_READ_CHUNK)
        self._held = 0  # bytes of the buffer read but not yet taken as messages
        self.ended = False

    def read(self, into: collections.deque) -> None:
        """Append every whole message the pipe holds now to `into`; at the pipe's end, mark it ended (a partial
        last message is dropped)."""
        while not self.ended:
            if self._held == len(self._buffer):  # one message longer than the buffer: make room for it
                self._buffer.extend(bytes(len(self._buffer)))
            try:
                count = os.readv(self.fd, [memoryview(self._buffer)[self._held:]])
            except BlockingIOError:
                return
            except OSError:
                count = 0
            if count == 0:
                if self._held:
                    log.warning("the pipe from %s ended in the middle of a message (%d bytes); dropped", self.sender,
                                self._held)
                self.ended = True
                self._held = 0
                return
            self._held += count
            self._take(into)

    def _take(self, into: collections.deque) -> None:
        buffer, start, held, needed = self._buffer, 0, self._held, 0
        with memoryview(buffer) as view:
            while held - start >= _LENGTH.size:
                (length,) = _LENGTH.unpack_from(buffer, start)
                if length > MAX_MESSAGE_BYTES:
                    log.warning("the pipe from %s announced a message of %d bytes; the pipe is out of step and "
                                "dropped", self.sender, length)
                    self.ended = True
                    self._held = 0
                    return
                end = start + _LENGTH.size + length
                if end > held:
                    needed = end - start
                    break
                into.append(bytes(view[start + _LENGTH.size:end]))
                start = end
        if start:
            buffer[:held - start] = buffer[start:held]
            self._held = held - start
        if needed > len(buffer):  # room for the whole of the next message, once
            buffer.extend(bytes(needed - len(buffer)))

    def close(self) -> None:
        self.connection.close()


class Post:
    """One process's pipes: the readers it takes mail from and the writers it sends on. The readers stay registered
    with one poll object for the Post's life (a master of many actors would otherwise register them all again for
    every wait); a writer is watched for room only while it has something pending."""

    def __init__(self, readers: list[PipeReader], writers: list[PipeWriter]):
        self.readers, self.writers = list(readers), list(writers)
        self._mail: collections.deque[bytes] = collections.deque()
        # poll, not select: a master of many actors holds more than select's 1024 descriptors.
        self._poller = select.poll()
        self._readers_by_fd = {reader.fd: reader for reader in self.readers}
        for fd in self._readers_by_fd:
            self._poller.register(fd, select.POLLIN)
        self._watched: set[int] = set()  # writers' fds registered for POLLOUT

    def wait(self, timeout: float) -> bytes | None:
        """The next message, waiting up to `timeout` seconds for one; pending writes go out meanwhile."""
        deadline = time.monotonic() + timeout
        while not self._mail:
            for writer in self.writers:
                writer.flush()
            if not self.readers:
                time.sleep(max(0.0, deadline - time.monotonic()))
                return None
            readable, writable = self._poll(max(0.0, deadline - time.monotonic()))
            self._read(readable)
            if not readable and not writable and time.monotonic() >= deadline:
                break
        return self._mail.popleft() if self._mail else None

    def ended(self, sender: str) -> bool:
        """Whether the pipe from `sender` has ended (its process exited)."""
        return all(r.sender != sender for r in self.readers)

    def flush(self, deadline: float) -> None:
        """Send what is pending, waiting until `deadline` (time.monotonic) at most. Mail that arrives meanwhile is
        taken in (kept for `wait`): a peer flushing to this process at the same time must not wait on it."""
        while time.monotonic() < deadline:
            for writer in self.writers:
                writer.flush()
            if not any(w.pending for w in self.writers):
                return
            readable, _ = self._poll(max(0.0, deadline - time.monotonic()))
            self._read(readable)

    def _poll(self, timeout: float) -> tuple[list[int], bool]:
        """The readers' fds with something to read (or at their end), and whether a pending writer has room."""
        for writer in self.writers:
            if writer.pending != (writer.fd in self._watched):
                if writer.pending:
                    self._poller.register(writer.fd, select.POLLOUT)
                    self._watched.add(writer.fd)
                else:
                    self._poller.unregister(writer.fd)
                    self._watched.discard(writer.fd)
        readable, writable = [], False
        for fd, event in self._poller.poll(timeout * 1000.0):
            if fd in self._watched:
                writable = True
            else:  # POLLIN, or POLLHUP / POLLERR: reading finds the pipe's end
                readable.append(fd)
        return readable, writable

    def _read(self, readable: list[int]) -> None:
        for fd in readable:
            reader = self._readers_by_fd[fd]
            reader.read(self._mail)
            if reader.ended:
                self._poller.unregister(fd)
                del self._readers_by_fd[fd]
                self.readers.remove(reader)
                reader.close()

    def close(self) -> None:
        for end in (*self.readers, *self.writers):
            end.close()
        self.readers.clear()
        self.writers.clear()
        self._readers_by_fd.clear()
        self._watched.clear()
