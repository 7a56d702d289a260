"""The local engine's transport (backend/engines/pipes.py): whole messages in order, writes that never block, a
writer killed in the middle of a message cutting only its own pipe, and frames no message of ours can have."""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import struct
import time

import pytest

from troupe.backend.engines.local import peer_pairs
from troupe.backend.engines.pipes import MAX_MESSAGE_BYTES, PipeReader, PipeWriter, Post
from troupe.backend.frame.rendering_actor import neighbour_table

CONTEXT = mp.get_context("spawn")


def pipe(sender: str = "peer"):
    reader, writer = CONTEXT.Pipe(duplex=False)
    return PipeReader(reader, sender), PipeWriter(writer)


def drain(post: Post, count: int, timeout: float = 10.0) -> list[bytes]:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        data = post.wait(0.5)
        if data is not None:
            got.append(data)
    return got


def test_messages_arrive_whole_and_in_order_whatever_their_sizes():
    reader, writer = pipe()
    post = Post([reader], [writer])
    sent = [bytes([i % 251]) * size for i, size in enumerate((0, 1, 3, 4096, 65535, 65536, 300_000, 7))]
    for data in sent:
        writer.send_bytes(data)
    assert drain(post, len(sent)) == sent
    assert post.wait(0.0) is None


def test_a_write_to_a_full_pipe_returns_at_once_and_goes_out_while_the_writer_waits_for_mail():
    reader, writer = pipe()
    block = b"x" * 1_000_000  # many times what a pipe holds
    t0 = time.perf_counter()
    for _ in range(8):
        writer.send_bytes(block)
    assert time.perf_counter() - t0 < 1.0 and writer.pending
    writer_post, reader_post = Post([], [writer]), Post([reader], [])
    got = []
    while len(got) < 8:  # the two ends take turns, as two actors' event loops do
        writer_post.wait(0.0)
        data = reader_post.wait(0.05)
        if data is not None:
            got.append(data)
    assert got == [block] * 8 and not writer.pending


def _write_forever(connection, size: int) -> None:
    writer = PipeWriter(connection)
    while True:
        writer.send_bytes(b"y" * size)
        Post([], [writer]).flush(time.monotonic() + 1.0)


def test_a_writer_killed_mid_message_cuts_only_its_own_pipe():
    dying_end, dying_writer = CONTEXT.Pipe(duplex=False)
    process = CONTEXT.Process(target=_write_forever, args=(dying_writer, 5_000_000), daemon=True)
    process.start()
    dying_writer.close()
    healthy_reader, healthy_writer = pipe("healthy")
    post = Post([PipeReader(dying_end, "dying"), healthy_reader], [])
    time.sleep(0.5)
    post.wait(0.2)  # part of a 5 MB message is in: the writer is in the middle of one
    os.kill(process.pid, signal.SIGKILL)
    process.join()
    healthy_writer.send_bytes(b"still here")
    got = drain(post, 1)
    while not post.ended("dying"):
        post.wait(0.1)
    assert b"still here" in got + drain(post, 1, timeout=1.0)
    assert all(len(m) in (5_000_000, len(b"still here")) for m in got)  # no partial message delivered
    healthy_writer.send_bytes(b"and again")
    assert drain(post, 1) == [b"and again"]


def test_a_write_to_a_process_that_is_gone_is_lost_without_an_error():
    reader, writer = pipe()
    reader.close()
    writer.send_bytes(b"to nobody")
    writer.send_bytes(b"again")
    assert writer.broken and not writer.pending


def test_a_frame_longer_than_any_message_ends_the_pipe_instead_of_being_awaited():
    reader_connection, writer_connection = CONTEXT.Pipe(duplex=False)
    os.write(writer_connection.fileno(), struct.pack(">I", MAX_MESSAGE_BYTES + 1) + b"junk")
    post = Post([PipeReader(reader_connection, "liar")], [])
    assert post.wait(0.5) is None and post.ended("liar")
    ok_reader, ok_writer = pipe()
    ok_writer.send_bytes(b"a" * 1000)
    assert Post([ok_reader], []).wait(1.0) == b"a" * 1000  # the bound is far above any real message


@pytest.mark.parametrize("actors", [2, 3, 9, 16])
def test_every_pair_that_the_frame_protocol_uses_has_a_pipe(actors):
    names = [f"actor-{i}" for i in range(actors)]
    table = neighbour_table(names)
    pairs = peer_pairs(table, hops=3)
    for thief, neighbours in table.items():
        for neighbour in neighbours:
            assert (thief, neighbour) in pairs  # a STEAL to a neighbour
    # A STEAL relayed three times in one direction reaches a victim that answers the thief directly.
    for thief, neighbours in table.items():
        for direction, first in enumerate(neighbours):
            victim = first
            for _ in range(2):
                victim = table[victim][direction]
                if victim != thief:
                    assert (victim, thief) in pairs
    assert all(a != b for a, b in pairs)


def _flush_back(from_master, to_master) -> None:
    writer = PipeWriter(to_master)
    post = Post([PipeReader(from_master, "master")], [writer])
    for _ in range(20):
        writer.send_bytes(b"t" * 100_000)
    post.flush(time.monotonic() + 30.0)
    got = drain(post, 20)
    writer.send_bytes(struct.pack(">I", len(got)))
    post.flush(time.monotonic() + 30.0)


def test_two_processes_flushing_to_each_other_at_once_do_not_wait_on_each_other():
    peer_reader, master_writer = CONTEXT.Pipe(duplex=False)
    master_reader, peer_writer = CONTEXT.Pipe(duplex=False)
    peer = CONTEXT.Process(target=_flush_back, args=(peer_reader, peer_writer), daemon=True)
    peer.start()
    peer_reader.close()
    peer_writer.close()
    writer = PipeWriter(master_writer)
    post = Post([PipeReader(master_reader, "peer")], [writer])
    for _ in range(20):
        writer.send_bytes(b"m" * 100_000)  # 2 MB each way: far more than either pipe holds
    t0 = time.monotonic()
    post.flush(t0 + 20.0)
    assert not writer.pending and time.monotonic() - t0 < 10.0
    got = drain(post, 21)
    assert got[:20] == [b"t" * 100_000] * 20 and struct.unpack(">I", got[20]) == (20,)
    peer.join(10)
