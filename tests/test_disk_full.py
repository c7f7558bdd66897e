"""The logger's file on a disk that fills up: it ends readable with what fitted, and what did not fit
is counted as dropped (a real tmpfs, `dream.faults.disk`); with `--on-disk-full crash`, the error
ends the logger as it did before."""

from __future__ import annotations

import errno
import os
from collections.abc import Iterator

import pytest
from mcap.reader import make_reader

from dream.faults.disk import DiskUnavailable, SmallDisk
from logs.logger import BALLAST_BYTES, Logger, McapLog, Record
from logs.stream import read_stream

KEY = "dream/test/robot/0/odom"


@pytest.fixture
def disk() -> Iterator[SmallDisk]:
    try:
        with SmallDisk("1m") as disk:
            yield disk
    except DiskUnavailable as why:
        pytest.skip(f"a small tmpfs cannot be mounted here: {why}")


def write(out: McapLog, first: int, count: int) -> None:
    for i in range(first, first + count):
        out.write(Record(KEY, os.urandom(200), i, i))  # incompressible: each takes its room


def test_a_full_disk_ends_the_file_readable_and_counts_what_did_not_fit(disk: SmallDisk) -> None:
    path = disk.path / "run.mcap"
    out = McapLog(path, chunk_bytes=4096)
    write(out, 0, 200)
    disk.fill()
    write(out, 200, 1800)
    # kept: the chunks written before the fill, and those that fitted in the last page the file had
    assert out.full and out.written + out.dropped == 2000 and 0 < out.written < 400
    stats = Logger(out).stats()  # what its ctl query answers
    assert (stats["written"], stats["dropped"], stats["disk_full"]) == (out.written, out.dropped, True)
    out.close()
    assert disk.free_bytes() >= BALLAST_BYTES - 4096  # the room kept for the footer, given back
    info = read_stream(path)
    assert info.complete and info.wire_messages == out.written, info
    with path.open("rb") as f:  # an indexed reader reads it too: no summary, so it scans the file
        sequences = [message.sequence for _, _, message in make_reader(f).iter_messages()]
    assert sequences == list(range(out.written))  # what fitted: the first messages, none missing


def test_a_disk_full_at_the_last_chunk_still_gets_its_footer(disk: SmallDisk) -> None:
    path = disk.path / "run.mcap"
    out = McapLog(path, chunk_bytes=1 << 20)
    write(out, 0, 200)  # all in the chunk still open: it finds no room when the file closes
    disk.fill()
    out.close()
    info = read_stream(path)
    assert out.full and out.dropped == 200 and info.complete and info.wire_messages == 0, info


def test_without_the_handling_the_full_disk_ends_the_logger(disk: SmallDisk) -> None:
    path = disk.path / "run.mcap"
    out = McapLog(path, chunk_bytes=4096, on_disk_full="crash")
    write(out, 0, 200)
    disk.fill()
    with pytest.raises(OSError) as err:
        write(out, 200, 1800)
    assert err.value.errno == errno.ENOSPC and not out.full
