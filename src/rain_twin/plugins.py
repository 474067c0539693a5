"""Your own COAC and localiser, named by dotted path: the interfaces and how a path resolves.

A scenario names a COAC (``[policy] coac``, an ``[[events]]`` rebind) or a localiser
(``[localization] recognizer``) either by a built-in name or by a dotted path
``"module:Class"`` (or ``"module.Class"``). The module is looked for first in the
scenario file's folder, then on ``sys.path``; ``module`` may also be a ``.py`` file name
in that folder. The class must implement the interface below; a path that does not
import, or a class that does not implement it, is a :class:`~rain_twin.core.errors.UserError`
(one line naming the file and the class, exit 2 from the CLI). What the class shows is checked
at load: which operations are processes (generator functions, :data:`ICOAC_OPERATIONS`) and the
parameters of each (``inspect.signature``); what only shows when it runs (a process result that
is no generator, a yield that is no ``Wait``) the TMote's main process checks as it runs it
(tmote/main_process.py ``PudpProcess._coac_process``).

The interfaces are the ones the real parts have (docs/guide/python.md has complete examples):

* :class:`ICoac` -- CRTK's ``icoac`` (A.1.1, §4.1.3): what the TMote's main process calls.
  A COAC is constructed as ``cls(bus, memory, **coac_kwargs)`` with the robot's
  :class:`I2CMaster` (the TMote's bus to PSoC_APF 0x11, PSoC_GRP 0x10) and the
  :class:`~rain_twin.tmote.coac.CoacMemory` every COAC variant of one robot shares
  (so a rebind keeps the goal and the localisation tables). Subclassing
  :class:`~rain_twin.tmote.coac.CoacBase` gives everything but ``COAC_start``.
* :class:`FrameLocaliser` -- the visual server's recogniser (§5.3): it gets each
  (webcam-processed) overhead frame and the robots' last poses, and returns fixes in the
  world frame. Constructed as ``cls(setup)`` with a :class:`LocaliserSetup`.
* :class:`PoseLocaliser` -- for truth mode: it gets the true poses and returns fixes
  (the built-in adds the recogniser's measured noise). Constructed as ``cls(setup)``.

This module imports nothing of the world: a plug-in sees what its real counterpart sees.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rain_twin.core.errors import UserError

Pose = tuple[float, float, float]          # (x_m, y_m, theta_rad), world frame


@runtime_checkable
class I2CMaster(Protocol):
    """The TMote's I2C master (hardware/i2c.py ``I2CBus``): each call is a process that
    clocks the bits on simulated time, ``ok = yield from bus.write(addr, data)``."""

    def write(self, addr: int, data: bytes) -> Generator[Any, None, bool]: ...

    def read(self, addr: int, n: int) -> Generator[Any, None, bytes]: ...


@runtime_checkable
class ICoac(Protocol):
    """CRTK's ``icoac`` (A.1.1): ``COAC_start`` and ``COAC_setGoalInt`` are processes."""

    def COAC_initParam(self, IdBot: int, numRobot: int) -> None: ...

    def COAC_start(self) -> Generator[Any, None, int]: ...

    def COAC_setGoalInt(self, status: bytes, threshold: int, len_: int) -> Generator[Any, None, bool]: ...

    def COAC_robPositionInt(self, idBot: int, status: bytes, len_: int) -> None: ...

    def COAC_robotIdentification(self) -> int: ...

    def COAC_robotRecognized(self) -> int: ...


class FixLike(Protocol):
    """One recognised robot (vision/recognizer.py ``Fix`` is one)."""

    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class LocaliserSetup:
    """What a localiser is built with: the robots, the camera calibration and the marker
    views of the robot database (vision mode; None in truth mode), and its own generator
    of the run's seed tree."""

    robot_ids: tuple[int, ...]
    calibration: Any = None
    markers: Mapping[int, Sequence[tuple[float, np.ndarray]]] | None = None
    rng: np.random.Generator | None = None


@runtime_checkable
class FrameLocaliser(Protocol):
    """Recognises robots in one overhead frame (RGB, H x W x 3 uint8)."""

    def detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list[FixLike]: ...


@runtime_checkable
class PoseLocaliser(Protocol):
    """Localises from the true poses (truth mode): returns the fixes to send."""

    def locate(self, t_s: float, true_poses: Mapping[int, Pose]) -> list[FixLike]: ...


def is_dotted(name: str) -> bool:
    """Whether ``name`` is a dotted path rather than a built-in name."""
    return ":" in name or "." in name


def _split(path: str, what: str) -> tuple[str, str]:
    if ":" in path:
        mod, _, attr = path.partition(":")
    else:
        mod, _, attr = path.rpartition(".")
    if not mod or not attr or not attr.isidentifier():
        raise UserError(f"{what} = {path!r}: expected 'module:Class' (or 'module.Class')")
    return mod, attr


def _import(mod: str, base_dir: Path | None, what: str, path: str) -> Any:
    if base_dir is not None:
        file = base_dir / (mod if mod.endswith(".py") else mod.replace(".", "/") + ".py")
        if file.is_file():
            key = f"rain_twin_plugin_{abs(hash(str(file.resolve())))}_{file.stem}"
            if key in sys.modules:
                return sys.modules[key]
            spec = importlib.util.spec_from_file_location(key, file)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            sys.modules[key] = module
            try:
                spec.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[key]
                raise UserError(f"{what} = {path!r}: {file} does not import "
                                f"({type(exc).__name__}: {exc})") from None
            return module
    try:
        return importlib.import_module(mod[:-3] if mod.endswith(".py") else mod)
    except ModuleNotFoundError as exc:
        where = f"{base_dir} or " if base_dir is not None else ""
        raise UserError(f"{what} = {path!r}: no module {exc.name!r} in {where}sys.path") from None
    except Exception as exc:
        raise UserError(f"{what} = {path!r}: module {mod!r} ({_module_file(mod)}) does not import "
                        f"({type(exc).__name__}: {exc})") from None


# What each icoac operation must be (A.1.1, as tmote/main_process.py calls it): whether it is a
# process (a generator function, run by ``yield from``; tmote/main_process.py) and the positional
# parameters it is called with after ``self``.
ICOAC_OPERATIONS: dict[str, tuple[bool, tuple[str, ...]]] = {
    "COAC_initParam": (False, ("IdBot", "numRobot")),
    "COAC_start": (True, ()),
    "COAC_setGoalInt": (True, ("status", "threshold", "len_")),
    "COAC_robPositionInt": (False, ("idBot", "status", "len_")),
    "COAC_robotIdentification": (False, ()),
    "COAC_robotRecognized": (False, ()),
}


def plugin_file(cls: type) -> str:
    """Where ``cls`` is defined (its source file, else its module's name), for a message."""
    try:
        return inspect.getsourcefile(cls) or inspect.getfile(cls)
    except (TypeError, OSError):
        return getattr(cls, "__module__", "?")


# The localiser's methods (FrameLocaliser, PoseLocaliser): plain methods, with these parameters after self.
LOCALISER_OPERATIONS: dict[str, tuple[str, ...]] = {
    "detect": ("image", "predicted"),
    "locate": ("t_s", "true_poses"),
}


def _module_file(mod: str) -> str:
    """Where ``mod`` would be imported from, for a message."""
    try:
        spec = importlib.util.find_spec(mod)
    except Exception:              # a parent package that raised again: name the module only
        spec = None
    return (spec.origin if spec is not None and spec.origin else mod)


def _operation_problem(cls: type, name: str) -> str | None:
    """What is wrong with ``cls.name`` as the icoac operation ``name``, or None."""
    process, params = ICOAC_OPERATIONS[name]
    return _method_problem(cls, name, process, params)


def _method_problem(cls: type, name: str, process: bool, params: tuple[str, ...]) -> str | None:
    """What is wrong with ``cls.name`` as a method with ``params`` (after self) that is (or is
    not) a process, or None."""
    raw = inspect.getattr_static(cls, name)
    takes_self = inspect.isfunction(raw)       # a plain function in the class: its first parameter is self
    fn = raw.__func__ if isinstance(raw, (staticmethod, classmethod)) else raw
    call = f"{name}(self{''.join(', ' + p for p in params)})"
    if process and not inspect.isgeneratorfunction(fn):
        return (f"{call} must be a process: a generator function that yields rain_twin.sim.contiki.Wait "
                f"(or `yield from` the bus) and returns its result; it is a plain function")
    if not process and inspect.isgeneratorfunction(fn):
        return (f"{call} must be a plain method that returns its result (it is called, not run as a process); "
                f"it is a generator")
    try:
        sig = inspect.signature(getattr(cls, name))
    except (TypeError, ValueError):
        return None                      # a builtin or C callable: nothing to check
    try:
        sig.bind(*([None] * (len(params) + takes_self)))
    except TypeError as exc:
        return f"expected {call}, got {name}{sig} ({exc})"
    return None


def _missing(cls: type, proto: type) -> list[str]:
    wanted = [n for n in vars(proto) if not n.startswith("_") and callable(getattr(proto, n))]
    return [n for n in wanted if not callable(getattr(cls, n, None))]


def resolve_coac(path: str, base_dir: Path | str | None = None, *, what: str = "policy.coac") -> type:
    """The COAC class named by ``path``; UserError unless it implements :class:`ICoac`."""
    mod, attr = _split(path, what)
    module = _import(mod, Path(base_dir) if base_dir else None, what, path)
    cls = getattr(module, attr, None)
    if not inspect.isclass(cls):
        raise UserError(f"{what} = {path!r}: module {mod!r} has no class {attr!r}")
    missing = _missing(cls, ICoac)
    if missing:
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} does not implement icoac "
                        f"(missing {', '.join(missing)}; "
                        f"subclass rain_twin.tmote.coac.CoacBase)")
    if inspect.isabstract(cls) or getattr(cls, "COAC_start", None) is (
            importlib.import_module("rain_twin.tmote.coac").CoacBase.COAC_start):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} does not implement COAC_start")
    from rain_twin.tmote.crtk import Component
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} is not a CRTK component "
                        f"(subclass rain_twin.tmote.coac.CoacBase)")
    for name in ICOAC_OPERATIONS:
        problem = _operation_problem(cls, name)
        if problem:
            raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr}: {problem}")
    return cls


def build_coac(cls: type, bus: Any, memory: Any, kwargs: Mapping[str, Any], path: str) -> Any:
    """``cls(bus, memory, **kwargs)``, with a construction failure reported as the plug-in's."""
    try:
        return cls(bus, memory, **kwargs)
    except Exception as exc:
        raise UserError(f"coac {path!r}: {plugin_file(cls)}: class {cls.__name__}: cls(bus, memory, **coac_kwargs) "
                        f"failed ({type(exc).__name__}: {exc})") from None


def resolve_localiser(path: str, base_dir: Path | str | None = None, *,
                      what: str = "localization.recognizer") -> type:
    """The localiser class named by ``path``; UserError unless it implements
    :class:`FrameLocaliser` (``detect``) or :class:`PoseLocaliser` (``locate``)."""
    mod, attr = _split(path, what)
    module = _import(mod, Path(base_dir) if base_dir else None, what, path)
    cls = getattr(module, attr, None)
    if not inspect.isclass(cls):
        raise UserError(f"{what} = {path!r}: module {mod!r} has no class {attr!r}")
    if not (callable(getattr(cls, "detect", None)) or callable(getattr(cls, "locate", None))):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} is not a localiser (it needs "
                        f"detect(image, predicted) for frames, or locate(t_s, true_poses) for truth mode)")
    for name, params in LOCALISER_OPERATIONS.items():
        if callable(getattr(cls, name, None)):
            problem = _method_problem(cls, name, False, params)
            if problem:
                raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr}: {problem}")
    return cls


def build_localiser(cls: type, setup: LocaliserSetup, path: str) -> Any:
    """``cls(setup)``, with a construction failure reported as the plug-in's."""
    try:
        return cls(setup)
    except Exception as exc:
        raise UserError(f"localization.recognizer = {path!r}: {plugin_file(cls)}: class {cls.__name__}: "
                        f"cls(setup) failed "
                        f"({type(exc).__name__}: {exc})") from None
