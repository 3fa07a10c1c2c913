"""The closed loop in two processes: the plant side and the controller side of a tick overlap.

Under real conditions the plant applies each command one control period late
(``PlantConfig.control_delay_ticks >= 1``): within tick k the plant's step (which applies
u_{k-1}) and the controller's step (which computes u_k from the sample s_k) do not depend on each
other. :func:`run_parallel` runs them at the same time in two processes forked from the set-up
loop, so both start from the same objects and nothing is compiled again:

- the parent runs the controller side (the sensor guard, as a robot's driver checks its
  readings, estimator, CoM target, controller, its log columns);
- the child runs the plant side (MuJoCo, actuators, sensors (raw readings), the plant's log
  columns, the stop condition on the true state). While the controller computes u_k, it steps the plant,
  logs, calls the stop condition's ``prepare`` (if any) and reads s_{k+1} ahead (the read is
  undone if the stop condition then ends the run: the serial loop would not have read it).

Per tick they exchange one small row each way through anonymous shared memory (a sequence
counter each way, spun on for up to ``ParallelOptions.spin_us``, then slept on through an
eventfd): the
parent sends u_k, the controller's contacts, mode and CoM offset; the child sends s_{k+1} once
the stop condition has let tick k pass. The log's arrays are shared, each side writing its own
columns. The two processes are pinned to two CPUs (``ParallelOptions.pin``), each under ``SCHED_FIFO`` at
``loop.rt_priority`` if set (:mod:`hidyn.experiments.scheduling`). At the end the child sends
the plant side's state (MuJoCo's data, the actuators, the sensors and their noise generator, the stop
condition's state) and the parent writes it into its own objects, so after ``run()`` the loop is
where a serial run leaves it, bit for bit (``tests/test_parallel_loop.py``).

What cannot be split exactly falls back to the serial loop, with the reason
(:func:`fallback_reason`): a command applied in its own tick (ideal conditions), ``on_tick``
hooks not declared :func:`~hidyn.experiments.loop.controller_side` (they may touch both sides;
declared ones run with the controller), fault injectors, a rerun recording, a stop condition not
declared to read only the plant and the log
(:func:`hidyn.experiments.loop.plant_side`).
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import enum
import io
import math
import mmap
import numbers
import os
import pickle
import select
import signal
import time
import traceback
import types
from collections.abc import Callable

import mujoco
import numpy as np

from hidyn.errors import ConfigurationError, SimulationError
from hidyn.experiments.log_rows import record_com_target, record_plant_row
from hidyn.experiments.prefault import break_copy_on_write
from hidyn.experiments.scheduling import FifoScheduling
from hidyn.sim import Plant
from hidyn.sim.robot_io import InProcessRobot
from hidyn.sim.sensor_guard import GuardedSensors

__all__ = ["CannotSplit", "ParallelOptions", "auto_processes", "fallback_reason", "idle_cpus", "run_parallel"]

@dataclasses.dataclass(frozen=True)
class ParallelOptions:
    """How the two-process loop runs (``ClosedLoop.parallel_options``; the flags of
    ``hidyn run``). The defaults are the measured choices below; none of them changes a
    result, only how fast and how steadily the two processes meet.

    Attributes:
        spin_us: [us] how long a waiting side spins before it sleeps on its eventfd (>= 0):
            spinning sees the other side's row at once (waking a sleeper costs tens of us on a
            VM), sleeping leaves the CPU to the other processes of a loaded machine.
        pin: pin the two processes to two different CPUs of the caller's set (measured on a
            loaded machine: the controller's tick ~340 us of CPU pinned, ~580 us when the two
            processes migrate).
        prefault: break the copy-on-write pages after the fork, before tick 0 (the plant's
            process copies, then the controller's makes its own pages writable again;
            :mod:`hidyn.experiments.prefault`: tick 0 took 539 page faults and 0.9-1.8 ms of
            CPU without).
        speculative_read: read the next sample while the controller computes (undone when
            the stop condition ends the run), rather than after the stop condition.
        cpu_clock: measure the per-side split (``loop.parallel_seconds``) in thread CPU time,
            not wall time (a benchmark's choice: the CPU clock costs a system call per reading).
        timeout_s: [s] longest wait for the other side before the run is abandoned (> 0; a
            loaded machine stalls a process for a few tens of milliseconds at most; a dead or
            hung worker is caught here).

    Raises:
        ConfigurationError: a value of the wrong kind or out of its range.
    """

    spin_us: float = 200.0
    pin: bool = True
    prefault: bool = True
    speculative_read: bool = True
    cpu_clock: bool = False
    timeout_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("pin", "prefault", "speculative_read", "cpu_clock"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise ConfigurationError(
                    f"ParallelOptions.{name} must be True or False, got {value!r}")
            object.__setattr__(self, name, bool(value))
        for name, low, strict in (("spin_us", 0.0, False), ("timeout_s", 0.0, True)):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
                    or not math.isfinite(value) or (value <= low if strict else value < low):
                unit = "[us]" if name == "spin_us" else "[s]"
                raise ConfigurationError(
                    f"ParallelOptions.{name} must be a finite number {'>' if strict else '>='} "
                    f"{low:g} {unit}, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def spin_s(self) -> float:
        """[s] :attr:`spin_us` in seconds."""
        return self.spin_us * 1e-6


def _is_plant_side(stop) -> bool:
    return stop is None or getattr(stop, "hidyn_plant_side", False)


def fallback_reason(loop, stop) -> str:
    """Why ``loop.run(..., processes=2)`` must run serially ("" when it can run in parallel)."""
    if not (hasattr(os, "fork") and hasattr(os, "eventfd")):
        return "os.fork and os.eventfd are not available on this platform"
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    if cpus < 2:
        return "one CPU available to this process"
    if type(loop.io) is not InProcessRobot or not isinstance(loop.plant, Plant):
        return "the plant is not the in-process MuJoCo plant"
    if loop.plant.config.control_delay_ticks < 1:
        return ("the plant applies each command in its own tick (control_delay_ticks = 0): "
                "the plant's and the controller's steps are not independent")
    hooks = [h for h in loop.on_tick if getattr(h, "hidyn_side", None) != "controller"]
    if hooks:
        return (f"on_tick hooks ({len(hooks)}) may touch both sides (declare one that touches "
                "the controller only with hidyn.experiments.loop.controller_side)")
    if loop.faults is not None:
        return "fault injectors"
    if loop.recorder is not None:
        return "a rerun recording reads both sides every tick"
    if not _is_plant_side(stop):
        return (f"the stop condition {getattr(stop, '__qualname__', stop)!r} is not declared "
                "to read only the plant and the log (hidyn.experiments.loop.plant_side)")
    return ""


# ------------------------------------------------------------------ state of the plant side
_LEAVES = (int, float, complex, str, bytes, bool, type(None), type, types.ModuleType,
           types.BuiltinFunctionType, types.BuiltinMethodType, slice, range, np.dtype,
           np.generic, enum.Enum, mujoco.MjModel, mujoco.MjSpec)


class CannotSplit(Exception):
    """The plant side holds an object whose state cannot be sent back (the loop runs
    serially; the message says which)."""


class _StateSync:
    """The mutable objects reachable from some roots, whose state one process sends and
    another, forked from the same image, writes back into its own copies of them.

    Objects are matched by identity: both processes hold the objects found before the fork at
    the same addresses (kept alive by :attr:`objects`). ``stop_at`` objects (the loop, its log,
    the controller side) are referred to, never synchronised; compiled leaves (MuJoCo's model,
    Pinocchio's objects, numba functions) are taken as constant during a run.
    """

    def __init__(self, roots, stop_at) -> None:
        self.objects: list = []
        self.index: dict[int, int] = {}
        self.external: dict[int, object] = {id(o): o for o in stop_at}
        self._capturers: list[Callable[[], object]] | None = None
        for root in roots:
            self._walk(root, type(root).__name__)

    def _walk(self, o, path: str) -> None:
        stack = [(o, path)]
        while stack:
            o, path = stack.pop()
            key = id(o)
            if key in self.index or key in self.external:
                continue
            if isinstance(o, _LEAVES) or type(o).__module__.split(".")[0] in ("numba", "pinocchio"):
                self.external[key] = o
                continue
            if isinstance(o, (tuple, frozenset)):
                self.external[key] = o  # immutable: its members are what may change
                stack.extend((x, f"{path}[{i}]") for i, x in enumerate(o))
                continue
            params = getattr(type(o), "__dataclass_params__", None)
            if params is not None and params.frozen:  # a frozen configuration
                self.external[key] = o
                stack.extend((getattr(o, f.name), f"{path}.{f.name}")
                             for f in dataclasses.fields(o))
                continue
            if isinstance(o, types.FunctionType):
                self.external[key] = o
                stack.extend((c, f"{path}.<cell>") for c in (o.__closure__ or ()))
                continue
            if isinstance(o, types.MethodType):
                self.external[key] = o
                stack.append((o.__self__, f"{path}.__self__"))
                continue
            self.index[key] = len(self.objects)
            self.objects.append(o)
            if isinstance(o, (np.ndarray, mujoco.MjData, np.random.Generator)):
                continue
            if isinstance(o, types.CellType):
                stack.append((o.cell_contents, f"{path}.cell_contents"))
            elif isinstance(o, (list, collections.deque, set)):
                stack.extend((x, f"{path}[{i}]") for i, x in enumerate(o))
            elif isinstance(o, dict):
                stack.extend((x, f"{path}[{k!r}]") for k, x in o.items())
            else:
                state = getattr(o, "__dict__", None)
                slots = _slots(type(o))
                if state is None and not slots:
                    raise CannotSplit(f"{path}: cannot send back the state of a {type(o).__qualname__}")
                for k, x in (state or {}).items():
                    stack.append((x, f"{path}.{k}"))
                for s in slots:
                    if hasattr(o, s):
                        stack.append((getattr(o, s), f"{path}.{s}"))

    def capture(self) -> list:
        """Every object's state (new objects they refer to are included by value)."""
        if self._capturers is None:  # one function per object, chosen once
            self._capturers = [_capturer(o) for o in self.objects]
        return [capture() for capture in self._capturers]

    def dumps(self, value) -> bytes:
        buffer = io.BytesIO()
        pickler = pickle.Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL)
        index, objects, external = self.index, self.objects, self.external

        def persistent_id(obj):
            key = id(obj)
            i = index.get(key)
            if i is not None and objects[i] is obj:
                return ("s", i)
            if external.get(key) is obj and not isinstance(obj, (int, float, str, bytes, bool)):
                return ("x", key)
            return None

        pickler.persistent_id = persistent_id  # type: ignore[method-assign]
        pickler.dump(value)
        return buffer.getvalue()

    def loads(self, data: bytes):
        unpickler = pickle.Unpickler(io.BytesIO(data))
        objects, external = self.objects, self.external

        def persistent_load(pid):
            kind, key = pid
            return objects[key] if kind == "s" else external[key]

        unpickler.persistent_load = persistent_load  # type: ignore[method-assign]
        return unpickler.load()

    def apply(self, states: list) -> None:
        """Write states captured in the other process into this process's objects."""
        for o, state in zip(self.objects, states, strict=True):
            if isinstance(o, np.ndarray):
                if o.flags.writeable:
                    o[...] = state
            elif isinstance(o, mujoco.MjData):
                mujoco.mj_copyData(o, o.model, state)
            elif isinstance(o, np.random.Generator):
                o.bit_generator.state = state
            elif isinstance(o, types.CellType):
                o.cell_contents = state
            elif isinstance(o, list):
                o[:] = state
            elif isinstance(o, (collections.deque, set)):
                o.clear()
                o.extend(state) if isinstance(o, collections.deque) else o.update(state)
            elif isinstance(o, dict):
                o.clear()
                o.update(state)
            else:
                slots = _slots(type(o))
                if hasattr(o, "__dict__"):
                    o.__dict__.clear()
                for k, v in state.items():
                    if k in slots:
                        object.__setattr__(o, k, v)
                    else:
                        o.__dict__[k] = v


class _OwnSnapshot:
    """:class:`_StateSync`'s ``capture``/``apply`` by an object's own ``snapshot``/``restore``."""

    def __init__(self, o) -> None:
        self.capture, self.apply = o.snapshot, o.restore


def _capturer(o) -> Callable[[], object]:
    """A function giving ``o``'s state now, as :meth:`_StateSync.apply` takes it back."""
    if isinstance(o, np.ndarray):
        return o.copy
    if isinstance(o, mujoco.MjData):
        return lambda: copy.copy(o)
    if isinstance(o, np.random.Generator):
        bit_generator = o.bit_generator
        return lambda: bit_generator.state
    if isinstance(o, types.CellType):
        return lambda: o.cell_contents
    if isinstance(o, (list, collections.deque, set)):
        return lambda: list(o)
    if isinstance(o, dict):
        return lambda: list(o.items())
    slots = _slots(type(o))
    if not slots:
        return lambda: dict(o.__dict__)

    def state() -> dict:
        values = dict(getattr(o, "__dict__", {}))
        values.update({s: getattr(o, s) for s in slots if hasattr(o, s)})
        return values

    return state


def _slots(cls) -> tuple[str, ...]:
    return tuple(s for c in cls.__mro__ for s in getattr(c, "__slots__", ())
                 if s not in ("__dict__", "__weakref__"))


# ------------------------------------------------------------------ the exchange
class _Readings:
    """Sensor readings packed into a flat float row and back (a layout per set of fields)."""

    def __init__(self) -> None:
        self.layouts: list[tuple] = []
        self._key_to_version: dict = {}
        self._packers: list = []

    @staticmethod
    def _packer(layout: tuple) -> Callable[[object, np.ndarray], None] | None:
        """A fast writer for a layout of float scalars and 1-D float64 arrays only (the
        sensors' readings): the slices written in one loop; None for another layout."""
        _, fields, _ = layout
        scalars, slices = [], []
        for name, kind, spec, offset, size in fields:
            if kind == "scalar":
                scalars.append((name, offset))
            elif kind == "array" and spec[1] == np.float64 and len(spec[0]) == 1:
                slices.append((name, None, offset, offset + size))
            elif kind == "dict" and all(dtype == np.float64 and len(shape) == 1
                                        for _, shape, dtype, _ in spec):
                slices.extend((name, k, o, o + shape[0]) for k, shape, _, o in spec)
            elif kind != "none":
                return None

        def pack(r, out: np.ndarray) -> None:
            for name, offset in scalars:
                out[offset] = getattr(r, name)
            for name, k, a, b in slices:
                value = getattr(r, name)
                out[a:b] = value if k is None else value[k]

        return pack

    @staticmethod
    def key(r) -> tuple:
        return (type(r), tuple(r.foot_wrench), r.mocap_q is None, r.mocap_v is None)

    def layout_of(self, r) -> tuple:
        fields, offset = [], 0
        for f in dataclasses.fields(r):
            value = getattr(r, f.name)
            if value is None:
                fields.append((f.name, "none", None, 0, 0))
            elif isinstance(value, dict):
                parts = []
                for k, w in value.items():
                    w = np.asarray(w)
                    parts.append((k, w.shape, w.dtype, offset))
                    offset += w.size
                fields.append((f.name, "dict", parts, 0, 0))
            elif isinstance(value, np.ndarray):
                fields.append((f.name, "array", (value.shape, value.dtype), offset, value.size))
                offset += value.size
            elif isinstance(value, (float, int, np.floating)):
                fields.append((f.name, "scalar", type(value), offset, 1))
                offset += 1
            else:
                raise SimulationError(f"parallel loop: cannot pass readings.{f.name} "
                                      f"({type(value).__name__})")
        extra = set(vars(r)) - {f.name for f in dataclasses.fields(r)}
        if extra:
            raise SimulationError(f"parallel loop: readings carry attributes {sorted(extra)}")
        return (type(r), tuple(fields), offset)

    def pack(self, r, out: np.ndarray) -> int:
        """Write ``r`` into ``out``; returns its layout version (new layouts are appended)."""
        key = self.key(r)
        version = self._key_to_version.get(key)
        if version is None:
            version = self._key_to_version[key] = len(self.layouts)
            self.layouts.append(self.layout_of(r))
            self._packers.append(self._packer(self.layouts[version]))
        packer = self._packers[version]
        if packer is not None:
            packer(r, out)
            return version
        _, fields, _ = self.layouts[version]
        for name, kind, spec, offset, size in fields:
            if kind == "array":
                out[offset: offset + size] = getattr(r, name).ravel()
            elif kind == "scalar":
                out[offset] = getattr(r, name)
            elif kind == "dict":
                d = getattr(r, name)
                for k, shape, _dtype, off in spec:
                    w = d[k]
                    out[off: off + w.size] = np.ravel(w)
        return version

    @staticmethod
    def unpacker(layout: tuple) -> Callable[[np.ndarray], object]:
        """A function of the flat row giving the readings back (fresh arrays, as the sensors
        make them: each its own contiguous float64 copy)."""
        cls, fields, _ = layout
        plain, none, scalars, reshaped, dicts = [], [], [], [], []
        for name, kind, spec, offset, size in fields:
            if kind == "none":
                none.append(name)
            elif kind == "array":
                shape, dtype = spec
                if dtype == np.float64 and len(shape) == 1:
                    plain.append((name, offset, offset + size))
                else:
                    reshaped.append((name, offset, offset + size, shape, dtype))
            elif kind == "scalar":
                scalars.append((name, offset, spec))
            else:
                dicts.append((name, [(k, off, off + int(np.prod(shape)), shape, dtype)
                                     for k, shape, dtype, off in spec]))

        fresh = not reshaped and all(dtype == np.float64 and len(shape) == 1
                                     for _, parts in dicts for _, _, _, shape, dtype in parts)
        size = max([b for _, _, b in plain] + [o + 1 for _, o, _ in scalars]
                   + [b for _, parts in dicts for _, _, b, _, _ in parts] + [0])

        def unpack_views(flat: np.ndarray):
            # one copy of the row, the arrays views of it (each contiguous float64, of no
            # other reading), built as hidyn.sim.sensors.make_readings does
            row = flat[:size].copy()
            values = {name: row[a:b] for name, a, b in plain}
            for name in none:
                values[name] = None
            for name, offset, kind in scalars:
                values[name] = kind(row[offset])
            for name, parts in dicts:
                values[name] = {k: row[a:b] for k, a, b, _, _ in parts}
            readings = object.__new__(cls)
            readings.__dict__.update(values)
            return readings

        if fresh and dataclasses.is_dataclass(cls) and not hasattr(cls, "__post_init__") \
                and not hasattr(cls, "__slots__"):
            return unpack_views

        def unpack(flat: np.ndarray):
            values = {name: flat[a:b].copy() for name, a, b in plain}
            for name in none:
                values[name] = None
            for name, offset, kind in scalars:
                values[name] = kind(flat[offset])
            for name, a, b, shape, dtype in reshaped:
                values[name] = flat[a:b].astype(dtype).reshape(shape)
            for name, parts in dicts:
                values[name] = {k: (flat[a:b].copy() if dtype == np.float64 and len(shape) == 1
                                    else flat[a:b].astype(dtype).reshape(shape))
                                for k, a, b, shape, dtype in parts}
            return cls(**values)

        return unpack


# counters (int64) of the shared block
(_SAMPLES, _COMMANDS, _VERSION, _LAYOUT, _MODE, _MODE_NAME_LEN, _NACTIVE, _ENDED,
 _ACTIVE) = range(9)
#: the samples counter once the plant side has ended (``_ENDED``: the samples it published)
_END = 1 << 62
_MAX_LAYOUT_BYTES = 1 << 16


class _Shared:
    """One anonymous shared mapping (inherited by a forked child): counters, the sample row,
    the command row, a mode name and the readings' layouts."""

    def __init__(self, nc: int, na: int, sample_size: int, options: ParallelOptions) -> None:
        self.nc, self.na = nc, na
        n_ints = _ACTIVE + nc
        n_floats = sample_size + na + 6
        size = 8 * (n_ints + n_floats) + 64 + _MAX_LAYOUT_BYTES
        self._map = mmap.mmap(-1, size)  # MAP_SHARED | MAP_ANONYMOUS
        self.ints = np.frombuffer(self._map, np.int64, n_ints, 0)
        floats = np.frombuffer(self._map, np.float64, n_floats, 8 * n_ints)
        self.sample = floats[:sample_size]
        self.tau = floats[sample_size: sample_size + na]
        self.com_offset = floats[sample_size + na: sample_size + na + 3]
        self.com_des = floats[sample_size + na + 3:]
        base = 8 * (n_ints + n_floats)
        self.mode_name = np.frombuffer(self._map, np.uint8, 64, base)
        self.layouts = np.frombuffer(self._map, np.uint8, _MAX_LAYOUT_BYTES, base + 64)
        self.samples = _Signal(self.ints, _SAMPLES, options)  # plant -> controller
        self.commands = _Signal(self.ints, _COMMANDS, options)  # controller -> plant

    def close(self) -> None:
        os.close(self.samples.fd)
        os.close(self.commands.fd)


class _Signal:
    """A counter in shared memory plus an eventfd to sleep on until it reaches a value
    (spun on for ``options.spin_us`` first, given up after ``options.timeout_s``)."""

    def __init__(self, ints: np.ndarray, slot: int, options: ParallelOptions) -> None:
        self.ints, self.slot = ints, slot
        self.spin_s, self.timeout_s = options.spin_s, options.timeout_s
        self.fd = os.eventfd(0, os.EFD_NONBLOCK)

    def post(self, value: int) -> None:
        self.ints[self.slot] = value
        os.eventfd_write(self.fd, 1)

    def wait(self, value: int, alive: Callable[[], str]) -> None:
        """Until the counter reaches ``value``; raises on a dead or hung peer."""
        ints, slot = self.ints, self.slot
        if ints[slot] >= value:
            return
        clock = time.perf_counter
        spin_end = clock() + self.spin_s
        while clock() < spin_end:
            if ints[slot] >= value:
                return
        deadline = time.monotonic() + self.timeout_s
        while ints[slot] < value:
            ready, _, _ = select.select([self.fd], [], [], 0.2)
            if ready:
                try:
                    os.eventfd_read(self.fd)  # resets it; the counter says what happened
                except BlockingIOError:
                    pass
                continue
            problem = alive()
            if problem:
                raise SimulationError(f"parallel loop: {problem}")
            if time.monotonic() > deadline:
                raise SimulationError(f"parallel loop: no answer from the other process in "
                                      f"{self.timeout_s:g} s")


# ------------------------------------------------------------------ the run
def run_parallel(loop, ticks: int, stop, options: ParallelOptions | None = None) -> str:
    """Run ``ticks`` ticks of ``loop`` (a reset :class:`~hidyn.experiments.loop.ClosedLoop`)
    with the plant side in a forked process; returns the stop reason as ``ClosedLoop.run``.

    Call only when :func:`fallback_reason` is empty; the log must have room for ``ticks``.
    ``options``: how the two processes run (None: ``loop.parallel_options``, or the defaults
    where the loop has none).

    Raises:
        ConfigurationError: ``options`` is not a :class:`ParallelOptions`.
        CannotSplit: before anything ran (the caller runs serially instead).
        SimulationError: the plant's process died, hung for ``options.timeout_s``, or failed.
    """
    if options is None:
        options = getattr(loop, "parallel_options", None) or ParallelOptions()
    if not isinstance(options, ParallelOptions):
        raise ConfigurationError(f"the parallel loop's options must be a ParallelOptions, got "
                                 f"{type(options).__name__} {options!r}")
    # the readings are guarded where the controller reads them, as a robot's driver does:
    # the plant's process sends the raw readings (the guard's state stays in this process)
    guard = loop.sensors if type(loop.sensors) is GuardedSensors else None
    sync = (_StateSync([loop.io, stop], _stop_at(loop)) if guard is None
            else _StateSync([loop.io, stop, guard.inner], [*_stop_at(loop), guard]))
    log = loop.log
    log.share_memory()
    readings_io = _Readings()
    # the sample's size: the readings' arrays as they are now (sizes do not change in a run)
    sample_size = 64 + 6 * len(loop.plant.sole_frames) + 4 * loop.robot.model.nv
    shared = _Shared(len(loop.robot.contacts), loop.robot.na, sample_size, options)
    read_fd, write_fd = os.pipe()
    cpus = _cpus()
    pid = os.fork()
    if pid == 0:  # the plant's process
        os.close(read_fd)
        code = 0
        try:
            if options.pin and len(cpus) >= 2:
                _pin(cpus[1])
            with FifoScheduling(loop.rt_priority) as fifo:
                prefault = break_copy_on_write() if options.prefault else (0, 0.0, "off")
                _plant_process(loop, ticks, stop, sync, shared, readings_io, write_fd, prefault,
                               loop.sensors if guard is None else guard.inner, fifo, options)
        except BaseException:  # noqa: BLE001 - everything goes to the parent
            code = 1
        finally:
            os._exit(code)
    os.close(write_fd)
    try:
        if options.pin and len(cpus) >= 2:
            _pin(cpus[0])
        # after the child's: it copies the shared pages, this process keeps its own (and its
        # caches) and only makes them writable again, once the first sample says the child is done
        def prefault() -> tuple[int, float, str]:
            return break_copy_on_write(exclusive=True) if options.prefault else (0, 0.0, "off")

        with FifoScheduling(loop.rt_priority) as fifo:
            return _control_process(loop, ticks, sync, shared, pid, read_fd, prefault, guard,
                                    fifo, options)
    finally:
        if options.pin and len(cpus) >= 2:
            _pin(*cpus)
        os.close(read_fd)
        _reap(pid)
        shared.close()


def _prefault_report(prefault: tuple[int, float, str]) -> dict:
    copied, seconds, reason = prefault
    return {"bytes": copied, "seconds": seconds, "reason": reason}


def idle_cpus(sample_s: float = 0.1) -> float | None:
    """How many of this process's CPUs were idle over the next ``sample_s`` [s] (the sum of
    their idle fractions, ``/proc/stat``); None where that cannot be read."""
    cpus = _cpus()
    if not cpus:
        return None

    def read() -> dict[int, tuple[int, int]]:
        out = {}
        with open("/proc/stat") as stat:
            for line in stat:
                name, *fields = line.split()
                if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
                    ticks = [int(x) for x in fields]
                    out[int(name[3:])] = (ticks[3] + ticks[4], sum(ticks))  # idle + iowait
        return out

    try:
        before = read()
        time.sleep(sample_s)
        after = read()
    except (OSError, ValueError, IndexError):
        return None
    idle = 0.0
    for cpu, (idle1, total1) in after.items():
        idle0, total0 = before.get(cpu, (idle1, total1))
        if total1 > total0:
            idle += (idle1 - idle0) / (total1 - total0)
    return idle


#: idle CPUs [count] the two-process loop needs to be chosen by ``processes="auto"``: measured,
#: two processes on cores busy with other work ran slower than one (realtime factor 1.03-1.10
#: and 64-125 missed deadlines, against 1.4-2.2 serial), on two free cores 3.7 (serial 2.2)
AUTO_IDLE_CPUS = 1.6


def auto_processes(sample_s: float = 0.1) -> tuple[int, str]:
    """2 when two of this process's CPUs are idle (:data:`AUTO_IDLE_CPUS`), else 1; with the
    reason, for the report."""
    if not (hasattr(os, "fork") and hasattr(os, "eventfd")):
        return 1, "auto: os.fork and os.eventfd are not available"
    idle = idle_cpus(sample_s)
    if idle is None:
        return 1, "auto: the CPU load cannot be read"
    n = len(_cpus())
    if idle >= AUTO_IDLE_CPUS:
        return 2, f"auto: {idle:.1f} of {n} CPUs idle"
    return 1, f"auto: {idle:.1f} of {n} CPUs idle, two processes need {AUTO_IDLE_CPUS:g}"


def _pin(*cpus: int) -> None:
    try:
        os.sched_setaffinity(0, set(cpus))
    except OSError:
        pass


def _cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def _stop_at(loop) -> list:
    """The objects the plant side refers to but does not own."""
    side = [loop, loop.log, loop.robot, loop.controller, loop.estimator, loop.load,
            loop.conditions, loop.on_tick]
    return side + ([loop.stack] if loop.stack is not None else [])


def _reap(pid: int) -> None:
    try:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done == 0:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    except ChildProcessError:
        pass


def _send(fd: int, payload: bytes) -> None:
    view = memoryview(len(payload).to_bytes(8, "little") + payload)
    while view:
        view = view[os.write(fd, view):]


def _receive(fd: int, alive: Callable[[], str], timeout_s: float) -> bytes:
    chunks, need, header = [], None, b""
    deadline = time.monotonic() + timeout_s
    while True:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if not ready:
            if time.monotonic() > deadline:
                raise SimulationError(f"parallel loop: the plant process sent no state in "
                                      f"{timeout_s:g} s")
            problem = alive()
            if problem:
                raise SimulationError(f"parallel loop: {problem}")
            continue
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            raise SimulationError("parallel loop: the plant process closed its pipe early")
        if need is None:
            header += chunk
            if len(header) < 8:
                continue
            need, chunk = int.from_bytes(header[:8], "little"), header[8:]
        chunks.append(chunk)
        need -= len(chunk)
        if need <= 0:
            return b"".join(chunks)


def _plant_process(loop, ticks, stop, sync, shared, readings_io, fd, prefault, sensors,
                   fifo, options: ParallelOptions) -> None:
    """The plant side: step, sense (``sensors``: the loop's sensors, or what its guard
    wraps), log the plant's columns, check the stop condition (``fifo``: the process's
    :class:`FifoScheduling`, released between ticks)."""
    ints = shared.ints
    parent = os.getppid()

    def alive() -> str:
        return "" if os.getppid() == parent else "the controller's process ended"

    outcome: dict = {"status": "done", "reason": "", "error": "",
                     "prefault": _prefault_report(prefault), "scheduler": fifo.applied}
    try:
        plant, log = loop.plant, loop.log
        a = log.columns()
        contacts = loop.robot.contacts
        names = [c.name for c in contacts]
        rows = loop.contact_rows(plant)
        loaded = loop.loaded_threshold()
        # the plant steps with a placeholder queued in its delay line, then the
        # controller's command u_k replaces it (amend_last_command)
        placeholder = plant.last_queued_command()
        layouts_sent = 0
        staging = np.zeros_like(shared.sample)
        prepare = getattr(stop, "prepare", None)
        # the next sample is read while the controller computes; a stop undoes that read
        # (the sensors' own snapshot where they have one: ~2 us instead of ~5 a tick)
        own = hasattr(sensors, "snapshot") and hasattr(sensors, "restore")
        sensors_state = (None if not options.speculative_read else
                         _OwnSnapshot(sensors) if own else
                         _StateSync([sensors], [*_stop_at(loop), plant, plant.data]))

        def sense(out: np.ndarray) -> int:
            nonlocal layouts_sent
            version = readings_io.pack(sensors.read(), out)
            if version >= layouts_sent:
                blob = pickle.dumps(readings_io.layouts)
                if len(blob) > _MAX_LAYOUT_BYTES:
                    raise SimulationError("parallel loop: the readings' layout is too large")
                shared.layouts[:len(blob)] = np.frombuffer(blob, np.uint8)
                layouts_sent = len(readings_io.layouts)
                ints[_LAYOUT] = (layouts_sent << 32) | len(blob)
            return version

        def publish(version: int, k: int) -> None:
            ints[_VERSION] = version  # the layout of this sample
            shared.samples.post(k + 1)

        publish(sense(shared.sample), 0)
        clock = time.thread_time if options.cpu_clock else time.perf_counter
        # [s] step + plant columns, prepared stop + read ahead, wait, target + stop + send
        spent = [0.0] * 5
        for k in range(ticks):
            t0 = clock()
            try:
                applied = plant.step(placeholder)
            except SimulationError as e:
                outcome.update(status="error", reason=f"simulation error: {e}", failed_tick=k)
                break
            loop.io.applied = applied
            row = log.next_row()
            record_plant_row(plant, a, row, rows, contacts, loaded, applied)
            t1 = clock()
            if prepare is not None:
                prepare(loop)
            last = k + 1 == ticks
            if sensors_state is not None and not last:
                before = sensors_state.capture()
                version = sense(staging)
            fifo.release()
            t2 = clock()
            shared.commands.wait(k + 1, alive)
            t3 = clock()
            # the controller's row k is in the shared log; its command joins the delay line
            tau = shared.tau
            plant.amend_last_command(tau)
            placeholder[:] = tau
            code = int(ints[_MODE])
            if code >= log.mode_count:  # a new mode: its name, as the controller coded it
                log.mode_code(bytes(shared.mode_name[: ints[_MODE_NAME_LEN]]).decode())
            active = [names[j] for j in ints[_ACTIVE: _ACTIVE + ints[_NACTIVE]].tolist()]
            record_com_target(loop, plant, a, row, rows, active, shared.com_offset,
                              shared.com_des)
            loop.tick += 1
            if stop is not None:
                reason = stop(loop)
                if reason:
                    outcome.update(status="stopped", reason=reason)
                    if sensors_state is not None and not last:
                        sensors_state.apply(before)  # the serial loop reads no further sample
                    break
            if not last:
                if sensors_state is not None:
                    shared.sample[:] = staging
                else:
                    version = sense(shared.sample)
                publish(version, k + 1)
            t4 = clock()
            spent[0] += t1 - t0
            spent[1] += t2 - t1
            spent[2] += t3 - t2
            spent[3] += t4 - t3
            spent[4] += t4 - t0
        outcome["seconds"] = dict(zip(("step_and_log", "ahead", "wait", "stop_and_send", "total"),
                                      spent))
    except BaseException as e:  # noqa: BLE001
        outcome.update(status="failed", error="".join(traceback.format_exception(e)))
    try:
        extra = (loop.tick, loop.target_bias)
        payload = sync.dumps((outcome, sync.capture(), extra))
    except BaseException as e:  # noqa: BLE001
        outcome.update(status="failed", error="".join(traceback.format_exception(e)))
        payload = pickle.dumps((outcome, None, None))
    # the samples published stay readable (after a failed step, the serial loop has read
    # that tick's sample and computed its command); then the parent is woken
    ints[_ENDED] = ints[_SAMPLES]
    shared.samples.post(_END)
    _send(fd, payload)


def _control_process(loop, ticks, sync, shared, pid, fd, prefault, guard, fifo,
                     options: ParallelOptions) -> str:
    """The controller side, in the parent (``guard``: the sensor guard the raw readings go
    through, or None; ``prefault()`` runs once the first sample is in; ``fifo``: the
    process's :class:`FifoScheduling`, released between ticks); then the plant side's state
    written back."""
    ints = shared.ints
    log = loop.log
    index = {c.name: j for j, c in enumerate(loop.robot.contacts)}
    loaded = loop.loaded_threshold()
    layouts: list = []
    tick0, dt = loop.tick, loop.dt
    hooks = list(loop.on_tick)  # all declared controller_side (fallback_reason)

    def alive() -> str:
        done, status = os.waitpid(pid, os.WNOHANG)
        return "" if done == 0 else f"the plant process ended (wait status {status})"

    last_row = None  # the log's marker before the tick in flight, to undo it on an error
    first_row = log.n
    clock = time.thread_time if options.cpu_clock else time.perf_counter
    spent = [0.0] * 4  # [s] wait, receive, control + its columns + send, all
    prefaulted = (0, 0.0, "no tick")
    for k in range(ticks):
        fifo.release()
        t0 = clock()
        shared.samples.wait(k + 1, alive)
        if k == 0:
            prefaulted = prefault()
            t0 = clock()
        t1 = clock()
        if ints[_SAMPLES] >= _END and ints[_ENDED] < k + 1:  # the plant side ended before
            # it published this tick's sample (stopped, failed or at an error)
            break
        if (ints[_LAYOUT] >> 32) > len(layouts):
            size = int(ints[_LAYOUT] & 0xFFFFFFFF)
            layouts = [_Readings.unpacker(layout)
                       for layout in pickle.loads(bytes(shared.layouts[:size]))]
        readings = layouts[int(ints[_VERSION])](shared.sample)
        if guard is not None:
            readings = guard.guard(readings)
        t = (tick0 + k) * dt
        t2 = clock()
        for hook in hooks:  # controller-side hooks, as ClosedLoop.step runs them
            hook(loop, t)
        out, com_des, times = loop.control(readings, t)
        tau = out.tau
        if not math.isfinite(float(np.dot(tau, tau))):
            raise SimulationError(
                f"parallel loop: non-finite command at t = {t:.3f} s; the serial loop stops "
                "before the plant's step, which the plant's process has taken already: rerun "
                "with processes=1")
        last_row = log.marker()
        loop.record_control(log, t, out, readings, times, loaded)
        code = int(log.columns()["mode"][log.n - 1])
        if log.mode_count > last_row.modes:  # a new mode: the plant side learns its name
            name = log.mode_name(code).encode()[:64]
            shared.mode_name[: len(name)] = np.frombuffer(name, np.uint8)
            ints[_MODE_NAME_LEN] = len(name)
        ints[_MODE] = code
        active = [index[c] for c in loop.controller.active_contacts]
        ints[_ACTIVE: _ACTIVE + len(active)] = active
        ints[_NACTIVE] = len(active)
        shared.tau[:] = tau
        shared.com_offset[:] = loop.com_offset
        shared.com_des[:] = com_des
        shared.commands.post(k + 1)
        t3 = clock()
        spent[0] += t1 - t0
        spent[1] += t2 - t1
        spent[2] += t3 - t2
        spent[3] += t3 - t0
    outcome, states, extra = sync.loads(_receive(fd, alive, options.timeout_s))
    loop.parallel_seconds = {
        "controller": dict(zip(("wait", "receive", "control_and_send", "total"), spent)),
        "plant": outcome.get("seconds", {}),
        "prefault": {"controller": _prefault_report(prefaulted),
                     "plant": outcome.get("prefault", {})}}
    loop.scheduler_used = {"controller": fifo.applied,
                           "plant": outcome.get("scheduler", "unknown")}
    if outcome["status"] == "failed":
        raise SimulationError(f"parallel loop: the plant process failed:\n{outcome['error']}")
    sync.apply(states)
    loop.tick, loop.target_bias = extra
    # the serial loop records no row for the tick whose plant step failed: the controller's
    # row of that tick is undone if it was recorded (the controller may have seen the plant
    # side end first, its last row then the tick before, which stays)
    if (outcome["status"] == "error" and last_row is not None
            and last_row.rows == first_row + outcome["failed_tick"] and log.n > last_row.rows):
        log.undo(last_row)
    return outcome["reason"]
