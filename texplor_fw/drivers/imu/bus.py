"""An I2C bus object for Adafruit drivers, backed by smbus2 (no Blinka ``board``/``busio``).

adafruit_bus_device's I2CDevice calls ``try_lock``/``unlock`` around every transfer,
``writeto(addr, b"")`` to probe at construction (falling back to a 1-byte read when that
raises OSError), ``readfrom_into`` and ``writeto`` with ``start``/``end`` slices, and
``writeto_then_readfrom`` for register reads. All of them are here.

    bus = SMBusI2C(1)                        # /dev/i2c-1
    bno = BNO08X_I2C(bus, address=0x4A)      # the Adafruit driver, unchanged
    ...
    bus.close()
"""

from __future__ import annotations

import functools
import threading

from smbus2 import SMBus, i2c_msg

# how long try_lock waits before giving up; I2CDevice spins on try_lock with sleep(0),
# so a short blocking wait saves that spin from burning a core when two IMUs share a bus
_LOCK_WAIT_S = 0.005


class BusLock:
    """The bus-object locking the Adafruit drivers expect, shared by real and fake buses.

    ``try_lock`` waits up to a few ms instead of failing at once, so two IMUs on one bus
    take turns without spinning a core.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # bound C methods: two of each per packet, so no Python frame of their own
        self.try_lock = functools.partial(self._lock.acquire, timeout=_LOCK_WAIT_S)
        self.unlock = self._lock.release

    def try_lock(self) -> bool:  # (replaced per instance in __init__)
        return self._lock.acquire(timeout=_LOCK_WAIT_S)

    def unlock(self) -> None:  # (replaced per instance in __init__)
        self._lock.release()


class SMBusI2C(BusLock):
    """One Linux I2C adapter (``/dev/i2c-N``) shaped like CircuitPython's ``busio.I2C``.

    The device file is opened on first use, and again on the next transfer after opening
    failed: a missing ``/dev/i2c-N`` (I2C not enabled) or one the user may not open raises
    that OSError from the transfer, where the IMU reader counts it and retries, instead of
    stopping the daemon at start. ``smbus`` lets tests pass an object with smbus2's
    ``i2c_rdwr`` and ``write_quick``.
    """

    def __init__(self, bus_number: int | str, *, smbus=None):
        self.bus_number = bus_number
        self._smbus = smbus
        super().__init__()

    @property
    def path(self) -> str:
        return self.bus_number if isinstance(self.bus_number, str) else f"/dev/i2c-{self.bus_number}"

    def open(self) -> None:
        """Open the device file now (raises its OSError); a no-op once open."""
        self._bus()

    def _bus(self):
        if self._smbus is None:
            self._smbus = SMBus(self.bus_number)  # FileNotFoundError, PermissionError: OSError
        return self._smbus

    def readfrom_into(self, address: int, buffer, *, start: int = 0, end: int | None = None) -> None:
        end = len(buffer) if end is None else end
        msg = i2c_msg.read(address, end - start)
        self._bus().i2c_rdwr(msg)
        buffer[start:end] = bytes(msg)

    def writeto(self, address: int, buffer, *, start: int = 0, end: int | None = None) -> None:
        end = len(buffer) if end is None else end
        if end <= start:
            # a zero-length write is how drivers probe; the SMBus quick command is the
            # portable way to send just the address (i2c_rdwr rejects empty messages on
            # some adapters)
            self._bus().write_quick(address)
            return
        self._bus().i2c_rdwr(i2c_msg.write(address, bytes(buffer[start:end])))

    def writeto_then_readfrom(self, address: int, out_buffer, in_buffer, *, out_start: int = 0,
                              out_end: int | None = None, in_start: int = 0,
                              in_end: int | None = None) -> None:
        out_end = len(out_buffer) if out_end is None else out_end
        in_end = len(in_buffer) if in_end is None else in_end
        write = i2c_msg.write(address, bytes(out_buffer[out_start:out_end]))
        read = i2c_msg.read(address, in_end - in_start)
        self._bus().i2c_rdwr(write, read)  # one transaction, repeated start between
        in_buffer[in_start:in_end] = bytes(read)

    def scan(self) -> list[int]:
        """Addresses that answer a quick write (like ``i2cdetect -q``)."""
        found = []
        for address in range(0x08, 0x78):
            try:
                self._bus().write_quick(address)
            except OSError:
                continue
            found.append(address)
        return found

    def close(self) -> None:
        if self._smbus is not None:
            self._smbus.close()

    def __enter__(self) -> "SMBusI2C":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
