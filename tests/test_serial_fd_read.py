"""hil/links/serial_link.read_available on a real pseudo-terminal through pyserial's POSIX port.

The fast path reads the port's descriptor itself (no ``port.timeout`` per read, which makes pyserial
re-apply its termios set-up): it must return what pyserial's own ``read`` returns, wait no longer
than asked, and turn the other end's going away into an error, not an endless empty read.
"""
from __future__ import annotations

import os
import pty
import time

import pytest
import serial

from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.links.serial_link import _posix_fd, read_available


@pytest.fixture
def pair():
    master, slave = pty.openpty()
    port = serial.serial_for_url(os.ttyname(slave), baudrate=921600, timeout=0)
    os.close(slave)  # pyserial holds its own descriptor of the slave
    yield master, port
    port.close()
    try:
        os.close(master)
    except OSError:
        pass


def test_the_fast_path_is_taken_and_returns_every_byte_that_arrived(pair):
    master, port = pair
    assert _posix_fd(port) == port.fd
    data = bytes(range(256)) * 4
    os.write(master, data)
    got = b""
    deadline = time.monotonic() + 5.0
    while len(got) < len(data) and time.monotonic() < deadline:
        got += read_available(port, 0.5)
    assert got == data


@pytest.mark.alone
def test_nothing_there_is_empty_within_the_timeout(pair):
    _, port = pair
    t0 = time.monotonic()
    assert read_available(port, 0.05) == b""
    assert 0.04 <= time.monotonic() - t0 < 1.0
    assert read_available(port, 0.0) == b""


@pytest.mark.alone
def test_a_byte_written_while_waiting_ends_the_wait(pair):
    master, port = pair
    import threading

    threading.Timer(0.05, os.write, (master, b"\x00")).start()
    t0 = time.monotonic()
    assert read_available(port, 5.0) == b"\x00"
    assert time.monotonic() - t0 < 2.0


def test_the_other_end_closing_is_an_error_not_an_empty_read(pair):
    master, port = pair
    os.close(master)
    with pytest.raises((LinkError, OSError)):
        read_available(port, 1.0)


def test_a_closed_port_is_not_read_by_descriptor(pair):
    _, port = pair
    port.close()
    assert _posix_fd(port) is None
